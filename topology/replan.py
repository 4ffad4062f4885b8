"""On-line re-planning: the plan over the agents still alive, a pure function of the view.

A *membership view* is the set of agents a process believes alive. :class:`Replanner` designs
the plan of a view exactly as the offline design does (Algorithm 1, rows ``T*``, one delivery
tree per origin), over the graph restricted to the alive agents: a dead agent neither sends
nor relays, so every edge into or out of it is removed. Nothing but the view enters, and the
design is deterministic (sorted ids, fixed tie-breaks), so every process that holds the same
view arrives at the same plan, bit for bit, without a coordinator.

Where the alive agents that reach ``i`` cannot complete the rank,

.. math:: r_i = \\mathrm{rank} [T_{i\\alpha}; \\mathrm{col}_{j \\to i} T_{j\\alpha}] < n,

agent ``i`` is *partial*: it takes the ``r_i - n_i`` rows that add rank (nearer agents first,
pivoted as Algorithm 1's rows are), its ``M_i`` has ``r_i < n`` rows, and
:attr:`ViewPlan.unseen` holds an orthonormal basis of the ``n - r_i`` directions it cannot see
(the null space of ``M_i``). Its estimate is the observable part; coordinates that the unseen
directions touch are NaN (agent/fixed_time.py).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from fdo.topology.cnsets import (
    CNChoice,
    NoComplementarySet,
    Objective,
    _choose_rows,
    choose_cn_sets,
)
from fdo.topology.observability import RANK_TOL, agent_observability, cond2, orthonormal_rows
from fdo.topology.plan import AgentPlan, Flow, Plan
from fdo.topology.routes import Adjacency, hops_to
from fdo.topology.trees import out_tree
from fdo.types import Array

__all__ = ["Replanner", "ViewPlan", "restrict"]


def restrict(adjacency: Adjacency, alive: Collection[int]) -> Adjacency:
    """The graph without the edges into or out of agents not in ``alive`` (1-based ids)."""
    adj = np.array(adjacency, dtype=np.int64, copy=True)
    dead = [i - 1 for i in range(1, adj.shape[0] + 1) if i not in alive]
    adj[dead, :] = 0
    adj[:, dead] = 0
    return adj


@dataclass(frozen=True)
class ViewPlan:
    """The plan of one membership view.

    Attributes
    ----------
    alive : the view: ids of the agents taken to be alive.
    plan : the plan over the restricted graph; a dead agent's entry has no CN set and no
        flows, a partial agent's ``M`` has fewer than ``n`` rows.
    unseen : ``{i: (n - r_i, n) orthonormal rows}`` spanning what partial agent ``i`` cannot see.
    """

    alive: frozenset[int]
    plan: Plan
    unseen: dict[int, Array]

    @property
    def complete(self) -> frozenset[int]:
        """Alive agents that can rebuild the whole state."""
        return frozenset(i for i in self.alive if i not in self.unseen)


class Replanner:
    """Designs (and caches) the plan of every membership view of one scenario.

    Parameters
    ----------
    A : state matrix ``(n, n)``.
    C : the agents' output matrices.
    adjacency : the full graph.
    objective : Algorithm 1's objective (the offline plan's).
    """

    def __init__(
        self, A: Array, C: Sequence[Array], adjacency: Adjacency, objective: Objective = "paper"
    ) -> None:
        self.A = A
        self.adjacency = np.asarray(adjacency, dtype=np.int64)
        self.objective: Objective = objective
        self.obs = [agent_observability(A, Ci, i + 1) for i, Ci in enumerate(C)]
        self.N = len(C)
        self.n = A.shape[0]
        self._cache: dict[frozenset[int], ViewPlan] = {}
        #: The full graph's choices and distances, ``{i: (choice, hops_to)}`` (on first use).
        self._base: dict[int, tuple[CNChoice, dict[int, int]]] | None = None

    def view(self, alive: Collection[int]) -> ViewPlan:
        """The plan of the view ``alive`` (computed once per view, then cached).

        Parameters
        ----------
        alive : ids of the agents taken to be alive.

        Returns
        -------
        The :class:`ViewPlan`; equal views give the identical object.
        """
        key = frozenset(int(i) for i in alive)
        vp = self._cache.get(key)
        if vp is None:
            vp = self._cache[key] = self._design(key)
        return vp

    def _unchanged(self, alive: frozenset[int], adj: Adjacency) -> dict[int, CNChoice]:
        """The full graph's paper-objective choices that the view ``alive`` leaves as they are.

        Agent ``i``'s choice reads only the agents within its radius ``P_i`` and their hop
        counts: ``P_i`` is the first ring that completes the rank, the search and the rows
        look no further. Removing agents never shortens a path, so when every agent within
        ``P_i`` of ``i`` is alive and as near as before, Algorithm 1 over the view takes the
        same steps and gives the same ``P_i``, CN set and rows: only the routes (the trees of
        the restricted graph) are designed again. A failure that touches no agent's
        neighbourhood then re-plans nothing but the trees.
        """
        if self.objective != "paper":  # the per-agent fallback reads every ring it needs
            return {}
        if self._base is None:
            try:
                base = choose_cn_sets(self.obs, self.adjacency, "paper")
            except NoComplementarySet:
                base = []
            self._base = {c.id: (c, hops_to(self.adjacency, c.id)) for c in base if c.cn}
        kept: dict[int, CNChoice] = {}
        for i, (c, full) in self._base.items():
            if i not in alive:
                continue
            dist = hops_to(adj, i)
            if all(j in alive and dist.get(j) == h for j, h in full.items() if h <= c.P):
                kept[i] = c
        return kept

    def _design(self, alive: frozenset[int]) -> ViewPlan:
        n, obs = self.n, self.obs
        adj = restrict(self.adjacency, alive)
        T = {o.id: o.T_alpha for o in obs}
        complete: set[int] = set()
        partial: dict[int, tuple[dict[int, int], int]] = {}
        kept = self._unchanged(alive, adj)
        complete.update(kept)
        for o in obs:
            if o.id not in alive or o.n_i == n or o.id in kept:
                continue
            dist = hops_to(adj, o.id)
            stack = np.vstack([o.basis] + [obs[j - 1].basis for j in dist])
            r = orthonormal_rows(stack).shape[0]
            if r == n:
                complete.add(o.id)
            else:
                partial[o.id] = (dist, r)
        while True:  # Algorithm 1's rank decisions are final: where it disagrees, partial
            try:
                found = choose_cn_sets(
                    obs, adj, self.objective, only=frozenset(complete - kept.keys())
                )
                break
            except NoComplementarySet as e:
                failed = {int(ln.split(":")[0].split()[1]) for ln in e.lines}
                for i in failed & complete:
                    complete.discard(i)
                    dist = hops_to(adj, i)
                    stack = np.vstack([obs[i - 1].basis] + [obs[j - 1].basis for j in dist])
                    partial[i] = (dist, min(n - 1, orthonormal_rows(stack).shape[0]))
        choices = {c.id: c for c in found if c.id in complete and c.id not in kept}
        choices.update(kept)
        cn: dict[int, tuple[int, ...]] = {}
        rows: dict[int, dict[int, tuple[int, ...]]] = {}
        for i, c in choices.items():
            cn[i] = tuple(c.cn)
            rows[i] = {j: tuple(r) for j, r in c.rows.items()}
        unseen: dict[int, Array] = {}
        for i, (dist, r) in partial.items():
            o = obs[i - 1]
            own = T[i][list(o.own_rows)]
            useful = [(h, j) for j, h in dist.items()]
            got: dict[int, list[int]] = {}
            for need in range(r - o.n_i, 0, -1):  # as many rows as the pivoting can find
                try:
                    got = _choose_rows(own, useful, T, need)
                    break
                except AssertionError:
                    continue
            cn[i] = tuple(sorted(got))
            rows[i] = {j: tuple(v) for j, v in sorted(got.items())}
            M = np.vstack([own] + [T[j][list(v)] for j, v in rows[i].items()])
            _, s, Vt = np.linalg.svd(M, full_matrices=True)
            rank = int(np.count_nonzero(s > RANK_TOL * max(1.0, float(s[0]))))
            unseen[i] = np.asarray(Vt[rank:], dtype=np.float64)
        needs: dict[int, dict[int, tuple[int, ...]]] = {}
        for i in sorted(cn):
            for j in cn[i]:
                needs.setdefault(j, {})[i] = rows[i][j]
        trees = {j: out_tree(adj, j, nd) for j, nd in sorted(needs.items())}
        agents = []
        flows = []
        for o in obs:
            i = o.id
            members = cn.get(i, ())
            mrows = rows.get(i, {})
            routes = {j: trees[j].path(i) for j in members}
            M = np.vstack([T[i][list(o.own_rows)]] + [T[j][list(mrows[j])] for j in members])
            ch = choices.get(i)
            agents.append(
                AgentPlan(
                    id=i,
                    n_i=o.n_i,
                    channels=o.channels,
                    dropped_rows=o.dropped_rows,
                    own_rows=o.own_rows,
                    P=ch.P if ch is not None else 0,
                    cn=members,
                    exact=ch.exact if ch is not None else True,
                    rows=mrows,
                    routes=routes,
                    sources={j: T[j] for j in (i, *members)},
                    cond_M=cond2(M) if M.shape[0] == n else float("inf"),
                )
            )
            flows += [Flow(j, i, mrows[j], routes[j]) for j in members]
        flows.sort(key=lambda f: (f.origin, f.dest))
        plan = Plan(
            n=n,
            objective=self.objective,
            adjacency=adj,
            agents=tuple(agents),
            flows=tuple(flows),
        )
        return ViewPlan(alive, plan, unseen)
