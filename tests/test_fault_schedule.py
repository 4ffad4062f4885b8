"""Faults, the membership logic: the plan of each view, the epochs a schedule or a sighting
starts, and the drivers that run them (in process, no run record needed).

Expected values are derived from the system itself (ranks of observability matrices, the
epoch rule's arithmetic), not from the planner under test.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario
from fdo.engine.bus import Bus
from fdo.engine.clock import Clock
from fdo.engine.epoch_driver import EpochDriver, drivers_for
from fdo.engine.inprocess import run_scenario
from fdo.engine.membership import EPOCH_GUARD, EPOCH_QUANTUM, epoch_start, schedule_for
from fdo.topology import obsv
from fdo.topology.replan import Replanner
from tests.helpers import (
    kill_at,
    rank,
    short_file,
)

# --- the plan of a view -----------------------------------------------------------------


def test_the_full_view_is_the_offline_plan(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0)
    plan = design(sc)
    vp = Replanner(sc.system.A, sc.system.C, sc.system.adjacency).view({1, 2, 3, 4})
    assert vp.plan.flows == plan.flows
    for a, b in zip(vp.plan.agents, plan.agents, strict=True):
        assert a.cn == b.cn and a.rows == b.rows and a.routes == b.routes
        np.testing.assert_array_equal(a.M, b.M)
    assert vp.unseen == {}


def test_without_agent_2_the_others_complete_the_state(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0)
    O = {i: obsv(sc.system.A, sc.system.C[i - 1]) for i in range(1, 5)}
    assert rank(np.vstack([O[1], O[4]])) == 6  # the claim, from the system itself
    rp = Replanner(sc.system.A, sc.system.C, sc.system.adjacency)
    vp = rp.view({1, 3, 4})
    assert vp is rp.view([4, 3, 1])  # one plan per view, whatever order it is given in
    assert vp.complete == {1, 3, 4} and vp.unseen == {}
    used = {(u, v) for f in vp.plan.flows for u, v in f.links()}
    assert not any(2 in e for e in used)  # nothing to, from or through the dead agent
    for i in (1, 3, 4):
        ap = vp.plan.agent(i)
        assert 2 not in ap.cn
        assert np.linalg.matrix_rank(ap.M) == 6 and ap.M.shape == (6, 6)
    # Agent 3's only in-neighbours were 1 and 2: what 4 owes it now goes 4 -> 1 -> 3.
    assert vp.plan.agent(3).routes.get(4) == (4, 1, 3)


def test_without_agent_1_agent_4_names_what_it_cannot_see(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0)
    vp = Replanner(sc.system.A, sc.system.C, sc.system.adjacency).view({2, 3, 4})
    # Agent 4's only in-neighbour is 1: alone it sees the row space of its own obsv matrix.
    O4 = obsv(sc.system.A, sc.system.C[3])
    r4 = rank(O4)
    assert 4 in vp.unseen and vp.unseen[4].shape == (6 - r4, 6)
    U = vp.unseen[4]
    np.testing.assert_allclose(U @ U.T, np.eye(6 - r4), atol=1e-12)
    np.testing.assert_allclose(O4 @ U.T, 0.0, atol=1e-9 * np.abs(O4).max())
    # Agents 2 and 3 reach each other only: they complete the state iff their pair does.
    pair = rank(np.vstack([obsv(sc.system.A, sc.system.C[1]), obsv(sc.system.A, sc.system.C[2])]))
    assert (2 in vp.complete) == (pair == 6) and (3 in vp.complete) == (pair == 6)


def _outputs_ahead(sc: Scenario, cuts: Sequence[int]) -> np.ndarray:
    """The in-process loop (engine/parallel.py), but every agent gets the outputs up to the next
    cut before it steps (as a swarm's plant runs ahead of slow relays): estimates only.
    A cut lies between a death and its restart (the swarm kills a process only once it
    has stepped and sent all it had to: parked)."""
    sched = schedule_for(sc, method_for(sc, design(sc), "kernel"))
    Y = sc.sensors().record(sc.plant().trajectory(sc.K))
    drivers = drivers_for(sched, sc.K)
    by_id = {d.id: d for d in drivers}
    bus = Bus()
    est = np.full((sc.system.N, sc.K, sc.system.n), np.nan)
    for k0, k1 in itertools.pairwise([0, *cuts, sc.K]):
        for d in drivers:
            for k in range(k0, k1):
                d.on_y(k, Y[d.id - 1][k])
            bus.post(d.id, d.sends())
        moved = True
        while moved:
            moved = False
            while (item := bus.pop()) is not None:
                src, dst, b, nbytes = item
                by_id[dst].on_link(src, b, nbytes)
                bus.post(dst, by_id[dst].sends())
            for d in drivers:
                for kk, x in d.steps():
                    est[d.id - 1, kk], moved = x, True
                bus.post(d.id, d.sends())
    return est


def test_a_re_plan_announced_early_changes_no_estimate(tmp_path: Path) -> None:
    """Agent 3 rebuilds without agent 2 only at 1.84 s (its new rows come over two hops)
    while agent 2's return is announced with the outputs of 2.5 s: given the outputs up to
    2.6 s at 1.4 s, it learns of the return first. Re-plans queue, so the estimates are the
    same to the bit (a swarm's plant may run that far ahead)."""
    sc = kill_at(tmp_path, 3.2, (1.3, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    ref = run_scenario(sc)
    assert ref.agents[2].switched[0] == (1300, 1840)  # the premise: rebuilt after 1.5 s
    for cuts in ([1400, 2600], range(37, sc.K, 37)):
        est = _outputs_ahead(sc, cuts)
        assert np.array_equal(est.view(np.uint64), ref.xhat.view(np.uint64)), cuts


def test_wall_clock_views_start_where_the_first_sighting_says(tmp_path: Path) -> None:
    """The epoch of a loss seen at plant time t: from t alone, so every agent that hears of
    it in time picks the same sample, whatever it has sent meanwhile (a sighting at
    1.7005 s must not split the views at 1750 and 2000 when one agent has sent 1700)."""
    sc = kill_at(tmp_path, 3.0, (1.5, "kill", "agent 2"))
    sched = schedule_for(sc, method_for(sc, design(sc), "kernel"))
    q, guard = round(EPOCH_QUANTUM / sc.system.dt), round(EPOCH_GUARD / sc.system.dt)

    def start(t: float, flushed: int) -> int:  # an agent whose only epoch began at 0
        return epoch_start(t, sched.dt, flushed, 0, lambda: True)

    t = 1.7005
    want = -(-(int(t / sc.system.dt) + guard) // q) * q
    assert want == 1750
    assert {start(t, f) for f in (1650, 1699, 1700, 1749)} == {want}
    # Too late for that quantum: the next one, a guard after what it has sent.
    assert start(t, 1750) == start(t, 1800) == 2000
    assert start(t, 1960) == 2250


def test_a_process_born_into_a_new_view_takes_its_plan(tmp_path: Path) -> None:
    """Wall clock: agent 1's new process hears of agent 2's loss (its view from sample 625)
    before its first output, which comes at sample 1043: its fresh core must follow the plan
    of that view from when it is exact: with the offline plan, whose member agent 2 never
    sends again, agent 1 would have no estimate to the end of the run."""
    from fdo.net.nodes.agent import driver_of

    sc = short_file(tmp_path, "paper", 3.0)
    method = method_for(sc, design(sc), "kernel")
    drv, views = driver_of(sc, method, 1, Clock.wall())
    assert views is not None and isinstance(drv, EpochDriver)
    ep = views.change(2, False, 0.6)  # told before any output of this process
    assert ep is not None and ep.vp.alive == frozenset({1, 3, 4})
    exact = drv.reborn(1043)  # its outputs begin (net/nodes/agent.py rejoin)
    drv.on_y(1043, np.zeros(sc.system.C[0].shape[0]))
    core = drv.core
    assert exact == 1043 + sc.system.k_delta
    # The re-plan of that view, from the first sample the fresh filters are exact at.
    assert core.replanning == max(ep.start, exact)
    assert core._pending[0].members == list(ep.vp.plan.agent(1).cn)
    assert 2 not in core._pending[0].members and 2 in core.members  # offline plan until then
