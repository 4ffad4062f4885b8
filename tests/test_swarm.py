"""The networked swarm: real OS processes, real Zenoh sessions, real TCP links.

Virtual time must reproduce ``fdo simulate`` bit for bit; wall time must be exact after
t_delta + tau_bar with no late message; losses must degrade, not stop; a dead process or a
Ctrl-C must stop everything within seconds, with no orphan left.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from fdo.config.design import design
from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.errors import RunError
from fdo.net.launcher import SwarmOptions, swarm_up
from fdo.net.lookahead import WALL_MARGIN, lookahead, wall_cap
from tests.helpers import STEAL_XFAIL, CpuSteal, edge, interruptible, short_file

pytestmark = pytest.mark.slow


def _short(tmp: Path, name: str, duration: float, extra: dict[str, Any] | None = None) -> Scenario:
    return short_file(tmp, name, duration, extra)


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64)


@pytest.mark.parametrize("name", ["paper", "ring-multihop"])
def test_virtual_swarm_is_bit_identical_to_simulate(tmp_path: Path, name: str) -> None:
    sc = _short(tmp_path, name, 2.0)
    out = tmp_path / "run"
    seen: set[tuple[str, int]] = set()
    m = swarm_up(
        sc, out, SwarmOptions(figures=False), on_status=lambda sw: seen.update(sw.up)
    ).to_dict()
    # The launcher saw every node's liveliness token.
    assert seen == {("agent", i) for i in range(1, sc.system.N + 1)} | {
        ("plant", 0),
        ("recorder", 0),
    }
    ref = run_scenario(sc, "kernel")
    tr = np.load(out / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))
    assert np.array_equal(tr["x"], ref.x)
    # N + 2 distinct processes, all really started, each listening on plain TCP (no --secure).
    procs = m["processes"]
    assert m["secure"] is False
    assert all(p["endpoints"][0].startswith("tcp/127.0.0.1:") for p in procs)
    assert sorted(p["role"] for p in procs) == ["agent"] * sc.system.N + ["plant", "recorder"]
    assert len({p["pid"] for p in procs}) == sc.system.N + 2
    # Per-edge traffic is the same as the in-process engine's, message for message.
    sim = {(s, d): c for (s, d), c in ref.edges.items()}
    for e in m["edges"]:
        c = sim[(e["src"], e["dst"])]
        assert (e["messages"], e["floats"], e["payload_bytes"]) == (
            c.messages,
            c.floats,
            c.payload_bytes,
        )
        assert e["wire_bytes"] > 0
        if e["messages"]:
            assert e["wire_bytes"] > e["payload_bytes"]  # framing on top of the payload
    # The Zenoh links between agents are exactly the graph's edges (in either direction).
    undirected = sorted(
        {
            tuple(sorted((i + 1, j + 1)))
            for i, j in zip(*np.nonzero(sc.system.adjacency), strict=True)
        }
    )
    assert [tuple(p) for p in m["agent_links"]] == undirected
    # One bundle per edge per sample at most, counted from what the receivers got over Zenoh.
    assert all(e["messages"] <= sc.K for e in m["edges"])
    if name == "ring-multihop":
        assert sum(a["relayed"] for a in m["agents"]) > 0
        # Agents 4, 1 and 2 all need rows of agent 3, behind the shared edge 3 -> 4: it
        # carried the union of those rows once per sample, not one stream per destination.
        need = [set(f.rows) for f in design(sc).flows if f.origin == 3]
        union, each = len(set().union(*need)), sum(len(r) for r in need)
        e34 = next(e for e in m["edges"] if (e["src"], e["dst"]) == (3, 4))
        assert union < each and e34["floats"] == union * (sc.K - sc.system.k_delta)


def test_wall_clock_run_is_exact_with_no_late_message(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 3.0)
    with CpuSteal() as steal:
        m = swarm_up(sc, tmp_path / "run", SwarmOptions(clock="wall", figures=False)).to_dict()
    assert m["clock"] == "wall"
    # What the design guarantees whatever the host does: exact after the fixed time (a late
    # block only makes an estimate a prediction, exact without noise).
    for a in m["agents"]:
        assert a["max_error_after_fixed_time"] <= 1e-6
        assert a["latency_ms"]["p50"] > 0 and "deadline_misses" in a
    print("\nwall clock:", [(a["id"], a["deadline_misses"], a["latency_ms"]) for a in m["agents"]])
    late = [a["late_messages"] for a in m["agents"]]
    missing = [a["missing_after_fixed_time"] for a in m["agents"]]
    # A block is late only if its sender fell behind real time by more than the link's slack:
    # a link holds a bundle H samples and it is due D samples after it was made
    # (net/lookahead.py), so lateness needs a lag of (D - H) dt less the transit. Below that
    # lag a late message, or a sample without an estimate, is fdo's fault; above it the host
    # did not give the run real time (seen on a loaded host: 826 late messages).
    slack = min(
        (D - (wall_cap(D, sc.system.dt) if D > 1 else 0)) * sc.system.dt
        for i, j in zip(*np.nonzero(sc.system.adjacency), strict=True)
        if (D := lookahead(sc.netem, int(i) + 1, int(j) + 1, sc.system.dt)) > 0
    )
    assert slack == pytest.approx(0.135)  # the paper's 0.27 s: half of it to spare
    behind = max(a["latency_ms"]["max"] for a in m["agents"]) / 1e3
    # Behind that far, the late messages are excused only when the host measurably stole the
    # run's CPU (tests/helpers.py, CpuSteal): a slowdown nobody stole is fdo's.
    if behind > slack - WALL_MARGIN and steal.share is not None and steal.share > STEAL_XFAIL:
        pytest.xfail(
            f"an agent fell {behind * 1e3:.0f} ms behind real time, past the links' slack "
            f"({slack * 1e3:.0f} ms), while the host stole {steal.share:.0%} of the CPU; late "
            f"messages {late}, missing {missing}"
        )
    assert late == [0] * sc.system.N
    assert missing == [0] * sc.system.N


def test_lossy_edges_degrade_but_never_stop(tmp_path: Path) -> None:
    extra = {"network": {"edge": [edge(2, 1, loss=0.2), edge(3, 2, loss=0.05)]}}
    sc = _short(tmp_path, "paper", 2.0, extra)
    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False)).to_dict()
    edges = {(e["src"], e["dst"]): e for e in m["edges"]}
    assert edges[(2, 1)]["lost"] > 0.1 * edges[(2, 1)]["messages"]
    assert edges[(3, 2)]["lost"] > 0
    a1 = m["agents"][0]
    assert a1["stale_estimates"] > 0  # it predicted forward from an older complete set
    # The plant is noise-free, so the prediction from an older exact set is still exact.
    assert a1["max_error_after_fixed_time"] <= 1e-6
    ref = run_scenario(sc, "kernel")
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))


def test_router_mode_runs_through_one_router(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 1.5)
    m = swarm_up(sc, tmp_path / "run", SwarmOptions(router=True, figures=False)).to_dict()
    roles = sorted(p["role"] for p in m["processes"])
    assert roles == ["agent"] * 4 + ["plant", "recorder", "router"]
    ref = run_scenario(sc, "kernel")
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))
    # Links do not separate edges here: per-edge wire bytes are estimated, and the estimate is
    # checked against each agent's measured socket to the router (the remainder is session
    # traffic no edge owns, so the estimate is below the measurement, but not far below).
    assert m["wire"].startswith("estimated")
    for a in m["wire_check"]["agents"].values():
        assert a["measured"] > 0
        assert -0.5 < a["relative_error"] < 0.05, a
    for e in m["edges"]:
        if e["messages"]:
            assert e["wire_bytes"] > e["payload_bytes"]


def _fdo_swarm(tmp: Path, scenario: Path) -> subprocess.Popen[str]:
    exe = Path(sys.executable).parent / "fdo"
    return subprocess.Popen(
        [str(exe), "swarm", "up", str(scenario), "--out", str(tmp / "run"), "--no-live"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=interruptible,
    )


def _wait_for_agents(
    proc: subprocess.Popen[str], n: int, timeout: float = 60
) -> list[psutil.Process]:
    t_end = time.time() + timeout
    while time.time() < t_end:
        kids = [
            c for c in psutil.Process(proc.pid).children(recursive=True) if "agent" in c.cmdline()
        ]
        if len(kids) == n:
            return kids
        time.sleep(0.1)
    raise AssertionError("agents did not start")


def _up(tmp: Path, agent: int, timeout: float = 60) -> None:
    log = tmp / "run" / "logs" / f"agent-{agent}.log"
    t_end = time.time() + timeout
    while time.time() < t_end:
        if log.exists() and "up:" in log.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"agent {agent} never came up")


def test_killing_an_agent_stops_the_swarm_cleanly(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 30.0)
    proc = _fdo_swarm(tmp_path, sc.path)
    try:
        kids = _wait_for_agents(proc, 4)
        all_kids = psutil.Process(proc.pid).children(recursive=True)
        _up(tmp_path, 2)
        victim = next(k for k in kids if k.cmdline()[k.cmdline().index("--id") + 1] == "2")
        t_kill = time.time()
        victim.kill()
        _, err = proc.communicate(timeout=15)
        elapsed = time.time() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert f"agent 2 (pid {victim.pid}) was killed by SIGKILL" in err
    assert err.strip().count("\n") == 0, err  # one clear line
    assert elapsed < 5.0
    time.sleep(0.2)
    assert not [k for k in all_kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]


def test_ctrl_c_stops_everything_within_five_seconds(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 30.0)
    proc = _fdo_swarm(tmp_path, sc.path)
    try:
        _wait_for_agents(proc, 4)
        all_kids = psutil.Process(proc.pid).children(recursive=True)
        _up(tmp_path, 1)
        t0 = time.time()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
        elapsed = time.time() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert elapsed < 5.0
    time.sleep(0.2)
    assert not [k for k in all_kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]


def test_swarm_cli_reports_where_the_outputs_are(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 1.5)
    exe = Path(sys.executable).parent / "fdo"
    r = subprocess.run(
        [str(exe), "swarm", "up", str(sc.path), "--out", str(tmp_path / "r"), "--no-figures"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr
    assert f"outputs in {tmp_path / 'r'}" in r.stdout.replace("\n", "")
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["engine"] == "swarm" and len(m["processes"]) == 6


def test_a_dead_process_is_a_run_error(tmp_path: Path) -> None:
    # Nodes that cannot start at all (here: not even an interpreter) are named with their code.
    sc = _short(tmp_path, "paper", 1.5)
    opts = SwarmOptions(figures=False, python="/bin/false")
    with pytest.raises(RunError, match=r"(agent \d|plant|recorder) \(pid \d+\) exited with code 1"):
        swarm_up(sc, tmp_path / "run", opts)


def test_bad_messages_are_counted_and_dropped(tmp_path: Path) -> None:
    import msgpack

    from fdo.agent.core import KIND_Z
    from fdo.engine.wire import Block, Bundle, encode

    sc = _short(tmp_path, "paper", 2.0)
    injected = {"done": False}

    def inject(sw) -> None:
        # Through the launcher's own session, connected to every process: junk on agent 1's
        # output key and on its in-edge from agent 2, as soon as agent 1 is up (it subscribes
        # before it declares its token, and its final counters come seconds later).
        if injected["done"] or sw.tr is None or ("agent", 1) not in sw.up:
            return
        y = sw.tr.publisher(sw.keys.y(1))
        link = sw.tr.publisher(sw.keys.link(2, 1))
        y.put(b"\x00not msgpack")
        link.put(msgpack.packb({"v": 99}))
        link.put(b"\xc1")
        # Well formed, but rows whose tree does not cross 2 -> 1 (agent 3's rows).
        link.put(encode(Bundle(5, 0, (Block(KIND_Z, 3, 5, (0,), np.zeros(1)),))))
        injected["done"] = True

    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False), on_status=inject).to_dict()
    assert injected["done"], "the run was over before the junk could be sent"
    a1 = m["agents"][0]
    assert a1["bad_messages"] == 4
    assert all(a["bad_messages"] == 0 for a in m["agents"][1:])
    ref = run_scenario(sc, "kernel")
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))


def test_a_stuck_run_ends_with_one_line_instead_of_a_time_limit(tmp_path: Path) -> None:
    """No run timeout: a frozen plant stops all progress, and the run ends ``stall`` s
    later naming how far it got (a long but moving run is never cut off)."""
    sc = _short(tmp_path, "paper", 30.0)
    frozen: dict[str, float] = {}

    def freeze(sw: Any) -> None:
        plant = next(p for p in sw.procs if p.role == "plant")
        if not frozen and sw.status.get("t", 0.0) > 0.5 and plant.popen is not None:
            os.kill(plant.popen.pid, signal.SIGSTOP)
            frozen["at"] = time.time()

    with pytest.raises(RunError, match=r"made no progress for 3 s \(plant time [0-9.]+ s of 30"):
        swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False, stall=3.0), on_status=freeze)
    assert frozen and time.time() - frozen["at"] < 3.0 + 10.0
