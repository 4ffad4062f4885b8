"""Algorithm 1 of the paper: complementary-neighbour (CN) sets and the rows ``T*`` they send.

Paper objective (default), per agent ``i`` with ``n_i < n``:

1. ``P`` is the smallest step count for which the agents that reach ``i`` within ``P`` hops,
   ``N_i^P``, complete the rank: ``rank [T_i_alpha; col_{j in N_i^P} T_j_alpha] = n``.
2. ``CN_i`` is a minimum-size subset of ``N_i^P`` with that rank; ties go to the
   lexicographically smallest sorted tuple of ids. The search is exhaustive (depth-first,
   lexicographic, cut by a rank bound) while it stays within ``budget`` rank evaluations
   (one candidate's rank gain modulo one partial set counts one); beyond that a greedy
   cover (largest rank gain first, ties to the smaller id, then pruning of members that
   became redundant) is used and the set is marked ``exact = False`` unless the exhaustive
   part already proved that no smaller set exists.
3. ``T*`` takes exactly ``n - n_i`` rows from the members' ``T_j_alpha``: rows of nearer
   members first (fewer hops), and within one hop count by QR with column pivoting on the
   normalised rows (the row farthest from the current span next; ties to the lower
   ``(agent, row)``). That keeps ``M_i = [T_i_alpha; T*]`` as well conditioned as the greedy
   can make it.

Float-hops objective (per agent): choose *rows* from every agent that can reach ``i``,
minimising ``sum(rows x hops)``, the floats per sample if every (origin, destination) flow
were relayed on its own. Rows are an element set of a linear matroid (independence = linear
independence modulo ``span(T_i_alpha)``) and the cost is additive, so the greedy in order of
hop count (pivoting within a hop class) returns a minimum-weight basis: it is exact. It
completes the rank at Algorithm 1's radius ``P``, so its routes are no longer than the
paper objective's.

Bandwidth objective: the floats the network really carries, with shared delivery, chosen
jointly across agents (:mod:`fdo.topology.joint`; exact where the search is small, a local
search beyond).

Rank decisions are made on orthonormal bases of the agents' observable subspaces in the
coordinates complementary to ``span(T_i_alpha)`` (Proposition 1 makes this equivalent to the
rank of the stacked ``T_alpha``); ``T*`` itself is chosen among the true ``T_j_alpha`` rows.
When the caller passes ``A`` and its eigenvalues are distinct, those subspaces are sums of
eigenvectors and every such rank is the size of a union of eigenvalue sets
(:mod:`fdo.topology.modes`): ``P``, the search and the greedy then count bits instead of
decomposing, taking exactly the same steps (and spending the same budget).
"""

from __future__ import annotations

from bisect import insort
from typing import cast

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from fdo.topology.choice import OBJECTIVES, CNChoice, NoComplementarySet, Objective
from fdo.topology.joint import joint_cn_sets
from fdo.topology.modes import modal_masks
from fdo.topology.observability import (
    RANK_TOL,
    AgentObservability,
    extend_basis,
    pivot_classes,
    pivot_rows,
    unit_rows,
)
from fdo.topology.routes import Adjacency, graph_of, shortest_route
from fdo.types import Array

#: Rank evaluations the exhaustive minimum-size search may spend before it falls back to
#: greedy. On generated systems (config/generate.py, 20 seeds each) an exact search needed at
#: most 35 evaluations for N = 16 agents, 217 for N = 25 and 2862 for N = 32 (98 % within
#: 1000; N = 40: 86 %), while at N = 100 no agent's search finishes within 20 000: there the
#: budget is pure cost, about 15 us per evaluation. 1000 keeps everything up to N = 25 exact
#: with a margin of 4 and bounds the waste at N = 100 to about 1.5 s (docs/benchmarks.md).
DEFAULT_BUDGET = 1_000


