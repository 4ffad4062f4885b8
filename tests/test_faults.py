"""Faults: the schedule, re-planning per membership view, epochs, rejoin (issue 12, items 1-5).

Expected values are derived from the system itself (ranks of observability matrices, route
delays as sums of the per-edge constants), not from the planner under test.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario
from fdo.engine.bus import Bus
from fdo.engine.clock import Clock
from fdo.engine.epoch_driver import EpochDriver, drivers_for
from fdo.engine.inprocess import run_scenario
from fdo.engine.membership import EPOCH_GUARD, EPOCH_QUANTUM, epoch_start, schedule_for
from fdo.engine.record import AgentRecord, RunRecord
from fdo.errors import InputError, RunError
from fdo.net.launcher import SwarmOptions, _waiting, swarm_up
from fdo.net.nodes.held import (
    RESEND_AFTER,
    Held,
    Histogram,
    Journal,
    Outage,
    add_range,
    ranges_of,
)
from fdo.net.nodes.recorder import Collector
from fdo.net.protocol import ProtocolError, arr, pack
from fdo.study.faults import FaultEvent, fault_events
from fdo.study.metrics import CONVERGED, error_norms, evaluate
from fdo.topology import obsv
from fdo.topology.replan import Replanner
from tests.helpers import CpuSteal, real_time_or_xfail, run_fdo, short_file
from tests.test_netns import needs_netns

PAPER_DELAY = 0.27  # every edge of examples/paper.toml


def kill_at(tmp: Path, duration: float, *faults: tuple[float, str, str]) -> Scenario:
    extra: dict[str, Any] = {"fault": [{"at": at, "action": a, "target": t} for at, a, t in faults]}
    return short_file(tmp, "paper", duration, extra)


#: The wall-clock fault runs sample at 500 Hz: at 1 kHz the paper example's swarm needs about
#: the two cores of this host by itself (docs/benchmarks.md), agents fall behind real time
#: and the run measures the host (such runs xfail); at 500 Hz it keeps up.
WALL_DT = 0.002


def wall_kill_at(tmp: Path, duration: float, *faults: tuple[float, str, str]) -> Scenario:
    """:func:`kill_at` at :data:`WALL_DT`."""
    extra: dict[str, Any] = {
        "fault": [{"at": at, "action": a, "target": t} for at, a, t in faults],
        "plant": {"dt": WALL_DT},
    }
    return short_file(tmp, "paper", duration, extra)


def rank(M: np.ndarray) -> int:
    return int(np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, float(np.abs(M).max()))))


def threshold(run: RunRecord) -> float:
    return CONVERGED * float(np.max(np.linalg.norm(run.x, axis=1)))


# --- the plan of a view -----------------------------------------------------------------


def test_the_full_view_is_the_offline_plan(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0)
    plan = design(sc)
    vp = Replanner(sc.A, sc.C, sc.adjacency).view({1, 2, 3, 4})
    assert vp.plan.flows == plan.flows
    for a, b in zip(vp.plan.agents, plan.agents, strict=True):
        assert a.cn == b.cn and a.rows == b.rows and a.routes == b.routes
        np.testing.assert_array_equal(a.M, b.M)
    assert vp.unseen == {}


def test_without_agent_2_the_others_complete_the_state(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0)
    O = {i: obsv(sc.A, sc.C[i - 1]) for i in range(1, 5)}
    assert rank(np.vstack([O[1], O[4]])) == 6  # the claim, from the system itself
    rp = Replanner(sc.A, sc.C, sc.adjacency)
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
    vp = Replanner(sc.A, sc.C, sc.adjacency).view({2, 3, 4})
    # Agent 4's only in-neighbour is 1: alone it sees the row space of its own obsv matrix.
    O4 = obsv(sc.A, sc.C[3])
    r4 = rank(O4)
    assert 4 in vp.unseen and vp.unseen[4].shape == (6 - r4, 6)
    U = vp.unseen[4]
    np.testing.assert_allclose(U @ U.T, np.eye(6 - r4), atol=1e-12)
    np.testing.assert_allclose(O4 @ U.T, 0.0, atol=1e-9 * np.abs(O4).max())
    # Agents 2 and 3 reach each other only: they complete the state iff their pair does.
    pair = rank(np.vstack([obsv(sc.A, sc.C[1]), obsv(sc.A, sc.C[2])]))
    assert (2 in vp.complete) == (pair == 6) and (3 in vp.complete) == (pair == 6)


# --- fdo simulate with a schedule -------------------------------------------------------


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunRecord]:
    sc = kill_at(tmp_path_factory.mktemp("kill"), 3.0, (1.5, "kill", "agent 2"))
    return sc, run_scenario(sc)


def test_kill_survivors_stay_exact_and_replan(killed: tuple[Scenario, RunRecord]) -> None:
    sc, run = killed
    e = error_norms(run.xhat, run.x)
    thr = threshold(run)
    k_fix, k_kill = sc.k_delta + sc.D, round(1.5 / sc.dt)
    for i in (1, 3, 4):  # no gap: the old members' newest rows, mapped forward, stay exact
        assert np.all(e[i - 1, k_fix:] < thr), i
    assert np.all(np.isnan(run.xhat[1, k_kill:]))  # the dead agent publishes nothing
    assert np.all(e[1, k_fix:k_kill] < thr)
    m = evaluate(sc, run, kalman=False).to_dict()
    (f,) = m["faults"]
    assert (f["at"], f["action"], f["target"]) == (1.5, "kill", "agent 2")
    assert f["detected_at"] == 1.5 and f["recovered_at"] == 1.5
    assert f["survivors"] == [1, 3, 4] and f["partial"] == {}
    # Agent 3's new route 4 -> 1 -> 3 has two constant hops: it re-plans that much later.
    assert f["long_routes"] == {"4 -> 1 -> 3": pytest.approx(2 * PAPER_DELAY)}
    assert f["replanned_at"] == pytest.approx(1.5 + 2 * PAPER_DELAY)
    sw = {a["id"]: a.get("switched") for a in m["agents"]}
    assert sw[3] == [[k_kill, k_kill + round(2 * PAPER_DELAY / sc.dt)]]
    assert sw[1] == [[k_kill, k_kill + round(PAPER_DELAY / sc.dt)]]  # 4 -> 1, one hop
    for a in m["agents"]:
        if a["id"] == 2:
            assert a["max_error_after_recovery"] is None
        else:
            assert a["max_error_after_recovery"] < thr
        assert a["bad_messages"] == 0


def test_a_loss_seen_after_the_run_ends_is_reported_not_a_crash(
    killed: tuple[Scenario, RunRecord],
) -> None:
    # A wall-clock swarm far behind real time sees tokens go at plant times past its last
    # sample (seen with fdo generate 16 at 500 Hz: the recorder died writing metrics.json).
    sc, run = killed
    before = evaluate(sc, run, kalman=False).to_dict()
    late = [
        FaultEvent(sc.duration + d, "died", f"agent {j}", sc.duration + d, survivors=(1, 3, 4))
        for d, j in ((0.5, 3), (0.8, 4))
    ]
    m = evaluate(sc, dataclasses.replace(run, faults=[*run.faults, *late]), kalman=False)
    got = m.to_dict()
    assert [f["recovered_at"] for f in got["faults"]] == [1.5, None, None]
    # What was recovered within the run stays what it was.
    assert [a["max_error_after_recovery"] for a in got["agents"]] == [
        a["max_error_after_recovery"] for a in before["agents"]
    ]


def test_a_token_lost_after_the_last_sample_is_no_fault_of_the_run(tmp_path: Path) -> None:
    # Agents 3 and 4 seen gone by the others: 3 within the run, 4 only at a plant time past
    # its end (a swarm behind real time, as the first agents to finish leave).
    sc = short_file(tmp_path, "paper", 2.0)
    method = method_for(sc, design(sc), "kernel")
    sched = schedule_for(sc, method, faults=())
    k3, k4 = 1250, sc.K + 150
    agents = [
        AgentRecord(id=i, views=[(3, False, k3 * sc.dt, k3), (4, False, k4 * sc.dt, k4)])
        for i in (1, 2)
    ]
    (ev,) = fault_events(sc, sched, agents, Clock.wall())
    assert (ev.action, ev.target, ev.at, ev.k_view) == ("died", "agent 3", k3 * sc.dt, k3)


def test_kill_with_noise_stays_bounded(tmp_path: Path) -> None:
    extra = {
        "noise": {"output": {"kind": "uniform", "bound": 0.01}},
        "fault": [{"at": 1.5, "action": "kill", "target": "agent 2"}],
    }
    sc = short_file(tmp_path, "paper", 2.2, extra)
    run = run_scenario(sc)
    e = error_norms(run.xhat, run.x)
    k_fix, k_kill = sc.k_delta + sc.D, round(1.5 / sc.dt)
    for i in (1, 3, 4):
        before = float(e[i - 1, k_fix:k_kill].max())
        after = float(e[i - 1, k_kill:].max())
        assert np.isfinite(after) and after < 20 * before, (i, before, after)


def test_kill_agent_1_publishes_the_observable_part(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.5, (1.5, "kill", "agent 1"))
    run = run_scenario(sc)
    k = round(1.5 / sc.dt) + 10
    O4 = obsv(sc.A, sc.C[3])
    r4 = rank(O4)
    # Coordinate c is determined by agent 4 alone iff e_c lies in the row space of O_4.
    seen = [c for c in range(6) if rank(np.vstack([O4, np.eye(6)[c]])) == r4]
    x4 = run.xhat[3, k:]
    for c in range(6):
        if c in seen:
            np.testing.assert_allclose(x4[:, c], run.x[k:, c], atol=1e-6)
        else:
            assert np.all(np.isnan(x4[:, c])), c
    m = evaluate(sc, run, kalman=False).to_dict()
    (f,) = m["faults"]
    assert "4" in f["partial"] and 4 not in f["survivors"]
    assert len(f["partial"]["4"]) == 6 - r4


def test_restart_rejoins_without_a_gap(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 3.4, (1.3, "kill", "agent 2"), (1.6, "restart", "agent 2"))
    run = run_scenario(sc)
    e = error_norms(run.xhat, run.x)
    thr = threshold(run)
    k_fix = sc.k_delta + sc.D
    k_back = round(1.6 / sc.dt) + sc.k_delta  # fresh filters are exact t_delta later
    for i in (1, 3, 4):
        assert np.all(e[i - 1, k_fix:] < thr), i
    # Agent 2's newest member rows cross one 0.27 s hop (3 -> 2; 1 -> 3 -> 2 is two).
    assert np.all(np.isnan(run.xhat[1, round(1.3 / sc.dt) : k_back]))
    m = evaluate(sc, run, kalman=False).to_dict()
    kill, back = m["faults"]
    assert kill["recovered_at"] == 1.3 and kill["survivors"] == [1, 3, 4]
    assert back["action"] == "restart" and back["survivors"] == [1, 2, 3, 4]
    assert back["recovered_at"] is not None
    assert 2.6 <= back["recovered_at"] <= 2.6 + 2 * PAPER_DELAY + 1e-9
    assert np.all(e[1, round(back["recovered_at"] / sc.dt) :] < thr)
    sw = {a["id"]: a.get("switched") for a in m["agents"]}
    for i in (1, 3, 4):  # each survivor went to the reduced plan and back to the original
        assert [s for s, _ in sw[i]] == [round(1.3 / sc.dt), k_back], sw[i]


def test_simulate_cli_reports_the_fault(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    out = tmp_path / "run"
    r = run_fdo("simulate", str(sc.path), "-o", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    assert "fault: kill agent 2 at 1.5 s" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["faults"][0]["recovered_at"] == 1.5


def test_faults_refuse_a_fused_plan_naming_the_field(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    with pytest.raises(InputError, match=r"plan\.fuse: expected no \[plan\] fuse"):
        run_scenario(dataclasses.replace(sc, fuse=True))


def test_faults_need_the_kernel_method(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    r = run_fdo("simulate", str(sc.path), "-o", str(tmp_path / "r"), "--method", "luenberger")
    assert r.returncode == 2
    assert r.stderr.startswith("fdo: error: ") and r.stderr.count("\n") == 1
    assert "fault: expected --method kernel" in r.stderr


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
    est = np.full((sc.N, sc.K, sc.n), np.nan)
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
    same to the bit (a swarm's plant may run that far ahead: CI saw 1e-10 differences)."""
    sc = kill_at(tmp_path, 3.2, (1.3, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    ref = run_scenario(sc)
    assert ref.agents[2].switched[0] == (1300, 1840)  # the premise: rebuilt after 1.5 s
    for cuts in ([1400, 2600], range(37, sc.K, 37)):
        est = _outputs_ahead(sc, cuts)
        assert np.array_equal(est.view(np.uint64), ref.xhat.view(np.uint64)), cuts


def test_wall_clock_views_start_where_the_first_sighting_says(tmp_path: Path) -> None:
    """The epoch of a loss seen at plant time t: from t alone, so every agent that hears of
    it in time picks the same sample, whatever it has sent meanwhile (CI once split the
    views at 1750 and 2000 for a sighting at 1.7005 s: one agent had sent sample 1700)."""
    sc = kill_at(tmp_path, 3.0, (1.5, "kill", "agent 2"))
    sched = schedule_for(sc, method_for(sc, design(sc), "kernel"))
    q, guard = round(EPOCH_QUANTUM / sc.dt), round(EPOCH_GUARD / sc.dt)

    def start(t: float, flushed: int) -> int:  # an agent whose only epoch began at 0
        return epoch_start(t, sched.dt, flushed, 0, lambda: True)

    t = 1.7005
    want = -(-(int(t / sc.dt) + guard) // q) * q
    assert want == 1750
    assert {start(t, f) for f in (1650, 1699, 1700, 1749)} == {want}
    # Too late for that quantum: the next one, a guard after what it has sent.
    assert start(t, 1750) == start(t, 1800) == 2000
    assert start(t, 1960) == 2250


# --- the swarm: real processes, real Zenoh traffic --------------------------------------


def test_virtual_swarm_kill_and_restart_are_bit_identical_to_simulate(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 3.2, (1.3, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    out = tmp_path / "run"
    procs: dict[str, Any] = {}
    pids: set[int] = set()

    def watch(sw: Any) -> None:
        procs.update({p.name: p for p in sw.procs})
        pids.update(p.popen.pid for p in sw.procs if p.name == "agent 2" and p.popen)

    m = swarm_up(sc, out, SwarmOptions(figures=False), on_status=watch).to_dict()
    # Agent 2 really died of the scheduled SIGKILL and came back as a new process.
    assert len(pids) == 2, pids
    log = procs["agent 2"].log.read_text()
    assert "parked at sample 1300" in log and log.count("] up:") == 2
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    want = evaluate(sc, ref, kalman=False).to_dict()
    assert m["faults"] == json.loads(json.dumps(want["faults"]))
    kill, back = m["faults"]
    assert kill["replanned_at"] == pytest.approx(1.3 + 2 * PAPER_DELAY)
    assert back["recovered_at"] == back["replanned_at"]  # agent 2 exact again: all are
    for a, b in zip(m["agents"], want["agents"], strict=True):
        for key in ("messages_received", "floats_received", "stale_estimates", "switched"):
            assert a[key] == b[key], (a["id"], key)
        assert a["bad_messages"] == 0


def test_virtual_swarm_stop_and_cont_are_bit_identical_to_simulate(tmp_path: Path) -> None:
    """Frozen at 1.3 s and continued at 1.5 s: the schedule gives the agent fresh filters
    there (its frozen ones missed samples), so the swarm starts it again, as a restart."""
    sc = kill_at(tmp_path, 3.2, (1.3, "stop", "agent 2"), (1.5, "cont", "agent 2"))
    out = tmp_path / "run"
    pids: set[int] = set()
    m = swarm_up(sc, out, SwarmOptions(figures=False), on_status=_pids_of("agent 2", pids))
    assert len(pids) == 2, pids
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    want = evaluate(sc, ref, kalman=False).to_dict()
    assert m.to_dict()["faults"] == json.loads(json.dumps(want["faults"]))


def gone_and_back(gone: int) -> tuple[tuple[float, str, str], ...]:
    """Agent ``gone`` killed for good at 1.0 s; agent 1 killed at 1.2 s and started again at
    1.5 s. Agent 1's offline plan sends to agent 4 and takes rows from agent 2."""
    return ((1.0, "kill", f"agent {gone}"), (1.2, "kill", "agent 1"), (1.5, "restart", "agent 1"))


def test_virtual_swarm_restart_while_another_is_gone_is_bit_identical(tmp_path: Path) -> None:
    """The restarted process waits only for the links of its new life's plan (before: for
    agent 4's subscriber, and the run ended 30 s later with a TimeoutError)."""
    sc = kill_at(tmp_path, 4.0, *gone_and_back(4))
    out = tmp_path / "run"
    m = swarm_up(sc, out, SwarmOptions(figures=False)).to_dict()
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    want = evaluate(sc, ref, kalman=False).to_dict()
    assert m["faults"] == json.loads(json.dumps(want["faults"]))
    # Not a comparison of two empty runs: the three agents left complete the state.
    err = error_norms(ref.xhat, ref.x)
    assert np.max(err[:3, -100:]) < threshold(ref) and np.isnan(err[3, -100:]).all()


def test_wall_clock_restart_while_another_is_gone_learns_the_loss(tmp_path: Path) -> None:
    """The new process of agent 1 saw agent 2 go from nobody: the survivors tell it again
    when it is back (net/nodes/agent.py ``retell``), with their sighting's time, and it plans
    without agent 2 (from a quantum after its rejoin, or from that sighting's quantum when the
    news comes before its first output: either way its filters restart in that view). Before,
    it kept agent 2 in its view, and it and agent 3 stayed without an estimate to the end."""
    sc = wall_kill_at(tmp_path, 5.0, *gone_and_back(2))
    out = tmp_path / "run"
    with CpuSteal() as steal:
        m = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False)).to_dict()
    log = (out / "logs" / "agent-1.log").read_text()
    (line,) = [ln for ln in log.splitlines() if "outputs resume at sample" in ln]
    k_r = int(line.split("outputs resume at sample ")[1].split()[0])
    agents = {a["id"]: a for a in m["agents"]}
    seen = {v[2] for i in (3, 4) for v in agents[i]["views"] if v[0] == 2 and not v[1]}
    (told,) = [v for v in agents[1]["views"] if v[0] == 2]  # its new life's only change
    assert not told[1] and told[2] in seen, (told, seen, k_r)
    (k_back,) = {v[3] for i in (3, 4) for v in agents[i]["views"] if v[0] == 1 and v[1]}
    real_time_or_xfail(m, steal)
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    # Agent 1 back in the survivors' plan at k_back: every member's rows a route's delay later
    # (the plan of the view {1, 3, 4} relays agent 4's rows to agent 3 through agent 1: two
    # edges of 0.27 s).
    back = m["faults"][2]
    assert back["long_routes"] == {"4 -> 1 -> 3": pytest.approx(2 * PAPER_DELAY)}
    after = err[[0, 2, 3], k_back + round(2 * PAPER_DELAY / sc.dt) + 10 :]
    assert after.size and not np.isnan(after).any(), np.isnan(after).sum(axis=1)
    assert np.max(after) < m["convergence_threshold"], np.max(after, axis=1)


def test_wall_clock_an_agent_lost_outside_any_schedule_is_survived(tmp_path: Path) -> None:
    """No ``[[fault]]`` at all: agent 2 is killed from outside at plant time 1.2 s. The run
    goes on (before: the launcher ended it, RunError naming agent 2); the survivors see the
    token go, re-plan without it and are exact again a route's delay after the new plan's
    first sample; the recorder completes without agent 2 and the loss is in metrics.json."""
    sc = wall_kill_at(tmp_path, 3.0)
    assert not sc.faults
    killed: list[float] = []

    def kill_agent_2(sw: Any) -> None:
        p = next(p for p in sw.procs if p.name == "agent 2")
        t0 = sw.faults.t0  # the plant's start (the launcher listens with failover on)
        if not killed and t0 is not None and time.time() >= t0 + 1.2 and p.popen is not None:
            at = time.time() - t0  # before the signal: nothing can see the loss earlier
            os.killpg(p.popen.pid, 9)
            killed.append(at)

    out = tmp_path / "run"
    with CpuSteal() as steal:
        run = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False), on_status=kill_agent_2)
    m = run.to_dict()
    assert killed
    (died,) = m["died"]
    assert died["agent"] == 2 and "was killed by SIGKILL" in died["exit"], died
    (f,) = m["faults"]
    assert (f["action"], f["target"], f["signalled_at"]) == ("died", "agent 2", None), f
    assert f["survivors"] == [1, 3, 4] and not f["partial"], f
    # Liveliness: as for a scheduled kill, a survivor sees the token go within 100 ms.
    seen = f["detected_at"] - killed[0]
    print(f"\nloss seen after {seen * 1e3:.1f} ms")
    real_time_or_xfail(m, steal)
    assert 0 <= seen < 0.1, (f, killed)
    views = {a["id"]: a.get("views") for a in m["agents"] if a["id"] != 2}
    assert all(v and [(j, up) for j, up, _, _ in v] == [(2, False)] for v in views.values())
    starts = {v[0][3] for v in views.values()}
    if len(starts) > 1:  # fair only if every agent heard the news within the guard
        worst = max(a["latency_ms"]["max"] for a in m["agents"] if a.get("latency_ms"))
        if worst > EPOCH_GUARD * 1e3:
            pytest.xfail(f"views split {views}: an agent fell {worst:.0f} ms behind real time")
    (k_view,) = starts
    # The plan without agent 2 relays agent 4's rows to agent 3 through agent 1 (two edges).
    assert f["long_routes"] == {"4 -> 1 -> 3": pytest.approx(2 * PAPER_DELAY)}
    assert f["replanned_at"] == pytest.approx(k_view * sc.dt + 2 * PAPER_DELAY, abs=0.05), f
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    after = err[[0, 2, 3], round(f["replanned_at"] / sc.dt) :]
    assert after.size and not np.isnan(after).any(), np.isnan(after).sum(axis=1)
    assert np.max(after) < m["convergence_threshold"], np.max(after, axis=1)
    # What agent 2 had not sent is lost with it, and not waited for.
    assert np.isnan(err[1, round((killed[0] + 0.3) / sc.dt) :]).all()
    assert set(m["lost_samples"]["agents"]) == {"1", "3", "4"}
    assert [a["id"] for a in m["agents"] if a["messages_received"]] == [1, 3, 4]


def test_wall_clock_kill_is_seen_within_100_ms_and_replanned(tmp_path: Path) -> None:
    sc = wall_kill_at(tmp_path, 2.6, (1.6, "kill", "agent 2"))
    with CpuSteal() as steal:
        m = swarm_up(sc, tmp_path / "run", SwarmOptions(clock="wall", figures=False)).to_dict()
    (f,) = m["faults"]
    assert f["signalled_at"] is not None and f["detected_at"] is not None
    # Every survivor holds the same view from the same sample (the first detector's quantum).
    views = {a["id"]: a.get("views") for a in m["agents"] if a["id"] != 2}
    starts = {v[0][3] for v in views.values() if v}
    assert all(views.values()), views
    if len(starts) > 1:  # fair only if every agent heard the news within the guard
        worst = max(a["latency_ms"]["max"] for a in m["agents"] if a.get("latency_ms"))
        if worst > EPOCH_GUARD * 1e3:
            pytest.xfail(f"views split {views}: an agent fell {worst:.0f} ms behind real time")
    assert len(starts) == 1, views
    # Liveliness: the killed process's connections close; a survivor sees its token go
    # (14-33 ms measured on an idle host).
    seen = f["detected_at"] - f["signalled_at"]
    print(f"\nkill seen after {seen * 1e3:.1f} ms")
    real_time_or_xfail(m, steal)
    assert seen < 0.1, f
    assert f["replanned_at"] is not None and f["recovered_at"] is not None
    thr = m["convergence_threshold"]
    for a in m["agents"]:
        if a["id"] != 2:
            assert a["max_error_after_recovery"] < thr, a


def test_wall_clock_stop_is_seen_within_1_5_s(tmp_path: Path) -> None:
    sc = wall_kill_at(tmp_path, 3.2, (1.4, "stop", "agent 2"))
    with CpuSteal() as steal:
        m = swarm_up(sc, tmp_path / "run", SwarmOptions(clock="wall", figures=False)).to_dict()
    (f,) = m["faults"]
    # A frozen process keeps its sockets open: only the lease (FAULT_LEASE_MS) tells.
    assert f["detected_at"] is not None, f
    seen = f["detected_at"] - f["signalled_at"]
    print(f"\nstop seen after {seen:.3f} s")
    real_time_or_xfail(m, steal)
    assert seen < 1.5, f
    assert f["recovered_at"] is not None  # the survivors never stopped being exact
    thr = m["convergence_threshold"]
    for a in m["agents"]:
        if a["id"] != 2:
            assert a["max_error_after_recovery"] < thr, a


def test_a_killed_plant_ends_the_run_with_one_clear_line(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "plant"))
    run = run_scenario(sc)  # in process: no estimate after the plant is gone
    k = round(1.5 / sc.dt)
    assert np.all(np.isnan(run.xhat[:, k:])) and not np.isnan(run.xhat[:, k - 1]).any()
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"), "--no-figures")
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1] == (
        "fdo: error: the plant was killed at plant time 1.5 s as scheduled: the run ends there "
        "(no plant, no samples; nothing is written)"
    )
    assert "Traceback" not in r.stderr


