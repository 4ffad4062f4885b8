"""Joint planning (the bandwidth objective): never worse than the per-agent plan, sound, and
optimal where it says so -- the optimum computed here by brute force, independently.

Independent here: the delivery trees (breadth-first layers, parent = smallest-id in-neighbour
one layer closer), the floats an edge carries (the union of rows behind it, per origin), the
rank of ``[obsv(A, C_i); T*]`` by ``np.linalg.matrix_rank``, and the enumeration of every
admissible choice of rows. Shared with the planner: the agents' ``T_alpha`` (the rows are
indices into them) and Algorithm 1's radius ``P_i`` from the paper-objective plan.
"""

from __future__ import annotations

import itertools
import json
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdo.config.design import design
from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario
from fdo.topology import NoComplementarySet, Plan, build_plan, observable_basis, obsv
from fdo.topology.cnsets import choose_cn_sets
from fdo.topology.joint import joint_cn_sets
from fdo.topology.observability import agent_observability
from tests.helpers import example, random_system, run_fdo

Rows = dict[int, dict[int, tuple[int, ...]]]  # consumer i -> {origin j: rows of T_j_alpha}


def _layers(adj: np.ndarray, origin: int) -> dict[int, int]:
    """Hops from ``origin`` to every agent it reaches (1-based ids), by BFS layers."""
    dist = {origin: 0}
    layer = [origin]
    while layer:
        nxt = sorted(
            {int(v) + 1 for u in layer for v in np.flatnonzero(adj[u - 1]) if v + 1 not in dist}
        )
        for v in nxt:
            dist[v] = dist[layer[0]] + 1
        layer = nxt
    return dist


def _tree_path(adj: np.ndarray, origin: int, dest: int) -> tuple[int, ...]:
    """The delivery-tree path: from ``dest`` back, the smallest-id in-neighbour one layer up."""
    dist = _layers(adj, origin)
    p = [dest]
    while p[-1] != origin:
        v = p[-1]
        p.append(min(u for u in dist if dist[u] == dist[v] - 1 and adj[u - 1, v - 1]))
    return tuple(reversed(p))


def _shared_floats(
    adj: np.ndarray, rows: Rows, paths: dict[tuple[int, int], tuple[int, ...]] | None = None
) -> int:
    """Floats per sample with shared delivery: per (origin, row), the tree edges to its users.

    ``paths`` caches the tree paths ``(j, i) -> path`` across calls.
    """
    paths = {} if paths is None else paths
    edges: dict[tuple[int, int], set[tuple[int, int]]] = {}  # (j, r) -> tree edges
    for i, got in rows.items():
        for j, rs in got.items():
            if (j, i) not in paths:
                paths[(j, i)] = _tree_path(adj, j, i)
            path = paths[(j, i)]
            for r in rs:
                edges.setdefault((j, r), set()).update(itertools.pairwise(path))
    return sum(len(e) for e in edges.values())


def _plan_rows(plan: Plan) -> Rows:
    return {a.id: dict(a.rows) for a in plan.agents if a.rows}


def _admissible(
    A: np.ndarray, C: list[np.ndarray], adj: np.ndarray, paper: Plan, i: int
) -> list[dict[int, tuple[int, ...]]]:
    """Every choice of ``n - n_i`` rows within ``P_i`` hops with ``rank [O_i; T*] = n``."""
    n = A.shape[0]
    O = obsv(A, C[i - 1])
    d = n - int(np.linalg.matrix_rank(O))
    cand = [
        (j, r)
        for j in range(1, len(C) + 1)
        if j != i and 0 < _layers(adj, j).get(i, 10**9) <= paper.agent(i).P
        for r in range(paper.agent(j).T_alpha.shape[0])
    ]
    out = []
    for S in itertools.combinations(cand, d):
        T = [paper.agent(j).T_alpha[r] for j, r in S]
        if np.linalg.matrix_rank(np.vstack([O, *T])) == n:
            got: dict[int, list[int]] = {}
            for j, r in S:
                got.setdefault(j, []).append(r)
            out.append({j: tuple(rs) for j, rs in got.items()})
    return out


