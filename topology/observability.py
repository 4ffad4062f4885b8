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
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components

from fdo.types import Array

__all__ = [
    "RANK_TOL",
    "AgentObservability",
    "Array",
    "Channel",
    "agent_observability",
    "canonical_channel",
    "channel_order",
    "cond2",
    "extend_basis",
    "observable_basis",
    "obsv",
    "orthonormal_rows",
    "pivot_classes",
    "pivot_rows",
    "unobservable_direction",
]


#: Relative tolerance below which a residual counts as "adds no rank".
RANK_TOL = 1e-9
#: Relative difference below which two residuals count as a tie in row pivoting.
TIE_TOL = 1e-10


def obsv(A: Array, C: Array) -> Array:
    """Observability matrix of ``(A, C)``.

    .. math:: O = [C; C A; C A^2; \\dots; C A^{n-1}]

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : output matrix (or one output row), shape ``(p, n)`` or ``(n,)``.

    Returns
    -------
    ``O``, shape ``(n p, n)``.
    """
    n = A.shape[0]
    blocks = [np.atleast_2d(C)]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


#: Matrices up to this size get one dense SVD in :func:`cond2` (a few ms); larger ones are
#: split into the blocks their zero pattern allows first.
DENSE_COND = 128


def _row_components(pattern: NDArray[np.bool_]) -> tuple[int, NDArray[np.int32], NDArray[np.int32]]:
    """Connected components of the rows and columns of a zero pattern (bipartite graph).

    Returns ``(k, row_label, col_label)``: rows and columns that share no component share no
    non-zero entry, so the matrix is block diagonal under that grouping.
    """
    m, n = pattern.shape
    r, c = np.nonzero(pattern)
    g = coo_matrix((np.ones(r.size, dtype=np.int8), (r, m + c)), shape=(m + n, m + n))
    k, label = connected_components(g, directed=False)
    return int(k), label[:m], label[m:]