def _complement(basis: Array) -> Array:
    """Orthonormal rows spanning the orthogonal complement of ``span(basis)``."""
    n = basis.shape[1]
    if basis.shape[0] == 0:
        return np.eye(n)
    _, _, Vt = np.linalg.svd(basis, full_matrices=True)
    return np.asarray(Vt[basis.shape[0] :], dtype=np.float64)


class _Bases:
    """Every agent's observable basis, stacked by dimension, for batched projections."""

    def __init__(self, obs: list[AgentObservability]) -> None:
        self.groups: list[tuple[list[int], Array]] = []
        for r in sorted({o.n_i for o in obs}):
            ids = [o.id for o in obs if o.n_i == r]
            self.groups.append((ids, np.stack([o.basis for o in obs if o.n_i == r])))

    def in_complement(self, U: Array, wanted: set[int]) -> dict[int, Array]:
        """``span(basis_j)`` projected on ``span(U)``, in ``U``'s coordinates, ``j`` in ``wanted``.

        Orthonormal rows, by one batched SVD per basis size. The bases have orthonormal
        rows, so the projections' sizes are absolute: round-off of 1e-17 must stay a zero,
        never be normalised into a direction (the rule of ``orthonormal_rows``).
        """
        out: dict[int, Array] = {}
        for ids, stack in self.groups:
            sel = [k for k, j in enumerate(ids) if j in wanted]
            if not sel:
                continue
            _, s, Vt = np.linalg.svd(stack[sel] @ U.T, full_matrices=False)
            # orthonormal_rows' rule, per matrix: s > tol * max(1, s_max).
            keep = s > RANK_TOL * np.maximum(1.0, s[:, :1])
            for k, kp, v in zip(sel, keep, Vt, strict=True):
                out[ids[k]] = np.asarray(v[kp], dtype=np.float64)
        return out


# --- rank gains of many candidates at once ------------------------------------------------
# A candidate is a block of stacked unit rows. Its *gain* modulo a span is the rank of its
# rows once that span is projected out (twice: Kahan-Parlett), decided by singular values
# above RANK_TOL: the rule of extend_basis. Projecting out more never raises a gain (matroid
# rank is submodular), so a gain of 0 stays 0 and is never evaluated again.


def _unit_rows(W: Array) -> Array:
    return unit_rows(W)


def _new_rows(R: Array) -> Array:
    """Orthonormal rows spanning a residual block (what ``extend_basis`` appends)."""
    _, s, Vt = np.linalg.svd(R, full_matrices=False)
    return np.asarray(Vt[s > RANK_TOL], dtype=np.float64)


