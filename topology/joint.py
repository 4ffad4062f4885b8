"""The bandwidth objective: rows chosen jointly, for the network as it really sends.

Every origin ``j`` sends its rows down one fixed delivery tree (:mod:`fdo.topology.trees`),
and a tree edge carries the union of the rows that the destinations behind it need, once.
A choice of rows ``R_j(i)`` (what ``i`` takes from ``j``) therefore costs

.. math::

    F = \\sum_j \\sum_{(u, v) \\in \\mathrm{tree}_j} |U_j(u, v)|
      = \\sum_{(j, r)} |\\mathrm{closure}_j\\{i : r \\in R_j(i)\\}|

floats per sample: per row ``(j, r)``, the number of edges of ``j``'s tree on the paths to
its consumers. Agent ``i`` must take ``d_i = n - n_i`` rows completing its rank,
``rank [T_i_alpha; T*_i] = n``, from agents at most ``P_i`` hops away (``P_i`` the radius of
Algorithm 1: the routes, and with them the delay-route check and the fixed time, stay those
of the per-agent objectives). The inflow bound ``F >= sum_i d_i`` holds because each of
``i``'s rows enters ``i`` over an edge; it is met exactly when every relay of a row also
uses it.

**Best response (exact).** With every other agent's rows fixed, the cost of ``i`` taking row
``(j, r)`` is the number of edges on its tree path from ``j`` that no other consumer of
``(j, r)`` already uses (0 if the row already passes through ``i``, 1 if it reaches ``i``'s
parent in that tree: rows that already pass through a neighbour are cheap). Rows are
independent elements of a linear matroid (modulo ``span(T_i_alpha)``) and that cost is
additive over them, so the greedy in order of (marginal cost, hops), pivoting for the
largest residual within a class, returns a cheapest basis: agent ``i``'s best response.

**Local search (heuristic).** Start from the per-agent ``float-hops`` plan (minimum
``sum rows x hops``, :func:`~fdo.topology.cnsets.choose_cn_sets`), then sweep the agents in
id order, each replacing its rows by its best response when that is strictly cheaper, until
a sweep changes nothing. ``F`` never increases, so the result never carries more than the
per-agent plan; it is deterministic; it is a local optimum (no single agent can do better
alone), not necessarily a global one.

**Exact where the search is small.** The plan is *proven optimal* (``exact``) when it meets
the inflow bound, or when a depth-first search over every agent's bases finishes within
:data:`JOINT_BUDGET` evaluations. That search takes agents with the fewest bases first,
each agent's bases cheapest-first, and cuts a branch at the lower bound
``sum_v max(d_v, a_v)``, with ``a_v`` the distinct rows already entering ``v``: final
arrivals only grow, and each ``v`` receives at least its own ``d_v`` rows. Only a strictly
cheaper plan replaces the local-search one. Beyond the budget the local optimum is kept and
marked ``exact = False``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from fdo.topology.choice import CNChoice
from fdo.topology.observability import (
    RANK_TOL,
    TIE_TOL,
    AgentObservability,
    SplitRows,
    _groups,
    extend_basis,
    unit_rows,
)
from fdo.topology.routes import Adjacency, graph_of
from fdo.topology.trees import out_tree, shared_loads, tree_parents
from fdo.types import Array

__all__ = ["JOINT_BUDGET", "JointResult", "joint_cn_sets", "shared_cost"]

#: Evaluations (one agent basis tried in one branch, or one subset tested for rank while
#: listing the bases) the exact search may spend before the local optimum is kept.
JOINT_BUDGET = 20_000

Ints = NDArray[np.int64]


@dataclass
class _Agent:
    """One consumer's candidates: rows ``cand`` (global indices) with their tree paths."""

    id: int
    d: int
    cand: Ints  # global row index of each candidate (origin j, row r)
    hops: Ints  # hops j -> i of each candidate
    paths: Ints  # (m, max hops) 0-based nodes of j's tree path to i, root excluded, padded
    R: Array | None  # the candidates' unit rows, own span projected out (rank decisions)
    split: SplitRows | None = None  # the same rows block by block, when they split (R None)

    def rows(self, S: list[int]) -> Array:
        """The residual rows ``S`` as one dense array."""
        if self.R is not None:
            return self.R[S]
        assert self.split is not None
        return self.split.dense(S)


