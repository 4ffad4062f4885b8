"""Baseline: the Luenberger-type distributed observer of Han, Trentelman, Wang and Shen (2019).

Reconstructed, not transcribed: the paper's full text was not available (see
``/work/shared/research/baselines.md``, section 1), so this is the Kim-Shim-Cho structure
extended to digraphs that its abstract and the seed paper describe. Agent ``i`` runs an
``n``-state observer

.. math::

    \\dot{\\hat x}_i = A \\hat x_i + L_i (y_i - C_i \\hat x_i)
        + \\gamma M_i \\sum_j W_{ij} \\left(\\hat x_j(t - \\tau_{ij}) - \\hat x_i\\right),
    \\qquad W = \\mathrm{adjacency}^T,

so ``W[i, j] = 1`` iff ``j`` sends to ``i``. The gains come from the system alone:

- only independent output rows are used (a pivoted QR; ``C_4`` of the paper has collinear rows);
- ``T_i`` (orthogonal, ``T_i = V^T`` of the SVD of ``obsv(A, C_i)``) splits
  ``T_i A T_i^T = [[A_io, 0], [A_ir, A_iu]]``, ``C_i T_i^T = [C_io, 0]`` with ``n_i`` observable
  coordinates;
- ``L_io`` places the poles of ``A_io - L_io C_io`` (``scipy.signal.place_poles`` on the dual
  pair), ``L_i = T_i^T [L_io; 0]``;
- ``(A_io - L_io C_io)^T P_io + P_io (A_io - L_io C_io) = -I``,
  ``P_i = T_i^T diag(k P_io, I) T_i`` and ``M_i = P_i^{-1}``.

Defaults (the tested row of baselines.md): poles evenly spread from -2 to -6
(``linspace(-2, -6, n_i)``), ``k = 10``, ``gamma = 5``. ``[baselines.luenberger]`` overrides
them: ``poles`` (agent ``i`` places the first ``n_i`` values; a list of two values
``[first, last]`` is spread evenly over ``n_i`` poles when ``n_i > 2``), ``k``, ``gamma``,
``x0_range`` and ``hold`` (below).

Delay-free, the stacked error ``e = x_hat - 1 kron x`` obeys

.. math::

    \\dot e = \\left(\\mathrm{blkdiag}(A - L_i C_i)
        - \\gamma\\, \\mathrm{blkdiag}(M_i) (\\mathcal{L} \\otimes I_n)\\right) e,
    \\qquad \\mathcal{L} = \\mathrm{diag}(W \\mathbf 1) - W,

whose eigenvalues give the decay rate (:meth:`LuenbergerMethod.design_report`). The design
has no delay handling: a delayed neighbour estimate biases the error by
``gamma M_i sum_j W_ij (x(t - tau_ij) - x(t))``.

Messages and discretisation (choices of this implementation, shared with
:mod:`.finite_time`):

- every agent sends ``x_hat_i(t_k)`` (``n`` floats, kind ``x``) on each of its out-edges at
  every sample from ``k = 0``;
- ``x_hat_i(0) = 0``, or uniform in ``[-r, r]`` from ``default_rng([seed, 0x1A, i])`` when
  ``x0_range = r > 0``. A neighbour's initial estimate stands for its history before its first
  message arrives (every agent can compute every initial estimate from the seed);
- one classical RK4 step of ``dt`` per sample, taken when the next output sample arrives
  (``observe(k + 1)``), so the output between samples is interpolated rather than held:
  linearly, or by the cubic through ``y_{k-2} .. y_{k+1}`` when the scenario's
  ``observer.interpolation`` is ``cubic`` (the default; RK4 only needs its value at the
  midpoint). Each neighbour's newest received estimate is extended over the step along the
  slope of its two newest samples (``hold = "linear"``, the default) or held constant
  (``hold = "zero"``). A held value lags by up to one step, and that lag alone leaves an error
  of ``O(dt)`` that decays only as fast as the plant (2e-3 at t = 5 s on the paper example,
  10 % of the observer's own error); the linear extension makes it ``O(dt^2)`` (1e-6);
- the right-hand side is linear, so the RK4 step is a fixed linear map of ``x_hat_i(t_k)`` and
  the stage inputs (``Phi = sum_{p<=4} (dt F)^p / p!``, see :func:`rk4_linear`), precomputed;
- of several messages from one neighbour only the newest sample counts (a late, older one is
  ignored);
- the message of sample ``k`` depends on everything ``estimate(k - 1)`` received, so a core
  must be stepped in lock-step, ``observe(k)`` only after ``estimate(k - 1)``
  (:class:`StepOrder` raises otherwise; the cores say ``lockstep = True``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import block_diag, solve_continuous_lyapunov
from scipy.signal import place_poles

from fdo.agent.baselines import options as opt
from fdo.agent.baselines.options import (
    hold_option,
    number_option,
    pole_set,
    poles_option,
    x0_range_option,
)
from fdo.agent.core import KIND_X, CoreStats, Message, MethodFlow, SystemSpec
from fdo.topology import Plan
from fdo.topology.observability import RANK_TOL, Array, obsv, pivot_rows
from fdo.topology.routes import edges, in_neighbours, is_strongly_connected, out_neighbours

__all__ = [
    "STAGES_CUBIC",
    "STAGES_LINEAR",
    "X0_SALT",
    "Decomposition",
    "LuenbergerAgent",
    "LuenbergerGains",
    "LuenbergerMethod",
    "NeighbourHold",
    "OutputTrack",
    "StepOrder",
    "decompose",
    "design_agent",
    "error_matrix",
    "frozen",
    "full_state_flows",
    "initial_estimate",
    "laplacian",
    "rk4_amplification",
    "rk4_linear",
    "spectrum_report",
]

#: Salt of the initial-estimate draws (shared by both baselines so they start alike).
X0_SALT = 0x1A


#: The output at the RK4 stage times ``t_k, t_k + dt/2, t_{k+1}`` from ``y_{k-2} .. y_{k+1}``:
#: the interpolating line through the last two, or the cubic through all four.
STAGES_LINEAR = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]])
STAGES_CUBIC = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1 / 16, -5 / 16, 15 / 16, 5 / 16], [0.0, 0.0, 0.0, 1.0]]
)


# --- helpers shared with agent/finite_time.py -----------------------------------------------


def initial_estimate(spec: SystemSpec, i: int, x0_range: float) -> Array:
    """``x_hat_i(0)``: zero, or uniform in ``[-r, r]`` keyed by the seed and the agent only."""
    if x0_range <= 0:
        return np.zeros(spec.n)
    rng = np.random.default_rng([spec.seed, X0_SALT, i])
    return np.asarray(rng.uniform(-x0_range, x0_range, spec.n), dtype=np.float64)


def laplacian(adjacency: Any) -> Array:
    """``diag(W 1) - W`` with ``W = adjacency^T`` (row ``i`` sums over ``i``'s in-neighbours)."""
    W = np.asarray(adjacency, dtype=np.float64).T
    return np.asarray(np.diag(W.sum(axis=1)) - W, dtype=np.float64)


def full_state_flows(spec: SystemSpec) -> list[MethodFlow]:
    """``n`` floats on every graph edge at every sample from ``k = 0``."""
    return [MethodFlow(s, d, (s, d), spec.n, 0, KIND_X) for s, d in edges(spec.adjacency)]


def frozen(x: Array) -> Array:
    """``x`` made read-only: the same array is the estimate and every message's payload."""
    x.flags.writeable = False
    return x


class OutputTrack:
    """The four newest output samples, oldest first (zeros before the first ones)."""

    def __init__(self, m: int, interpolation: str) -> None:
        self.cubic = interpolation == "cubic"
        self.H = np.zeros((4, m))
        self.count = 0

    def push(self, y: Array) -> None:
        self.H[:-1] = self.H[1:]
        self.H[-1] = y
        self.count += 1

    def weights(self) -> Array:
        """Rows give ``y(t_k)``, ``y(t_k + dt/2)``, ``y(t_{k+1})`` from the four newest samples
        once ``y_{k+1}`` has been pushed (linear until four samples exist)."""
        return STAGES_CUBIC if self.cubic and self.count >= 4 else STAGES_LINEAR


class NeighbourHold:
    """Each in-neighbour's newest received estimate and the slope of its two newest samples.

    Before the first message a neighbour's initial estimate stands in, as its sample 0 (the
    message of sample 0 carries exactly that value).
    """

    def __init__(
        self, i: int, n: int, dt: float, initial: dict[int, Array], linear: bool, stats: CoreStats
    ) -> None:
        self.id = i
        self.n = n
        self.dt = dt
        self.linear = linear
        self.stats = stats
        self.ids = sorted(initial)
        self.value = {j: initial[j] for j in self.ids}
        self.sample = dict.fromkeys(self.ids, 0)
        self.slope = {j: np.zeros(n) for j in self.ids}
        self.sum_value = self._sum(self.value)
        self.sum_slope = np.zeros(n)

    def _sum(self, d: dict[int, Array]) -> Array:
        if not self.ids:
            return np.zeros(self.n)
        out = d[self.ids[0]]
        for j in self.ids[1:]:  # fixed order: the same rounding in every engine
            out = out + d[j]
        return out

    def take(self, inbox: Sequence[Message]) -> None:
        changed = False
        for m in inbox:
            ok = (
                m.kind == KIND_X
                and m.dest == self.id
                and m.origin in self.sample
                and m.values.shape == (self.n,)
            )
            if not ok:
                self.stats.bad_messages += 1
                continue
            self.stats.messages += 1
            self.stats.floats += m.values.size
            j, s = m.origin, m.sample
            if s <= self.sample[j]:
                continue
            v = np.asarray(m.values, dtype=np.float64)
            if self.linear:
                self.slope[j] = (v - self.value[j]) / ((s - self.sample[j]) * self.dt)
            self.value[j], self.sample[j] = v, s
            changed = True
        if changed:
            self.sum_value = self._sum(self.value)
            if self.linear:
                self.sum_slope = self._sum(self.slope)


class StepOrder:
    """``observe(0), estimate(0), observe(1), estimate(1), ...``: the only order accepted.

    The message of sample ``k`` is ``x_hat_i(t_k)``, which depends on every message handed to
    ``estimate(k - 1)``: unlike the kernel's, it cannot be produced ahead of the estimates. A
    driver that runs ``observe`` ahead would silently change the results, so it is an error.
    """

    def __init__(self, i: int) -> None:
        self.id = i
        self.next = ("observe", 0)

    def _fail(self, call: str, k: int) -> ValueError:
        want, kk = self.next
        return ValueError(
            f"agent {self.id}: {call}({k}) called where {want}({kk}) was due; a full-state "
            "core runs in lock-step (observe(k) only after estimate(k - 1))"
        )

    def observe(self, k: int) -> None:
        if self.next != ("observe", k):
            raise self._fail("observe", k)
        self.next = ("estimate", k)

    def estimate(self, k: int) -> None:
        if self.next != ("estimate", k):
            raise self._fail("estimate", k)
        self.next = ("observe", k + 1)


def rk4_linear(F: Array, dt: float) -> tuple[Array, Array, Array, Array]:
    """One RK4 step of ``x' = F x + u(t)``: ``Phi x + W_a u(t) + W_b u(t + h/2) + W_c u(t + h)``.

    From the stages ``k1 = F x + u_a``, ``k2 = F (x + dt/2 k1) + u_b``,
    ``k3 = F (x + dt/2 k2) + u_b``, ``k4 = F (x + dt k3) + u_c`` and
    ``x+ = x + dt/6 (k1 + 2 k2 + 2 k3 + k4)``:
    ``Phi = I + hF + (hF)^2/2 + (hF)^3/6 + (hF)^4/24``,
    ``W_a = h/6 (I + hF + (hF)^2/2 + (hF)^3/4)``, ``W_b = h/6 (4 I + 2 hF + (hF)^2/2)``,
    ``W_c = h/6 I``.
    """
    n = F.shape[0]
    I = np.eye(n)
    H = dt * F
    H2 = H @ H
    H3 = H2 @ H
    Phi = I + H + H2 / 2 + H3 / 6 + H3 @ H / 24
    W_a = dt / 6 * (I + H + H2 / 2 + H3 / 4)
    W_b = dt / 6 * (4 * I + 2 * H + H2 / 2)
    W_c = dt / 6 * I
    return Phi, W_a, W_b, W_c


# --- the Luenberger-type design -------------------------------------------------------------


@dataclass(frozen=True)
class Decomposition:
    """Orthogonal observability split of one agent: ``x_bar = T x = [x_io; x_iu]``."""

    rows: tuple[int, ...]  # independent output rows used
    T: Array  # (n, n) orthogonal, observable rows first
    n_i: int

    def blocks(self, A: Array, C_i: Array) -> tuple[Array, Array]:
        """``A_io`` and ``C_io`` (of the independent rows)."""
        To = self.T[: self.n_i]
        return To @ A @ To.T, C_i[list(self.rows)] @ To.T


def decompose(A: Array, C_i: Array) -> Decomposition:
    """Independent rows of ``C_i`` and the SVD-based observability decomposition."""
    n = A.shape[0]
    C_i = np.atleast_2d(C_i)
    chosen, _ = pivot_rows(np.zeros((0, n)), C_i)
    rows = tuple(sorted(chosen))
    _, s, Vt = np.linalg.svd(obsv(A, C_i[list(rows)]), full_matrices=True)
    n_i = int(np.sum(s > RANK_TOL * max(1.0, float(s[0]))))
    return Decomposition(rows=rows, T=np.asarray(Vt, dtype=np.float64), n_i=n_i)


@dataclass(frozen=True)
class LuenbergerGains:
    """One agent's gains: ``L_i`` (over all of ``C_i``'s rows) and ``M_i``."""

    decomposition: Decomposition
    poles: Array
    L: Array  # (n, m_i); the columns of dropped rows are zero
    M: Array  # (n, n)


def design_agent(A: Array, C_i: Array, poles: Sequence[float], k_P: float) -> LuenbergerGains:
    """``L_i`` and ``M_i = P_i^{-1}`` for one agent (see the module docstring)."""
    n = A.shape[0]
    C_i = np.atleast_2d(C_i)
    dec = decompose(A, C_i)
    n_i = dec.n_i
    p = pole_set(poles, n_i, "luenberger")
    A_io, C_io = dec.blocks(A, C_i)
    # Dual pole placement: A_io^T - C_io^T G has the poles, so L_io = G^T.
    L_io = place_poles(A_io.T, C_io.T, p).gain_matrix.T
    F_io = A_io - L_io @ C_io
    P_io = solve_continuous_lyapunov(F_io.T, -np.eye(n_i))
    P_io = 0.5 * (P_io + P_io.T)
    To = dec.T[:n_i]
    L = np.zeros((n, C_i.shape[0]))
    L[:, list(dec.rows)] = To.T @ L_io
    # P_i^{-1} = T^T diag((k P_io)^{-1}, I) T because T is orthogonal. (The option ``k`` is
    # k_P here: in this module a bare k is a sample index.)
    M = dec.T.T @ block_diag(np.linalg.inv(k_P * P_io), np.eye(n - n_i)) @ dec.T
    return LuenbergerGains(dec, p, np.asarray(L), np.asarray(0.5 * (M + M.T)))


def error_matrix(
    A: Array, C: Sequence[Array], gains: Sequence[LuenbergerGains], adjacency: Any, gamma: float
) -> Array:
    """``blkdiag(A - L_i C_i) - gamma blkdiag(M_i) (Lap kron I_n)`` (delay-free error dynamics)."""
    n = A.shape[0]
    local = block_diag(*[A - g.L @ Ci for g, Ci in zip(gains, C, strict=True)])
    Mb = block_diag(*[g.M for g in gains])
    return np.asarray(local - gamma * Mb @ np.kron(laplacian(adjacency), np.eye(n)))


def rk4_amplification(eigs: np.ndarray[Any, Any], dt: float) -> float:
    """``max |R(dt lambda)|`` of the RK4 stability polynomial over the eigenvalues (< 1: stable)."""
    z = dt * eigs
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    return float(np.max(np.abs(R)))


def spectrum_report(F: Array, dt: float) -> dict[str, Any]:
    """Decay rate, stiffness and RK4 stability of the linear error dynamics ``e' = F e``."""
    eigs = np.linalg.eigvals(F)
    max_re = float(np.max(eigs.real))
    return {
        "max_real_part": max_re,
        "decay_rate": -max_re,
        "max_abs_eig": float(np.max(np.abs(eigs))),
        "stable": max_re < 0,
        "rk4_amplification": rk4_amplification(eigs, dt),
    }


class LuenbergerAgent:
    """One agent's Luenberger-type observer core.

    ``observe(k, y)`` first integrates ``[t_{k-1}, t_k]`` (now that ``y_k`` is known) and returns
    the messages carrying ``x_hat_i(t_k)``; ``estimate(k, inbox)`` files the neighbours' estimates
    for the next step and returns ``x_hat_i(t_k)``. The calls must alternate
    (:class:`StepOrder`); ``lockstep`` tells a driver so.
    """

    lockstep = True

    def __init__(
        self,
        spec: SystemSpec,
        gains: LuenbergerGains,
        gamma: float,
        hold: str,
        i: int,
        initial: dict[int, Array],
    ) -> None:
        self.id = i
        self.stats = CoreStats()
        self.out = out_neighbours(spec.adjacency, i)
        nbrs = in_neighbours(spec.adjacency, i)
        C_i = spec.C[i - 1]
        F = spec.A - gains.L @ C_i - gamma * len(nbrs) * gains.M
        Phi, W_a, W_b, W_c = rk4_linear(F, spec.dt)
        # One matrix maps [x_hat_i(t_k), y_{k-2..k+1}, v, s] to x_hat_i(t_{k+1}): the output
        # stages (rows of the interpolation weights) enter through L_i, and the neighbour sum
        # v + theta s at theta = 0, dt/2, dt through gamma M_i, which is
        # (W_a + W_b + W_c) gamma M_i v + (dt/2 W_b + dt W_c) gamma M_i s.
        W_st = (W_a @ gains.L, W_b @ gains.L, W_c @ gains.L)
        gM = gamma * gains.M
        B_v = (W_a + W_b + W_c) @ gM
        B_s = (spec.dt / 2 * W_b + spec.dt * W_c) @ gM

        def step_matrix(stages: Array) -> Array:
            G_y = [sum(stages[st, r] * W_st[st] for st in range(3)) for r in range(4)]
            return np.hstack([Phi, *G_y, B_v, B_s])

        self.step_linear = step_matrix(STAGES_LINEAR)
        self.step_cubic = step_matrix(STAGES_CUBIC)
        self.x = frozen(initial[i].copy())
        self.order = StepOrder(i)
        self.track = OutputTrack(C_i.shape[0], spec.interpolation)
        self.hold = NeighbourHold(
            i, spec.n, spec.dt, {j: initial[j] for j in nbrs}, hold == "linear", self.stats
        )

    def observe(self, k: int, y: Array) -> list[Message]:
        self.order.observe(k)
        self.track.push(y)
        if k > 0:
            B = self.step_cubic if self.track.weights() is STAGES_CUBIC else self.step_linear
            h = self.hold
            u = np.concatenate((self.x, self.track.H.ravel(), h.sum_value, h.sum_slope))
            self.x = frozen(B @ u)
        return [Message(KIND_X, self.id, d, k, (), self.x) for d in self.out]

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        self.order.estimate(k)
        self.hold.take(inbox)
        return self.x


class LuenbergerMethod:
    """Han et al.'s distributed observer: ``n`` floats on every edge at every sample."""

    name = "luenberger"
    #: The ``[baselines.luenberger]`` options (the scenario schema reads the same table).
    section = "luenberger"
    options = opt.LUENBERGER

    def __init__(self, spec: SystemSpec, plan: Plan | None = None) -> None:
        self.spec = spec
        sec = self.section
        opts = dict(spec.baselines.get(sec, {}))
        self.k_P = number_option(opts, sec, "k", 0.0, np.inf)
        self.gamma = number_option(opts, sec, "gamma", 0.0, np.inf)
        self.x0_range = x0_range_option(opts, sec)
        self.hold = hold_option(opts, sec)
        poles = poles_option(opts, sec)
        self.gains = [design_agent(spec.A, Ci, poles, self.k_P) for Ci in spec.C]
        self.initial = {i: initial_estimate(spec, i, self.x0_range) for i in range(1, spec.N + 1)}

    def flows(self) -> list[MethodFlow]:
        return full_state_flows(self.spec)

    def core(self, i: int) -> LuenbergerAgent:
        return LuenbergerAgent(self.spec, self.gains[i - 1], self.gamma, self.hold, i, self.initial)

    def error_matrix(self) -> Array:
        return error_matrix(self.spec.A, self.spec.C, self.gains, self.spec.adjacency, self.gamma)

    def design_report(self) -> dict[str, Any]:
        """The design and its delay-free check, for ``metrics.json``."""
        return {
            "method": self.name,
            "gamma": self.gamma,
            "k": self.k_P,
            "x0_range": self.x0_range,
            "hold": self.hold,
            "interpolation": self.spec.interpolation,
            "n_i": [g.decomposition.n_i for g in self.gains],
            "rows_used": [list(g.decomposition.rows) for g in self.gains],
            "poles": [[float(p) for p in g.poles] for g in self.gains],
            **spectrum_report(self.error_matrix(), self.spec.dt),
            "strongly_connected": is_strongly_connected(self.spec.adjacency),
        }