class _Residuals:
    """Candidate blocks ``R[first[q] : first[q] + dims[q]]`` reduced modulo a growing span.

    ``pos[q]`` is the candidate's position in the caller's id list. ``sv[q]`` holds the
    block's singular values as of its last SVD (padded with ``-inf``), ``drift[q]`` a bound
    on how far the block has moved since: the norm of what was projected out of it. By
    Weyl's inequality no singular value has moved further, so while every stored one is more
    than ``drift`` away from RANK_TOL the gain is decided without a new SVD: blocks that the
    new directions do not touch (other modes, other subsystems) cost a matrix product, not a
    decomposition.
    """

    def __init__(
        self,
        R: Array,
        first: NDArray[np.int64],
        dims: NDArray[np.int64],
        pos: NDArray[np.int64],
        gain: NDArray[np.int64],
        sv: Array,
        drift: Array,
    ) -> None:
        self.R, self.first, self.dims, self.pos = R, first, dims, pos
        self.gain, self.sv, self.drift = gain, sv, drift

    @classmethod
    def of(cls, ids: list[int], W: dict[int, Array], d: int) -> _Residuals:
        """Orthonormal blocks modulo nothing: every singular value is 1, the gain the size."""
        dims = np.array([W[j].shape[0] for j in ids], dtype=np.int64)
        first = np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64)
        R = _unit_rows(np.vstack([W[j] for j in ids])) if ids else np.zeros((0, d))
        width = int(dims.max()) if ids else 0
        sv = np.where(np.arange(width) < dims[:, None], 1.0, -np.inf)
        drift = np.full(len(ids), 1e-12)  # orthonormal to round-off, not exactly
        pos = np.arange(len(ids), dtype=np.int64)
        return cls(R, first, dims, pos, dims.copy(), sv, drift)

    def block(self, q: int) -> Array:
        return self.R[self.first[q] : self.first[q] + self.dims[q]]

    def tail(self, q: int) -> _Residuals:
        """The candidates after index ``q`` that still have a gain (a copy)."""
        return self.take(q + 1 + np.flatnonzero(self.gain[q + 1 :] > 0))

    def take(self, keep: NDArray[np.int64]) -> _Residuals:
        """The candidates ``keep`` (increasing indices), as a copy."""
        dims = self.dims[keep]
        width = np.arange(self.sv.shape[1])
        rows = (self.first[keep, None] + width)[width < dims[:, None]]
        first = np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64)
        return _Residuals(
            self.R[rows],
            first,
            dims,
            self.pos[keep],
            self.gain[keep],
            self.sv[keep],
            self.drift[keep],
        )

    def remove(self, V: Array) -> None:
        """Project ``span(V)`` (orthonormal rows) out of every block and update the gains."""
        live = np.flatnonzero(self.gain > 0)
        if live.size == 0:
            return
        R = self.R
        moved = np.zeros(R.shape[0])
        for _ in range(2):
            Cp = R @ V.T
            R = R - Cp @ V
            moved += np.sqrt(np.add.reduce(Cp * Cp, axis=1))
        self.R = R
        # ||dR_block||_2 <= sum over its rows of ||dR_row||, per pass.
        self.drift = self.drift + np.add.reduceat(moved, self.first)
        near = np.abs(self.sv[live] - RANK_TOL) <= self.drift[live, None]
        sel = live[near.any(axis=1)]
        if sel.size == 0:
            return
        # One batched SVD: blocks padded to a common height with a zero row (no new values).
        width = int(self.dims[sel].max())
        idx = self.first[sel, None] + np.arange(width)
        idx[np.arange(width) >= self.dims[sel, None]] = R.shape[0]
        s = np.linalg.svd(np.vstack([R, np.zeros((1, R.shape[1]))])[idx], compute_uv=False)
        s[np.arange(width) >= self.dims[sel, None]] = -np.inf
        self.sv[sel, :width] = s
        self.drift[sel] = 0.0
        self.gain[sel] = np.count_nonzero(s > RANK_TOL, axis=1)


def _top_sums(g: NDArray[np.int64], t: int) -> tuple[list[int], list[int]]:
    """``(a, b)``: ``a[p]`` = sum of the ``t`` largest of ``g[p:]``, ``b[p]`` of the ``t - 1``.

    Both end with a 0 (``a[len(g)] = b[len(g)] = 0``). Layer cake: the sum of the ``t``
    largest non-negative integers is ``sum_{v >= 1} min(t, #{values >= v})``.
    """
    V = int(g.max()) if g.size else 0
    if t <= 0 or V <= 0:
        z = [0] * (g.size + 1)
        return z, z
    ge = np.cumsum(g[::-1, None] >= np.arange(1, V + 1), axis=0)[::-1]  # (p, v): #{g[p:] >= v}
    a = np.minimum(ge, t).sum(axis=1).tolist()
    b = np.minimum(ge, t - 1).sum(axis=1).tolist()
    return [*a, 0], [*b, 0]


#: Candidate lists at least this long get :func:`_top_sums` instead of :func:`_top_sums_py`.
_LONG = 48


