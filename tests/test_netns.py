"""``fdo swarm up --netns``: every process in its own network namespace, as on separate hosts.

The estimates must still be bit-identical to ``fdo simulate``; every process must really sit
in a namespace of its own and reach the others only through the router over TCP; and no
namespace, veth or bridge may outlive a run, whether it ends well, fails, is interrupted,
or its launcher is killed outright (then the next run removes the leftovers).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.errors import RunError
from fdo.net import netns
from fdo.net.launcher import Swarm, SwarmOptions, swarm_up
from tests.helpers import example, interruptible, run_fdo, short_file


def _unavailable() -> str | None:
    """Why namespaces cannot be used here, or None (tries the real thing)."""
    if not sys.platform.startswith("linux"):
        return "not Linux"
    if os.geteuid() != 0:
        return "not root (network namespaces and veth pairs need root)"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"fdo-probe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"'ip netns add' failed: {r.stderr.strip()}"
    try:
        r = subprocess.run(
            ["ip", "-n", probe, "link", "add", "v0", "type", "veth", "peer", "name", "v1"],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            return f"no veth pairs: {r.stderr.strip()}"
        r = subprocess.run(
            ["ip", "-n", probe, "link", "add", "b0", "type", "bridge"],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            return f"no bridges: {r.stderr.strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


_WHY = _unavailable()
if _WHY is not None:
    print(f"\ntests/test_netns.py: namespace tests skipped: {_WHY}", file=sys.stderr)
needs_netns = pytest.mark.skipif(_WHY is not None, reason=f"network namespaces: {_WHY}")


def _short(tmp: Path, name: str, duration: float) -> Scenario:
    return short_file(tmp, name, duration)


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64)


def _leftovers(tag: str) -> list[str]:
    """Anything of run ``tag`` still there: namespaces, the root-side veth, the state file."""
    left = [n for n in netns.list_namespaces() if n.startswith(f"fdo-{tag}-")]
    r = subprocess.run(["ip", "link", "show", "dev", f"fdo{tag}h"], capture_output=True)
    if r.returncode == 0:
        left.append(f"fdo{tag}h")
    if (netns.STATE_DIR / f"{tag}.json").exists():
        left.append(str(netns.STATE_DIR / f"{tag}.json"))
    return left


class _Probe:
    """Looks at a live run from the launcher's on_status hook."""

    def __init__(self) -> None:
        self.sw: Swarm | None = None
        self.ns_inodes: dict[str, str] = {}
        self.agent1_peers: list[str] | None = None

    def __call__(self, sw: Swarm) -> None:
        self.sw = sw
        if sw.net is None or not sw.procs or any(p.popen is None for p in sw.procs):
            return
        if not self.ns_inodes:
            own = os.readlink("/proc/self/ns/net")
            with_ns = {}
            for p in sw.procs:
                assert p.popen is not None
                try:
                    with_ns[p.name] = os.readlink(f"/proc/{p.popen.pid}/ns/net")
                except OSError:
                    return
            # Until `ip netns exec` has switched, a child is still in our namespace: look again.
            if own not in with_ns.values():
                self.ns_inodes = with_ns
        a1 = next(p for p in sw.procs if p.name == "agent 1")
        # Once up, an agent holds its session until the recorder's stop.
        if self.agent1_peers is None and "up:" in a1.log.read_text(errors="replace"):
            ns = sw.net.host("agent", 1).netns
            r = subprocess.run(
                ["ip", "netns", "exec", ns, "ss", "-Htn", "state", "established"],
                capture_output=True,
                text=True,
            )
            self.agent1_peers = [ln.split()[-1] for ln in r.stdout.splitlines() if ln.strip()]


@pytest.mark.parametrize("name", ["paper", "ring-multihop"])
@pytest.mark.slow
@pytest.mark.netns
@needs_netns
def test_netns_run_is_bit_identical_to_simulate(tmp_path: Path, name: str) -> None:
    sc = _short(tmp_path, name, 2.0)
    out = tmp_path / "run"
    probe = _Probe()
    t0 = time.time()
    m = swarm_up(sc, out, SwarmOptions(netns=True, figures=False), on_status=probe).to_dict()
    wall = time.time() - t0
    ref = run_scenario(sc, "kernel")
    tr = np.load(out / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))
    assert np.array_equal(tr["x"], ref.x)
    # Every process (router, plant, recorder, N agents) in a network namespace of its own.
    assert len(probe.ns_inodes) == sc.system.N + 3, probe.ns_inodes
    assert len(set(probe.ns_inodes.values())) == sc.system.N + 3
    desc = json.loads((out / "netns.json").read_text())
    hosts = desc["hosts"]
    assert sorted(h["role"] for h in hosts) == ["agent"] * sc.system.N + [
        "plant",
        "recorder",
        "router",
    ]
    assert len({h["address"] for h in hosts} | {desc["launcher"]["address"]}) == sc.system.N + 4
    router = next(h for h in hosts if h["role"] == "router")["address"]
    # An agent's only TCP connection is its session with the router (client mode).
    assert probe.agent1_peers == [f"{router}:7447"], probe.agent1_peers
    # Per-edge wire bytes are estimated (links do not separate edges) and checked against
    # each agent's socket to the router, measured inside the agent's own namespace.
    assert m["wire"].startswith("estimated")
    for a in m["wire_check"]["agents"].values():
        assert a["measured"] > 0
        assert -0.5 < a["relative_error"] < 0.05, a
    # The run tore down what it made.
    assert probe.sw is not None and probe.sw.net is not None
    net = probe.sw.net
    assert _leftovers(net.tag) == []
    print(
        f"\nnetns {name}: {wall:.1f} s wall, setup {net.setup_seconds:.2f} s, "
        f"teardown {net.teardown_seconds:.2f} s, {sc.system.N + 3} namespaces in {net.subnet}"
    )