def test_wall_clock_restart_rejoins_once_exact(tmp_path: Path) -> None:
    """Agent 2 killed, then started again: its new process restarts the kernel filters at
    its first output and says from when it is exact; the others take it back into their
    view at the first quantum after that, all from the same sample, and keep estimating
    throughout (no gap)."""
    sc = wall_kill_at(tmp_path, 5.5, (1.2, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    out = tmp_path / "run"
    with CpuSteal() as steal:
        m = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False)).to_dict()
    log = (out / "logs" / "agent-2.log").read_text()
    assert log.count("] up:") == 2, log
    (line,) = [ln for ln in log.splitlines() if "outputs resume at sample" in ln]
    k_r = int(line.split("outputs resume at sample ")[1].split()[0])
    k_exact = k_r + round(sc.t_delta / sc.dt)
    # Every survivor saw the loss, then the rejoin from one sample, after agent 2 is exact.
    backs = set()
    for a in m["agents"]:
        if a["id"] == 2:
            continue
        ups = [v for v in a["views"] if v[0] == 2 and v[1]]
        assert len(ups) == 1 and any(v[0] == 2 and not v[1] for v in a["views"]), a["views"]
        assert ups[0][2] == pytest.approx(k_exact * sc.dt)  # the announced time, not a token's
        backs.add(ups[0][3])
    (k_back,) = backs
    assert k_exact <= k_back <= k_exact + round((EPOCH_QUANTUM + EPOCH_GUARD) / sc.dt)
    back = m["faults"][1]
    assert back["detected_at"] == pytest.approx(k_exact * sc.dt)
    assert back["replanned_at"] is not None and back["replanned_at"] > k_back * sc.dt
    real_time_or_xfail(m, steal)
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    thr = m["convergence_threshold"]
    D = round(sc.tau_bar / sc.dt)
    # Agent 2's fresh filters and the others' rows: exact a delay bound after the rejoin.
    assert np.max(err[1, k_back + D + 10 :]) < thr, np.max(err[1, k_back + D + 10 :])
    for i in (1, 3, 4):  # the survivors never stop estimating, and stay exact throughout
        after = err[i - 1, round(sc.fixed_time / sc.dt) + 10 :]
        assert not np.isnan(after).any() and np.max(after) < thr, (i, np.max(after))