def _top_sums_py(g: list[int], t: int) -> tuple[list[int], list[int]]:
    """:func:`_top_sums` on a short list of ints, without numpy's per-call overhead."""
    n = len(g)
    a, b = [0] * (n + 1), [0] * (n + 1)
    if t <= 0:
        return a, b
    seen: list[int] = []  # g[p:], ascending
    for p in range(n - 1, -1, -1):
        insort(seen, g[p])
        a[p] = sum(seen[-t:])
        b[p] = sum(seen[-(t - 1) :]) if t > 1 else 0
    return a, b


class _MinCoverSearch:
    """Exhaustive lexicographic search for a minimum-size spanning subset, with a budget.

    Depth-first over the subsets of each size ``k`` in lexicographic order; a branch is cut
    when even the largest remaining gains cannot complete the rank,
    ``rank(chosen) + g_j + (sum of the k - |chosen| - 1 largest gains after j) < d``, gains
    taken modulo the span chosen so far. That bound only removes branches with no spanning
    subset, so the first subset found is still the lexicographically smallest of its size.
    ``visited`` counts rank evaluations (one candidate's gain modulo one partial set); the
    search gives up once it exceeds ``budget``.
    """

    def __init__(
        self,
        ids: list[int],
        W: dict[int, Array],
        d: int,
        budget: int,
        masks: dict[int, int] | None = None,
    ) -> None:
        self.ids = ids
        self.d = d
        self.budget = budget
        self.visited = 0
        # Eigenvalue sets when A allows them (topology/modes.py): the same gains, counted.
        self.masks = None if masks is None else [masks[j] for j in ids]
        self.root = _Residuals.of(ids, W, d) if masks is None else None

    def run(self) -> tuple[list[int] | None, int]:
        """Return (the set or None if the budget ran out, the size proven infeasible below)."""
        proven = 0  # every size <= proven is known infeasible
        if self.masks is not None:
            dims = [m.bit_count() for m in self.masks]
        else:
            assert self.root is not None
            dims = self.root.dims.tolist()
        order = sorted(dims, reverse=True)
        for k in range(1, len(self.ids) + 1):
            if sum(order[:k]) < self.d:
                proven = k
                continue
            try:
                if self.masks is not None:
                    found = self._dfs_masks(k, 0, self.masks, list(range(len(self.ids))), [])
                else:
                    assert self.root is not None
                    found = self._dfs(k, 0, self.root, [])
            except _BudgetExhausted:
                return None, proven
            if found is not None:
                return found, proven
            proven = k
        return None, proven

    def _dfs_masks(
        self, k: int, rank: int, masks: list[int], pos: list[int], chosen: list[int]
    ) -> list[int] | None:
        """:meth:`_dfs` on eigenvalue sets: ``masks`` are the live candidates' sets (at
        positions ``pos`` of ``ids``) minus ``chosen``'s union; a gain is a set's size.

        Step for step the residual search: the same order, cuts, children and counts.
        """
        need = k - len(chosen)
        g = [m.bit_count() for m in masks]
        # The same integers either way; numpy's per-call cost pays off on long lists only.
        head, tail = _top_sums_py(g, need) if len(g) < _LONG else _top_sums(np.array(g), need)
        for t in range(len(g) - need + 1):
            if rank + head[t] < self.d:
                break
            if g[t] == 0 or rank + g[t] + tail[t + 1] < self.d:
                continue
            j = self.ids[pos[t]]
            if need == 1:
                return [*chosen, j]
            live = [q for q in range(t + 1, len(g)) if g[q] > 0]
            self.visited += len(live)
            if self.visited > self.budget:
                raise _BudgetExhausted
            new = masks[t]
            found = self._dfs_masks(
                k,
                rank + g[t],
                [masks[q] & ~new for q in live],
                [pos[q] for q in live],
                [*chosen, j],
            )
            if found is not None:
                return found
        return None

    def _dfs(self, k: int, rank: int, res: _Residuals, chosen: list[int]) -> list[int] | None:
        """``res``: the live candidates after ``chosen``'s last, modulo ``span(chosen)``."""
        need = k - len(chosen)
        head, tail = _top_sums(res.gain, need)
        g = res.gain.tolist()
        for t in range(len(g) - need + 1):
            if rank + head[t] < self.d:
                break  # not even the best `need` of what is left completes the rank
            if g[t] == 0 or rank + g[t] + tail[t + 1] < self.d:
                continue
            j = self.ids[int(res.pos[t])]
            if need == 1:
                return [*chosen, j]
            new = _new_rows(res.block(t))
            child = res.tail(t)
            self.visited += child.pos.size
            if self.visited > self.budget:
                raise _BudgetExhausted
            child.remove(new)
            found = self._dfs(k, rank + new.shape[0], child, [*chosen, j])
            if found is not None:
                return found
        return None


