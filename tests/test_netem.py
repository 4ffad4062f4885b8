"""The netem model: bounded profiles, pure (order-free) draws, due samples, route checks."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from fdo.netem import (
    Constant,
    EdgeModel,
    Netem,
    RandomWalk,
    Sine,
    Trace,
    Uniform,
    check_routes,
    due_sample,
)


@pytest.mark.parametrize(
    "profile",
    [Constant(0.05), Uniform(0.01, 0.05), Sine(0.05, 0.03, 2.0), RandomWalk(0.01, 0.05, 0.004)],
    ids=["constant", "uniform", "sine", "random_walk"],
)
def test_profiles_stay_within_their_bound(profile) -> None:
    d = [profile.delay(t, (1, 2, 0, 1, 2, k)) for k, t in enumerate(np.linspace(0, 20, 4001))]
    assert max(d) <= profile.bound + 1e-15
    assert min(d) >= 0.0


def test_random_walk_moves_and_reflects() -> None:
    w = RandomWalk(0.01, 0.02, 0.005, interval=0.01)
    d = np.array([w.delay(t, (3, 4)) for t in np.arange(0, 50, 0.01)])
    assert d.min() >= 0.01 and d.max() <= 0.02
    assert len(np.unique(np.round(d, 12))) > 100
    # The walk of an edge does not depend on the order it is asked in.
    w2 = RandomWalk(0.01, 0.02, 0.005, interval=0.01)
    assert w2.delay(37.5, (3, 4)) == w.delay(37.5, (3, 4))


def test_trace_file(tmp_path: Path) -> None:
    f = tmp_path / "trace.csv"
    f.write_text("time, delay\n0.0, 0.01\n1.0, 0.05\n2.5, 0.02\n")
    tr = Trace.from_file(f)
    assert tr.bound == 0.05
    assert [tr.delay(t, ()) for t in (-1, 0.5, 1.0, 2.0, 9.0)] == [0.01, 0.01, 0.05, 0.05, 0.02]


def test_draws_are_pure_functions_of_the_message() -> None:
    net = Netem(EdgeModel(Uniform(0.0, 0.1), loss=0.3), seed=5)
    a = [net.transit((1, 2, 3), k, 1e-3) for k in range(2000)]
    b = [net.transit((1, 2, 3), k, 1e-3) for k in reversed(range(2000))][::-1]
    assert a == b
    lost = np.mean([t.lost for t in a])
    assert 0.4 < lost < 0.6  # two hops, 0.3 each: 1 - 0.7^2 = 0.51
    assert all(len(t.hops) == 1 for t in a if t.lost_on == (1, 2))


def test_bursty_loss_loses_whole_windows_at_the_same_rate() -> None:
    """burst = L: a flow's samples are lost in aligned windows of L, one draw per window, so
    the long-run rate is still ``loss``; burst = 1 is the independent model, draw for draw."""
    L, p, K = 50, 0.1, 200_000
    burst = Netem(EdgeModel(Constant(0.0), loss=p, burst=L), seed=3)
    lost = np.array([burst.hop(1, 2, 0.0, (1, 2, k)).lost for k in range(K)])
    windows = lost.reshape(-1, L)
    assert (windows.all(axis=1) | ~windows.any(axis=1)).all()  # all or nothing per window
    # K / L = 4000 windows, each lost w.p. 0.1: the rate is within 4 standard errors.
    assert abs(lost.mean() - p) < 4 * np.sqrt(p * (1 - p) / (K / L))
    # One window per draw: the losses start where a window starts, and only there.
    starts = np.flatnonzero(np.diff(lost.astype(int)) == 1) + 1
    assert starts.size > 100 and (starts % L == 0).all()
    single = Netem(EdgeModel(Constant(0.0), loss=p), seed=3)
    same = Netem(EdgeModel(Constant(0.0), loss=p, burst=1), seed=3)
    assert [single.hop(1, 2, 0.0, (1, 2, k)) for k in range(500)] == [
        same.hop(1, 2, 0.0, (1, 2, k)) for k in range(500)
    ]
    with pytest.raises(ValueError, match="burst"):
        EdgeModel(Constant(0.0), burst=0)


@pytest.mark.parametrize(
    "model",
    [
        EdgeModel(Constant(0.05)),
        EdgeModel(Constant(0.02), loss=0.3),
        EdgeModel(Uniform(0.005, 0.02)),
        EdgeModel(Uniform(0.0, 0.013), loss=0.25),
        EdgeModel(Uniform(0.01, 0.05), loss=0.1, burst=7),
        EdgeModel(Sine(0.05, 0.03, 0.7), loss=0.2),
        EdgeModel(RandomWalk(0.01, 0.05, 0.004)),
    ],
    ids=["constant", "constant-lossy", "uniform", "uniform-lossy", "bursty", "sine", "walk"],
)
def test_an_edge_s_hops_at_once_are_its_hops_one_by_one(model: EdgeModel) -> None:
    """The vectorised draws (what a node's hop table uses) equal the per-hop model bit for
    bit, hop table included: a different bit would break swarm = simulate."""
    from fdo.engine.hops import BLOCK, HopTable
    from fdo.netem.rng import uniform01, uniform01_many

    dt = 0.001
    net = Netem(edges={(3, 7): model}, seed=11)
    ts = np.arange(0, 3 * BLOCK + 5)
    delay, lost = net.edge_hops(3, 7, ts, dt)
    one = [net.hop(3, 7, t * dt, (3, 7, t)) for t in ts.tolist()]
    assert delay.tolist() == [h.delay for h in one]
    assert lost.tolist() == [h.lost for h in one]
    table = HopTable(net, dt)
    for t in [*range(2 * BLOCK + 3, 0, -5), 3 * BLOCK + 4, 0]:  # out of order, across blocks
        h = one[t]
        lag = None if h.lost else due_sample(t, h.delay, dt) - t
        assert table.transit(3, 7, t) == (h.delay, h.lost, lag)
    big = np.array([0, 1, 2**40 + 3, 2**62 + 1])
    assert uniform01_many((5, 2**64 + 9), big, (1, 2)).tolist() == [
        uniform01(5, 2**64 + 9, int(k), 1, 2) for k in big
    ]


def test_path_timings_follow_each_hop_s_own_draw() -> None:
    """A block's arrival and forward ticks along a path, computed hop by hop from the
    per-hop model, equal the hop table's (looked up in any order, and as arrays)."""
    from fdo.engine.hops import BLOCK, HopTable

    dt = 0.002
    net = Netem(
        default=EdgeModel(Uniform(0.0, 0.011), loss=0.1),
        edges={(2, 1): EdgeModel(Constant(0.0)), (1, 4): EdgeModel(Sine(0.004, 0.003, 0.5))},
        seed=5,
    )

    def by_hand(path: tuple[int, ...], s: int) -> tuple[int, int] | None:
        t = s
        for u, v in pairwise(path):
            h = net.hop(u, v, t * dt, (u, v, t))
            if h.lost:
                return None
            A = due_sample(t, h.delay, dt)
            F = A + 1 if (t == A and u > v) else A  # zero delay into a lower id: next tick
            t = F
        return A, F

    paths = [(3, 2), (3, 2, 1), (3, 2, 1, 4), (2, 1, 4, 5)]
    table = HopTable(net, dt)
    order = [*range(3 * BLOCK - 1, -1, -7), BLOCK - 1, BLOCK, 0]
    for p in paths:
        want = [by_hand(p, s) for s in order]
        assert [table.timing(p, s) for s in order] == want
        A, F = table.timings(p, np.array(order))
        got = zip(A.tolist(), F.tolist(), strict=True)
        assert [None if a < 0 else (a, f) for a, f in got] == want
    assert any(by_hand(paths[2], s) is None for s in order)  # losses are exercised
    via_zero = [by_hand(paths[1], s) for s in range(20)]  # 2 -> 1 has no delay
    assert all(tm is None or tm[1] == tm[0] + 1 for tm in via_zero)  # so the extra tick
    assert any(tm is not None for tm in via_zero)


def test_the_hop_table_keeps_a_window_of_blocks_over_a_long_run() -> None:
    """Memory is bounded however long the run (the soak's RSS target): blocks of draws far
    behind the newest are dropped, and a look back over the whole run keeps none."""
    from fdo.engine.hops import BLOCK, WINDOW, HopTable

    net = Netem(default=EdgeModel(Uniform(0.0, 0.011), loss=0.1), seed=2)
    table = HopTable(net, 0.001)
    path = (1, 2, 3)
    for b in range(200):  # about 51 000 samples, a block at a time as the runtime asks
        table.timings(path, np.arange(b * BLOCK, (b + 1) * BLOCK))
        table.transit(1, 2, b * BLOCK)
    kept = len(table._lag_by_block)
    assert kept <= 2 * WINDOW // BLOCK + 1
    assert len(table._by_block) <= 2 * WINDOW // BLOCK + 1
    A, _ = table.timings(path, np.arange(0, 200 * BLOCK, 7), keep=False)
    assert len(table._lag_by_block) == kept
    fresh = HopTable(net, 0.001)  # and the look back is the same as from a fresh table
    assert np.array_equal(A, fresh.timings(path, np.arange(0, 200 * BLOCK, 7))[0])


def test_due_sample_treats_exact_multiples_exactly() -> None:
    assert due_sample(100, 0.27, 1e-3) == 370  # 0.27 / 0.001 = 270.00000000000006
    assert due_sample(100, 0.2701, 1e-3) == 371
    assert due_sample(5, 0.0, 1e-3) == 5


def test_route_check_names_the_route() -> None:
    net = Netem(EdgeModel(Constant(0.1)), edges={(2, 3): EdgeModel(Sine(0.1, 0.05, 1.0))})
    assert check_routes(net, [(1, 2, 3)], 0.2) == [
        "route 1 -> 2 -> 3: worst accumulated delay 0.25 s > tau_bar = 0.2 s"
    ]
    assert check_routes(net, [(1, 2, 3)], 0.25) == []
