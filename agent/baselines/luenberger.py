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

Messages, initial estimates, the timing of the steps and the cores' plumbing are the full-state
baselines' common ones (:mod:`.fullstate`); this module holds the law: the gains, the error
matrix and the RK4 step as one linear map.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import block_diag, solve_continuous_lyapunov
from scipy.signal import place_poles

from fdo.agent.baselines import options as opt
from fdo.agent.baselines.fullstate import (
    STAGES_CUBIC,
    STAGES_LINEAR,
    FullStateAgent,
    FullStateMethod,
    frozen,
    spectrum_report,
)
from fdo.agent.baselines.options import number_option, pole_set
from fdo.agent.core import SystemSpec
from fdo.topology.observability import RANK_TOL, obsv, pivot_rows
from fdo.types import Array

__all__ = [
    "Decomposition",
    "LuenbergerAgent",
    "LuenbergerGains",
    "LuenbergerMethod",
    "decompose",
    "design_agent",
    "error_matrix",
    "laplacian",
    "rk4_linear",
]


def laplacian(adjacency: Any) -> Array:
    """``diag(W 1) - W`` with ``W = adjacency^T`` (row ``i`` sums over ``i``'s in-neighbours)."""
    W = np.asarray(adjacency, dtype=np.float64).T
    return np.asarray(np.diag(W.sum(axis=1)) - W, dtype=np.float64)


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


class LuenbergerAgent(FullStateAgent):
    """One agent's Luenberger-type observer core: the step is one matrix product.

    Parameters
    ----------
    spec, i, initial, hold
        As :class:`.fullstate.FullStateAgent`.
    gains
        The agent's ``L_i`` and ``M_i``.
    gamma
        The coupling gain.
    """

    def __init__(
        self,
        spec: SystemSpec,
        gains: LuenbergerGains,
        gamma: float,
        hold: str,
        i: int,
        initial: dict[int, Array],
    ) -> None:
        super().__init__(spec, i, initial, hold)
        C_i = spec.C[i - 1]
        F = spec.A - gains.L @ C_i - gamma * len(self.nbrs) * gains.M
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

    def _step(self) -> None:
        B = self.step_cubic if self.track.weights() is STAGES_CUBIC else self.step_linear
        h = self.hold
        u = np.concatenate((self.x, self.track.H.ravel(), h.sum_value, h.sum_slope))
        self.x = frozen(B @ u)


class LuenbergerMethod(FullStateMethod):
    """Han et al.'s distributed observer: ``n`` floats on every edge at every sample."""

    name = "luenberger"
    #: The ``[baselines.luenberger]`` options (the scenario schema reads the same table).
    section = "luenberger"
    options = opt.LUENBERGER

    def _numbers(self, opts: dict[str, Any]) -> None:
        self.k_P = number_option(opts, self.section, "k", 0.0, np.inf)

    def _design(self, poles: Sequence[float]) -> None:
        self.gains = [design_agent(self.spec.A, Ci, poles, self.k_P) for Ci in self.spec.C]

    def core(self, i: int) -> LuenbergerAgent:
        return LuenbergerAgent(self.spec, self.gains[i - 1], self.gamma, self.hold, i, self.initial)

    def error_matrix(self) -> Array:
        return error_matrix(self.spec.A, self.spec.C, self.gains, self.spec.adjacency, self.gamma)

    def _law_options(self) -> dict[str, Any]:
        return {"gamma": self.gamma, "k": self.k_P}

    def _law_report(self) -> dict[str, Any]:
        return {
            "n_i": [g.decomposition.n_i for g in self.gains],
            "rows_used": [list(g.decomposition.rows) for g in self.gains],
            "poles": [[float(p) for p in g.poles] for g in self.gains],
            **spectrum_report(self.error_matrix(), self.spec.dt),
        }