class _BudgetExhausted(Exception):
    pass


def _greedy_cover(
    ids: list[int], W: dict[int, Array], d: int, masks: dict[int, int] | None = None
) -> list[int]:
    """Largest rank gain first (ties to the smaller id), then drop members made redundant.

    ``masks``: the candidates' eigenvalue sets (topology/modes.py) when ``A`` allows them;
    the same gains, decided by counting instead of SVDs.
    """
    ids = sorted(ids)
    if masks is not None:
        return _prune_masks(_greedy_masks(ids, masks, d), masks, d)
    res = _Residuals.of(ids, W, d)
    rank = 0
    picked: list[int] = []
    while rank < d:
        p = int(np.argmax(res.gain))  # the first maximum: the smallest id of the largest gain
        if res.gain[p] <= 0:
            raise AssertionError("greedy cover called without a spanning candidate set")
        new = _new_rows(res.block(p))
        rank += new.shape[0]
        picked.append(ids[int(res.pos[p])])
        res.gain[p] = 0
        res = res.take(np.flatnonzero(res.gain > 0))  # the spent ones never gain again
        res.remove(new)
    return _prune(sorted(picked), W, d)


def _bits(masks: list[int]) -> NDArray[np.bool_]:
    """Eigenvalue sets as rows of booleans, column ``b`` for bit ``b``."""
    width = max((m.bit_length() for m in masks), default=0)
    nbytes = (width + 7) // 8
    raw = b"".join(m.to_bytes(nbytes, "little") for m in masks)
    bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), bitorder="little")
    return bits.reshape(len(masks), 8 * nbytes).astype(bool)


def _greedy_masks(ids: list[int], masks: dict[int, int], d: int) -> list[int]:
    """The greedy's picks (before pruning) on eigenvalue sets: the same gains, counted.

    One boolean row per candidate: a pick clears its eigenvalues from every row, and each
    candidate's gain drops by the ones it had among them.
    """
    B = _bits([masks[j] for j in ids])
    gain = B.sum(axis=1)
    rank = 0
    picked: list[int] = []
    while rank < d:
        p = int(gain.argmax()) if gain.size else -1  # the first maximum
        if p < 0 or gain[p] <= 0:
            raise AssertionError("greedy cover called without a spanning candidate set")
        new = np.flatnonzero(B[p])
        rank += int(gain[p])
        picked.append(ids[p])
        gain -= B[:, new].sum(axis=1)
        B[:, new] = False
    return sorted(picked)


def _prune_masks(chosen: list[int], masks: dict[int, int], d: int) -> list[int]:
    """:func:`_prune` on eigenvalue sets: drop, highest id first, every member whose
    removal leaves a union of ``d`` eigenvalues."""
    chosen = sorted(chosen)
    for j in sorted(chosen, reverse=True):
        rest = [m for m in chosen if m != j]
        if rest and _union(rest, masks).bit_count() == d:
            chosen = rest
    return chosen


def _union(ids: list[int], masks: dict[int, int]) -> int:
    u = 0
    for j in ids:
        u |= masks[j]
    return u


