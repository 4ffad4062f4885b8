"""The offline design as one data artefact: every process loads the same plan file.

A plan holds, per agent, its channels (``c``, ``a_p``, ``T_alpha``), the rows it uses of its
own coordinates, its CN set with the rows taken from each member and their routes, and
``M_i = [T_i_alpha(own); T*]`` with its condition number; per edge, the floats per sample it
carries (relayed traffic included); and the totals beside a Luenberger-type observer that
sends all ``n`` states on every edge.

Floats are written with ``repr`` precision, so a plan read back is bit-identical to the one
that was built.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from fdo.topology.cnsets import DEFAULT_BUDGET, Objective, choose_cn_sets
from fdo.topology.observability import Channel, agent_observability, cond2
from fdo.topology.routes import Adjacency, edges, graph_of
from fdo.topology.trees import OriginTree, out_tree, shared_loads
from fdo.types import Array

__all__ = [
    "PLAN_VERSION",
    "AgentPlan",
    "Flow",
    "Plan",
    "build_plan",
    "plan_from_dict",
    "plan_to_dict",
    "read_plan",
    "write_plan",
]

PLAN_VERSION = 2
#: Versions :func:`plan_from_dict` reads: 1 also held every ``M`` and tree, derived again now.
READABLE_VERSIONS = (1, 2)


@dataclass(frozen=True)
class Flow:
    """A stream of rows from ``origin`` to ``dest`` along ``route`` (ids, both ends included).

    The offline design (Algorithm 1): what complementary-set member ``origin`` owes ``dest``
    and the route it takes; written to the plan file. The run-time stream an engine relays
    (kind, floats per sample, first sample) is :class:`fdo.agent.core.MethodFlow`.
    """

    origin: int
    dest: int
    rows: tuple[int, ...]
    route: tuple[int, ...]

    @property
    def hops(self) -> int:
        """Edges on the route: ``len(route) - 1``."""
        return len(self.route) - 1

    def links(self) -> list[tuple[int, int]]:
        """The route's directed edges ``(src, dst)``, from ``origin`` to ``dest``."""
        return list(zip(self.route[:-1], self.route[1:], strict=True))


@dataclass(frozen=True)
class AgentPlan:
    """Agent ``i``'s part of the plan: its channels, its CN set and ``M_i``.

    Attributes
    ----------
    id : the agent ``i``.
    n_i : dimension of its observable subspace.
    channels : its single-output channels (``c``, ``a_p``, ``T_alpha``).
    dropped_rows : output rows that add no rank (no channel of their own).
    own_rows : ``n_i`` independent rows of its stacked ``T_i_alpha`` used for reconstruction.
    P : Algorithm 1's hop radius (0 if ``n_i = n``).
    cn : ``CN_i``, sorted ids (empty: the agent sees the full state).
    exact : ``CN_i`` is proven minimum-size.
    rows : ``{j: row indices into T_j_alpha}`` that member ``j`` sends (``T*``).
    routes : ``{j: route j -> i}`` (ids, inclusive), the paths of ``j``'s delivery tree.
    sources : ``{j: T_j_alpha}`` for ``i`` and every member, the stacked channel rows that
        ``M`` is taken from; the arrays are the agents' own, shared by every plan that uses
        them, so a plan of ``N`` agents holds no ``N`` dense ``n x n`` matrices.
    cond_M : 2-norm condition number of ``M``.
    weights : WLS weights over the rows of ``M`` in a fused plan; ``None`` if ``M`` is square.
    weight_schedule : ``((t_b, W_b), ...)``, the time-varying weights of a fused plan
        (topology/fuse.py): ``W_b`` from plant time ``t_b`` on; empty: ``weights`` always.
    """

    id: int
    n_i: int
    channels: tuple[Channel, ...]
    dropped_rows: tuple[int, ...]
    own_rows: tuple[int, ...]
    P: int
    cn: tuple[int, ...]
    exact: bool
    rows: dict[int, tuple[int, ...]]
    routes: dict[int, tuple[int, ...]]
    sources: Mapping[int, Array]
    cond_M: float
    #: Weights ``W`` of the weighted least-squares reconstruction over the rows of ``M``
    #: (a fused plan, where ``M`` has more rows than ``n``); ``None``: ``M`` is square.
    weights: Array | None = None
    #: ``((t_b, W_b), ...)``: from plant time ``t_b`` (s) on the core weighs by ``W_b``, the
    #: inverse covariance at ``t_b`` (topology/fuse.py); empty: ``weights`` throughout.
    weight_schedule: tuple[tuple[float, Array], ...] = ()

    @property
    def full_state(self) -> bool:
        """The agent observes everything on its own (``CN_i`` empty, ``n_i = n``)."""
        return not self.cn

    @property
    def M(self) -> Array:
        """``M_i = [T_i_alpha(own_rows); T_j_alpha(rows_j) for j in cn]``, shape ``(n, n)``.

        More rows in a fused plan; stacked in the order the agent stacks its vector. Built on
        each access from :attr:`sources` (a fresh array: a caller may change it).
        """
        S = self.sources
        return np.vstack(
            [S[self.id][list(self.own_rows)]] + [S[j][list(self.rows[j])] for j in self.cn]
        )

    @property
    def T_alpha(self) -> Array:
        """All its channels' rows stacked, ``T_i_alpha``, shape ``(sum r, n)``."""
        return np.vstack([ch.T_alpha for ch in self.channels])

    @property
    def inflow_floats(self) -> int:
        """Floats it receives per sample: ``sum_j |rows_j|``."""
        return sum(len(r) for r in self.rows.values())