@dataclass
class JointResult:
    """What the joint planner chose and how sure it is.

    Attributes
    ----------
    choices : one :class:`~fdo.topology.cnsets.CNChoice` per agent, in id order.
    floats : ``F``, floats per sample with shared delivery.
    start : ``F`` of the per-agent ``float-hops`` plan the search started from.
    local : ``F`` after the local search (before the exact search, if it ran).
    bound : the inflow bound ``sum_i (n - n_i)``.
    exact : ``F`` is proven minimal (bound met, or the exhaustive search finished).
    sweeps : local-search sweeps until no agent improved.
    visited : evaluations the exact search spent (0 if it did not run).
    """

    choices: list[CNChoice]
    floats: int
    start: int
    local: int
    bound: int
    exact: bool
    sweeps: int
    visited: int


class _Use:
    """``use[q, v]``: consumers of row ``q`` whose tree path enters node ``v`` (root excluded).

    Column ``N`` is a dummy that is always 1, the padding of the paths. The shared cost is
    the number of non-zero entries; adding consumer ``i`` of ``q`` costs the zeros on its path.
    """

    def __init__(self, rows: int, N: int) -> None:
        self.use = np.zeros((rows, N + 1), dtype=np.int64)
        self.use[:, N] = 1
        self.N = N

    def marginal(self, a: _Agent) -> Ints:
        """Per candidate of ``a``, the floats per sample that taking it would add."""
        return np.asarray(
            np.count_nonzero(self.use[a.cand[:, None], a.paths] == 0, axis=1), dtype=np.int64
        )

    def add(self, a: _Agent, picks: Ints, sign: int) -> None:
        """Add (``sign = 1``) or remove (``-1``) ``a`` as consumer of its candidates ``picks``."""
        rows = np.broadcast_to(a.cand[picks][:, None], (picks.size, a.paths.shape[1]))
        np.add.at(self.use, (rows, a.paths[picks]), sign)
        self.use[:, self.N] = 1

    def cost(self) -> int:
        return int(np.count_nonzero(self.use[:, : self.N]))

    def arrivals(self) -> Ints:
        """Per node ``v``, the distinct rows entering it."""
        return np.asarray(np.count_nonzero(self.use[:, : self.N], axis=0), dtype=np.int64)


def _greedy_basis(a: _Agent, weight: Ints) -> Ints:
    """A cheapest basis: in order of ``(weight, hops)``, the largest residual within a class.

    Matroid greedy (exact for an additive weight); ties within ``TIE_TOL`` of the largest
    residual go to the lowest candidate index. Returns candidate indices, sorted.
    """
    key = weight * (int(a.hops.max()) + 1) + a.hops
    if a.R is None:
        assert a.split is not None
        return _greedy_split(a, a.split.copy(), key)
    R = a.R.copy()
    picked: list[int] = []
    for _ in range(a.d):
        res = np.sqrt(np.einsum("ij,ij->i", R, R))
        res[picked] = -1.0
        ok = res > RANK_TOL
        if not ok.any():
            raise AssertionError(f"agent {a.id}: the candidates cannot complete the rank")
        klass = ok & (key == key[ok].min())
        best = float(res[klass].max())
        k = int(np.flatnonzero(klass & (res >= best * (1.0 - TIE_TOL)))[0])
        v = R[k] / res[k]
        picked.append(k)
        R = R - np.outer(R @ v, v)
    return np.array(sorted(picked), dtype=np.int64)


