"""Faults of the other processes in a swarm: the recorder's restart, the router's loss, the
plant's death (real processes, real Zenoh traffic)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.errors import RunError
from fdo.net.launcher import SwarmOptions, swarm_up
from fdo.study.metrics import error_norms, evaluate
from tests.helpers import (
    CpuSteal,
    kill_at,
    pids_of,
    real_time_or_xfail,
    run_fdo,
    wall_kill_at,
)


def test_a_killed_plant_ends_the_run_with_one_clear_line(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "plant"))
    run = run_scenario(sc)  # in process: no estimate after the plant is gone
    k = round(1.5 / sc.system.dt)
    assert np.all(np.isnan(run.xhat[:, k:])) and not np.isnan(run.xhat[:, k - 1]).any()
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"), "--no-figures")
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1] == (
        "fdo: error: the plant was killed at plant time 1.5 s as scheduled: the run ends there "
        "(no plant, no samples; nothing is written)"
    )
    assert "Traceback" not in r.stderr


# --- the other processes: recorder restart, router loss, plant death ---------------------


def _recorder_restart(tmp: Path, duration: float) -> Scenario:
    return kill_at(tmp, duration, (1.0, "kill", "recorder"), (1.5, "restart", "recorder"))


def test_virtual_recorder_restart_loses_no_sample(tmp_path: Path) -> None:
    sc = _recorder_restart(tmp_path, 3.0)
    out = tmp_path / "run"
    pids: set[int] = set()
    m = swarm_up(sc, out, SwarmOptions(figures=False), on_status=pids_of("recorder", pids))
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
    k_exact = int(line.split("outputs resume at sample ")[1].split()[0]) + sc.system.k_delta
    for a in m["agents"]:
        if a["id"] != 2:
            assert [v[:2] for v in a["views"]] == [[2, False], [2, True]], a["views"]
            assert a["views"][1][3] >= k_exact
    real_time_or_xfail(m, steal, frozen=2)
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    k_back = m["agents"][0]["views"][1][3]
    assert np.max(err[1, k_back + sc.system.D + 10 :]) < m["convergence_threshold"]
    for i in (1, 3, 4):
        after = err[i - 1, round(sc.fixed_time / sc.system.dt) + 10 :]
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


def test_secure_recorder_restart_loses_no_sample(tmp_path: Path) -> None:
    """Mutual TLS and the ACL: a restarted recorder may still acknowledge every node (it
    publishes ack/<role>/<id>, each node subscribes its own) and is sent what they hold."""
    sc = _recorder_restart(tmp_path, 3.0)
    out = tmp_path / "run"
    pids: set[int] = set()
    opts = SwarmOptions(secure=True, figures=False)
    d = swarm_up(sc, out, opts, on_status=pids_of("recorder", pids)).to_dict()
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
            sc, out, SwarmOptions(clock="wall", figures=False), on_status=pids_of("recorder", pids)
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
        assert a["deadline_misses"] >= 0.9 * gap / sc.system.dt, (a["id"], gone, again)
    assert all(type(n) is int and n > 0 for n in m["undelivered_bundles"].values())
    # The estimates stepped in the gap reached the recorder once it was reachable again.
    assert m["lost_samples"]["samples"] == 0, m["lost_samples"]
    tr = np.load(out / "trace.npz")
    assert not np.isnan(tr["x"]).any()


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
