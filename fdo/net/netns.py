"""``fdo swarm up --netns``: every process in its own Linux network namespace, as on separate hosts.

Layout of one run (``T`` is a random 6-hex-digit tag, so concurrent runs never share a name)::

    root namespace          fdo-T-sw (the switch)           one namespace per process
    launcher  fdoTh  ====== up0 --+
      10.201.x.1/P                |  br0 (bridge)
                                  +-- p1 ================== eth0 10.201.x.2  fdo-T-rt  (router)
                                  +-- p2 ================== eth0 10.201.x.3  fdo-T-pl  (plant)
                                  +-- ...                   ...             fdo-T-rec, fdo-T-a<i>

The bridge lives in a namespace of its own, not in the root namespace, so the host's
firewall (e.g. Docker's ``FORWARD DROP`` with ``br_netfilter``) never sees the traffic
between nodes. Each node namespace has only ``lo`` and ``eth0``: no default route, so a node
can reach the other namespaces and nothing else. Only one root-namespace interface is made,
the launcher's ``fdoTh``, so that the launcher's own Zenoh session (which must stay in the
root namespace, where its other threads live) can join the router through the bridge.

Teardown removes the namespaces (their veth ends go with them) and ``fdoTh``. Each run first
writes ``STATE_DIR/T.json`` (owner pid and start time, names): a later run removes the
leftovers of any run whose owner is dead, so even a ``kill -9`` of the launcher leaves
nothing behind for long. Setup and cleanup hold one lock file, so two launchers never
pick the same subnet.
"""

from __future__ import annotations

import contextlib
import fcntl
import ipaddress
import json
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil

from fdo.errors import InputError, RunError

#: Where the runs' records live (tmpfs: gone after a reboot, like the namespaces themselves).
STATE_DIR = Path(os.environ.get("FDO_NETNS_STATE", "/run/fdo-netns"))
PREFIX = "fdo-"
#: The subnets are cut from here, skipping any that overlaps a root-namespace route.
POOL = ipaddress.IPv4Network("10.201.0.0/16")
#: A Linux bridge has at most 1024 ports (BR_MAX_PORTS); one goes to the launcher's uplink.
MAX_NODES = 1000

_SHORT = {"router": "rt", "plant": "pl", "recorder": "rec", "agent": "a"}


@dataclass(frozen=True)
class Host:
    """One process's place on the network."""

    role: str
    id: int
    netns: str
    address: str


@dataclass
class Net:
    """The namespaces, bridge and veth pairs of one run (use :func:`create`)."""

    tag: str
    run: str
    subnet: ipaddress.IPv4Network
    switch: str
    host_if: str
    launcher_address: str
    hosts: dict[tuple[str, int], Host] = field(default_factory=dict)
    setup_seconds: float = 0.0
    teardown_seconds: float | None = None

    @property
    def namespaces(self) -> list[str]:
        return [self.switch, *(h.netns for h in self.hosts.values())]

    def host(self, role: str, ident: int) -> Host:
        return self.hosts[(role, ident)]

    def exec_prefix(self, role: str, ident: int) -> list[str]:
        """Prepend to a command line to run it inside that process's namespace."""
        return ["ip", "netns", "exec", self.host(role, ident).netns]

    def describe(self) -> dict[str, Any]:
        return {
            "tag": self.tag,
            "run": self.run,
            "subnet": str(self.subnet),
            "switch_netns": self.switch,
            "bridge": "br0",
            "launcher": {
                "netns": "(root)",
                "interface": self.host_if,
                "address": self.launcher_address,
            },
            "hosts": [
                {"role": h.role, "id": h.id, "netns": h.netns, "address": h.address}
                for h in self.hosts.values()
            ],
            "setup_seconds": self.setup_seconds,
        }

    def destroy(self) -> None:
        """Remove everything this run made (idempotent); Ctrl-C cannot interrupt it halfway."""
        if self.teardown_seconds is not None:
            return
        t0 = time.time()
        with _signals_ignored(), _locked():
            _teardown(self.namespaces, self.host_if)
            _state_file(self.tag).unlink(missing_ok=True)
        self.teardown_seconds = time.time() - t0


# --- checks -----------------------------------------------------------------------------