@dataclass(frozen=True)
class Plan:
    """The whole offline design, as every process loads it from the plan file.

    Attributes
    ----------
    n : state dimension.
    objective : ``"paper"``, ``"bandwidth"`` or ``"float-hops"``
        (:func:`~fdo.topology.cnsets.choose_cn_sets`).
    adjacency : ``adj[i-1][j-1] = 1`` iff agent ``i`` sends to ``j``, shape ``(N, N)``.
    agents : one :class:`AgentPlan` per agent, in id order.
    flows : one :class:`Flow` per (member ``j``, consumer ``i``), sorted by ``(j, i)``.
    fuse : more rows than the minimum, combined by weighted least squares (topology/fuse.py).
    """

    n: int
    objective: Objective
    adjacency: Adjacency
    agents: tuple[AgentPlan, ...]
    flows: tuple[Flow, ...]
    #: More rows than the minimum, combined by weighted least squares (topology/fuse.py).
    fuse: bool = False

    def agent(self, i: int) -> AgentPlan:
        """The plan of agent ``i`` (1-based id)."""
        return self.agents[i - 1]

    @property
    def N(self) -> int:
        """Number of agents."""
        return len(self.agents)

    @cached_property
    def trees(self) -> dict[int, OriginTree]:
        """Each origin's delivery tree (shared relays), derived from the graph and the flows."""
        return _trees(self.adjacency, self.flows)

    def edge_loads(self) -> dict[tuple[int, int], int]:
        """Floats per sample on every graph edge as the swarm sends them: each origin's rows
        cross an edge once, the union of what the destinations behind it need (0 if unused)."""
        load = dict.fromkeys(edges(self.adjacency), 0)
        load.update(shared_loads(list(self.trees.values())))
        return load

    def unicast_edge_loads(self) -> dict[tuple[int, int], int]:
        """Floats per sample per edge if every (origin, destination) flow were relayed on its
        own (the first version's delivery; kept for comparison)."""
        load = dict.fromkeys(edges(self.adjacency), 0)
        for f in self.flows:
            for e in f.links():
                load[e] += len(f.rows)
        return load

    @property
    def proposed_floats_per_sample(self) -> int:
        """Floats per sample over all edges with shared relays: ``sum_e load_e``."""
        return sum(self.edge_loads().values())

    @property
    def edges_used(self) -> int:
        """Edges that carry something: at most one bundle each per sample is sent."""
        return sum(1 for v in self.edge_loads().values() if v)

    @property
    def unicast_floats_per_sample(self) -> int:
        """Floats per sample over all edges if each flow were relayed on its own."""
        return sum(self.unicast_edge_loads().values())

    @property
    def inflow_bound(self) -> int:
        """``sum_i (n - n_i)``: every agent must receive what it cannot see, so no delivery of
        every sample carries fewer floats per sample."""
        return sum(self.n - a.n_i for a in self.agents)

    @property
    def luenberger_floats_per_sample(self) -> int:
        """What a Luenberger-type observer sends: ``n`` floats on every edge, ``n |E|``."""
        return self.n * len(edges(self.adjacency))

    @property
    def float_hops(self) -> int:
        """Unicast network load: ``sum_flows |rows| * hops``."""
        return sum(len(f.rows) * f.hops for f in self.flows)