# --- the other processes: recorder restart, router loss, plant death ---------------------


def _recorder_restart(tmp: Path, duration: float) -> Scenario:
    return kill_at(tmp, duration, (1.0, "kill", "recorder"), (1.5, "restart", "recorder"))


def _pids_of(name: str, pids: set[int]) -> Any:
    def watch(sw: Any) -> None:
        pids.update(p.popen.pid for p in sw.procs if p.name == name and p.popen)

    return watch


def test_virtual_recorder_restart_loses_no_sample(tmp_path: Path) -> None:
    sc = _recorder_restart(tmp_path, 3.0)
    out = tmp_path / "run"
    pids: set[int] = set()
    m = swarm_up(sc, out, SwarmOptions(figures=False), on_status=_pids_of("recorder", pids))
    d = m.to_dict()
    assert len(pids) == 2, pids  # really killed, really a new process
    log = (out / "logs" / "recorder.log").read_text()
    assert "restarted:" in log and "replayed from recorder.journal" in log
    assert not (out / "recorder.journal").exists()  # written: nothing left to replay
    # Every sample the agents held reached the new recorder: the recording is simulate's.
    assert d["lost_samples"]["samples"] == 0
    assert d["lost_samples"]["agents"] == {str(i): [] for i in range(1, 5)}
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    assert np.array_equal(tr["x"].view(np.uint64), ref.x.view(np.uint64))
    assert [(f["action"], f["target"]) for f in d["faults"]] == [
        ("kill", "recorder"),
        ("restart", "recorder"),
    ]
    # The agents' counters arrived once per process (a resent report is not a second life).
    want = evaluate(sc, ref, kalman=False).to_dict()
    for a, b in zip(d["agents"], want["agents"], strict=True):
        assert a["messages_received"] == b["messages_received"], a["id"]