def _greedy_split(a: _Agent, split: SplitRows, key: Ints) -> Ints:
    """:func:`_greedy_basis` on rows reduced block by block (:class:`SplitRows`).

    A projection never raises a residual, so once the cheapest class has no row above
    RANK_TOL it never has one again: the classes are taken in increasing key, each until it
    adds no rank, and a step looks at its own class only.
    """
    picked: list[int] = []
    classes = iter(_groups(key).items())
    _, idx = next(classes)
    while len(picked) < a.d:
        res = split.res[idx]  # chosen rows are at -1
        best = float(res.max())
        if best <= RANK_TOL:
            nxt = next(classes, None)
            if nxt is None:
                raise AssertionError(f"agent {a.id}: the candidates cannot complete the rank")
            idx = nxt[1]
            continue
        k = int(idx[int((res >= best * (1.0 - TIE_TOL)).argmax())])  # the first within the tie
        split.take(k)
        picked.append(k)
    return np.array(sorted(picked), dtype=np.int64)


def _full_rank(R: Array) -> bool:
    """The rows of ``R`` (unit residuals) are independent: every singular value > RANK_TOL."""
    s = np.linalg.svd(R, compute_uv=False)
    return bool(s.size == R.shape[0] and s[-1] > RANK_TOL)


def _agents(
    obs: list[AgentObservability], adj: Adjacency, start: list[CNChoice]
) -> tuple[
    list[_Agent], dict[tuple[int, int], int], list[tuple[int, int]], dict[int, dict[int, int]]
]:
    """Every consumer's candidates within its radius ``P_i``, the global row numbering
    (``index[(j, r)]`` and its inverse ``label``) and every origin's tree parents."""
    T = [o.T_alpha for o in obs]
    first = np.concatenate([[0], np.cumsum([t.shape[0] for t in T])]).astype(np.int64)
    label = [(o.id, r) for o, t in zip(obs, T, strict=True) for r in range(t.shape[0])]
    index = {lab: q for q, lab in enumerate(label)}
    U = unit_rows(np.vstack(T))  # row by row, so the same as per agent
    Us = csr_matrix(U)
    g = graph_of(adj)
    parents = {o.id: tree_parents(g, o.id) for o in obs}  # the graph's own: read only
    N = len(obs)
    # up[j - 1, v - 1]: v's parent in j's tree, 0-based (N where there is none).
    up = np.full((N, N), N, dtype=np.int64)
    for jj, par in parents.items():
        if par:
            up[jj - 1, np.fromiter(par.keys(), np.int64) - 1] = (
                np.fromiter(par.values(), np.int64) - 1
            )
    sizes = np.array([t.shape[0] for t in T], dtype=np.int64)
    agents: list[_Agent] = []
    for o, ch in zip(obs, start, strict=True):
        if not ch.rows:
            continue
        # The origins whose tree reaches i within P_i hops: tree paths are shortest paths,
        # so the walk up j's tree from i takes dist(j -> i) steps; all members at once.
        dist = g.hops_to(o.id)
        js = np.array(sorted(k for k, h in dist.items() if h <= ch.P), dtype=np.int64)
        hop = np.array([dist[int(k)] for k in js], dtype=np.int64)
        width = int(hop.max())
        pad = np.full((js.size, width), N, dtype=np.int64)
        cur = np.full(js.size, o.id - 1, dtype=np.int64)
        for s in range(width):
            on = s < hop
            pad[on, s] = cur[on]
            cur[on] = up[js[on] - 1, cur[on]]
        counts = sizes[js - 1]
        offset = np.repeat(first[js - 1] - (np.cumsum(counts) - counts), counts)
        cand = offset + np.arange(int(counts.sum()), dtype=np.int64)
        hops = np.repeat(hop, counts)
        paths = np.repeat(pad, counts, axis=0)
        Q = extend_basis(np.zeros((0, o.basis.shape[1])), T[o.id - 1][list(o.own_rows)])
        started = np.isin(cand, [index[(jj, r)] for jj, rs in ch.rows.items() for r in rs])
        split = SplitRows.reduced(Us[cand], Q)
        R: Array | None = None
        if split is None:
            R = U[cand]
            for _ in range(2):  # twice (Kahan-Parlett), as pivot_rows does
                R = R - (R @ Q.T) @ Q
            # Rows inside span(T_i_alpha) can never be picked (the start's rows never are).
            keep = np.sqrt(np.einsum("ij,ij->i", R, R)) > RANK_TOL
            keep |= started
            R = R[keep]
        else:
            keep = (split.res > RANK_TOL) | started
            split = split.subset(keep)
        agents.append(
            _Agent(
                id=o.id,
                d=o.basis.shape[1] - o.n_i,
                cand=cand[keep],
                hops=hops[keep],
                paths=paths[keep],
                R=R,
                split=split,
            )
        )
    return agents, index, label, parents