def _brute_force(
    A: np.ndarray, C: list[np.ndarray], adj: np.ndarray, paper: Plan, limit: int
) -> int | None:
    """The fewest shared floats over every admissible combination (None: more than ``limit``)."""
    consumers = [a.id for a in paper.agents if not a.full_state]
    options = [_admissible(A, C, adj, paper, i) for i in consumers]
    if math.prod(len(o) for o in options) > limit:
        return None
    paths: dict[tuple[int, int], tuple[int, ...]] = {}
    return min(
        _shared_floats(adj, dict(zip(consumers, combo, strict=True)), paths)
        for combo in itertools.product(*options)
    )


def _check_sound(
    A: np.ndarray, C: Sequence[np.ndarray], adj: np.ndarray
) -> tuple[Plan, Plan] | None:
    """The properties every joint plan has; returns (joint, paper) plans, None if unplannable."""
    try:
        paper = build_plan(A, C, adj, "paper")
    except NoComplementarySet:
        return None
    joint = build_plan(A, C, adj, "bandwidth")
    per_agent = build_plan(A, C, adj, "float-hops")
    n = A.shape[0]
    # Never more than the per-agent plan it started from, never below the inflow bound.
    assert joint.proposed_floats_per_sample <= per_agent.proposed_floats_per_sample
    assert joint.proposed_floats_per_sample >= joint.inflow_bound
    # Counted independently: the union of rows per tree edge.
    assert joint.proposed_floats_per_sample == _shared_floats(adj, _plan_rows(joint))
    for a in joint.agents:
        O = obsv(A, C[a.id - 1])
        T = [joint.agent(j).T_alpha[list(r)] for j, r in a.rows.items()]
        # The plan completes the agent's state: rank [O_i; T*] = n with n - n_i rows.
        assert np.linalg.matrix_rank(np.vstack([O, *T])) == n
        assert a.inflow_floats == n - int(np.linalg.matrix_rank(O))
        assert a.M.shape == (n, n) and np.linalg.matrix_rank(a.M) == n
        for j, route in a.routes.items():
            # Every route is the origin's delivery-tree path, within Algorithm 1's radius.
            assert route == _tree_path(adj, j, a.id)
            assert len(route) - 1 <= paper.agent(a.id).P
    if joint.proposed_floats_per_sample == joint.inflow_bound:
        assert all(a.exact for a in joint.agents)  # the bound is the proof
    if all(a.exact for a in joint.agents):
        assert joint.proposed_floats_per_sample <= paper.proposed_floats_per_sample
    return joint, paper