def _prune(chosen: list[int], W: dict[int, Array], d: int) -> list[int]:
    """Drop, highest id first, every member without which the others still span ``d``.

    The test is ``_span_dim(rest) == d``. Most members are needed, and that is certified
    without a decomposition of the rest: with ``B = Q R`` the stacked unit rows of all
    members (rank ``d``, so ``R`` is invertible) and ``u`` the unit vector that member
    ``j``'s rows of ``Q`` capture most, the others' rows map ``x = R^-1 u / |R^-1 u|`` to a
    vector whose norm bounds ``sigma_min(rest)`` from above; below ``RANK_TOL / 2`` the rest
    is rank deficient under the SVD rule as well.
    """
    chosen = sorted(chosen)
    factored: tuple[Array, NDArray[np.int64], Array, Array] | None = None
    for j in sorted(chosen, reverse=True):
        rest = [m for m in chosen if m != j]
        if not rest:
            continue
        if factored is None:
            B = _unit_rows(np.vstack([W[m] for m in chosen]))
            own = np.repeat(np.asarray(chosen), [W[m].shape[0] for m in chosen])
            Q, Rq = np.linalg.qr(B)
            factored = (B, own, Q, Rq)
        B, own, Q, Rq = factored
        _, _, vt = np.linalg.svd(Q[own == j], full_matrices=False)
        x = np.linalg.solve(Rq, vt[0])
        x /= np.linalg.norm(x)
        if np.linalg.norm(B[own != j] @ x) <= 0.5 * RANK_TOL:
            continue  # the others miss x: j is needed
        if _span_dim(rest, W, d) == d:
            chosen = rest
            factored = None
    return chosen


def _rank(rows: Array) -> int:
    """Rank of a stack of rows: singular values of the unit rows above RANK_TOL.

    The rule of ``extend_basis`` on an empty span, without the singular vectors.
    """
    if rows.shape[0] == 0:
        return 0
    s = np.linalg.svd(_unit_rows(rows), compute_uv=False)
    return int(np.count_nonzero(s > RANK_TOL))


def _span_dim(ids: list[int], W: dict[int, Array], d: int) -> int:
    """Dimension of the joint span of the candidates ``ids``."""
    return _rank(np.vstack([W[j] for j in ids])) if ids else 0


def _choose_rows(
    own: Array,
    members: list[tuple[int, int]],
    T: dict[int, Array],
    need: int,
    units: _Units | None = None,
) -> dict[int, list[int]]:
    """``need`` rows from the members' ``T_j_alpha``: by hop class, pivoting within a class.

    ``members`` holds ``(hops, id)``; the returned row indices are sorted per member.
    ``units``: every agent's unit rows, kept by a caller that chooses for many agents.
    """
    Q = extend_basis(np.zeros((0, own.shape[1])), own)
    hops = sorted({h for h, _ in members})
    klasses = [sorted(j for hop, j in members if hop == h) for h in hops]
    labels = [[(j, r) for j in klass for r in range(T[j].shape[0])] for klass in klasses]
    cands = [np.vstack([T[j] for j in klass]) for klass in klasses]
    U = None if units is None else units.of([j for klass in klasses for j in klass])
    picks = pivot_classes(Q, cands, need, units=U)
    if picks is None:  # one block: class by class on the dense stack
        picks = []
        taken = 0
        for cand in cands:
            picked, Q = pivot_rows(Q, cand, limit=need - taken) if taken < need else ([], Q)
            picks.append(picked)
            taken += len(picked)
    rows: dict[int, list[int]] = {}
    for lab, picked in zip(labels, picks, strict=True):
        for p in picked:
            j, r = lab[p]
            rows.setdefault(j, []).append(r)
    if sum(len(p) for p in picks) != need:
        raise AssertionError("row selection could not complete the rank")
    return {j: sorted(r) for j, r in sorted(rows.items())}