def _local_search(agents: list[_Agent], use: _Use, picks: list[Ints]) -> int:
    """Best responses in id order until a sweep changes nothing; returns the sweeps."""
    sweeps = 0
    changed = True
    while changed:
        changed = False
        sweeps += 1
        for k, a in enumerate(agents):
            use.add(a, picks[k], -1)
            w = use.marginal(a)
            now = int(w[picks[k]].sum())
            # No basis costs less than its d cheapest candidates: then nothing to gain.
            if now > int(np.sort(w)[: a.d].sum()):
                new = _greedy_basis(a, w)
                if int(w[new].sum()) < now:
                    picks[k] = new
                    changed = True
            use.add(a, picks[k], 1)
    return sweeps


class _Exhausted(Exception):
    pass


def _exact_search(
    agents: list[_Agent], use: _Use, picks: list[Ints], best: int, d: Ints, budget: int
) -> tuple[list[Ints] | None, int, int]:
    """Depth-first search over every agent's bases for a plan cheaper than ``best``.

    ``use`` holds ``picks``' consumption on entry and on return. Returns the cheaper picks
    (None if ``best`` is optimal), their cost and the evaluations spent; raises
    :class:`_Exhausted` beyond ``budget``.
    """
    visited = 0
    bases: list[Ints] = []
    for a in agents:
        if math.comb(a.cand.size, a.d) + visited > budget:
            raise _Exhausted
        found = []
        for S in itertools.combinations(range(a.cand.size), a.d):
            visited += 1
            if _full_rank(a.rows(list(S))):
                found.append(S)
        bases.append(np.array(found, dtype=np.int64).reshape(len(found), a.d))
    order = sorted(range(len(agents)), key=lambda k: (bases[k].shape[0], agents[k].id))
    saved = use.use.copy()
    for k in order:
        use.add(agents[k], picks[k], -1)
    found_picks: list[Ints] | None = None
    chosen: list[Ints] = [np.zeros(0, dtype=np.int64)] * len(agents)

    def dfs(level: int) -> None:
        nonlocal best, found_picks, visited
        if level == len(order):
            cost = use.cost()
            if cost < best:
                best, found_picks = cost, list(chosen)
            return
        k = order[level]
        a = agents[k]
        w = use.marginal(a)
        cost_of = w[bases[k]].sum(axis=1)
        for b in np.argsort(cost_of, kind="stable").tolist():
            visited += 1
            if visited > budget:
                raise _Exhausted
            use.add(a, bases[k][b], 1)
            if int(np.maximum(d, use.arrivals()).sum()) < best:
                chosen[k] = bases[k][b]
                dfs(level + 1)
            use.add(a, bases[k][b], -1)

    try:
        dfs(0)
    finally:
        use.use = saved  # the state the caller handed in, whatever happened
    return found_picks, best, visited


def _tree_path(parent: dict[int, int], origin: int, dest: int) -> list[int]:
    """The path ``origin -> ... -> dest`` of the origin's delivery tree (ids, inclusive)."""
    p = [dest]
    while p[-1] != origin:
        p.append(parent[p[-1]])
    return p[::-1]