def cond2(M: Array) -> float:
    """2-norm condition number ``s_max / s_min`` of a square matrix, as ``np.linalg.cond``.

    A large matrix whose zero pattern makes it block diagonal up to a permutation of rows and
    columns (every block square) has the union of its blocks' singular values, so the
    decomposition is done block by block: an agent's ``M_i`` over a sparse plant is hundreds
    of small blocks, and one dense SVD of it costs a cube of ``n``. Small matrices, and those
    that do not split so, get the dense SVD (the same value to rounding).

    Parameters
    ----------
    M : the matrix, shape ``(m, n)``.

    Returns
    -------
    ``cond_2(M)``; ``inf`` if ``M`` is singular.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape[0] != M.shape[1] or M.shape[0] <= DENSE_COND:
        return float(np.linalg.cond(M))
    k, rl, cl = _row_components(M != 0)
    rows = [np.flatnonzero(rl == q) for q in range(k)]
    cols = [np.flatnonzero(cl == q) for q in range(k)]
    if k == 1 or any(r.size != c.size for r, c in zip(rows, cols, strict=True)):
        return float(np.linalg.cond(M))
    s_max, s_min = 0.0, np.inf
    by_size: dict[int, list[Array]] = {}
    for r, c in zip(rows, cols, strict=True):
        by_size.setdefault(r.size, []).append(M[np.ix_(r, c)])
    for blocks in by_size.values():  # one batched SVD per block size
        s = np.linalg.svd(np.stack(blocks), compute_uv=False)
        s_max, s_min = max(s_max, float(s[:, 0].max())), min(s_min, float(s[:, -1].min()))
    return s_max / s_min if s_min > 0 else float("inf")


def unit_rows(W: Array) -> Array:
    """Every row of ``W`` divided by its 2-norm (zero rows stay zero), overflow-free.

    ``w_hat = v / |v|_2`` with ``v = w / max_j |w_j|``.

    The row is first divided by its largest magnitude, so a row of 1e300s (whose squares
    overflow) or of 1e-300s (whose squares underflow to 0) is the same direction as a row of
    ones. That makes every rank decision independent of the scale of a row: a sensor reporting
    in millivolts instead of volts is the same sensor.
    """
    W = np.atleast_2d(np.asarray(W, dtype=np.float64))
    peak = np.max(np.abs(W), axis=1) if W.shape[1] else np.zeros(W.shape[0])
    safe = np.where(peak > 0, peak, 1.0)
    V = W / safe[:, None]
    norms = np.sqrt(np.einsum("ij,ij->i", V, V))
    return np.asarray(V / np.where(norms > 0, norms, 1.0)[:, None], dtype=np.float64)


def orthonormal_rows(M: Array, tol: float = RANK_TOL) -> Array:
    """Orthonormal basis (as rows) of the row space of ``M``, rank decided relative to ``tol``.

    The right singular vectors ``V^T`` of ``M = U S V^T`` whose singular values exceed
    ``tol * max(1, s_max)``.

    Parameters
    ----------
    M : any matrix, shape ``(m, n)`` (a vector counts as one row).
    tol : relative rank tolerance.

    Returns
    -------
    Rows ``Q`` with ``Q Q^T = I`` and ``rowspace(Q) = rowspace(M)``, shape ``(rank, n)``;
    ``(0, n)`` if ``M`` is empty or zero.
    """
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
    The residual ``W - W Q^T Q`` is formed twice (classical Gram-Schmidt with
    reorthogonalisation) and its row space kept via an SVD.

    Parameters
    ----------
    Q : orthonormal rows, shape ``(k, n)`` (``k`` may be 0).
    W : candidate rows, shape ``(m, n)``; zero rows are ignored.
    tol : singular-value threshold on the normalised residual.

    Returns
    -------
    Orthonormal rows, also orthogonal to ``Q``, spanning the new directions; shape
    ``(k_new, n)`` with ``k_new = 0`` when ``W`` adds no rank.
    """
    W = unit_rows(W)
    W = W[np.any(W != 0, axis=1)]
    if W.shape[0] == 0:
        return np.zeros((0, Q.shape[1] if Q.size else W.shape[1]))
    if Q.shape[0]:
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            W = W - (W @ Q.T) @ Q
    _, s, Vt = np.linalg.svd(W, full_matrices=False)
    keep = s > tol
    return np.asarray(Vt[keep], dtype=np.float64)


def observable_basis(A: Array, C: Array, tol: float = RANK_TOL) -> Array:
    """Orthonormal rows spanning the observable subspace of ``(A, C)`` (block Krylov).

    The row space of ``obsv(A, C)``, built without powers of ``A``: start from the rows of
    ``C`` and extend by ``new A`` (``new`` = the last directions added) until nothing new
    appears or the basis has ``n`` rows.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : output rows, shape ``(p, n)``.
    tol : rank tolerance passed to :func:`extend_basis`.

    Returns
    -------
    Orthonormal rows ``Q``, shape ``(n_i, n)``, ``n_i = rank obsv(A, C)``.
    """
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
    """A unit vector orthogonal to the observable subspace (only meaningful if one exists).

    The leading right singular vector of the projector ``P = I - Q^T Q`` onto the complement
    of ``Q = observable_basis(A, C)``, signed so its largest-magnitude entry is positive.
    Then ``obsv(A, C) v = 0``: no output of this agent ever sees the direction ``v``.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : output rows, shape ``(p, n)``.

    Returns
    -------
    ``v``, shape ``(n,)``, ``|v| = 1``. If ``(A, C)`` is observable ``P = 0`` and ``v`` is
    an arbitrary unit vector.
    """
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
        """Observability order ``r`` of the channel (the number of coefficients ``a_p``)."""
        return int(self.a.shape[0])

    @property
    def A_z(self) -> Array:
        """Observer companion matrix of the channel, ``z' = A_z z``.

        First column ``(a_{r-1}, ..., a_0)``, ones on the superdiagonal, zeros elsewhere;
        it satisfies ``T_alpha A = A_z T_alpha``. Shape ``(r, r)``.
        """
        r = self.order
        Az = np.zeros((r, r))
        Az[:, 0] = self.a[::-1]
        Az[: r - 1, 1:] += np.eye(r - 1)
        return Az


