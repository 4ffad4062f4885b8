"""Algorithm 1 of the paper: complementary-neighbour (CN) sets and the rows ``T*`` they send.

Paper objective (default), per agent ``i`` with ``n_i < n``:

1. ``P`` is the smallest step count for which the agents that reach ``i`` within ``P`` hops,
   ``N_i^P``, complete the rank: ``rank [T_i_alpha; col_{j in N_i^P} T_j_alpha] = n``.
2. ``CN_i`` is a minimum-size subset of ``N_i^P`` with that rank; ties go to the
   lexicographically smallest sorted tuple of ids. The search is exhaustive (depth-first,
   lexicographic, with a rank bound) while it stays within ``budget`` visited subsets;
   beyond that a greedy cover (largest rank gain first, ties to the smaller id, then pruning
   of members that became redundant) is used and the set is marked ``exact = False`` unless
   the exhaustive part already proved that no smaller set exists.
3. ``T*`` takes exactly ``n - n_i`` rows from the members' ``T_j_alpha``: rows of nearer
   members first (fewer hops), and within one hop count by QR with column pivoting on the
   normalised rows (the row farthest from the current span next; ties to the lower
   ``(agent, row)``). That keeps ``M_i = [T_i_alpha; T*]`` as well conditioned as the greedy
   can make it.

Bandwidth objective: choose *rows* from every agent that can reach ``i``, minimising
``sum(rows x hops)``. Rows are an element set of a linear matroid (independence = linear
independence modulo ``span(T_i_alpha)``) and the cost is additive, so the greedy in order of
hop count (pivoting within a hop class) returns a minimum-weight basis: it is exact.

Rank decisions are made on orthonormal bases of the agents' observable subspaces in the
coordinates complementary to ``span(T_i_alpha)`` (Proposition 1 makes this equivalent to the
rank of the stacked ``T_alpha``); ``T*`` itself is chosen among the true ``T_j_alpha`` rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from topology.observability import (
    RANK_TOL,
    AgentObservability,
    Array,
    extend_basis,
    orthonormal_rows,
    pivot_rows,
)
from topology.routes import Adjacency, hops_to, shortest_route

Objective = Literal["paper", "bandwidth"]

#: Subsets visited by the exhaustive minimum-size search before it falls back to greedy.
DEFAULT_BUDGET = 20_000


class NoComplementarySet(ValueError):
    """Assumption 2 fails for at least one agent (one line per agent in ``lines``)."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("; ".join(lines))
        self.lines = lines


@dataclass
class CNChoice:
    """The design for one consumer agent ``i``."""

    id: int
    P: int
    cn: list[int]
    exact: bool
    rows: dict[int, list[int]] = field(default_factory=dict)
    hops: dict[int, int] = field(default_factory=dict)
    routes: dict[int, list[int]] = field(default_factory=dict)
    visited: int = 0

    @property
    def inflow_floats(self) -> int:
        return sum(len(r) for r in self.rows.values())

    @property
    def float_hops(self) -> int:
        return sum(len(r) * self.hops[j] for j, r in self.rows.items())


def _complement(basis: Array) -> Array:
    """Orthonormal rows spanning the orthogonal complement of ``span(basis)``."""
    n = basis.shape[1]
    if basis.shape[0] == 0:
        return np.eye(n)
    _, _, Vt = np.linalg.svd(basis, full_matrices=True)
    return np.asarray(Vt[basis.shape[0] :], dtype=np.float64)


def _in_complement(U: Array, basis: Array) -> Array:
    """``span(basis)`` projected on ``span(U)``, in ``U``'s coordinates (orthonormal rows).

    ``basis`` has orthonormal rows, so the projections' sizes are absolute: round-off of
    1e-17 must stay a zero, never be normalised into a direction.
    """
    return orthonormal_rows(basis @ U.T)


class _MinCoverSearch:
    """Exhaustive lexicographic search for a minimum-size spanning subset, with a budget."""

    def __init__(self, ids: list[int], W: dict[int, Array], d: int, budget: int) -> None:
        self.ids = ids
        self.W = W
        self.d = d
        self.budget = budget
        self.visited = 0
        self.dims = [W[j].shape[0] for j in ids]

    def run(self) -> tuple[list[int] | None, int]:
        """Return (the set or None if the budget ran out, the size proven infeasible below)."""
        proven = 0  # every size <= proven is known infeasible
        order = sorted(self.dims, reverse=True)
        for k in range(1, len(self.ids) + 1):
            if sum(order[:k]) < self.d:
                proven = k
                continue
            try:
                found = self._dfs(k, 0, np.zeros((0, self.d)), [], order)
            except _BudgetExhausted:
                return None, proven
            if found is not None:
                return found, proven
            proven = k
        return None, proven

    def _dfs(
        self, k: int, start: int, Q: Array, chosen: list[int], order: list[int]
    ) -> list[int] | None:
        if len(chosen) == k:
            return list(chosen) if Q.shape[0] == self.d else None
        need = k - len(chosen)
        if Q.shape[0] + sum(order[:need]) < self.d:
            return None
        for pos in range(start, len(self.ids) - need + 1):
            self.visited += 1
            if self.visited > self.budget:
                raise _BudgetExhausted
            j = self.ids[pos]
            new = extend_basis(Q, self.W[j]) if Q.shape[0] else self.W[j]
            if new.shape[0] == 0:
                continue
            found = self._dfs(k, pos + 1, np.vstack([Q, new]), [*chosen, j], order)
            if found is not None:
                return found
        return None


