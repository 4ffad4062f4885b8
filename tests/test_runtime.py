"""The agent runtime on an in-memory bus that delivers in a random order.

Whatever the order in which samples and bundles reach the agents (per-link FIFO, as Zenoh
guarantees, but arbitrary interleaving across links and agents), the runtimes must step their
cores with exactly the in-process engine's inputs: bit-identical estimates, identical per-edge
counts. This is the logic proof; the Zenoh swarm tests prove it over real processes.
"""

from __future__ import annotations

import random
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.agent.core import KIND_Z
from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.driver import AgentDriver
from fdo.engine.inprocess import run_scenario
from fdo.engine.runtime import AgentRuntime
from fdo.engine.traffic import EdgeCount
from fdo.engine.wire import Block, Bundle, decode, encode
from tests.helpers import edge, example, short_file


def run_on_random_bus(
    sc: Scenario, method: str, seed: int
) -> tuple[np.ndarray, dict[tuple[int, int], EdgeCount]]:
    rng = random.Random(seed)
    plan = design(sc)
    m = make_method(method, sc.system, plan)
    flows = m.flows()
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    drv = {
        i: AgentDriver(AgentRuntime(m.core(i), flows, sc.netem, sc.system.dt), sc.K)
        for i in range(1, sc.system.N + 1)
    }
    links: dict[tuple[int, int], deque[bytes]] = {}
    ys = dict.fromkeys(drv, 0)
    xhat = np.full((sc.system.N, sc.K, sc.system.n), np.nan)

    def post(i: int) -> None:
        for f in drv[i].sends():
            links.setdefault((i, f.dst), deque()).append(encode(f.msg))

    while not all(d.done for d in drv.values()):
        busy = [e for e, q in links.items() if q]
        if busy and rng.random() < 0.6:
            src, dst = rng.choice(busy)
            raw = links[(src, dst)].popleft()
            drv[dst].on_link(src, decode(raw), len(raw))
            post(dst)
        else:
            i = rng.choice(list(drv))
            d = drv[i]
            if ys[i] < sc.K and d.rt.observed < d.rt.k + 50:  # the plant's window
                d.on_y(ys[i], Y[i - 1][ys[i]])
                ys[i] += 1
                post(i)
        for i, d in drv.items():
            for k, x in d.steps():
                xhat[i - 1, k] = x
            post(i)
    while busy := [e for e, q in links.items() if q]:  # what is still in flight at the end
        src, dst = rng.choice(busy)
        raw = links[(src, dst)].popleft()
        drv[dst].on_link(src, decode(raw), len(raw))
    for d in drv.values():  # the counts a process waits for before it reports
        assert {s: c.messages for s, c in d.rt.edges.items()} == d.rt.expected_in(sc.K)
    counts = {(s, i): c for i, d in drv.items() for s, c in d.rt.edges.items()}
    return xhat, counts


def _short(
    name: str, tmp: Path, extra: dict[str, Any] | None = None, duration: float = 1.6
) -> Scenario:
    return short_file(tmp, name, duration, extra)


@pytest.mark.parametrize(
    ("name", "extra"),
    [
        ("paper", None),
        ("paper-delay-free", None),
        ("ring-multihop", None),
        ("ring-multihop", {"network": {"edge": [edge(4, 1, loss=0.2)]}}),
        ("ring-multihop", {"network": {"edge": [edge(4, 1, loss=0.2, burst=40)]}}),
    ],
    ids=["paper", "delay-free", "multihop", "multihop-lossy", "multihop-bursty"],
)
@pytest.mark.parametrize("method", ["kernel", "luenberger", "finite-time"])
def test_random_bus_is_bit_identical_to_simulate(
    tmp_path: Path, name: str, extra: dict[str, Any] | None, method: str
) -> None:
    sc = _short(name, tmp_path, extra)
    ref = run_scenario(sc, method)
    got, counts = run_on_random_bus(sc, method, seed=1)
    assert np.array_equal(ref.xhat.view(np.uint64), got.view(np.uint64))
    assert not np.isnan(got[:, -1]).any()
    for e, c in ref.edges.items():
        g = counts.get(e)
        assert (c.messages, c.floats, c.payload_bytes, c.lost) == (
            (g.messages, g.floats, g.payload_bytes, g.lost) if g else (0, 0, 0, 0)
        )