def channel_order(A: Array, c: Array, tol: float = RANK_TOL) -> int:
    """Observability order ``r`` of a single output row.

    .. math:: r = \\operatorname{rank} [c; c A; \\dots; c A^{n-1}]

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    c : one output row, shape ``(n,)``.
    tol : rank tolerance.

    Returns
    -------
    ``r`` (0 for a zero row).
    """
    return int(observable_basis(A, np.atleast_2d(c), tol).shape[0])


def canonical_channel(
    A: Array, c: Array, row: int, tol: float = RANK_TOL, order: int | None = None
) -> Channel:
    """Build the channel of output row ``c``: order, coefficients ``a_p`` and ``T_alpha``.

    ``c A^r`` lies in the span of ``c, c A, ..., c A^{r-1}``; the coefficients solve
    ``c A^r = sum_{p<r} a_p c A^p`` (least squares), and row ``q`` of ``T_alpha`` is

    .. math:: T_{\\alpha, q} = c A^q - \\sum_{p<q} a_{r-q+p}\\, c A^p,

    so ``z = T_alpha x`` are the observer-canonical coordinates (module docstring).

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    c : the output row, shape ``(n,)``.
    row : its index among the agent's output rows (kept in :attr:`Channel.row`).
    tol : rank tolerance for the order.
    order : ``channel_order(A, c, tol)`` when the caller already has it (skips recomputing).

    Returns
    -------
    The :class:`Channel` with ``a`` of shape ``(r,)`` and ``T_alpha`` of shape ``(r, n)``;
    ``inputs`` is empty (``y[row]`` alone).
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
        """All channels' rows stacked, ``[T_alpha^1; T_alpha^2; ...]``, shape ``(sum r, n)``."""
        return np.vstack([ch.T_alpha for ch in self.channels])

    @property
    def max_order(self) -> int:
        """Largest channel order ``max r`` (how many derivatives the agent's kernels need)."""
        return max(ch.order for ch in self.channels)


#: Stacks of at least this many candidate rows drop their spent rows as they go (pivot_rows).
_COMPACT_ROWS = 64