def test_virtual_recorder_stop_and_cont_lose_no_sample(tmp_path: Path) -> None:
    """A frozen recorder (SIGSTOP) publishes no plant time: the schedule's cont comes from
    the agents' progress instead, and what they held while it was frozen all arrives."""
    sc = kill_at(tmp_path, 3.0, (1.0, "stop", "recorder"), (2.0, "cont", "recorder"))
    out = tmp_path / "run"
    d = swarm_up(sc, out, SwarmOptions(figures=False)).to_dict()
    assert [(f["action"], f["target"]) for f in d["faults"]] == [
        ("stop", "recorder"),
        ("cont", "recorder"),
    ]
    assert d["lost_samples"]["samples"] == 0, d["lost_samples"]
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    assert np.array_equal(tr["x"].view(np.uint64), ref.x.view(np.uint64))


def test_wall_clock_a_continued_agent_rejoins_and_spreads_no_false_loss(tmp_path: Path) -> None:
    """A frozen agent (SIGSTOP) is dropped when its lease runs out. Continued, it finds every
    peer's lease run out on its side at once: it takes that for its own isolation and tells
    nobody (once it told the others that agents 1 and 3 were gone). Its outputs resume after
    the gap, so it rejoins as a restarted one does; the survivors keep estimating, exact,
    throughout."""
    sc = wall_kill_at(tmp_path, 4.5, (1.2, "stop", "agent 2"), (2.4, "cont", "agent 2"))
    out = tmp_path / "run"
    with CpuSteal() as steal:
        m = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False)).to_dict()
    log = (out / "logs" / "agent-2.log").read_text()
    # No live agent taken for gone. Whether its session saw the peers' leases run out at all
    # depends on whether, on waking, Zenoh reads their keepalives before it checks the leases
    # (if it does, there is nothing to take for news: once in nine runs here).
    assert log.count("] up:") == 1 and not any(f"agent {j} gone" in log for j in (1, 3, 4)), log
    (line,) = [ln for ln in log.splitlines() if "outputs resume at sample" in ln]
    k_exact = int(line.split("outputs resume at sample ")[1].split()[0]) + sc.k_delta
    for a in m["agents"]:
        if a["id"] != 2:
            assert [v[:2] for v in a["views"]] == [[2, False], [2, True]], a["views"]
            assert a["views"][1][3] >= k_exact
    real_time_or_xfail(m, steal, frozen=2)
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    k_back = m["agents"][0]["views"][1][3]
    assert np.max(err[1, k_back + sc.D + 10 :]) < m["convergence_threshold"]
    for i in (1, 3, 4):
        after = err[i - 1, round(sc.fixed_time / sc.dt) + 10 :]
        assert not np.isnan(after).any() and np.max(after) < m["convergence_threshold"], i


