"""Faults in ``fdo simulate``: kill, restart and noise with a schedule, in process.

Expected values are derived from the system itself (ranks of observability matrices, route
delays as sums of the per-edge constants), not from the planner under test.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario
from fdo.engine.clock import Clock
from fdo.engine.fault_record import FaultEvent, fault_events
from fdo.engine.inprocess import run_scenario
from fdo.engine.membership import schedule_for
from fdo.engine.record import AgentRecord, RunRecord
from fdo.study.metrics import error_norms, evaluate
from fdo.topology import obsv
from tests.helpers import (
    PAPER_DELAY,
    kill_at,
    rank,
    run_fdo,
    short_file,
    threshold,
)

# --- fdo simulate with a schedule -------------------------------------------------------


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunRecord]:
    sc = kill_at(tmp_path_factory.mktemp("kill"), 3.0, (1.5, "kill", "agent 2"))
    return sc, run_scenario(sc)


def test_kill_survivors_stay_exact_and_replan(killed: tuple[Scenario, RunRecord]) -> None:
    sc, run = killed
    e = error_norms(run.xhat, run.x)
    thr = threshold(run)
    k_fix, k_kill = sc.system.k_delta + sc.system.D, round(1.5 / sc.system.dt)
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
    assert sw[3] == [[k_kill, k_kill + round(2 * PAPER_DELAY / sc.system.dt)]]
    assert sw[1] == [[k_kill, k_kill + round(PAPER_DELAY / sc.system.dt)]]  # 4 -> 1, one hop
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
        AgentRecord(
            id=i, views=[(3, False, k3 * sc.system.dt, k3), (4, False, k4 * sc.system.dt, k4)]
        )
        for i in (1, 2)
    ]
    (ev,) = fault_events(sc, sched, agents, Clock.wall())
    assert (ev.action, ev.target, ev.at, ev.k_view) == ("died", "agent 3", k3 * sc.system.dt, k3)


def test_kill_with_noise_stays_bounded(tmp_path: Path) -> None:
    extra = {
        "noise": {"output": {"kind": "uniform", "bound": 0.01}},
        "fault": [{"at": 1.5, "action": "kill", "target": "agent 2"}],
    }
    sc = short_file(tmp_path, "paper", 2.2, extra)
    run = run_scenario(sc)
    e = error_norms(run.xhat, run.x)
    k_fix, k_kill = sc.system.k_delta + sc.system.D, round(1.5 / sc.system.dt)
    for i in (1, 3, 4):
        before = float(e[i - 1, k_fix:k_kill].max())
        after = float(e[i - 1, k_kill:].max())
        assert np.isfinite(after) and after < 20 * before, (i, before, after)


def test_kill_agent_1_publishes_the_observable_part(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.5, (1.5, "kill", "agent 1"))
    run = run_scenario(sc)
    k = round(1.5 / sc.system.dt) + 10
    O4 = obsv(sc.system.A, sc.system.C[3])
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
    k_fix = sc.system.k_delta + sc.system.D
    k_back = round(1.6 / sc.system.dt) + sc.system.k_delta  # fresh filters are exact t_delta later
    for i in (1, 3, 4):
        assert np.all(e[i - 1, k_fix:] < thr), i
    # Agent 2's newest member rows cross one 0.27 s hop (3 -> 2; 1 -> 3 -> 2 is two).
    assert np.all(np.isnan(run.xhat[1, round(1.3 / sc.system.dt) : k_back]))
    m = evaluate(sc, run, kalman=False).to_dict()
    kill, back = m["faults"]
    assert kill["recovered_at"] == 1.3 and kill["survivors"] == [1, 3, 4]
    assert back["action"] == "restart" and back["survivors"] == [1, 2, 3, 4]
    assert back["recovered_at"] is not None
    assert 2.6 <= back["recovered_at"] <= 2.6 + 2 * PAPER_DELAY + 1e-9
    assert np.all(e[1, round(back["recovered_at"] / sc.system.dt) :] < thr)
    sw = {a["id"]: a.get("switched") for a in m["agents"]}
    for i in (1, 3, 4):  # each survivor went to the reduced plan and back to the original
        assert [s for s, _ in sw[i]] == [round(1.3 / sc.system.dt), k_back], sw[i]


def test_simulate_cli_reports_the_fault(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    out = tmp_path / "run"
    r = run_fdo("simulate", str(sc.path), "-o", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    assert "fault: kill agent 2 at 1.5 s" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["faults"][0]["recovered_at"] == 1.5
