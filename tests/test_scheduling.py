"""``fdo swarm up --rt-priority``: real-time scheduling of every node, asked, granted or refused.

Real processes and a real Zenoh run: the policy each node got is read from the kernel while
the run goes (``os.sched_getscheduler`` of its pid), independently of what the node reports.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest

from fdo.net.launcher import Swarm, SwarmOptions, swarm_up
from fdo.net.nodes.common import RT_MAX
from fdo.study.outputs import realtime_lines
from tests.helpers import example, run_fdo, short_file, variant_file

PRIO = 9  # the plant at 10: the summary orders priorities as numbers
#: The paper example at 200 Hz for 2 s: the run itself is not what is tested, so it is cheap.
FAST = {"plant": {"dt": 0.005}}


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--clock", "wall", "--rt-priority", str(RT_MAX + 1)], f"priority 0-{RT_MAX}"),
        (["--clock", "wall", "--rt-priority", "-1"], f"priority 0-{RT_MAX}"),
        (["--rt-priority", "5"], "is for --clock wall"),  # virtual time, the default
    ],
)
def test_a_priority_outside_its_range_or_in_virtual_time_is_one_line_and_exit_2(
    tmp_path: Path, args: list[str], why: str
) -> None:
    r = run_fdo("swarm", "up", str(example("paper")), "-o", str(tmp_path / "run"), *args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("fdo: error: --rt-priority: ") and why in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()  # refused before anything started


def _lines(text: str) -> dict[str, str]:
    return {
        m.group(1): m.group(0)
        for m in re.finditer(r"^(real time|scheduling|note|hint):.*$", text, re.M)
    }


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (or CAP_SYS_NICE)")
def test_every_node_runs_at_sched_fifo_when_asked(tmp_path: Path) -> None:
    sc = short_file(tmp_path, "paper", 2.0, FAST)
    seen: dict[str, set[tuple[int, int]]] = {}

    def look(sw: Swarm) -> None:  # the kernel's view of each node, while it runs
        for p in sw.procs:
            if p.popen is None or p.popen.poll() is not None:
                continue
            name = p.role if p.role != "agent" else f"agent {p.id}"
            try:
                pol = os.sched_getscheduler(p.popen.pid)
                prio = os.sched_getparam(p.popen.pid).sched_priority
            except OSError:  # it just exited
                continue
            seen.setdefault(name, set()).add((pol, prio))

    opts = SwarmOptions(clock="wall", figures=False, rt_priority=PRIO)
    m = swarm_up(sc, tmp_path / "run", opts, look)
    fifo, plant = {(os.SCHED_FIFO, PRIO)}, {(os.SCHED_FIFO, PRIO + 1)}
    # The plant one above the agents (its tick is the clock), the recorder at theirs while it
    # collects: it drops back to ordinary scheduling to write the run (figures are long work).
    rec = seen.pop("recorder")
    assert seen == {**{f"agent {i}": fifo for i in range(1, sc.system.N + 1)}, "plant": plant}
    assert fifo <= rec <= fifo | {(os.SCHED_OTHER, 0)}
    # ... and each says so in metrics.json, as the kernel had it.
    for a in m.agents:
        assert a.record.process is not None
        assert (a.record.process.scheduling, a.record.process.refused) == (f"fifo:{PRIO}", None)
    assert m.extra["plant"]["process"]["scheduling"] == f"fifo:{PRIO + 1}"
    assert m.extra["recorder"]["process"]["scheduling"] == f"fifo:{PRIO}"
    agents = ", ".join(f"agent {i}" for i in range(1, sc.system.N + 1))
    lines = realtime_lines(m)
    assert f"scheduling: SCHED_FIFO {PRIO} ({agents}, recorder); {PRIO + 1} (plant)" in lines
    assert not any(line.startswith("note:") for line in lines)
    # Without the option, ordinary scheduling (and nothing claims otherwise).
    m0 = swarm_up(sc, tmp_path / "run0", SwarmOptions(clock="wall", figures=False))
    assert {a.record.process.scheduling for a in m0.agents if a.record.process} == {"other"}
    assert m0.extra["plant"]["process"]["scheduling"] == "other"
    # The summary points to the option when more than 1 % of the steps were late.
    late = max(a.record.deadline_misses for a in m0.agents) > 0.01 * m0.samples
    lines0 = realtime_lines(m0)
    assert any(line.startswith("hint: --rt-priority") for line in lines0) == late
    assert not any(line.startswith(("scheduling:", "note:")) for line in lines0)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux's setpriv")
def test_a_refused_priority_is_a_note_and_the_run_goes_on(tmp_path: Path) -> None:
    """Without CAP_SYS_NICE (dropped by setpriv, as an ordinary user has none) every node is
    refused: the run completes as usual and the summary names the refusal and its reason."""
    path = variant_file(tmp_path, "paper", 2.0, FAST)
    out = tmp_path / "run"
    drop = [
        shutil.which("setpriv") or "setpriv",
        "--inh-caps=-sys_nice",
        "--bounding-set=-sys_nice",
    ]
    r = run_fdo(
        "swarm", "up", str(path), "-o", str(out), "--clock", "wall",
        "--rt-priority", str(PRIO), "--no-figures", wrap=drop,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    names = [f"agent {a['id']}" for a in m["agents"]] + ["plant", "recorder"]
    procs = [a["process"] for a in m["agents"]] + [m["plant"]["process"], m["recorder"]["process"]]
    why = f"SCHED_FIFO {PRIO}: Operation not permitted"
    assert all(p["scheduling"] == "other" and p["refused"] == why for p in procs)
    lines = _lines(r.stdout)
    assert lines["note"] == (
        f"note: real-time scheduling refused for {', '.join(names)} ({why}): "
        "they ran with ordinary scheduling"
    )
    assert "scheduling" not in lines and "hint" not in lines  # asked for, and refused
    # The timing line is the metrics' own numbers.
    misses = [a["deadline_misses"] for a in m["agents"]]
    late = sum(a["late_messages"] for a in m["agents"])
    assert lines["real time"].startswith(
        f"real time: deadline misses (steps later than 2 ms) {min(misses)}-{max(misses)} per "
        f"agent of {m['samples']} samples"
    )
    assert lines["real time"].endswith(f", {late} late messages")
    p99 = max(a["latency_ms"]["p99"] for a in m["agents"])
    assert f"p99 {p99:.3g} ms (the worst agent's)" in lines["real time"]
    # A step needs its sample's output: no step is earlier than that output's arrival, so no
    # percentile of the step latency is below the same percentile of the arrival lag.
    for a in m["agents"]:
        came, lat = a["arrival_ms"], a["latency_ms"]
        assert 0 < came["p50"] <= lat["p50"] and came["p99"] <= lat["p99"], (came, lat)
    c50, c99 = (max(a["arrival_ms"][q] for a in m["agents"]) for q in ("p50", "p99"))
    assert f"of which the outputs' arrival p50 {c50:.3g} ms, p99 {c99:.3g} ms" in lines["real time"]