def test_wall_clock_recorder_stop_and_cont_lose_no_sample(tmp_path: Path) -> None:
    sc = wall_kill_at(tmp_path, 3.0, (1.0, "stop", "recorder"), (2.0, "cont", "recorder"))
    out = tmp_path / "run"
    with CpuSteal() as steal:
        d = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False)).to_dict()
    stop, cont = d["faults"]
    assert 1.0 <= stop["signalled_at"] < cont["signalled_at"]
    # What the agents and the plant sent to the frozen recorder waited, and all arrived.
    assert d["lost_samples"]["samples"] == 0, d["lost_samples"]
    tr = np.load(out / "trace.npz")
    assert not np.isnan(tr["x"]).any()
    real_time_or_xfail(d, steal)  # an agent behind real time may lack its first rows (NaN) longer
    ref = run_scenario(sc)
    for i in range(1, 5):
        got = ~np.isnan(tr["xhat"][i - 1]).any(axis=1)
        assert np.all(got | np.isnan(ref.xhat[i - 1]).any(axis=1)), i


@pytest.mark.netns
@needs_netns
def test_netns_kill_and_restart_are_bit_identical_to_simulate(tmp_path: Path) -> None:
    """Every process in a network namespace of its own, through the router on the bridge:
    the new agent process enters the dead one's namespace and rejoins as on loopback."""
    sc = kill_at(tmp_path, 3.2, (1.3, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    out = tmp_path / "run"
    pids: set[int] = set()
    m = swarm_up(
        sc, out, SwarmOptions(netns=True, figures=False), on_status=_pids_of("agent 2", pids)
    ).to_dict()
    assert len(pids) == 2, pids
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    want = evaluate(sc, ref, kalman=False).to_dict()
    assert m["faults"] == json.loads(json.dumps(want["faults"]))


def test_secure_recorder_restart_loses_no_sample(tmp_path: Path) -> None:
    """Mutual TLS and the ACL: a restarted recorder may still acknowledge every node (it
    publishes ack/<role>/<id>, each node subscribes its own) and is sent what they hold."""
    sc = _recorder_restart(tmp_path, 3.0)
    out = tmp_path / "run"
    pids: set[int] = set()
    opts = SwarmOptions(secure=True, figures=False)
    d = swarm_up(sc, out, opts, on_status=_pids_of("recorder", pids)).to_dict()
    assert d["secure"] is True and len(pids) == 2, pids
    assert d["lost_samples"]["samples"] == 0, d["lost_samples"]
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    for a in d["agents"]:
        assert a["bad_messages"] == 0, a


def test_recorder_restart_with_too_small_a_buffer_names_the_lost_samples(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # One batch (100 samples) held per agent: whatever the agents step while no recorder
    # is up, beyond their newest batch, is given up. The premise needs the recorder gone
    # for longer than that: a fresh interpreter's start-up (a forked recorder can be back
    # within 100 samples), and after the fixed time, so that what is lost had a value.
    monkeypatch.setenv("FDO_HOLD_SAMPLES", "100")
    sc = kill_at(tmp_path, 4.0, (2.0, "kill", "recorder"), (2.5, "restart", "recorder"))
    out = tmp_path / "run"
    d = swarm_up(sc, out, SwarmOptions(figures=False, fork=False)).to_dict()
    lost = d["lost_samples"]
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert lost["samples"] > 0, lost  # the recorder was gone for longer than 100 samples
    assert lost["truth"] == [] and np.array_equal(tr["x"], ref.x)  # the plant's bound sufficed
    for i in range(1, 5):
        want = np.zeros(sc.K, dtype=bool)
        for a, b in lost["agents"][str(i)]:
            want[a:b] = True
        # The reported ranges are exactly what the recording lacks: NaN inside (where
        # simulate has a number, no estimate came), simulate's bits everywhere else.
        assert np.all(np.isnan(tr["xhat"][i - 1][want]))
        assert np.any(want & ~np.isnan(ref.xhat[i - 1]).any(axis=1)), i
        # ... each within what the agent said it gave up, and the rest bit-identical.
        gave = np.zeros(sc.K, dtype=bool)
        for a, b in lost["given_up"].get(str(i), []):
            gave[a:b] = True
        assert not np.any(want & ~gave), i
        keep = ~want
        assert np.array_equal(
            tr["xhat"][i - 1][keep].view(np.uint64), ref.xhat[i - 1][keep].view(np.uint64)
        )
    assert lost["samples"] == sum(b - a for rs in lost["agents"].values() for a, b in rs)


def test_wall_clock_recorder_restart_loses_no_sample(tmp_path: Path) -> None:
    sc = wall_kill_at(tmp_path, 3.0, (1.0, "kill", "recorder"), (1.5, "restart", "recorder"))
    out = tmp_path / "run"
    pids: set[int] = set()
    with CpuSteal():
        m = swarm_up(
            sc, out, SwarmOptions(clock="wall", figures=False), on_status=_pids_of("recorder", pids)
        )
    d = m.to_dict()
    assert len(pids) == 2, pids
    assert d["lost_samples"]["samples"] == 0, d["lost_samples"]
    tr = np.load(out / "trace.npz")
    assert not np.isnan(tr["x"]).any()
    ref = run_scenario(sc)  # what is NaN in simulate (before the fixed time) may be here too
    for i in range(1, 5):
        got = ~np.isnan(tr["xhat"][i - 1]).any(axis=1)
        assert np.all(got | np.isnan(ref.xhat[i - 1]).any(axis=1)), i
    kill, back = d["faults"]
    # The launcher's own session saw the recorder's token go, and come back.
    assert 1.0 <= kill["signalled_at"] < back["signalled_at"]
    assert kill["detected_at"] is not None and kill["detected_at"] >= kill["signalled_at"]
    assert back["detected_at"] is not None and back["detected_at"] > back["signalled_at"]


def test_router_loss_is_reported_and_the_run_completes_when_it_returns(tmp_path: Path) -> None:
    sc = wall_kill_at(tmp_path, 4.0, (1.0, "kill", "router"), (1.5, "restart", "router"))
    out = tmp_path / "run"
    opts = SwarmOptions(clock="wall", router=True, figures=False)
    m = swarm_up(sc, out, opts).to_dict()
    kill, back = m["faults"]
    assert kill["detected_at"] is not None and kill["detected_at"] >= kill["signalled_at"]
    assert back["detected_at"] is not None and back["detected_at"] > back["signalled_at"]
    # Every process says when it lost the router and when it had it back (clients reconnect).
    lost = m["router_lost"]
    assert set(lost) == {"plant", *(f"agent {i}" for i in range(1, 5))}, lost
    for who, spans in lost.items():
        (gone, again) = spans[-1]
        assert again is not None and again > gone, (who, spans)
    # A router loss is not an agent's: no view changed, nobody re-planned.
    for a in m["agents"]:
        assert not a.get("views"), a
        gone, again = lost[f"agent {a['id']}"][-1]
        # No output came in the gap: every sample of it was stepped after its deadline.
        gap = min(again, sc.duration) - gone  # (the router may come back after the last sample)
        assert a["deadline_misses"] >= 0.9 * gap / sc.dt, (a["id"], gone, again)
    assert all(type(n) is int and n > 0 for n in m["undelivered_bundles"].values())
    # The estimates stepped in the gap reached the recorder once it was reachable again.
    assert m["lost_samples"]["samples"] == 0, m["lost_samples"]
    tr = np.load(out / "trace.npz")
    assert not np.isnan(tr["x"]).any()


def test_a_router_fault_needs_a_router_and_the_wall_clock(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.0, "kill", "router"))
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "fault[1].target: expected a router to fault: run with --router" in r.stderr
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"), "--router")
    assert r.returncode == 2 and "fault[1].target: expected --clock wall" in r.stderr


def test_an_unscheduled_plant_death_ends_the_run_naming_it(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 3.0)
    killed: list[int] = []

    def kill_plant(sw: Any) -> None:  # from outside the schedule, mid-run
        p = next(p for p in sw.procs if p.name == "plant")
        if not killed and float(sw.status.get("t", 0.0)) > 0.5 and p.popen is not None:
            os.kill(p.popen.pid, 9)
            killed.append(p.popen.pid)

    with pytest.raises(RunError) as e:
        swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False), on_status=kill_plant)
    msg = str(e.value)
    assert killed and msg.startswith(f"plant (pid {killed[0]}) was killed by SIGKILL"), msg
    assert "\n" not in msg and "its last output: " in msg