def pivot_rows(
    Q: Array, candidates: Array, limit: int | None = None, tol: float = RANK_TOL
) -> tuple[list[int], Array]:
    """Greedy QR with column pivoting on row candidates, outside ``span(Q)``.

    Picks, one at a time, the candidate whose normalised residual against the current span
    is largest (ties, within ``TIE_TOL``, to the lowest index), until no candidate adds rank
    or ``limit`` rows are taken.

    Parameters
    ----------
    Q : orthonormal rows already spanned, shape ``(k, n)`` (``k`` may be 0).
    candidates : candidate rows, shape ``(m, n)``; zero rows are never chosen.
    limit : most rows to choose (``None``: as many as add rank).
    tol : a normalised residual at or below ``tol`` adds no rank.

    Returns
    -------
    chosen : indices into ``candidates``, in choice order.
    basis : ``Q`` extended by the chosen rows' orthonormalised residuals, shape
        ``(k + len(chosen), n)``.
    """
    cand = np.atleast_2d(candidates).astype(np.float64)
    R = unit_rows(cand)
    if Q.shape[0]:
        for _ in range(2):
            R = R - (R @ Q.T) @ Q
    chosen: list[int] = []
    new: list[Array] = []
    live = np.arange(R.shape[0])  # R's rows are candidates live[0], live[1], ...
    if R.shape[0] >= _COMPACT_ROWS:  # a large class is mostly spanned already: drop those
        keep = np.sqrt(np.add.reduce(R * R, axis=1)) > 0.5 * tol
        R, live = R[keep], live[keep]
    spent: list[int] = []  # rows of R already chosen
    while limit is None or len(chosen) < limit:
        res = np.sqrt(np.add.reduce(R * R, axis=1))  # np.linalg.norm's sum, fewer calls
        if spent:
            res[spent] = -1.0
        best = res.max() if res.size else 0.0
        if best <= tol:
            break
        # Ties to the lowest index, within round-off: residuals of equal size in exact
        # arithmetic (symmetric rows, a row given in other units) must pick the same row.
        k = int((res >= best * (1.0 - TIE_TOL)).argmax())  # the first within the tie
        v = R[k] / res[k]
        chosen.append(int(live[k]))
        spent.append(k)
        new.append(v)
        R -= np.outer(R @ v, v)
        # Many candidates of a large class are spanned early. Rows below tol / 2 can never be
        # picked again (a projection only shrinks them): once they and the chosen ones are
        # half of a large stack, drop them, so each step updates only the live rows.
        if R.shape[0] >= _COMPACT_ROWS:
            keep = res > 0.5 * tol
            keep[spent] = False
            if 2 * int(np.count_nonzero(keep)) < R.shape[0]:
                R, live, spent = R[keep], live[keep], []
    n = cand.shape[1]
    if new:
        return chosen, np.vstack([Q, *new])
    return chosen, (Q.copy() if Q.shape[0] else np.zeros((0, n)))


#: Stacks of at least this many rows are reduced block by block (:class:`SplitRows`).
SPLIT_ROWS = 64


def _groups(label: NDArray[np.integer[Any]]) -> dict[int, NDArray[np.intp]]:
    """``{q: the increasing indices with label q}``, by one stable sort, in increasing ``q``."""
    order = np.argsort(label, kind="stable")
    cuts = np.flatnonzero(np.diff(label[order])) + 1
    return {int(label[g[0]]): g for g in np.split(order, cuts) if g.size}