def check_available() -> None:
    """Raise a one-line InputError saying what ``--netns`` needs, if it is missing."""
    if not sys.platform.startswith("linux"):
        raise InputError("needs Linux network namespaces (this is not Linux)", field="--netns")
    if os.geteuid() != 0:
        raise InputError(
            "needs root to create network namespaces and veth pairs (run as root, e.g. sudo)",
            field="--netns",
        )
    if shutil.which("ip") is None:
        raise InputError(
            "needs the ip command with 'ip netns' (Debian: apt-get install iproute2)",
            field="--netns",
        )
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if r.returncode != 0:
        raise InputError(
            f"'ip netns list' failed: {_first_line(r.stderr)} (needs iproute2 with netns support)",
            field="--netns",
        )


# --- setup ------------------------------------------------------------------------------


def create(
    processes: list[tuple[str, int]], run: str, note: Callable[[str], None] | None = None
) -> Net:
    """Namespaces, bridge and veth pairs for ``processes`` (``(role, id)`` pairs)."""
    check_available()
    if len(processes) > MAX_NODES:
        raise InputError(
            f"expected at most {MAX_NODES} processes (a Linux bridge has 1024 ports), "
            f"found {len(processes)}",
            field="--netns",
        )
    t0 = time.time()
    with _locked():
        for line in cleanup_stale():
            if note is not None:
                note(line)
        tag = _new_tag()
        subnet = _free_subnet(len(processes) + 1)
        addrs = (str(a) for a in subnet.hosts())
        net = Net(
            tag=tag,
            run=run,
            subnet=subnet,
            switch=f"{PREFIX}{tag}-sw",
            host_if=f"fdo{tag}h",
            launcher_address=next(addrs),
        )
        for role, ident in processes:
            short = _SHORT[role] + (str(ident) if role == "agent" else "")
            net.hosts[(role, ident)] = Host(role, ident, f"{PREFIX}{tag}-{short}", next(addrs))
        _write_state(net)
        try:
            _build(net)
        except BaseException:
            with _signals_ignored():
                _teardown(net.namespaces, net.host_if)
                _state_file(tag).unlink(missing_ok=True)
            raise
    net.setup_seconds = time.time() - t0
    return net


def _build(net: Net) -> None:
    plen = net.subnet.prefixlen
    _ip_batch(None, [f"netns add {ns}" for ns in net.namespaces])
    sw = ["link set lo up", "link add br0 type bridge", "link set br0 up"]
    for k, h in enumerate(net.hosts.values(), 1):
        sw += [
            f"link add p{k} type veth peer name eth0 netns {h.netns}",
            f"link set p{k} master br0",
            f"link set p{k} up",
        ]
    _ip_batch(net.switch, sw)
    _ip_batch(
        None,
        [
            f"link add {net.host_if} type veth peer name up0 netns {net.switch}",
            f"addr add {net.launcher_address}/{plen} dev {net.host_if}",
            f"link set {net.host_if} up",
        ],
    )
    _ip_batch(net.switch, ["link set up0 master br0", "link set up0 up"])
    for h in net.hosts.values():
        _ip_batch(
            h.netns,
            ["link set lo up", f"addr add {h.address}/{plen} dev eth0", "link set eth0 up"],
        )


def _new_tag() -> str:
    taken = {n[len(PREFIX) :].split("-")[0] for n in list_namespaces() if n.startswith(PREFIX)}
    taken |= {p.stem for p in STATE_DIR.glob("*.json")}
    while (tag := secrets.token_hex(3)) in taken:
        pass
    return tag


def _free_subnet(n_addresses: int) -> ipaddress.IPv4Network:
    """The first subnet of POOL big enough for ``n_addresses`` that the host does not route."""
    prefix = min(24, 32 - math.ceil(math.log2(n_addresses + 2)))
    used = _root_networks() | {
        ipaddress.IPv4Network(s["subnet"]) for s in _states() if "subnet" in s
    }
    for cand in POOL.subnets(new_prefix=prefix):
        if not any(cand.overlaps(u) for u in used):
            return cand
    raise RunError(f"--netns: no free /{prefix} subnet left in {POOL} (see ip route)")


def _root_networks() -> set[ipaddress.IPv4Network]:
    nets: set[ipaddress.IPv4Network] = set()
    for args in (["-j", "-4", "route", "show", "table", "all"], ["-j", "-4", "addr"]):
        r = subprocess.run(["ip", *args], capture_output=True, text=True)
        if r.returncode != 0:
            continue
        for entry in json.loads(r.stdout or "[]"):
            dst = entry.get("dst")
            if dst and dst != "default":
                with contextlib.suppress(ValueError):
                    nets.add(ipaddress.IPv4Network(dst, strict=False))
            for a in entry.get("addr_info", []):
                with contextlib.suppress(ValueError, KeyError):
                    nets.add(ipaddress.IPv4Network(f"{a['local']}/{a['prefixlen']}", strict=False))
    return nets