# --- the pieces: held batches, the journal, streamed percentiles --------------------------


def test_the_recorder_does_not_wait_for_an_agent_lost_before_its_report(tmp_path: Path) -> None:
    """Wall clock: a token gone before the agent's final counters is a lost process (agents
    leave only after the recorder's stop); one gone after them is a normal exit."""
    col = Collector(short_file(tmp_path, "paper", 2.0))
    assert not col.token(2, False, 0.0)  # virtual time: every agent hands over everything
    col.wall = True
    assert col.needed.tolist() == [1, 2, 3, 4]
    assert col.token(2, False, 1.0) and not col.token(2, False, 1.1)
    assert col.needed.tolist() == [1, 3, 4] and col.gone == {2: 1.0}
    assert col.token(2, True, 1.5) and col.needed.tolist() == [1, 2, 3, 4]
    rec, rows = asdict(AgentRecord(3)), arr(np.zeros((0, 5)))
    col.on("stats", "k", pack("stats", role="agent", id=3, stats=rec, edges_in={}, netem=rows))
    assert col.reports.tolist() == [0, 0, 1, 0]
    assert not col.token(3, False, 2.0) and col.needed.tolist() == [1, 2, 3, 4]
    assert not col.token(9, False, 2.0)  # not an agent of this run


def test_an_incomplete_recording_says_what_it_waits_for(tmp_path: Path) -> None:
    # What recorder.log says every so often of a run that does not complete (and the
    # launcher's "no progress" error repeats), from the recorder's own masks.
    sc = short_file(tmp_path, "paper", 2.0)
    col = Collector(sc)
    assert sc.K == 2001
    col.on("truth", "k", pack("truth", k0=0, x=arr(np.zeros((1000, sc.n))), n=sc.n))
    none = arr(np.zeros((0, 5)))
    for i, (k0, k1) in ((1, (0, 500)), (2, (0, 2001)), (3, (0, 1990)), (4, (10, 2001))):
        x = arr(np.zeros((k1 - k0, sc.n)))
        col.on("est", "k", pack("est", i=i, k0=k0, x=x, n=sc.n, life=0.0, netem=none))
    rec = asdict(AgentRecord(2))
    col.on("stats", "k", pack("stats", role="agent", id=2, stats=rec, edges_in={}, netem=none))
    assert col.waiting() == (
        "true states samples 1000..2000; agent 1's estimates samples 500..2000; "
        "agent 3's estimates samples 1990..2000; agent 4's estimates samples 0..9; "
        "the final counters of agents [1, 3, 4]; the plant's final counters"
    )
    col.wall = True
    assert col.token(3, False, 1.0)  # lost before its report: no longer waited for
    assert "agent 3" not in col.waiting() and "agents [1, 4];" in col.waiting()
    logs = tmp_path / "run" / "logs"
    assert _waiting(tmp_path / "run") == ""  # no log yet
    logs.mkdir(parents=True)
    (logs / "recorder.log").write_text(
        f"t [recorder] still waiting for a\nt [recorder] still waiting for {col.waiting()}\n"
    )
    assert _waiting(tmp_path / "run") == f"; the recorder still waits for {col.waiting()}"


