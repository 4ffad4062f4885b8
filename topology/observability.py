"""Per-agent observability: observable subspaces, single-output channels, canonical coordinates.

For an agent with output ``y_i = C_i x`` the observable subspace is the row space of
``obsv(A, C_i) = [C_i; C_i A; ...; C_i A^{n-1}]`` and ``n_i`` is its dimension.

Every output row ``c`` that adds rank becomes a single-output *channel* of order ``r``
(the paper's remark on multi-output systems). A channel's observer-canonical coordinates are

.. math::

    y^{(r)} = \\sum_{p=0}^{r-1} a_p y^{(p)}, \\qquad
    z_q = y^{(q)} - \\sum_{p=0}^{q-1} a_{r-q+p}\\, y^{(p)}, \\quad q = 0, \\dots, r-1,

so ``z = T_alpha x`` with row ``q`` of ``T_alpha`` equal to
``c A^q - sum_{p<q} a_{r-q+p} c A^p``. In these coordinates ``z' = A_z z`` with ``A_z`` the
observer companion matrix (first column ``a_{r-1}, ..., a_0``, ones on the superdiagonal)
and ``y = z_0``.

Subspace dimensions are computed from orthonormal Krylov bases (stable for large ``n``);
powers of ``A`` are only formed for the canonical form of each channel, where they are
intrinsic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "RANK_TOL",
    "AgentObservability",
    "Array",
    "Channel",
    "agent_observability",
    "canonical_channel",
    "channel_order",
    "extend_basis",
    "observable_basis",
    "obsv",
    "orthonormal_rows",
    "pivot_rows",
    "unobservable_direction",
]

Array = NDArray[np.float64]

#: Relative tolerance below which a residual counts as "adds no rank".
RANK_TOL = 1e-9


def obsv(A: Array, C: Array) -> Array:
    """Observability matrix ``[C; CA; ...; CA^{n-1}]``."""
    n = A.shape[0]
    blocks = [np.atleast_2d(C)]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def orthonormal_rows(M: Array, tol: float = RANK_TOL) -> Array:
    """Orthonormal basis (as rows) of the row space of ``M``, rank decided relative to ``tol``."""
    M = np.atleast_2d(M)
    if M.size == 0:
        return np.zeros((0, M.shape[1]))
    _, s, Vt = np.linalg.svd(M, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((0, M.shape[1]))
    keep = s > tol * max(1.0, s[0])
    return np.asarray(Vt[keep], dtype=np.float64)


def extend_basis(Q: Array, W: Array, tol: float = RANK_TOL) -> Array:
    """Orthonormal rows spanning ``W``'s rows outside ``span(Q)`` (``Q`` has orthonormal rows).

    Rows of ``W`` are normalised first, so ``tol`` is a relative angle-like threshold.
    """
    W = np.atleast_2d(W).astype(np.float64)
    norms = np.linalg.norm(W, axis=1)
    W = W[norms > 0] / norms[norms > 0, None]
    if W.shape[0] == 0:
        return np.zeros((0, Q.shape[1] if Q.size else W.shape[1]))
    if Q.shape[0]:
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            W = W - (W @ Q.T) @ Q
    _, s, Vt = np.linalg.svd(W, full_matrices=False)
    keep = s > tol
    return np.asarray(Vt[keep], dtype=np.float64)


def observable_basis(A: Array, C: Array, tol: float = RANK_TOL) -> Array:
    """Orthonormal rows spanning the observable subspace of ``(A, C)`` (block Krylov)."""
    n = A.shape[0]
    Q = np.zeros((0, n))
    new = extend_basis(Q, np.atleast_2d(C), tol)
    while new.shape[0]:
        Q = np.vstack([Q, new])
        if Q.shape[0] == n:
            break
        new = extend_basis(Q, new @ A, tol)
    return Q


def unobservable_direction(A: Array, C: Array) -> Array:
    """A unit vector orthogonal to the observable subspace (only meaningful if one exists)."""
    Q = observable_basis(A, C)
    n = A.shape[0]
    P = np.eye(n) - Q.T @ Q
    _, _, Vt = np.linalg.svd(P)
    v = Vt[0]
    k = int(np.argmax(np.abs(v)))
    return np.asarray(v * np.sign(v[k]), dtype=np.float64)


@dataclass(frozen=True)
class Channel:
    """One single-output channel: output row ``c`` of an agent, of observability order ``r``.

    Attributes
    ----------
    row : index of ``c`` among the agent's output rows (``C_i[row]``).
    c : the output row, shape ``(n,)``.
    a : characteristic coefficients ``a_0 .. a_{r-1}`` with ``y^(r) = sum_p a_p y^(p)``.
    T_alpha : canonical coordinates ``z = T_alpha x``, shape ``(r, n)``.
    inputs : the channel's input as weights on the agent's output rows, ``((row, w), ...)``;
        empty means ``y[row]`` alone. Redundant rows ``c_d = lambda_d c`` (they add no rank
        but carry their own noise) are averaged in: ``y = (y_row + sum_d lambda_d y_d) /
        (1 + sum_d lambda_d^2)``, still ``c x`` without noise and, for rows of equal noise,
        the minimum-variance combination (variance ``1 / (1 + sum_d lambda_d^2)`` of one row's).
    """

    row: int
    c: Array
    a: Array
    T_alpha: Array
    inputs: tuple[tuple[int, float], ...] = ()

    @property
    def noise_gain(self) -> float:
        """Variance of the channel's input noise relative to one output row's: ``sum w^2``."""
        return sum(w * w for _, w in self.inputs) if self.inputs else 1.0

    @property
    def order(self) -> int:
        return int(self.a.shape[0])

    @property
    def A_z(self) -> Array:
        """Observer companion matrix of the channel (``z' = A_z z``)."""
        r = self.order
        Az = np.zeros((r, r))
        Az[:, 0] = self.a[::-1]
        Az[: r - 1, 1:] += np.eye(r - 1)
        return Az


def channel_order(A: Array, c: Array, tol: float = RANK_TOL) -> int:
    """Observability order of a single output row."""
    return int(observable_basis(A, np.atleast_2d(c), tol).shape[0])


def canonical_channel(
    A: Array, c: Array, row: int, tol: float = RANK_TOL, order: int | None = None
) -> Channel:
    """Build the channel of output row ``c``: order, coefficients ``a_p`` and ``T_alpha``.

    ``order`` may pass ``channel_order(A, c, tol)`` when the caller already has it.
    """
    c = np.asarray(c, dtype=np.float64).reshape(-1)
    r = channel_order(A, c, tol) if order is None else order
    powers = [c]
    for _ in range(r):
        powers.append(powers[-1] @ A)
    O_r = np.vstack(powers[:r])  # rows c A^p, p < r
    # c A^r lies in the row space of O_r: solve a^T O_r = c A^r.
    a, *_ = np.linalg.lstsq(O_r.T, powers[r], rcond=None)
    T = np.zeros((r, c.shape[0]))
    for q in range(r):
        T[q] = powers[q] - sum((a[r - q + p] * powers[p] for p in range(q)), np.zeros_like(c))
    return Channel(row=row, c=c, a=np.asarray(a, dtype=np.float64), T_alpha=T)


@dataclass(frozen=True)
class AgentObservability:
    """What one agent can observe on its own.

    ``T_alpha`` stacks the channels' coordinates; its rank is ``n_i``. ``own_rows`` selects
    ``n_i`` independent rows of it (all of them unless channels overlap) for reconstruction.
    ``dropped_rows`` are the output rows that add no rank (no channel of their own); those
    that are multiples of a channel's row still feed that channel (``Channel.inputs``).
    """

    id: int
    n_i: int
    channels: tuple[Channel, ...]
    dropped_rows: tuple[int, ...]
    basis: Array  # orthonormal rows of the observable subspace, (n_i, n)
    own_rows: tuple[int, ...]

    @property
    def T_alpha(self) -> Array:
        return np.vstack([ch.T_alpha for ch in self.channels])

    @property
    def max_order(self) -> int:
        return max(ch.order for ch in self.channels)


def pivot_rows(
    Q: Array, candidates: Array, limit: int | None = None, tol: float = RANK_TOL
) -> tuple[list[int], Array]:
    """Greedy QR with column pivoting on row candidates, outside ``span(Q)``.

    Picks, one at a time, the candidate whose normalised residual against the current span
    is largest (ties to the lowest index), until no candidate adds rank or ``limit`` rows
    are taken. Returns the chosen indices (in choice order) and the extended basis.
    """
    cand = np.atleast_2d(candidates).astype(np.float64)
    norms = np.linalg.norm(cand, axis=1)
    safe = np.where(norms > 0, norms, 1.0)
    R = cand / safe[:, None]
    R[norms == 0] = 0.0
    if Q.shape[0]:
        for _ in range(2):
            R = R - (R @ Q.T) @ Q
    chosen: list[int] = []
    basis = list(Q)
    while limit is None or len(chosen) < limit:
        res = np.linalg.norm(R, axis=1)
        if chosen:
            res[chosen] = -1.0
        k = int(np.argmax(res))
        if res[k] <= tol:
            break
        v = R[k] / res[k]
        chosen.append(k)
        basis.append(v)
        R = R - np.outer(R @ v, v)
    n = cand.shape[1]
    return chosen, (np.vstack(basis) if basis else np.zeros((0, n)))


def _multiple_of(c: Array, channels: list[Channel]) -> tuple[int, float] | None:
    """``(row, lambda)`` of the first channel whose output row ``c_k`` has ``c = lambda c_k``."""
    for ch in channels:
        lam = float(c @ ch.c) / float(ch.c @ ch.c)
        if np.linalg.norm(c - lam * ch.c) <= RANK_TOL * np.linalg.norm(c):
            return ch.row, lam
    return None


def _merge(ch: Channel, extra: list[tuple[int, float]]) -> Channel:
    """The channel fed by the noise-weighted mean of its row and its multiples ``lambda_d c``."""
    if not extra:
        return ch
    s = 1.0 + sum(lam * lam for _, lam in extra)
    inputs = ((ch.row, 1.0 / s), *((d, lam / s) for d, lam in extra))
    return Channel(row=ch.row, c=ch.c, a=ch.a, T_alpha=ch.T_alpha, inputs=inputs)


def agent_observability(A: Array, C_i: Array, agent_id: int) -> AgentObservability:
    """Channels, ``n_i`` and an independent set of own rows for one agent."""
    n = A.shape[0]
    C_i = np.atleast_2d(np.asarray(C_i, dtype=np.float64))
    channels: list[Channel] = []
    dropped: list[int] = []
    multiples: dict[int, list[tuple[int, float]]] = {}
    Q = np.zeros((0, n))
    for row, c in enumerate(C_i):
        Qc = observable_basis(A, c[None, :])
        new = extend_basis(Q, Qc)
        if new.shape[0] == 0:
            dropped.append(row)
            hit = _multiple_of(c, channels)
            if hit is not None:
                multiples.setdefault(hit[0], []).append((row, hit[1]))
            continue
        channels.append(canonical_channel(A, c, row, order=Qc.shape[0]))
        Q = np.vstack([Q, new])
    channels = [_merge(ch, multiples.get(ch.row, [])) for ch in channels]
    T = np.vstack([ch.T_alpha for ch in channels])
    own, _ = pivot_rows(np.zeros((0, n)), T, limit=Q.shape[0])
    return AgentObservability(
        id=agent_id,
        n_i=int(Q.shape[0]),
        channels=tuple(channels),
        dropped_rows=tuple(dropped),
        basis=Q,
        own_rows=tuple(sorted(own)),
    )