class _Units:
    """Every agent's unit rows (``unit_rows`` of its ``T_alpha``), one sparse stack.

    ``unit_rows`` works row by row, so a member's rows are the same whether they are
    normalised here once or in each consumer's stack.
    """

    def __init__(self, T: dict[int, Array]) -> None:
        ids = sorted(T)
        self.first = dict(
            zip(ids, np.cumsum([0] + [T[j].shape[0] for j in ids]).tolist()[:-1], strict=True)
        )
        self.count = {j: T[j].shape[0] for j in ids}
        self.U = csr_matrix(unit_rows(np.vstack([T[j] for j in ids])))

    def of(self, ids: list[int]) -> csr_matrix:
        """The unit rows of ``ids``, stacked in that order."""
        idx = np.concatenate([np.arange(self.first[j], self.first[j] + self.count[j]) for j in ids])
        return self.U[idx]


def _radius(
    useful: list[int], dist: dict[int, int], W: dict[int, Array], d: int
) -> tuple[int, int]:
    """``(P, rank)``: the first hop count at which the agents within reach complete the
    rank ``d`` (``P = 0`` if none does), and the rank reached.

    The rows met so far are carried as the triangular factor of their QR decomposition:
    same row space, same singular values, at most ``d`` rows.
    """
    rank = 0
    Rf = np.zeros((0, d))
    for hop in sorted({dist[j] for j in useful}):
        ring = _unit_rows(np.vstack([W[j] for j in useful if dist[j] == hop]))
        Rf = cast(Array, np.linalg.qr(np.vstack([Rf, ring]), mode="r"))  # stubs: QRResult
        rank = int(np.count_nonzero(np.linalg.svd(Rf, compute_uv=False) > RANK_TOL))
        if rank == d:
            return hop, rank
    return 0, rank


def _radius_masks(
    useful: list[int], dist: dict[int, int], M: dict[int, int], d: int
) -> tuple[int, int]:
    """:func:`_radius` on eigenvalue sets: the rank within ``hop`` is the union's size."""
    rank, seen = 0, 0
    for hop in sorted({dist[j] for j in useful}):
        seen |= _union([j for j in useful if dist[j] == hop], M)
        rank = seen.bit_count()
        if rank == d:
            return hop, rank
    return 0, rank