def test_held_batches_are_bounded_and_say_what_they_gave_up() -> None:
    h = Held(250)
    for k0 in range(0, 500, 100):  # five batches of 100 samples, none acknowledged yet
        h.add(k0, 100, f"b{k0}".encode())
        if k0 == 100:
            h.ack(0)  # journaled: no longer held
    # 250 samples at most: the oldest unacknowledged ones go, as one merged range.
    assert h.pending() == [b"b300", b"b400"] and h.samples == 200
    assert h.given_up == [[100, 300]]
    h.ack(300)
    h.ack(12345)  # an unknown batch: nothing happens
    assert h.pending() == [b"b400"] and h.samples == 100
    add_range(h.given_up, 300, 310)
    add_range(h.given_up, 0, 50)
    assert h.given_up == [[0, 50], [100, 310]]
    assert ranges_of(np.array([1, 1, 0, 1, 0, 0, 1], dtype=bool)) == [[0, 2], [3, 4], [6, 7]]


def test_an_unacknowledged_batch_is_sent_again_with_a_doubling_wait() -> None:
    # A resend on the recorder's token can be lost (through a router, the recorder's
    # subscription may not be back yet): the node sends it again unasked, ever more rarely.
    h = Held(1000)
    h.add(0, 100, b"b0", now=0.0)
    h.add(100, 100, b"b100", now=1.0)
    assert h.overdue(RESEND_AFTER - 0.1) == []
    assert h.overdue(RESEND_AFTER) == [b"b0"]
    assert h.overdue(RESEND_AFTER + 1.0) == [b"b100"]
    h.ack(100)
    # Then after twice the wait, and twice that: b0 at 2 + 4 = 6, then at 6 + 8 = 14.
    sent = [t for t in range(0, 40) if h.overdue(float(t))]
    assert sent == [6, 14, 30]  # the wait doubles: 4, 8, 16 (RESEND_MAX)
    h.ack(0)
    assert h.overdue(1e9) == [] and h.pending() == []


def test_the_journal_replays_whole_records_of_its_own_run(tmp_path: Path) -> None:
    p = tmp_path / "j"
    j = Journal(p, "run1")
    j.append("est", "k/1", b"\x00\x01")
    j.append("truth", "k/t", b"xyz")
    j.close()
    with p.open("ab") as fh:  # a record cut short by a SIGKILL
        fh.write(b"\x40\x00\x00\x00abc")
    j = Journal(p, "run1")
    assert j.replayed == [("est", "k/1", b"\x00\x01"), ("truth", "k/t", b"xyz")]
    j.append("stats", "k/s", b"")
    j.close()
    j = Journal(p, "run1")
    assert j.replayed[-1] == ("stats", "k/s", b"")  # the torn tail is gone
    j.close()
    j = Journal(p, "run2")
    assert j.replayed == []  # another run's journal is discarded
    j.close()


@pytest.mark.parametrize("scale", [0.003, 0.05, 3.0, 50.0])
def test_streamed_percentiles_are_within_half_a_bin(scale: float) -> None:
    lags = np.random.default_rng(1).exponential(scale, 5000)
    h = Histogram()
    h.add(list(lags[:1234]))
    h.add(list(lags[1234:]))
    for q in (50, 99):
        exact = float(np.percentile(lags, q, method="inverted_cdf"))  # nearest rank
        half = 5e-6 if exact < 0.1 else 5e-4 if exact < 10 else 0.05  # the bin's half width
        assert abs(h.percentile(q) - exact) <= half + 1e-9, (q, exact)
    assert h.max == lags.max() and h.n == lags.size
    assert h.latency().max == pytest.approx(lags.max() * 1e3)