def test_bursty_loss_is_counted_in_whole_windows(tmp_path: Path) -> None:
    """Every bundle of a lost window is counted lost, and the estimate rides it out: the
    prediction from the newest complete set is exact without noise."""
    L = 40
    sc = _short("ring-multihop", tmp_path, {"network": {"edge": [edge(4, 1, loss=0.3, burst=L)]}})
    run = run_scenario(sc, "kernel")
    rows = np.array([r for r in run.netem.rows if (r[0], r[1]) == (4, 1)])
    lost = rows[np.argsort(rows[:, 2])]
    by_window: dict[int, set[bool]] = {}
    for r in lost:
        by_window.setdefault(int(r[2]) // L, set()).add(bool(r[4]))
    assert all(len(v) == 1 for v in by_window.values())  # a window is lost whole or not at all
    assert any(v == {True} for v in by_window.values())
    assert run.edges[(4, 1)].lost == int(lost[:, 4].sum()) > L
    k_fixed = sc.system.k_delta + sc.system.D
    err = np.linalg.norm(run.xhat[:, k_fixed:] - run.x[None, k_fixed:], axis=2)
    assert err.max() <= 1e-6


def test_one_bundle_per_used_edge_per_sample() -> None:
    sc = load_scenario(example("ring-multihop"))
    run = run_scenario(sc, "kernel")
    for (s, d), c in run.edges.items():
        assert c.messages <= sc.K, (s, d)
    # Each sample's bundles on one edge are logged once: (sample, src, dst) never repeats.
    keys = [(r[2], r[0], r[1]) for r in run.netem.rows]
    assert len(keys) == len(set(keys))


def test_a_shared_relay_carries_the_union_of_rows_once(tmp_path: Path) -> None:
    # Ring 3 -> 4 -> 1 -> 2: agents 1 and 2 both need rows of agent 3 (from the plan:
    # 1 takes rows (0, 1), 2 takes (0, 1, 2, 3)); they share the edges 3 -> 4 and 4 -> 1.
    sc = load_scenario(example("ring-multihop"))
    plan = design(sc)
    need = {f.dest: set(f.rows) for f in plan.flows if f.origin == 3}
    assert {1, 2} <= set(need)
    union = len(need[1] | need[2] | need.get(4, set()))
    run = run_scenario(sc, "kernel")
    sending = sc.K - sc.system.k_delta
    # 3 -> 4 carries 3's rows for 4, 1 and 2 once: the union, not the sum.
    assert run.edges[(3, 4)].floats == union * sending
    unicast = sum(len(r) for r in need.values())
    assert union < unicast
    assert plan.edge_loads()[(3, 4)] == union
    assert plan.unicast_edge_loads()[(3, 4)] == unicast


def test_foreign_bundles_are_counted_and_dropped(tmp_path: Path) -> None:
    sc = _short("ring-multihop", tmp_path)
    plan = design(sc)
    m = make_method("kernel", sc.system, plan)
    rt1 = AgentRuntime(m.core(1), m.flows(), sc.netem, sc.system.dt)
    # Agent 1 relays 3's rows (3 -> 4 -> 1 -> 2) and receives from 3 (via 4) and from 4.
    assert sorted(rt1.relays) == [3]
    assert sorted(rt1.inbound) == [3, 4]
    assert rt1.in_links == [4]
    block = Block(KIND_Z, 3, sc.system.k_delta, (0, 1), np.zeros(2))
    # From a sender that is no tree parent of agent 1: the whole bundle is dropped, uncounted.
    rt1.on_link(2, Bundle(sc.system.k_delta, 0, (block,)), 10)
    assert rt1.bad == 1 and not rt1.edges
    # From the right parent, but rows that are not the tree's (3 -> 4 -> 1 carries the union
    # of what 1 and 2 need): dropped too.
    assert rt1.origins[3].in_rows != (0, 1)
    rt1.on_link(4, Bundle(sc.system.k_delta, 0, (block,)), 10)
    assert rt1.bad == 2 and not rt1.edges
    # The right rows are taken and counted; the same sample again is a duplicate.
    rows = rt1.origins[3].in_rows
    good = Bundle(
        sc.system.k_delta, 0, (Block(KIND_Z, 3, sc.system.k_delta, rows, np.zeros(len(rows))),)
    )
    rt1.on_link(4, good, 10)
    assert rt1.bad == 2 and rt1.edges[4].messages == 1
    rt1.on_link(4, good, 10)
    assert rt1.bad == 3 and rt1.edges[4].messages == 1