def build_plan(
    A: Array,
    C: Sequence[Array],
    adjacency: Adjacency,
    objective: Objective = "paper",
    budget: int = DEFAULT_BUDGET,
) -> Plan:
    """Design the whole scheme: observability per agent, Algorithm 1, rows, routes, ``M_i``.

    Per agent :func:`~fdo.topology.observability.agent_observability`, then
    :func:`~fdo.topology.cnsets.choose_cn_sets`; each member ``j``'s rows go out on one
    delivery tree (:func:`~fdo.topology.trees.out_tree`, shared relays) whose paths are the
    routes; and

    .. math:: M_i = [T_i^\\alpha(\\mathrm{own}); T_{j_1}^\\alpha(\\mathrm{rows}_{j_1}); \\dots],

    members in id order, with ``cond_M = cond_2(M_i)``.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : the agents' output matrices ``C_1 .. C_N``, each ``(p_i, n)``.
    adjacency : ``adj[i-1][j-1] = 1`` iff agent ``i`` sends to ``j``, shape ``(N, N)``.
    objective : ``"paper"`` (Algorithm 1), ``"bandwidth"`` (fewest floats on the edges with
        shared delivery, rows chosen jointly: :mod:`fdo.topology.joint`) or ``"float-hops"``
        (per agent, fewest rows x hops).
    budget : rank evaluations for the exhaustive CN search per agent (paper objective).

    Returns
    -------
    The :class:`Plan` (not fused).

    Raises
    ------
    NoComplementarySet
        If Assumption 2 fails for some agent.
    """
    obs = [agent_observability(A, Ci, i + 1) for i, Ci in enumerate(C)]
    choices = choose_cn_sets(obs, adjacency, objective, budget, A=A)
    agents = []
    flows = []
    needs: dict[int, dict[int, tuple[int, ...]]] = {}
    for o, ch in zip(obs, choices, strict=True):
        for j in ch.cn:
            needs.setdefault(j, {})[o.id] = tuple(ch.rows[j])
    g = graph_of(adjacency)
    trees = {j: out_tree(adjacency, j, nd, g) for j, nd in sorted(needs.items())}
    T = {o.id: o.T_alpha for o in obs}  # stacked once, shared by every agent's sources
    for o, ch in zip(obs, choices, strict=True):
        # Routes are the tree paths (shortest paths, like the planner's, but shared).
        ch.routes = {j: list(trees[j].path(o.id)) for j in ch.cn}
        ap = AgentPlan(
            id=o.id,
            n_i=o.n_i,
            channels=o.channels,
            dropped_rows=o.dropped_rows,
            own_rows=o.own_rows,
            P=ch.P,
            cn=tuple(ch.cn),
            exact=ch.exact,
            rows={j: tuple(r) for j, r in ch.rows.items()},
            routes={j: tuple(r) for j, r in ch.routes.items()},
            sources={j: T[j] for j in (o.id, *ch.cn)},
            cond_M=0.0,
        )
        agents.append(dataclasses.replace(ap, cond_M=cond2(ap.M)))
        for j in ch.cn:
            flows.append(Flow(j, o.id, tuple(ch.rows[j]), tuple(ch.routes[j])))
    flows.sort(key=lambda f: (f.origin, f.dest))
    return Plan(
        n=A.shape[0],
        objective=objective,
        adjacency=adjacency,
        agents=tuple(agents),
        flows=tuple(flows),
    )