def _state_of(pid: int, timeout: float = 60.0) -> dict[str, Any]:
    t_end = time.time() + timeout
    while time.time() < t_end:
        for p in netns.STATE_DIR.glob("*.json"):
            try:
                st = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            if st.get("pid") == pid:
                return dict(st)
        time.sleep(0.1)
    raise AssertionError(f"no netns state file for launcher pid {pid}")


def _launch(tmp: Path, scenario: Path) -> subprocess.Popen[str]:
    exe = Path(sys.executable).parent / "fdo"
    args = ["swarm", "up", str(scenario), "--out", str(tmp / "run1"), "--netns", "--no-live"]
    return subprocess.Popen(
        [str(exe), *args, "--no-figures"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=interruptible,
    )


def _wait_up(log: Path, timeout: float = 60.0) -> None:
    t_end = time.time() + timeout
    while time.time() < t_end:
        if log.exists() and "up:" in log.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{log} never said up")


@pytest.mark.slow
@pytest.mark.netns
@needs_netns
def test_leftovers_of_a_killed_launcher_are_removed_by_the_next_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = _short(tmp_path, "paper", 30.0)
    proc = _launch(tmp_path, sc.path)
    try:
        st = _state_of(proc.pid)
        _wait_up(tmp_path / "run1" / "logs" / "agent-1.log")
        kids = psutil.Process(proc.pid).children(recursive=True)
        proc.kill()  # no teardown can run: a real crash
        proc.communicate(timeout=10)
        psutil.wait_procs(kids, timeout=10)  # the nodes follow it (PR_SET_PDEATHSIG)
    finally:
        if proc.poll() is None:
            proc.kill()
    tag = str(st["tag"])
    left = _leftovers(tag)
    assert len(left) == len(st["namespaces"]) + 2, left  # namespaces, veth, state file
    capsys.readouterr()
    opts = SwarmOptions(netns=True, figures=False)
    m = swarm_up(_short(tmp_path, "paper", 1.5), tmp_path / "run2", opts).to_dict()
    assert m["samples"] == 1501
    err = capsys.readouterr().err
    assert f"removed {len(st['namespaces'])} network namespaces left by run {st['run']}" in err
    assert _leftovers(tag) == []


def _fdo_objects() -> set[str]:
    """Every fdo namespace and root-side veth on the host, whoever made them."""
    r = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True)
    links = {ln.split(":")[1].strip().split("@")[0] for ln in r.stdout.splitlines()}
    return {n for n in netns.list_namespaces() if n.startswith("fdo-")} | {
        x for x in links if x.startswith("fdo")
    }


def _owners() -> dict[str, int]:
    """Tag -> launcher pid of every fdo run on record (a concurrent run may come and go)."""
    out = {}
    for p in netns.STATE_DIR.glob("*.json"):
        st = json.loads(p.read_text())
        out[str(st["tag"])] = int(st["pid"])
    return out


@pytest.mark.slow
@pytest.mark.netns
@needs_netns
def test_a_failing_run_leaves_no_namespace_or_veth(tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 1.5)
    before = _fdo_objects()
    opts = SwarmOptions(netns=True, figures=False, python="/bin/false")
    # The router starts first, and here it cannot start at all.
    with pytest.raises(RunError, match=r"router \(pid \d+\) exited with code 1"):
        swarm_up(sc, tmp_path / "run", opts)
    new = _fdo_objects() - before
    owners = _owners()
    assert os.getpid() not in owners.values()
    others = [t for t, pid in owners.items() if pid != os.getpid()]
    assert [x for x in new if not any(t in x for t in others)] == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
@pytest.mark.netns
@needs_netns
def test_an_interrupted_run_tears_down(tmp_path: Path, sig: signal.Signals) -> None:
    sc = _short(tmp_path, "paper", 30.0)
    proc = _launch(tmp_path, sc.path)
    try:
        st = _state_of(proc.pid)
        _wait_up(tmp_path / "run1" / "logs" / "agent-1.log")
        t0 = time.time()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
        elapsed = time.time() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert _leftovers(str(st["tag"])) == []
    print(f"\n{sig.name}: stopped and torn down in {elapsed:.2f} s")


def test_without_root_netns_is_one_clear_input_error(tmp_path: Path) -> None:
    fdo = str(Path(sys.executable).parent / "fdo")
    argv = [fdo, "swarm", "up", str(example("paper")), "--out", str(tmp_path / "r"), "--netns"]
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root and no setpriv to drop to an unprivileged user")
        argv = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *argv]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (
        "fdo: error: --netns: needs root to create network namespaces and veth pairs "
        "(run as root, e.g. sudo)"
    )
    assert not (tmp_path / "r").exists()  # refused before planning anything


@pytest.mark.skipif(os.geteuid() != 0, reason="the root check comes first: needs root")
def test_without_ip_netns_is_one_clear_input_error(tmp_path: Path) -> None:
    empty = tmp_path / "bin"
    empty.mkdir()
    env = dict(os.environ, PATH=str(empty))
    fdo = str(Path(sys.executable).parent / "fdo")
    r = subprocess.run(
        [fdo, "swarm", "up", str(example("paper")), "--out", str(tmp_path / "r"), "--netns"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 2, r.stderr
    assert "--netns: needs the ip command with 'ip netns'" in r.stderr
    assert r.stderr.strip().count("\n") == 0


def test_cli_help_lists_netns() -> None:
    r = run_fdo("swarm", "up", "--help")
    assert r.returncode == 0 and "--netns" in r.stdout