# --- leftovers --------------------------------------------------------------------------


def cleanup_stale() -> list[str]:
    """Remove what runs whose owner process is dead left behind; one line per run removed.

    Call with the lock held (``create`` does).
    """
    done = []
    for st in _states():
        if _owner_alive(st):
            continue
        namespaces = [str(n) for n in st.get("namespaces", [])]
        present = set(list_namespaces())
        _teardown(namespaces, str(st.get("host_if", "")))
        _state_file(str(st["tag"])).unlink(missing_ok=True)
        done.append(
            f"removed {len([n for n in namespaces if n in present])} network namespaces left "
            f"by run {st.get('run')} (launcher pid {st.get('pid')}, no longer running)"
        )
    return done


def _owner_alive(st: dict[str, Any]) -> bool:
    try:
        p = psutil.Process(int(st["pid"]))
        # A recycled pid is another process: it started at another time.
        return abs(p.create_time() - float(st["pid_start"])) < 0.5
    except (psutil.Error, KeyError, ValueError, TypeError):
        return False


def _state_file(tag: str) -> Path:
    return STATE_DIR / f"{tag}.json"


def _write_state(net: Net) -> None:
    me = psutil.Process()
    st = {
        "tag": net.tag,
        "run": net.run,
        "pid": me.pid,
        "pid_start": me.create_time(),
        "created": time.time(),
        "subnet": str(net.subnet),
        "host_if": net.host_if,
        "namespaces": net.namespaces,
    }
    path = _state_file(net.tag)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(st, indent=1))
    tmp.replace(path)


def _states() -> list[dict[str, Any]]:
    out = []
    for p in sorted(STATE_DIR.glob("*.json")):
        try:
            st = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(st, dict) and st.get("tag") == p.stem:
            out.append(st)
    return out


def _teardown(namespaces: list[str], host_if: str) -> None:
    """Kill what still runs in the namespaces, then delete them and the root-side veth."""
    present = set(list_namespaces())
    namespaces = [n for n in namespaces if n in present]
    pids: list[int] = []
    for ns in namespaces:
        r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
        pids += [int(x) for x in r.stdout.split() if x.isdigit() and int(x) != os.getpid()]
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    psutil.wait_procs([p for p in map(_proc, pids) if p is not None], timeout=3)
    # The root-side end first: deleting one end of a veth pair deletes both at once, whereas
    # a namespace is freed (and its interfaces with it) only asynchronously.
    if host_if and _link_exists(host_if):
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
    if namespaces:
        subprocess.run(
            ["ip", "-force", "-batch", "-"],
            input="".join(f"netns del {ns}\n" for ns in namespaces),
            capture_output=True,
            text=True,
        )


def _proc(pid: int) -> psutil.Process | None:
    try:
        return psutil.Process(pid)
    except psutil.Error:
        return None


# --- ip ---------------------------------------------------------------------------------


def list_namespaces() -> list[str]:
    """Every named network namespace (``ip netns list``)."""
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return [ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()]


def _link_exists(name: str) -> bool:
    r = subprocess.run(["ip", "link", "show", "dev", name], capture_output=True, text=True)
    return r.returncode == 0


def _ip_batch(netns: str | None, lines: list[str]) -> None:
    argv = ["ip"] + (["-n", netns] if netns else []) + ["-batch", "-"]
    r = subprocess.run(
        argv, input="".join(ln + "\n" for ln in lines), capture_output=True, text=True
    )
    if r.returncode != 0:
        where = f" in namespace {netns}" if netns else ""
        raise RunError(f"--netns: setting up the network failed{where}: {_first_line(r.stderr)}")


def _first_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] if lines else "(no message)"


# --- process hygiene --------------------------------------------------------------------


@contextlib.contextmanager
def _locked() -> Iterator[None]:
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    with (STATE_DIR / ".lock").open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@contextlib.contextmanager
def _signals_ignored() -> Iterator[None]:
    """Hold SIGINT and SIGTERM off while kernel objects are removed (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