class _BudgetExhausted(Exception):
    pass


def _greedy_cover(ids: list[int], W: dict[int, Array], d: int) -> list[int]:
    """Largest rank gain first (ties to the smaller id), then drop members made redundant."""
    Q = np.zeros((0, d))
    chosen: list[int] = []
    left = list(ids)
    while Q.shape[0] < d:
        gains = [(extend_basis(Q, W[j]).shape[0], -j) for j in left]
        best_gain, neg_j = max(gains)
        if best_gain == 0:
            raise AssertionError("greedy cover called without a spanning candidate set")
        j = -neg_j
        Q = np.vstack([Q, extend_basis(Q, W[j])])
        chosen.append(j)
        left.remove(j)
    for j in sorted(chosen, reverse=True):
        rest = [m for m in chosen if m != j]
        if rest and _span_dim(rest, W, d) == d:
            chosen = rest
    return sorted(chosen)


def _span_dim(ids: list[int], W: dict[int, Array], d: int) -> int:
    Q = np.zeros((0, d))
    for j in ids:
        Q = np.vstack([Q, extend_basis(Q, W[j])])
    return int(Q.shape[0])


def _choose_rows(
    own: Array, members: list[tuple[int, int]], obs: dict[int, AgentObservability], need: int
) -> dict[int, list[int]]:
    """``need`` rows from the members' ``T_j_alpha``: by hop class, pivoting within a class.

    ``members`` holds ``(hops, id)``; the returned row indices are sorted per member.
    """
    Q = extend_basis(np.zeros((0, own.shape[1])), own)
    rows: dict[int, list[int]] = {}
    taken = 0
    for h in sorted({hop for hop, _ in members}):
        klass = sorted(j for hop, j in members if hop == h)
        labels = [(j, r) for j in klass for r in range(obs[j].T_alpha.shape[0])]
        cand = np.vstack([obs[j].T_alpha for j in klass])
        picked, Q = pivot_rows(Q, cand, limit=need - taken)
        for p in picked:
            j, r = labels[p]
            rows.setdefault(j, []).append(r)
        taken += len(picked)
        if taken == need:
            break
    if taken != need:
        raise AssertionError("row selection could not complete the rank")
    return {j: sorted(r) for j, r in sorted(rows.items())}


def choose_cn_sets(
    obs: list[AgentObservability],
    adj: Adjacency,
    objective: Objective = "paper",
    budget: int = DEFAULT_BUDGET,
) -> list[CNChoice]:
    """Run Algorithm 1 (or the bandwidth objective) for every agent.

    Raises :class:`NoComplementarySet` naming every agent for which Assumption 2 fails.
    """
    n = obs[0].basis.shape[1]
    by_id = {o.id: o for o in obs}
    results: list[CNChoice] = []
    failures: list[str] = []
    for o in obs:
        i = o.id
        if o.n_i == n:
            results.append(CNChoice(id=i, P=0, cn=[], exact=True))
            continue
        dist = hops_to(adj, i)
        U = _complement(o.basis)
        d = n - o.n_i
        W = {j: _in_complement(U, by_id[j].basis) for j in sorted(dist)}
        useful = [j for j in sorted(dist) if W[j].shape[0] > 0]
        reach_rank = o.n_i + _span_dim(useful, W, d)
        if reach_rank < n:
            failures.append(
                f"agent {i}: no complementary set: the agents that can reach it give rank "
                f"{reach_rank} < {n}"
            )
            continue
        own = o.T_alpha[list(o.own_rows)]
        if objective == "bandwidth":
            members = [(dist[j], j) for j in useful]
            rows = _choose_rows(own, members, by_id, d)
            choice = CNChoice(
                id=i,
                P=max(dist[j] for j in rows),
                cn=sorted(rows),
                exact=True,
                rows=rows,
                hops={j: dist[j] for j in rows},
            )
        else:
            P = next(
                L
                for L in range(1, max(dist.values()) + 1)
                if _span_dim([j for j in useful if dist[j] <= L], W, d) == d
            )
            cand = [j for j in useful if dist[j] <= P]
            search = _MinCoverSearch(cand, W, d, budget)
            found, proven = search.run()
            if found is not None:
                cn, exact = found, True
            else:
                cn = _greedy_cover(cand, W, d)
                exact = len(cn) == proven + 1
            rows = _choose_rows(own, [(dist[j], j) for j in cn], by_id, d)
            choice = CNChoice(
                id=i,
                P=P,
                cn=cn,
                exact=exact,
                rows=rows,
                hops={j: dist[j] for j in cn},
                visited=search.visited,
            )
        choice.routes = {j: shortest_route(adj, j, i) for j in choice.cn}
        results.append(choice)
    if failures:
        raise NoComplementarySet(failures)
    return results


__all__ = [
    "DEFAULT_BUDGET",
    "RANK_TOL",
    "CNChoice",
    "NoComplementarySet",
    "Objective",
    "choose_cn_sets",
]