@st.composite
def systems(draw: st.DrawFn) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    n = draw(st.integers(2, 5))
    N = draw(st.integers(2, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return random_system(rng, n, N, draw(st.floats(0.25, 0.8)))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(systems())
def test_random_systems_joint_is_sound_and_optimal_where_exact(
    sys_: tuple[np.ndarray, list[np.ndarray], np.ndarray],
) -> None:
    A, C, adj = sys_
    if observable_basis(A, np.vstack(C)).shape[0] < A.shape[0]:
        return
    plans = _check_sound(A, C, adj)
    if plans is None:
        return
    joint, paper = plans
    best = _brute_force(A, C, adj, paper, limit=3000)
    if best is not None:
        assert all(a.exact for a in joint.agents)  # small: the exact search finishes
        assert joint.proposed_floats_per_sample == best


@settings(max_examples=15, deadline=None)
@given(st.integers(4, 12), st.integers(0, 10_000))
def test_generated_scenarios_joint_is_sound(N: int, seed: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "g.toml"
        path.write_text(generate_scenario(N, seed))
        sc = load_scenario(path)
    assert _check_sound(sc.system.A, sc.system.C, sc.system.adjacency) is not None


def test_paper_example_stays_at_its_inflow_bound() -> None:
    sc = load_scenario(example("paper"))
    p = design(sc, "bandwidth")
    assert p.inflow_bound == (6 - 2) + (6 - 5) + (6 - 1) + (6 - 5) == 11
    assert p.proposed_floats_per_sample == 11
    assert all(a.exact for a in p.agents)
    assert sum(p.edge_loads().values()) == 11


def test_plan_cli_bandwidth_json_and_table() -> None:
    r = run_fdo("plan", str(example("paper")), "--objective", "bandwidth", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    t = d["totals"]
    assert d["objective"] == "bandwidth"
    assert t["proposed_floats_per_sample"] == 11 == t["inflow_bound_floats_per_sample"]
    assert t["luenberger_floats_per_sample"] == 6 * 6  # n = 6 on each of the 6 edges
    assert sum(e["floats_per_sample"] for e in d["edges"]) == 11
    assert t["edges_used"] == sum(1 for e in d["edges"] if e["floats_per_sample"])
    assert "paper" in d["comparison"]
    r = run_fdo("plan", str(example("ring-multihop")), "--objective", "bandwidth")
    assert r.returncode == 0, r.stderr
    assert "total 14 beside the inflow bound 14" in r.stdout
    assert "proven optimal" in r.stdout


# A five-agent, three-state system where no agent alone can improve on the per-agent plan
# (8 floats per sample) but the joint optimum is 7, the inflow bound.
A5 = np.array([[-2.4, 0.0, 0.0], [0.0, -1.7, 0.0], [-1.0, 0.0, -1.0]])
C5 = [
    np.array([[0.0, -1.0, 0.0]]),
    np.array([[-2.0, 0.0, 0.0]]),
    np.array([[2.0, -1.0, 0.0], [-1.0, 1.0, 0.0]]),
    np.array([[0.0, 2.0, -1.0]]),
    np.array([[-2.0, 0.0, 0.0]]),
]
ADJ5 = np.array(
    [
        [0, 0, 1, 1, 0],
        [1, 0, 1, 0, 1],
        [1, 1, 0, 0, 0],
        [0, 1, 0, 0, 0],
        [0, 1, 0, 1, 0],
    ]
)


def test_small_graph_joint_optimum_by_brute_force() -> None:
    paper = build_plan(A5, C5, ADJ5, "paper")
    per_agent = build_plan(A5, C5, ADJ5, "float-hops")
    joint = build_plan(A5, C5, ADJ5, "bandwidth")
    best = _brute_force(A5, C5, ADJ5, paper, limit=10**6)
    assert best == 7 == joint.inflow_bound
    assert per_agent.proposed_floats_per_sample == 8
    assert joint.proposed_floats_per_sample == best
    assert all(a.exact for a in joint.agents)
    # The local search alone stays at 8: the exhaustive search found the 7.
    obs = [agent_observability(A5, c, i + 1) for i, c in enumerate(C5)]
    start = choose_cn_sets(obs, ADJ5, "float-hops")
    res = joint_cn_sets(obs, ADJ5, start)
    assert (res.start, res.local, res.floats, res.exact) == (8, 8, 7, True)
    # Without budget for the search the local optimum is kept, and said not to be proven.
    res0 = joint_cn_sets(obs, ADJ5, start, budget=0)
    assert (res0.floats, res0.exact) == (8, False)
    assert all(not c.exact for c in res0.choices if c.rows)


def test_topology_modules_import_without_a_cycle() -> None:
    # Every import counts, function-level ones too: a deferred import hides a cycle, it does
    # not remove it.
    import ast
    import graphlib

    root = Path(__file__).resolve().parent.parent / "topology"
    graph: dict[str, set[str]] = {}
    for f in root.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[f"fdo.topology.{f.stem}"] = {
            d for d in deps if d.startswith("fdo.topology.") and d != "fdo.topology"
        }
    graph.pop("fdo.topology.__init__")
    graphlib.TopologicalSorter(graph).prepare()  # raises CycleError on a cycle
    assert "fdo.topology.cnsets" not in graph["fdo.topology.joint"]