# --- JSON ---------------------------------------------------------------------------------


def _floats(a: Array) -> list[Any]:
    return np.asarray(a, dtype=np.float64).tolist()  # type: ignore[no-any-return]


def plan_to_dict(plan: Plan, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The plan as JSON-ready data (the ``fdo plan --json`` schema, plus design detail).

    Parameters
    ----------
    plan : the plan.
    extra : keys merged into the top level (e.g. the scenario); they override.

    Returns
    -------
    ``version``, ``n``, ``N``, ``objective``, ``fuse``, ``adjacency``, ``agents`` (with
    channels), ``edges`` (loads), ``flows`` and ``totals``; floats as Python floats, so JSON
    keeps ``repr`` precision. What the reader derives again is left out: each ``M_i`` (the
    rows its agent and members send, from their channels) and the delivery trees (from the
    graph and the flows). ``totals`` counts the way the swarm
    sends: ``proposed_floats_per_sample`` is ``sum_e load_e`` with shared relays (each
    origin's rows cross an edge once), ``luenberger_floats_per_sample`` is ``n |E|``,
    ``inflow_bound_floats_per_sample`` is ``sum_i (n - n_i)``, ``edges_used`` the bundles
    per sample; ``unicast_floats_per_sample`` and ``float_hops_per_sample`` are the
    first version's relaying of every flow on its own, for comparison.
    """
    loads = plan.edge_loads()
    out: dict[str, Any] = {
        "version": PLAN_VERSION,
        "n": plan.n,
        "N": plan.N,
        "objective": plan.objective,
        "fuse": plan.fuse,
        "adjacency": plan.adjacency.tolist(),
        "agents": [],
        "edges": [],
        "flows": [],
        "totals": {
            "proposed_floats_per_sample": plan.proposed_floats_per_sample,
            "luenberger_floats_per_sample": plan.luenberger_floats_per_sample,
            "inflow_bound_floats_per_sample": plan.inflow_bound,
            "unicast_floats_per_sample": plan.unicast_floats_per_sample,
            "ratio": plan.proposed_floats_per_sample / max(1, plan.luenberger_floats_per_sample),
            "bound_ratio": plan.proposed_floats_per_sample / max(1, plan.inflow_bound),
            "float_hops_per_sample": plan.float_hops,
            "edges_used": plan.edges_used,
        },
    }
    for ap in plan.agents:
        out["agents"].append(
            {
                "id": ap.id,
                "n_i": ap.n_i,
                "P": ap.P,
                "cn": list(ap.cn),
                "exact": ap.exact,
                "full_state": ap.full_state,
                "rows": {str(j): list(r) for j, r in ap.rows.items()},
                "routes": {str(j): list(r) for j, r in ap.routes.items()},
                "inflow_floats": ap.inflow_floats,
                "cond_M": ap.cond_M,
                "own_rows": list(ap.own_rows),
                "dropped_rows": list(ap.dropped_rows),
                "channels": [
                    {
                        "row": ch.row,
                        "order": ch.order,
                        "c": _floats(ch.c),
                        "a": _floats(ch.a),
                        "T_alpha": _floats(ch.T_alpha),
                        "inputs": [[r, w] for r, w in ch.inputs],
                    }
                    for ch in ap.channels
                ],
            }
        )
        if ap.weights is not None:
            out["agents"][-1]["weights"] = _floats(ap.weights)
        if ap.weight_schedule:
            out["agents"][-1]["weight_schedule"] = [[t, _floats(W)] for t, W in ap.weight_schedule]
    uni = plan.unicast_edge_loads()
    for (src, dst), floats in loads.items():
        out["edges"].append(
            {
                "src": src,
                "dst": dst,
                "floats_per_sample": floats,
                "unicast_floats_per_sample": uni[(src, dst)],
            }
        )
    for f in plan.flows:
        out["flows"].append(
            {"origin": f.origin, "dest": f.dest, "rows": list(f.rows), "route": list(f.route)}
        )
    if extra:
        out.update(extra)
    return out


def plan_from_dict(d: dict[str, Any]) -> Plan:
    """Inverse of :func:`plan_to_dict` (extra keys are ignored).

    Parameters
    ----------
    d : the dict read from a plan file.

    Returns
    -------
    The :class:`Plan`, bit-identical to the one written.

    Raises
    ------
    ValueError
        If ``d["version"]`` is not one of :data:`READABLE_VERSIONS`.
    """
    if d.get("version") not in READABLE_VERSIONS:
        raise ValueError(
            f"plan version {d.get('version')!r} is not one of {READABLE_VERSIONS} "
            "(make the plan again with this fdo)"
        )
    agents = []
    T: dict[int, Array] = {}
    for a in d["agents"]:
        channels = tuple(
            Channel(
                row=int(c["row"]),
                c=np.asarray(c["c"], dtype=np.float64),
                a=np.asarray(c["a"], dtype=np.float64).reshape(-1),
                T_alpha=np.asarray(c["T_alpha"], dtype=np.float64).reshape(int(c["order"]), -1),
                inputs=tuple((int(r), float(w)) for r, w in c.get("inputs", [])),
            )
            for c in a["channels"]
        )
        T[int(a["id"])] = np.vstack([ch.T_alpha for ch in channels])
        agents.append(
            AgentPlan(
                id=int(a["id"]),
                n_i=int(a["n_i"]),
                channels=channels,
                dropped_rows=tuple(a["dropped_rows"]),
                own_rows=tuple(a["own_rows"]),
                P=int(a["P"]),
                cn=tuple(a["cn"]),
                exact=bool(a["exact"]),
                rows={int(j): tuple(r) for j, r in a["rows"].items()},
                routes={int(j): tuple(r) for j, r in a["routes"].items()},
                sources=T,  # completed below: every agent's rows are read first
                cond_M=float(a["cond_M"]),
                weights=np.asarray(a["weights"], dtype=np.float64) if "weights" in a else None,
                weight_schedule=tuple(
                    (float(t), np.asarray(W, dtype=np.float64))
                    for t, W in a.get("weight_schedule", [])
                ),
            )
        )
    agents = [dataclasses.replace(ap, sources={j: T[j] for j in (ap.id, *ap.cn)}) for ap in agents]
    flows = tuple(
        Flow(int(f["origin"]), int(f["dest"]), tuple(f["rows"]), tuple(f["route"]))
        for f in d["flows"]
    )
    return Plan(
        n=int(d["n"]),
        objective=d["objective"],
        adjacency=np.asarray(d["adjacency"], dtype=np.int64),
        agents=tuple(agents),
        flows=flows,
        fuse=bool(d.get("fuse", False)),
    )


def write_plan(plan: Plan, path: Path, extra: dict[str, Any] | None = None) -> None:
    """Write :func:`plan_to_dict` of ``plan`` (plus ``extra``) to ``path`` as JSON.

    Parameters
    ----------
    plan : the plan.
    path : the file to (over)write.
    extra : top-level keys added to the file.
    """
    # Compact: an indented file of N agents' channels is several times the size, for nothing
    # a reader needs.
    path.write_text(json.dumps(plan_to_dict(plan, extra), separators=(",", ":")) + "\n")


def read_plan(path: Path) -> tuple[Plan, dict[str, Any]]:
    """Read a plan file written by :func:`write_plan`.

    Parameters
    ----------
    path : the plan file.

    Returns
    -------
    plan : the :class:`Plan`.
    raw : the file's dict, for the extra keys.
    """

    d = json.loads(path.read_text())
    return plan_from_dict(d), d


def _trees(adjacency: Adjacency, flows: tuple[Flow, ...]) -> dict[int, OriginTree]:
    needs: dict[int, dict[int, tuple[int, ...]]] = {}
    for f in flows:
        needs.setdefault(f.origin, {})[f.dest] = f.rows
    g = graph_of(adjacency)
    return {j: out_tree(adjacency, j, nd, g) for j, nd in sorted(needs.items())}
