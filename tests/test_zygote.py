"""The nodes' fork server (net/zygote.py): real forks, real exit codes, real logs.

The swarm tests (test_swarm, test_fault_swarm, test_simulate...) run every node through it; here
the contract the launcher relies on: a fork behaves as the fresh interpreter it replaces.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

from fdo.net.launcher import free_ports
from fdo.net.zygote import Zygote
from tests.helpers import example


def _env() -> dict[str, str]:
    return dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


@pytest.fixture
def zygote(tmp_path: Path) -> Iterator[Zygote]:
    z = Zygote(sys.executable, _env(), tmp_path / "zygote.log")
    z.wait_ready()
    yield z
    z.close()


def test_a_fork_exits_like_the_command(zygote: Zygote, tmp_path: Path) -> None:
    """Bad input in a fork: exit 2 and the one-line error in its own log, as ``fdo`` does."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\ndt = -1\n")
    log = tmp_path / "agent.log"
    child = zygote.spawn(["agent", str(bad), "--id", "1"], log, False, _env())
    assert child.wait(timeout=30) == 2
    lines = log.read_text().strip().splitlines()
    fresh = subprocess.run(
        [sys.executable, "-m", "fdo", "agent", str(bad), "--id", "1"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert fresh.returncode == 2
    assert lines == fresh.stderr.strip().splitlines()  # the same line, to the same place
    assert len(lines) == 1 and lines[0].startswith("fdo: error:")


def test_a_killed_fork_reports_its_signal_and_name(zygote: Zygote, tmp_path: Path) -> None:
    """SIGKILL gives returncode -9 (Popen's convention); the fork is a session leader that
    ps shows as the command it runs, and appending keeps the earlier log (a restart)."""
    log = tmp_path / "router.log"
    log.write_text("before\n")
    port = free_ports(1)[0]
    child = zygote.spawn(["router", "--listen", f"tcp/127.0.0.1:{port}"], log, True, _env())
    assert child.poll() is None
    deadline = time.time() + 30
    while "listening on" not in log.read_text() and time.time() < deadline:
        time.sleep(0.05)
    assert Path(f"/proc/{child.pid}/comm").read_text().strip() == "fdo-router"
    cmd = psutil.Process(child.pid).cmdline()  # what ps and pgrep -f show
    assert cmd == [sys.executable, "-m", "fdo", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    assert os.getsid(child.pid) == child.pid  # its own session: killpg reaches only it
    os.killpg(child.pid, signal.SIGKILL)
    assert child.wait(timeout=10) == -signal.SIGKILL
    assert child.returncode == -signal.SIGKILL
    assert log.read_text().startswith("before\n")


def test_the_zygote_holds_no_session_and_one_thread(zygote: Zygote) -> None:
    """What makes forking safe: a single thread, no Zenoh session (no TCP socket) in it."""
    pid = zygote.proc.pid
    assert len(os.listdir(f"/proc/{pid}/task")) == 1
    fds = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
    assert not [f for f in fds if f.startswith("socket:")]


def test_a_forked_swarm_equals_fresh_interpreters(tmp_path: Path) -> None:
    """The paper example's virtual-clock swarm, forked and not: the same estimates, bit for
    bit."""
    import numpy as np

    from fdo.config.scenario import load_scenario
    from fdo.net.launcher import SwarmOptions, swarm_up

    sc = load_scenario(example("paper")).with_duration(2.0)
    runs = {}
    for fork in (True, False):
        out = tmp_path / f"fork-{fork}"
        m = swarm_up(sc, out, SwarmOptions(figures=False, fork=fork))
        runs[fork] = (np.load(out / "trace.npz")["xhat"], m)
        assert (out / "logs" / "zygote.log").exists() == fork
    assert np.array_equal(runs[True][0].view(np.uint64), runs[False][0].view(np.uint64))