def choose_cn_sets(
    obs: list[AgentObservability],
    adj: Adjacency,
    objective: Objective = "paper",
    budget: int = DEFAULT_BUDGET,
    only: frozenset[int] | None = None,
    A: Array | None = None,
) -> list[CNChoice]:
    """Run Algorithm 1 (or the bandwidth objective) for every agent.

    For each agent ``i`` with ``n_i < n``: the radius ``P`` (smallest hop count with
    ``rank [T_i_alpha; col_{j in N_i^P} T_j_alpha] = n``), a minimum-size ``CN_i``
    within ``N_i^P``, and ``T*``: ``n - n_i`` rows of the members' ``T_j_alpha`` with
    ``M_i = [T_i_alpha; T*]`` invertible (module docstring for the tie-breaks and the
    bandwidth objective). Agents with ``n_i = n`` get an empty choice.

    Parameters
    ----------
    obs : every agent's :class:`~fdo.topology.observability.AgentObservability`, in id order.
    adj : adjacency, ``adj[i-1][j-1] = 1`` iff ``i`` sends to ``j``.
    objective : ``"paper"`` (Algorithm 1, minimum ``|CN_i|``), ``"float-hops"`` (minimum
        ``sum rows x hops`` per agent, exact) or ``"bandwidth"`` (minimum floats on the
        edges with shared delivery, jointly: :func:`fdo.topology.joint.joint_cn_sets`).
    budget : rank evaluations the exhaustive search may spend per agent before the greedy
        cover (:data:`DEFAULT_BUDGET`; paper objective only).
    only : plan these agents only (the others get an empty choice but still send and relay:
        on-line re-planning over the agents still alive, topology/replan.py).
    A : the state matrix, optional. When its eigenvalues are distinct and the agents'
        subspaces are clear-cut sums of its eigenvectors (:func:`~fdo.topology.modes.
        modal_masks`), every rank decision of ``P``, the CN search and the greedy is the
        size of a union of eigenvalue sets, the same decisions without SVDs.

    Returns
    -------
    One :class:`CNChoice` per agent, in the order of ``obs``.

    Raises
    ------
    NoComplementarySet
        Naming every agent for which Assumption 2 fails.
    """
    if objective == "bandwidth" and only is not None:
        # A re-plan over survivors (some agents left out): the per-agent objective, whose
        # choices do not depend on the agents left out.
        objective = "float-hops"
    if objective == "bandwidth":  # the joint search starts from the float-hops plan
        start = choose_cn_sets(obs, adj, "float-hops", budget, A=A)
        return joint_cn_sets(obs, adj, start).choices
    n = obs[0].basis.shape[1]
    T = {o.id: o.T_alpha for o in obs}
    modal = modal_masks(A, [o.basis for o in obs]) if A is not None else None
    bases = _Bases(obs) if modal is None else None
    g = graph_of(adj)
    out = g.out
    units = _Units(T)
    results: list[CNChoice] = []
    failures: list[str] = []
    for o in obs:
        i = o.id
        if o.n_i == n or (only is not None and i not in only):
            results.append(CNChoice(id=i, P=0, cn=[], exact=True))
            continue
        dist = g.hops_to(i)  # the graph's own dict: read, never changed
        d = n - o.n_i
        W: dict[int, Array] = {}
        M: dict[int, int] | None = None
        if modal is not None:
            # Eigenvalue sets modulo the own ones: what each j adds to span(T_i_alpha).
            M = {j: modal[j - 1] & ~modal[i - 1] for j in dist}
            useful = [j for j in sorted(dist) if M[j]]
            P, rank = _radius_masks(useful, dist, M, d)
        else:
            assert bases is not None
            W = bases.in_complement(_complement(o.basis), set(dist))
            useful = [j for j in sorted(dist) if W[j].shape[0] > 0]
            P, rank = _radius(useful, dist, W, d)
        reach_rank = o.n_i + rank
        if reach_rank < n:
            failures.append(
                f"agent {i}: no complementary set: the agents that can reach it give rank "
                f"{reach_rank} < {n}"
            )
            continue
        own = T[i][list(o.own_rows)]
        if objective == "float-hops":
            members = [(dist[j], j) for j in useful]
            rows = _choose_rows(own, members, T, d, units)
            choice = CNChoice(
                id=i,
                P=max(dist[j] for j in rows),
                cn=sorted(rows),
                exact=True,
                rows=rows,
                hops={j: dist[j] for j in rows},
            )
        else:
            cand = [j for j in useful if dist[j] <= P]
            search = _MinCoverSearch(cand, W, d, budget, M)
            found, proven = search.run()
            if found is not None:
                cn, exact = found, True
            else:
                cn = _greedy_cover(cand, W, d, M)
                exact = len(cn) == proven + 1
            rows = _choose_rows(own, [(dist[j], j) for j in cn], T, d, units)
            choice = CNChoice(
                id=i,
                P=P,
                cn=cn,
                exact=exact,
                rows=rows,
                hops={j: dist[j] for j in cn},
                visited=search.visited,
            )
        choice.routes = {j: shortest_route(adj, j, i, dist, out) for j in choice.cn}
        results.append(choice)
    if failures:
        raise NoComplementarySet(failures)
    return results


__all__ = [
    "DEFAULT_BUDGET",
    "OBJECTIVES",
    "RANK_TOL",
    "CNChoice",
    "NoComplementarySet",
    "Objective",
    "choose_cn_sets",
]
