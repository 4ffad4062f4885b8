"""Agent faults in a swarm: real processes, real Zenoh traffic.

Virtual time: bit-identical to ``fdo simulate``. Wall clock: the losses seen from liveliness,
re-planned around and recovered from within stated times (route delays as sums of the
per-edge constants).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.engine.inprocess import run_scenario
from fdo.engine.membership import EPOCH_GUARD, EPOCH_QUANTUM
from fdo.net.launcher import SwarmOptions, swarm_up
from fdo.study.metrics import error_norms, evaluate
from tests.helpers import (
    PAPER_DELAY,
    CpuSteal,
    kill_at,
    pids_of,
    real_time_or_xfail,
    split_view_or_xfail,
    threshold,
    wall_kill_at,
)
from tests.test_netns import needs_netns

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
    m = swarm_up(sc, out, SwarmOptions(figures=False), on_status=pids_of("agent 2", pids))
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
    """The restarted process waits only for the links of its new life's plan (not for
    agent 4's subscriber, which never comes: the run would end in a TimeoutError)."""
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
    after = err[[0, 2, 3], k_back + round(2 * PAPER_DELAY / sc.system.dt) + 10 :]
    assert after.size and not np.isnan(after).any(), np.isnan(after).sum(axis=1)
    assert np.max(after) < m["convergence_threshold"], np.max(after, axis=1)


def test_wall_clock_an_agent_lost_outside_any_schedule_is_survived(tmp_path: Path) -> None:
    """No ``[[fault]]`` at all: agent 2 is killed from outside at plant time 1.2 s. The run
    goes on (the launcher does not end it); the survivors see the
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
    split_view_or_xfail(views, starts, m, steal)
    (k_view,) = starts
    # The plan without agent 2 relays agent 4's rows to agent 3 through agent 1 (two edges).
    assert f["long_routes"] == {"4 -> 1 -> 3": pytest.approx(2 * PAPER_DELAY)}
    assert f["replanned_at"] == pytest.approx(k_view * sc.system.dt + 2 * PAPER_DELAY, abs=0.05), f
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    after = err[[0, 2, 3], round(f["replanned_at"] / sc.system.dt) :]
    assert after.size and not np.isnan(after).any(), np.isnan(after).sum(axis=1)
    assert np.max(after) < m["convergence_threshold"], np.max(after, axis=1)
    # What agent 2 had not sent is lost with it, and not waited for.
    assert np.isnan(err[1, round((killed[0] + 0.3) / sc.system.dt) :]).all()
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
    split_view_or_xfail(views, starts, m, steal)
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
    k_exact = k_r + round(sc.system.t_delta / sc.system.dt)
    # Every survivor saw the loss, then the rejoin from one sample, after agent 2 is exact.
    backs = set()
    for a in m["agents"]:
        if a["id"] == 2:
            continue
        ups = [v for v in a["views"] if v[0] == 2 and v[1]]
        assert len(ups) == 1 and any(v[0] == 2 and not v[1] for v in a["views"]), a["views"]
        assert ups[0][2] == pytest.approx(
            k_exact * sc.system.dt
        )  # the announced time, not a token's
        backs.add(ups[0][3])
    (k_back,) = backs
    assert k_exact <= k_back <= k_exact + round((EPOCH_QUANTUM + EPOCH_GUARD) / sc.system.dt)
    back = m["faults"][1]
    assert back["detected_at"] == pytest.approx(k_exact * sc.system.dt)
    assert back["replanned_at"] is not None and back["replanned_at"] > k_back * sc.system.dt
    real_time_or_xfail(m, steal)
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    thr = m["convergence_threshold"]
    D = round(sc.system.tau_bar / sc.system.dt)
    # Agent 2's fresh filters and the others' rows: exact a delay bound after the rejoin.
    assert np.max(err[1, k_back + D + 10 :]) < thr, np.max(err[1, k_back + D + 10 :])
    for i in (1, 3, 4):  # the survivors never stop estimating, and stay exact throughout
        after = err[i - 1, round(sc.fixed_time / sc.system.dt) + 10 :]
        assert not np.isnan(after).any() and np.max(after) < thr, (i, np.max(after))


@pytest.mark.netns
@needs_netns
def test_netns_kill_and_restart_are_bit_identical_to_simulate(tmp_path: Path) -> None:
    """Every process in a network namespace of its own, through the router on the bridge:
    the new agent process enters the dead one's namespace and rejoins as on loopback."""
    sc = kill_at(tmp_path, 3.2, (1.3, "kill", "agent 2"), (1.5, "restart", "agent 2"))
    out = tmp_path / "run"
    pids: set[int] = set()
    m = swarm_up(
        sc, out, SwarmOptions(netns=True, figures=False), on_status=pids_of("agent 2", pids)
    ).to_dict()
    assert len(pids) == 2, pids
    ref = run_scenario(sc)
    tr = np.load(out / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    want = evaluate(sc, ref, kalman=False).to_dict()
    assert m["faults"] == json.loads(json.dumps(want["faults"]))