def shared_cost(choices: list[CNChoice], adj: Adjacency) -> int:
    """``F`` of a choice: floats per sample with shared delivery on the fixed trees.

    Parameters
    ----------
    choices : one :class:`~fdo.topology.cnsets.CNChoice` per agent.
    adj : adjacency, shape ``(N, N)``.

    Returns
    -------
    ``sum_j sum_{(u, v) in tree_j} |U_j(u, v)|``.
    """
    needs: dict[int, dict[int, list[int]]] = {}
    for ch in choices:
        for j, r in ch.rows.items():
            needs.setdefault(j, {})[ch.id] = r
    g = graph_of(adj)
    trees = [out_tree(adj, j, nd, g) for j, nd in sorted(needs.items())]
    return sum(shared_loads(trees).values())


def joint_cn_sets(
    obs: list[AgentObservability],
    adj: Adjacency,
    start: list[CNChoice],
    budget: int = JOINT_BUDGET,
) -> JointResult:
    """The bandwidth objective: rows of every agent chosen jointly, minimising ``F``.

    Local search from the per-agent ``float-hops`` plan by exact best responses, then the
    exact search when it fits within ``budget`` (module docstring). Every agent ``i`` takes
    ``n - n_i`` rows from agents within Algorithm 1's radius ``P_i`` with
    ``rank [T_i_alpha; T*_i] = n``.

    Parameters
    ----------
    obs : every agent's :class:`~fdo.topology.observability.AgentObservability`, in id order.
    adj : adjacency, ``adj[i-1][j-1] = 1`` iff ``i`` sends to ``j``.
    start : the per-agent ``float-hops`` plan, ``choose_cn_sets(obs, adj, "float-hops")``
        (:func:`~fdo.topology.cnsets.choose_cn_sets`): the search starts from it.
    budget : evaluations the exact search may spend (:data:`JOINT_BUDGET`).

    Returns
    -------
    The :class:`JointResult`; its choices carry ``exact`` = the plan is proven optimal.
    """
    agents, index, label, parents = _agents(obs, adj, start)
    use = _Use(len(label), len(obs))
    by_id = {ch.id: ch for ch in start}
    picks: list[Ints] = []
    for a in agents:
        mine = {int(q): k for k, q in enumerate(a.cand)}
        had = by_id[a.id].rows
        picks.append(np.array(sorted(mine[index[(j, r)]] for j in had for r in had[j])))
        use.add(a, picks[-1], 1)
    F0 = use.cost()
    sweeps = _local_search(agents, use, picks)
    F = F_local = use.cost()
    n = obs[0].basis.shape[1]
    d = np.array([n - o.n_i for o in obs], dtype=np.int64)
    bound = int(d.sum())
    exact, visited = bound == F, 0
    if not exact:
        try:
            better, F, visited = _exact_search(agents, use, picks, F, d, budget)
            exact = True
        except _Exhausted:
            better = None
        if better is not None:
            for k, a in enumerate(agents):
                use.add(a, picks[k], -1)
            picks = better
            for k, a in enumerate(agents):
                use.add(a, picks[k], 1)
    choices: list[CNChoice] = []
    chosen = {a.id: (a, p) for a, p in zip(agents, picks, strict=True)}
    for o, ch0 in zip(obs, start, strict=True):
        if o.id not in chosen:
            choices.append(ch0)
            continue
        a, p = chosen[o.id]
        rows: dict[int, list[int]] = {}
        hops: dict[int, int] = {}
        for k in p.tolist():
            j, r = label[int(a.cand[k])]
            rows.setdefault(j, []).append(r)
            hops[j] = int(a.hops[k])
        ch = CNChoice(
            id=o.id,
            P=max(hops.values()),
            cn=sorted(rows),
            exact=exact,
            rows={j: sorted(r) for j, r in sorted(rows.items())},
            hops=dict(sorted(hops.items())),
            routes={j: _tree_path(parents[j], j, o.id) for j in rows},
            visited=visited,
        )
        choices.append(ch)
    for ch in choices:
        ch.exact = exact if ch.rows else True
    return JointResult(choices, F, F0, F_local, bound, exact, sweeps, visited)
