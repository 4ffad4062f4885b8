"""The multi-hop and not-strongly-connected examples, and Assumption 2 failing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.errors import InputError
from fdo.topology.observability import agent_observability
from fdo.topology.routes import is_strongly_connected
from tests.helpers import cycle_loads, example, run_fdo


def test_ring_needs_multihop_routes() -> None:
    sc = load_scenario(example("ring-multihop"))
    p = design(sc)
    assert not any(a.full_state for a in p.agents)
    hops = [len(r) - 1 for a in p.agents for r in a.routes.values()]
    assert max(hops) == 3
    # Agent 2 is fed by agent 3 over 3 -> 4 -> 1 -> 2: agents 4 and 1 relay.
    assert p.agent(2).routes == {3: (3, 4, 1, 2)}
    # Relayed rows cross every edge of their route: on the ring the routes are forced, so
    # the unicast loads follow from the rows each agent is owed (cycle_loads), and every agent
    # is owed exactly the n - n_i rows it cannot observe (n_i by Krylov rank, not by the plan).
    n_i = [agent_observability(sc.system.A, Ci, i).n_i for i, Ci in enumerate(sc.system.C, 1)]
    assert [sum(map(len, p.agent(i).rows.values())) for i in (1, 2, 3, 4)] == [
        sc.system.n - m for m in n_i
    ]
    rows = {a.id: a.rows for a in p.agents}
    assert p.unicast_edge_loads() == cycle_loads(rows, sc.system.N)
    assert p.float_hops == sum(cycle_loads(rows, sc.system.N).values())
    # Shared delivery: an origin's rows cross an edge once, the union of what the flows over
    # it need (3 -> 4 carries agent 3's rows for 4, 1 and 2).
    for e, load in p.edge_loads().items():
        by_origin: dict[int, set[int]] = {}
        for f in p.flows:
            if e in f.links():
                by_origin.setdefault(f.origin, set()).update(f.rows)
        assert load == sum(len(r) for r in by_origin.values()), e
    assert p.edge_loads()[(3, 4)] == len({r for f in p.flows if f.origin == 3 for r in f.rows})


def test_leader_graph_is_not_strongly_connected() -> None:
    sc = load_scenario(example("leader-not-strongly-connected"))
    assert not is_strongly_connected(sc.system.adjacency)
    p = design(sc)
    leader = p.agent(1)
    assert leader.full_state and leader.n_i == 6 and leader.cn == ()
    assert [ch.order for ch in leader.channels] == [2, 4, 2]
    assert p.agent(3).routes == {1: (1, 2, 3)}


def test_full_state_agent_is_reported_not_failed() -> None:
    r = run_fdo("plan", str(example("leader-not-strongly-connected")))
    assert r.returncode == 0, r.stderr
    assert "observes the full state" in r.stdout


def _write(tmp: Path, text: str) -> Path:
    p = tmp / "s.toml"
    p.write_text(text)
    return p


def _paper_with(tmp: Path, old: str, new: str) -> Path:
    text = example("paper").read_text()
    assert old in text
    return _write(tmp, text.replace(old, new, 1))


def test_assumption_2_violation_names_every_agent(tmp_path: Path) -> None:
    # Agent 1 receives from nobody and agent 3 only from agent 1.
    path = _paper_with(
        tmp_path,
        "adjacency = [\n  [0, 0, 1, 1],\n  [1, 0, 1, 0],\n  [0, 1, 0, 0],\n  [1, 0, 0, 0],\n]",
        "adjacency = [\n  [0, 0, 1, 1],\n  [0, 0, 0, 0],\n  [0, 1, 0, 0],\n  [0, 0, 0, 0],\n]",
    )
    with pytest.raises(InputError) as e:
        design(load_scenario(path))
    msg = str(e.value)
    assert "agent 1: no complementary set: the agents that can reach it give rank 2 < 6" in msg
    assert "agent 3: no complementary set" in msg
    r = run_fdo("plan", str(path))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "agent 1: no complementary set" in r.stderr


def test_route_delay_above_tau_bar_is_rejected(tmp_path: Path) -> None:
    path = _paper_with(tmp_path, "\ntau_bar = 0.27\n", "\ntau_bar = 0.2\n")
    r = run_fdo("plan", str(path))
    assert r.returncode == 2
    assert "network.tau_bar" in r.stderr and "route 2 -> 1" in r.stderr
    assert "0.27 s > tau_bar = 0.2 s" in r.stderr


def _cover(tmp: Path, rows: dict[int, list[int]]) -> Path:
    # Agent i sees the modes in rows[i] through one output row (distinct modes, so a row
    # observes exactly those states); the graph is complete.
    A = np.diag(-1.0 - 0.5 * np.arange(7))
    C = {i: [[1.0 if j + 1 in s else 0.0 for j in range(7)]] for i, s in rows.items()}
    adj = (np.ones((4, 4)) - np.eye(4)).astype(int).tolist()
    text = f"""name = "cover"
[system]
A = {A.tolist()}
{"".join(f"[[agent]]{chr(10)}C = {C[i]}{chr(10)}" for i in rows)}
[graph]
adjacency = {adj}
[observer]
t_delta = 1.0
omega = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
omega_bar = 2.0
[plant]
dt = 0.001
duration = 2.0
"""
    return _write(tmp, text)


def test_greedy_then_prune_recovers_the_minimum(tmp_path: Path) -> None:
    # Agent 1 must cover x2..x7 from S2 = {2,3,4,5}, S3 = {2,3,6}, S4 = {4,5,7}. Greedy takes
    # S2 first and then needs both others; pruning drops S2 again, leaving the minimum {3, 4}.
    sc = load_scenario(_cover(tmp_path, {1: [1], 2: [2, 3, 4, 5], 3: [2, 3, 6], 4: [4, 5, 7]}))
    assert design(sc).agent(1).cn == (3, 4)
    budgeted = design(sc, budget=1).agent(1)
    assert budgeted.cn == (3, 4) and budgeted.exact  # size 1 is impossible by the rank bound


def test_greedy_beyond_budget_is_marked_not_exact(tmp_path: Path) -> None:
    # Three members of rank 3 each, any two of which leave one mode out: the rank bound
    # cannot rule out a pair, so only the exhaustive search proves that three are needed.
    sc = load_scenario(_cover(tmp_path, {1: [1], 2: [2, 3, 4], 3: [4, 5, 6], 4: [6, 7, 2]}))
    exact = design(sc).agent(1)
    assert exact.cn == (2, 3, 4) and exact.exact
    budgeted = design(sc, budget=1).agent(1)
    assert budgeted.cn == (2, 3, 4)
    assert not budgeted.exact
    assert np.linalg.matrix_rank(budgeted.M) == 7


def test_rank_bound_certifies_greedy(tmp_path: Path) -> None:
    # On the ring, no single agent can complete agent 1's rank (bound), so a greedy set of
    # two is provably minimum even when the exhaustive search is cut off at once.
    a1 = design(load_scenario(example("ring-multihop")), budget=1).agent(1)
    assert a1.cn == (3, 4) and a1.exact
