"""Baseline: a finite-time distributed observer in the style of Silm, Ushirobira, Efimov, Richard
and Michiels ("A note on distributed finite-time observers", IEEE TAC 64(2), 2019).

Reconstructed, not transcribed: the paper's text was not available (see
``/work/shared/research/baselines.md``, section 2). What is known of it (from the seed paper and
the abstracts): homogeneity-based, the error vanishes in finite time on a strongly connected
digraph, and with a 0.27 s delay it stays bounded. The design below keeps those ingredients,
homogeneous (sign-power) output injection in observability coordinates of the locally
observable part and sign-power consensus for the rest, written as a cascade so that each part
is a known construction. With ``⌈v⌋^a := sign(v) |v|^a`` elementwise, agent ``i`` runs:

1. **Local part, one chain per output channel** (the plan's channels: every output row that
   adds rank, in its observer-canonical coordinates ``z = T_alpha x`` of
   :mod:`topology.observability`, where ``z_q' = a_{r-1-q} y + z_{q+1}`` and ``y = z_0``).
   The homogeneous observer of Perruquetti, Floquet and Moulay (IEEE TAC 2008) is

   .. math::

       \\dot{\\hat z}_q = a_{r-1-q}\\, y + \\hat z_{q+1}
           + l_q \\lceil y - \\hat z_0 \\rfloor^{\\alpha_{q+1}},
       \\qquad \\alpha_q = q\\alpha - (q - 1),\\ q = 1..r,\\ \\hat z_r := 0,

   so the channel error ``e = z - z_hat`` obeys ``e_q' = e_{q+1} - l_q ⌈e_0⌋^{alpha_{q+1}}``
   exactly, whatever the plant does: a homogeneous system of degree ``alpha - 1 < 0``, which is
   finite-time stable for ``alpha`` close enough to 1 when ``s^r + l_0 s^{r-1} + ... + l_{r-1}``
   is Hurwitz (its roots are the ``poles``). Using ``y`` itself in the ``a``-terms (rather than
   ``z_hat_0``, as baselines.md sketches) is what makes the error dynamics independent of the
   plant; ``alpha > 1 - 1/r`` keeps every exponent positive. For ``r = 1`` the error is
   ``e' = -l ⌈e⌋^alpha``, exactly zero from ``T = |e(0)|^{1-alpha} / ((1-alpha) l)`` on.
2. **Unobservable part by consensus.** With ``basis_i`` (orthonormal rows of the observable
   subspace) and ``U_i`` (orthonormal rows of its complement, from the SVD of ``basis_i``), the
   estimate is ``x_hat_i = basis_i^T v_hat_i + U_i^T w_hat_i`` with ``v_hat_i`` the least-squares
   solution of ``T_alpha basis_i^T v = z_hat`` (exact when channels overlap, too), and

   .. math::

       \\dot{\\hat w}_i = U_i A \\hat x_i
           + \\gamma \\left\\lceil U_i \\sum_j W_{ij}
           \\left(\\hat x_j(t - \\tau_{ij}) - \\hat x_i\\right) \\right\\rfloor^{\\beta},
       \\qquad W = \\mathrm{adjacency}^T.

   This is Han et al.'s coupling (:mod:`.luenberger`) in the limit ``k -> infinity``, where
   ``M_i`` only acts on the unobservable coordinates (there it is ``I``), with the elementwise
   sign-power of the reconstructed Silm et al. consensus. (The isotropic power
   ``v ||v||^{beta-1}`` gave the same errors within 10 % in a check.)

For ``alpha = beta = 1`` all of this is linear; :meth:`FiniteTimeMethod.design_report` gives the
spectrum of that linear limit (a cascade: the chains' poles plus the consensus modes). No
finite-time proof for the coupled network is claimed: the order-1 chains provably vanish in
finite time, the rest was measured (``docs/baselines.md``): delay-free on the paper example the
error falls at about 3.6/s (twice the linear limit's 2/s) down to a floor of ~3e-7 at
t = 6 s, which the fixed step leaves in the order-5 chains; it is not machine zero.

Defaults: ``alpha = 0.95`` (``beta = alpha``), chain poles evenly spread from -2 to -6, and
``gamma = 5``; ``[baselines.finite_time]`` overrides ``alpha``, ``beta``, ``poles`` (the rule of
:func:`.options.pole_set`, per channel of order ``r``), ``gamma``, ``x0_range`` and
``hold``. Smaller ``alpha`` converges sooner but chatters more: the floor grows quickly as
``alpha`` falls (on the paper example about 1e-5 for 0.9 versus 3e-7 for 0.95 at
``dt = 1e-3``).

Messages, initial estimates, the timing of the steps and the cores' plumbing are the
full-state baselines' common ones (:mod:`.fullstate`: ``n`` floats per edge per sample; the
step ``[t_{k-1}, t_k]`` taken in ``observe(k)`` with the output interpolated and the
neighbours' estimates extended along their newest slope). The sign-powers are not Lipschitz
at 0, so the RK4 step (four stage evaluations) is fixed, never adaptive: near 0 the error
chatters at a level set by ``dt`` instead of stalling the step size.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdo.agent.baselines import options as opt
from fdo.agent.baselines.fullstate import (
    STAGES_CUBIC,
    STAGES_LINEAR,
    FullStateAgent,
    FullStateMethod,
    frozen,
    spectrum_report,
)
from fdo.agent.baselines.options import number_option, option_error, pole_set
from fdo.agent.core import SystemSpec
from fdo.topology.observability import Channel, agent_observability
from fdo.topology.routes import in_neighbours
from fdo.types import Array, IntArray

__all__ = [
    "SECTION",
    "FiniteTimeAgent",
    "FiniteTimeDesign",
    "FiniteTimeMethod",
    "chain_exponents",
    "chain_gains",
    "design_agent",
    "linear_error_matrix",
]

SECTION = "finite_time"


def chain_gains(poles: Array) -> Array:
    """``l_0 .. l_{r-1}``: ``s^r + l_0 s^{r-1} + ... + l_{r-1} = prod (s - p)``."""
    return np.asarray(np.real(np.poly(poles))[1:], dtype=np.float64)


def chain_exponents(alpha: float, r: int) -> Array:
    """``alpha_q = q alpha - (q - 1)`` for ``q = 1 .. r``."""
    q = np.arange(1, r + 1, dtype=np.float64)
    return np.asarray(q * alpha - (q - 1), dtype=np.float64)


@dataclass(frozen=True)
class FiniteTimeDesign:
    """One agent's structure: its chains, the split ``x = basis^T v + U^T w`` and the gains.

    The agent's state is ``s = [z_hat (all chains, nz); w_hat (nw)]``; ``x_hat = X s``.
    """

    channels: tuple[Channel, ...]
    poles: tuple[Array, ...]  # per channel
    n_i: int
    U: Array  # (nw, n)
    X: Array  # (n, nz + nw)
    l: Array  # (nz,) chain gains
    ex: Array  # (nz,) chain exponents
    a: Array  # (nz,) the a_{r-1-q} of each chain coordinate
    row_of: IntArray  # (nz,) the output row feeding each chain coordinate
    head: IntArray  # (nz,) the position of its chain's z_hat_0 in s
    shift: Array  # (nz, nz) z_hat_{q+1} within each chain

    @property
    def T_z(self) -> Array:
        """The chains' coordinates ``z = T_z x`` (every channel's ``T_alpha``, stacked)."""
        return np.vstack([ch.T_alpha for ch in self.channels])

    @property
    def nz(self) -> int:
        return int(self.l.size)

    @property
    def nw(self) -> int:
        return int(self.U.shape[0])


def design_agent(
    A: Array, C_i: Array, i: int, poles: Sequence[float], alpha: float
) -> FiniteTimeDesign:
    ob = agent_observability(A, C_i, i)
    basis = ob.basis
    _, _, Vt = np.linalg.svd(basis, full_matrices=True)
    U = np.asarray(Vt[basis.shape[0] :], dtype=np.float64)
    T = ob.T_alpha
    X_z = basis.T @ np.linalg.pinv(T @ basis.T)
    X = np.hstack([X_z, U.T])
    parts: dict[str, list[Array]] = {k: [] for k in ("l", "ex", "a")}
    rows: list[IntArray] = []
    heads: list[IntArray] = []
    chain_poles = []
    nz = T.shape[0]
    shift = np.zeros((nz, nz))
    off = 0
    for ch in ob.channels:
        r = ch.order
        if alpha <= 1 - 1 / r:
            raise option_error(
                SECTION, "alpha", f"a number in ({1 - 1 / r:g}, 1] (agent {i} has order {r})", alpha
            )
        p = pole_set(poles, r, SECTION)
        chain_poles.append(p)
        parts["l"].append(chain_gains(p))
        parts["ex"].append(chain_exponents(alpha, r))
        parts["a"].append(np.asarray(ch.a[::-1], dtype=np.float64))
        rows.append(np.full(r, ch.row, dtype=np.int64))
        heads.append(np.full(r, off, dtype=np.int64))
        shift[off : off + r - 1, off + 1 : off + r] = np.eye(r - 1)
        off += r
    return FiniteTimeDesign(
        channels=ob.channels,
        poles=tuple(chain_poles),
        n_i=ob.n_i,
        U=U,
        X=np.asarray(X, dtype=np.float64),
        l=np.concatenate(parts["l"]),
        ex=np.concatenate(parts["ex"]),
        a=np.concatenate(parts["a"]),
        row_of=np.concatenate(rows),
        head=np.concatenate(heads),
        shift=shift,
    )


def linear_error_matrix(
    A: Array, designs: Sequence[FiniteTimeDesign], adjacency: Any, gamma: float
) -> Array:
    """The stacked error dynamics of the linear limit ``alpha = beta = 1`` (delay-free).

    Per agent ``eps = s_true - s_hat``: ``eps_z' = (shift - l e_head^T) eps_z`` and
    ``eps_w' = U A e_i + gamma U sum_j W_ij (e_j - e_i)`` with ``e_i = X eps_i``.
    """
    sizes = [d.nz + d.nw for d in designs]
    off = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    F = np.zeros((off[-1], off[-1]))

    def embed(i: int) -> Array:
        E = np.zeros((A.shape[0], off[-1]))
        E[:, off[i] : off[i + 1]] = designs[i].X
        return E

    Ex = [embed(i) for i in range(len(designs))]
    for i, d in enumerate(designs):
        o = off[i]
        Fz = d.shift.copy()
        Fz[np.arange(d.nz), d.head] -= d.l
        F[o : o + d.nz, o : o + d.nz] = Fz
        if d.nw:
            nbrs = in_neighbours(adjacency, i + 1)
            cons = sum((Ex[j - 1] - Ex[i] for j in nbrs), np.zeros_like(Ex[i]))
            F[o + d.nz : off[i + 1]] = d.U @ A @ Ex[i] + gamma * d.U @ cons
    return F


class FiniteTimeAgent(FullStateAgent):
    """One agent's finite-time observer core (the plumbing: :class:`.fullstate.FullStateAgent`).

    The RK4 stages work with ``K = (dt/2) s'``, so that ``s + K_1``, ``s + K_2``, ``s + 2 K_3``
    are the stage points and ``s + (K_1 + 2 K_2 + 2 K_3 + K_4) / 3`` the step. Every
    sign-power term ``(dt/2) g ⌈v⌋^a`` is computed as ``⌈((dt/2) g)^{1/a} v⌋^a``, with the
    factor folded into the matrices that make ``v``. Both choices only save numpy calls, which
    at this size cost about a microsecond each whatever their length.
    """

    def __init__(
        self,
        spec: SystemSpec,
        d: FiniteTimeDesign,
        beta: float,
        gamma: float,
        hold: str,
        i: int,
        initial: dict[int, Array],
    ) -> None:
        super().__init__(spec, i, initial, hold)
        self.d = d
        nbrs = self.nbrs
        nz, nw = d.nz, d.nw
        ns = nz + nw
        self.nz, self.ns = nz, ns
        half = spec.dt / 2
        # Per coordinate of s: the exponent and the folded gain of its sign-power term.
        self.ex = np.concatenate([d.ex, np.full(nw, beta)])
        scale = np.concatenate(
            [(half * d.l) ** (1.0 / d.ex), np.full(nw, (half * gamma) ** (1 / beta))]
        )
        # One product gives the linear part of K and the s-dependent part of every sign-power
        # argument: scale * z_hat_0 of the coordinate's chain, and scale * |N_i| U x_hat_i.
        lin = np.zeros((ns, ns))
        lin[:nz, :nz] = d.shift
        lin[nz:] = d.U @ spec.A @ d.X
        own = np.zeros((ns, ns))
        own[np.arange(nz), d.head] = 1.0
        own[nz:] = len(nbrs) * d.U @ d.X
        self.R = np.vstack([half * lin, scale[:, None] * own])
        # And one product of [y_{k-3..k}, sum_j x_hat_j, its slope] gives, per stage time, the
        # rest of the arguments (scale * y of the chain's row; scale * U sum_j x_hat_j at
        # t_{k-1} + theta) and the output terms (dt/2) a y. Rows (part, stage, coordinate).
        m = spec.C[i - 1].shape[0]
        n = spec.n
        sel = np.zeros((ns, m))
        sel[np.arange(nz), d.row_of] = 1.0
        ay = np.concatenate([half * d.a, np.zeros(nw)])
        Uw = np.zeros((ns, n))
        Uw[nz:] = scale[nz:, None] * d.U

        def stage_matrix(W: Array) -> Array:
            Y = np.kron(W, sel)  # (3 ns, 4 m) on H.ravel(), H rows oldest first
            nb = np.vstack([np.hstack([Uw, theta * Uw]) for theta in (0.0, half, 2 * half)])
            args = np.hstack([np.tile(scale, 3)[:, None] * Y, nb])
            outs = np.hstack([np.tile(ay, 3)[:, None] * Y, np.zeros((3 * ns, 2 * n))])
            return np.vstack([args, outs])

        self.stage_linear = stage_matrix(STAGES_LINEAR)
        self.stage_cubic = stage_matrix(STAGES_CUBIC)
        self.X = d.X
        x0 = initial[i]
        self.s = np.concatenate([d.T_z @ x0, d.U @ x0])

    def _K(self, s: Array, b: Array, bias: Array) -> Array:
        """``(dt/2) s'`` at one stage; ``b`` are the stage's argument terms, ``bias`` the output
        terms."""
        ns = self.ns
        r = self.R @ s
        v = b - r[ns:]
        p = np.abs(v)
        np.power(p, self.ex, out=p)
        np.copysign(p, v, out=p)
        p += bias
        p += r[:ns]
        return p

    def _step(self) -> None:
        """RK4 over ``[t_{k-1}, t_k]`` with the interpolated output and the extended neighbours."""
        cubic = self.track.weights() is STAGES_CUBIC
        h = self.hold
        u = np.concatenate((self.track.H.ravel(), h.sum_value, h.sum_slope))
        q = ((self.stage_cubic if cubic else self.stage_linear) @ u).reshape(2, 3, self.ns)
        B, bias = q[0], q[1]
        s = self.s
        K1 = self._K(s, B[0], bias[0])
        K2 = self._K(s + K1, B[1], bias[1])
        K3 = self._K(s + K2, B[1], bias[1])
        K4 = self._K(s + 2.0 * K3, B[2], bias[2])
        K2 += K3
        K2 *= 2.0
        K2 += K1
        K2 += K4
        K2 *= 1.0 / 3.0
        self.s = s + K2
        self.x = frozen(self.X @ self.s)


class FiniteTimeMethod(FullStateMethod):
    """The finite-time baseline: ``n`` floats on every edge at every sample."""

    name = "finite-time"
    #: The ``[baselines.finite_time]`` options (the scenario schema reads the same table).
    section = SECTION
    options = opt.FINITE_TIME

    def _numbers(self, opts: dict[str, Any]) -> None:
        self.alpha = number_option(opts, SECTION, "alpha", 0.0, 1.0)
        self.beta = number_option(opts, SECTION, "beta", 0.0, 1.0, default=self.alpha)

    def _design(self, poles: Sequence[float]) -> None:
        self.designs = [
            design_agent(self.spec.A, Ci, i, poles, self.alpha)
            for i, Ci in enumerate(self.spec.C, 1)
        ]

    def core(self, i: int) -> FiniteTimeAgent:
        return FiniteTimeAgent(
            self.spec, self.designs[i - 1], self.beta, self.gamma, self.hold, i, self.initial
        )

    def linear_error_matrix(self) -> Array:
        return linear_error_matrix(self.spec.A, self.designs, self.spec.adjacency, self.gamma)

    def _law_options(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "beta": self.beta, "gamma": self.gamma}

    def _law_report(self) -> dict[str, Any]:
        """The chains and the spectrum of the linear limit (``alpha = beta = 1``)."""
        return {
            "n_i": [d.n_i for d in self.designs],
            "channels": [
                [
                    {
                        "row": ch.row,
                        "order": ch.order,
                        "poles": [float(v) for v in p],
                        "gains": [float(v) for v in chain_gains(p)],
                        "exponents": [float(v) for v in chain_exponents(self.alpha, ch.order)],
                    }
                    for ch, p in zip(d.channels, d.poles, strict=True)
                ]
                for d in self.designs
            ],
            "linear_limit": spectrum_report(self.linear_error_matrix(), self.spec.dt),
        }