class SplitRows:
    """Unit rows reduced modulo a growing span, one dense block per connected component.

    Rows and columns that share no non-zero entry (``_row_components``) never meet in a
    projection: the direction of a row of one block is zero on every other block's columns,
    so projecting it out leaves the other blocks exactly as they were. Each step therefore
    updates the chosen row's block only, a few columns wide on a sparse plant instead of
    ``n``. The choices are those of the dense reduction (:func:`pivot_rows`); residuals
    agree to rounding.

    Attributes
    ----------
    res : every row's residual norm (``-1`` once chosen).
    """

    def __init__(self, R: Array) -> None:
        self.n = R.shape[1]
        _, rl, cl = _row_components(R != 0)
        self.comp = rl
        self.blocks: dict[int, tuple[NDArray[np.intp], NDArray[np.intp], Array]] = {}
        self.local = np.zeros(R.shape[0], dtype=np.intp)
        row_of = _groups(rl)
        col_of = _groups(cl)
        for q, rows in row_of.items():
            cols = col_of.get(q, np.zeros(0, dtype=np.intp))  # a zero row: no columns
            self.local[rows] = np.arange(rows.size)
            self.blocks[q] = (rows, cols, R[np.ix_(rows, cols)])
        self.res = np.sqrt(np.add.reduce(R * R, axis=1))

    @classmethod
    def of(cls, R: Array) -> SplitRows | None:
        """The split of ``R``, or ``None`` when it is small or its rows form one block."""
        if R.shape[0] < SPLIT_ROWS:
            return None
        split = cls(R)
        return split if len(split.blocks) > 1 else None

    @classmethod
    def reduced(cls, U: csr_matrix, Q: Array) -> SplitRows | None:
        """Sparse unit rows ``U`` modulo ``span(Q)``, block by block; ``None`` as :meth:`of`.

        The rows of ``Q`` join the blocks whose columns they touch, and each block is
        projected on its own (twice, Kahan-Parlett, as :func:`pivot_rows` does): nothing of
        size ``rows x n`` is formed.
        """
        m, n = U.shape
        if m < SPLIT_ROWS:
            return None
        k = Q.shape[0]
        coo = U.tocoo()
        qr, qc = np.nonzero(Q)
        src = np.concatenate([coo.row, m + qr])
        dst = m + k + np.concatenate([coo.col, qc])
        g = coo_matrix((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(m + k + n, m + k + n))
        _, label = connected_components(g, directed=False)
        rl, ql, cl = label[:m], label[m : m + k], label[m + k :]
        row_of = _groups(rl)
        if len(row_of) < 2:
            return None
        col_of, q_of = _groups(cl), _groups(ql)
        out = object.__new__(cls)
        out.n, out.comp = n, rl
        out.local = np.zeros(m, dtype=np.intp)
        out.blocks = {}
        col_local = np.zeros(n, dtype=np.intp)
        for q, rows in row_of.items():
            out.local[rows] = np.arange(rows.size)
            col_local[col_of.get(q, np.zeros(0, dtype=np.intp))] = np.arange(
                col_of.get(q, np.zeros(0, dtype=np.intp)).size
            )
        entry = _groups(rl[coo.row])
        res = np.zeros(m)
        for q, rows in row_of.items():
            cols = col_of.get(q, np.zeros(0, dtype=np.intp))  # a zero row: no columns
            B = np.zeros((rows.size, cols.size))
            e = entry.get(q)
            if e is not None:
                B[out.local[coo.row[e]], col_local[coo.col[e]]] = coo.data[e]
            if q in q_of:
                Qb = Q[np.ix_(q_of[q], cols)]
                for _ in range(2):
                    B = B - (B @ Qb.T) @ Qb
            out.blocks[q] = (rows, cols, B)
            res[rows] = np.sqrt(np.add.reduce(B * B, axis=1))
        out.res = res
        return out

    def subset(self, keep: NDArray[np.bool_]) -> SplitRows:
        """The rows ``keep`` only, renumbered in order (each row's reduction is its own)."""
        new = np.cumsum(keep) - 1
        out = object.__new__(SplitRows)
        out.n, out.comp, out.res = self.n, self.comp[keep], self.res[keep]
        out.local = np.zeros(out.comp.size, dtype=np.intp)
        out.blocks = {}
        for q, (r, c, B) in self.blocks.items():
            sel = keep[r]
            if sel.any():
                rows = new[r[sel]]
                out.local[rows] = np.arange(rows.size)
                out.blocks[q] = (rows, c, B[sel])
        return out

    def copy(self) -> SplitRows:
        out = object.__new__(SplitRows)
        out.n, out.comp, out.local, out.res = self.n, self.comp, self.local, self.res.copy()
        out.blocks = {q: (r, c, B.copy()) for q, (r, c, B) in self.blocks.items()}
        return out

    def take(self, g: int) -> None:
        """Choose row ``g``: project its direction out of its block."""
        rows, _, B = self.blocks[int(self.comp[g])]
        v = B[self.local[g]] / self.res[g]
        B -= (B @ v)[:, None] * v
        self.res[rows] = np.sqrt(np.add.reduce(B * B, axis=1))
        self.res[g] = -1.0

    def dense(self, rows: NDArray[np.intp] | list[int] | None = None) -> Array:
        """The current residual rows (all, or ``rows``), as one dense array."""
        out = np.zeros((self.comp.size, self.n))
        for r, c, B in self.blocks.values():
            out[np.ix_(r, c)] = B
        return out if rows is None else out[rows]


def pivot_classes(
    Q: Array,
    classes: list[Array],
    need: int,
    tol: float = RANK_TOL,
    units: csr_matrix | None = None,
) -> list[list[int]] | None:
    """:func:`pivot_rows` over hop classes in turn, ``need`` rows in all, block by block.

    The rows of every class are reduced modulo ``span(Q)`` and the rows chosen so far; class
    after class, the greedy of :func:`pivot_rows` picks until the class adds no rank or
    ``need`` rows are taken. Returns the chosen indices per class (choice order), or
    ``None`` when the stack does not split (:meth:`SplitRows.of`): then the caller's dense
    reduction costs no more. ``units`` may pass ``unit_rows`` of the stacked classes, as a
    sparse matrix, when the caller keeps them.
    """
    sizes = [c.shape[0] for c in classes]
    if units is None:
        units = csr_matrix(unit_rows(np.vstack(classes)))
    split = SplitRows.reduced(units, Q)
    if split is None:
        return None
    out: list[list[int]] = []
    lo, taken = 0, 0
    for size in sizes:
        picked: list[int] = []
        out.append(picked)
        while taken < need and size:
            res = split.res[lo : lo + size]
            best = res.max()
            if best <= tol:
                break
            k = int((res >= best * (1.0 - TIE_TOL)).argmax())  # the first within the tie
            split.take(lo + k)
            picked.append(k)
            taken += 1
        lo += size
    return out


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


#: ``agent_observability`` results for the latest ``A`` only, keyed by ``(C_i, id)`` bytes:
#: loading a scenario checks every agent's channels twice and each design derives them again,
#: from the same matrices (exact byte equality, so a cached answer is the computed one).
_OBS_CACHE: dict[bytes, dict[tuple[tuple[int, ...], bytes, int], AgentObservability]] = {}


def agent_observability(A: Array, C_i: Array, agent_id: int) -> AgentObservability:
    """Channels, ``n_i`` and an independent set of own rows for one agent.

    The result is the one of :func:`_agent_observability` (its docstring), remembered for
    the latest ``A``: the same ``(A, C_i, agent_id)`` bytes return the same object, whose
    arrays are read-only so that no caller can change what the next one gets.
    """
    A = np.asarray(A, dtype=np.float64)
    C = np.array(C_i, dtype=np.float64, ndmin=2)  # a private copy: channels view its rows
    a_key = repr(A.shape).encode() + A.tobytes()
    per_A = _OBS_CACHE.get(a_key)
    if per_A is None:
        _OBS_CACHE.clear()
        per_A = _OBS_CACHE[a_key] = {}
    key = (C.shape, C.tobytes(), agent_id)
    hit = per_A.get(key)
    if hit is None:
        hit = per_A[key] = _frozen(_agent_observability(A, C, agent_id))
    return hit


def _frozen(ob: AgentObservability) -> AgentObservability:
    """``ob`` with every array it holds marked read-only (it is shared through the cache)."""
    arrays = [ob.basis] + [x for ch in ob.channels for x in (ch.c, ch.a, ch.T_alpha)]
    for x in arrays:
        x.flags.writeable = False
    return ob


def _agent_observability(A: Array, C_i: Array, agent_id: int) -> AgentObservability:
    """Channels, ``n_i`` and an independent set of own rows for one agent.

    Output rows are taken in order; a row ``c`` becomes a channel (of its own order ``r``,
    :func:`canonical_channel`) when its observable subspace adds rank to the agent's so
    far. Other rows are dropped; a dropped row ``c_d = lambda_d c`` that is a multiple of a
    channel's row is averaged into that channel's input (:class:`Channel`). Then
    ``n_i = rank obsv(A, C_i)`` and ``own_rows`` are ``n_i`` independent rows of the stacked
    ``T_alpha`` chosen by :func:`pivot_rows`.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C_i : the agent's output matrix, shape ``(p_i, n)`` (a vector counts as one row).
    agent_id : the agent's index ``i``, kept in :attr:`AgentObservability.id`.

    Returns
    -------
    The :class:`AgentObservability` of agent ``i``.
    """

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