def test_the_recorder_drops_a_batch_outside_the_run_and_goes_on(tmp_path: Path) -> None:
    """A batch whose samples are not the run's is a bad message, counted and dropped: sliced
    in as it came, a one-row block past the end broadcast into nothing and set the newest
    sample beyond the arrays, and the next status crashed the recorder (IndexError)."""
    sc = short_file(tmp_path, "paper", 2.0)
    col = Collector(sc)
    K, n = sc.K, sc.n
    row = arr(np.ones((1, n)))
    for k0, x, nn in [(K, row, n), (K - 1, arr(np.ones((2, n))), n), (-1, row, n), (0, row, n + 1)]:
        with pytest.raises(ProtocolError):
            col.on("est", "k", pack("est", i=2, k0=k0, x=x, n=nn, life=0.0))
        with pytest.raises(ProtocolError):
            col.on("truth", "k", pack("truth", k0=k0, x=x, n=nn))
    assert col.newest.tolist() == [-1] * (sc.N + 1) and not col.xhat_mask.any()
    col.status()  # nothing out of bounds
    # The last sample itself is the run's.
    col.on("est", "k", pack("est", i=2, k0=K - 1, x=row, n=n, life=0.0))
    assert col.newest[2] == K - 1 and col.status()["agents"]["2"]["k"] == K - 1


class _Put:
    """A publisher that keeps what is put."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)

    def matched(self) -> bool:
        return False


def test_outputs_held_through_a_router_loss_wait_until_their_agent_is_reachable() -> None:
    # Held outputs leave, in order, only once their agent is reachable again (``ready``: the
    # plant asks for its publisher matched and its token back), not as soon as the router is.
    up = {"router": True, "agent": False}
    losses: list[int] = []
    out = Outage(lambda: up["router"], 100, lambda pub: up["agent"], lambda: losses.append(1))
    pub = _Put()
    assert out.offer(0, 0.0, [(pub, b"0")]) == [(pub, b"0")]  # no loss: straight through
    out.suspect, up["router"] = True, False  # a token went, and the router is gone
    assert out.offer(1, 0.001, [(pub, b"1")]) == [] and losses == [1]
    up["router"] = True
    assert out.offer(2, 0.002, [(pub, b"2")]) == []  # back, but the agent not reachable yet
    up["agent"] = True
    sent = out.offer(3, 0.003, [(pub, b"3")])
    assert [m for _, m in sent] == [b"0", b"1", b"2", b"3"]  # 0 again: it may have been lost
    assert out.offer(4, 0.004, [(pub, b"4")]) == [(pub, b"4")] and losses == [1]
    # A token's loss told before the session drops the router from its peers: still asked
    # on the next ticks (before: once, and the loss went unseen, its outputs into the void).
    out.suspect = True
    assert out.offer(5, 0.005, [(pub, b"5")]) == [(pub, b"5")]  # the router still listed
    up["router"] = False
    assert out.offer(6, 0.006, [(pub, b"6")]) == [] and losses == [1, 1]


def test_outputs_resuming_after_a_gap_label_each_batch_and_give_up_the_gap(
    tmp_path: Path,
) -> None:
    """Wall clock, agent 1's loop: its outputs stop after sample 149 and resume at 400 (a
    freeze, or a router's return whose held outputs were lost on the way). The estimates it
    had not sent go in a batch of their own (before: the rows after the gap were appended to
    them, labelled as the samples that followed 149), and the samples it never estimated are
    given up, so the recorder does not wait for them (before: it waited to the end)."""
    from fdo.net.nodes.agent import EST_BATCH, Publishers, _Loop, driver_of
    from fdo.net.protocol import unarr, unpack

    sc = short_file(tmp_path, "paper", 1.5)
    method = method_for(sc, design(sc), "kernel")
    drv, views = driver_of(sc, method, 1, Clock.wall())
    est = _Put()
    pubs = {j: _Put() for j in (3, 4)}
    outs = Publishers(pubs, est, _Put(), _Put())  # type: ignore[arg-type]
    loop = _Loop(1, drv, outs, 0.0, outputs=sc.C[0].shape[0], views=views)
    t0 = 1000.0
    for k in [*range(150), *range(400, 520)]:
        loop.handle("y", "y/1", pack("y", k=k, y=arr(np.full(2, float(k))), t0=t0))
        loop.tick(t0 + k * sc.dt + 5e-4)
    batches = [unpack(b, "est") for b in est.sent]
    spans = [(int(d["k0"]), unarr(d["x"], (-1, sc.n)).shape[0]) for d in batches]
    # A batch ends at the agent's own phase (every EST_BATCH samples) or before the gap.
    ends = [k for k in range(520) if (k + loop.est_phase) % EST_BATCH == EST_BATCH - 1]

    def cut(a: int, last: list[int]) -> list[tuple[int, int]]:  # batches from a, ending at last
        out = []
        for k in last:
            out.append((a, k + 1 - a))
            a = k + 1
        return out

    want = cut(0, [k for k in ends if k < 149] + [149])
    want += cut(400, [k for k in ends if 400 <= k < 519])
    assert spans == want and len(want) >= 4
    assert batches[-1]["given_up"] == [[150, 400]]
    col = Collector(sc)
    for b in est.sent:
        col.on("est", "est/1", b)
    sent_to = spans[-1][0] + spans[-1][1]
    assert f"agent 1's estimates samples {sent_to}..1500; agent 2's" in col.waiting()


def test_a_process_born_into_a_new_view_takes_its_plan(tmp_path: Path) -> None:
    """Wall clock: agent 1's new process hears of agent 2's loss (its view from sample 625)
    before its first output, which comes at sample 1043: its fresh core must follow the plan
    of that view from when it is exact. Before, it kept the offline plan, whose member
    agent 2 never sent again: agent 1 had no estimate to the end of the run (CI, 2026-12-17)."""
    from fdo.net.nodes.agent import driver_of

    sc = short_file(tmp_path, "paper", 3.0)
    method = method_for(sc, design(sc), "kernel")
    drv, views = driver_of(sc, method, 1, Clock.wall())
    assert views is not None and isinstance(drv, EpochDriver)
    ep = views.change(2, False, 0.6)  # told before any output of this process
    assert ep is not None and ep.vp.alive == frozenset({1, 3, 4})
    exact = drv.reborn(1043)  # its outputs begin (net/nodes/agent.py rejoin)
    drv.on_y(1043, np.zeros(sc.C[0].shape[0]))
    core = drv.core
    assert exact == 1043 + sc.spec().k_delta
    # The re-plan of that view, from the first sample the fresh filters are exact at.
    assert core.replanning == max(ep.start, exact)
    assert core._pending[0].members == list(ep.vp.plan.agent(1).cn)
    assert 2 not in core._pending[0].members and 2 in core.members  # offline plan until then
