"""Supervision of a swarm's processes: spawn, liveliness, exits, measurements, stop.

Every node is ``fdo <role> ...`` in a session of its own, forked from one zygote that
imported the node code once and never opens a Zenoh session (net/zygote.py; with --netns,
or ``SwarmOptions(fork=False)``, a fresh interpreter each). The launcher opens its own
session only after they are started. Any process dying outside the fault schedule is a
failure (:meth:`Swarm.dead`); :meth:`Swarm.stop` ends them all (SIGINT, then SIGKILL after
a grace period).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.scenario import Scenario
from fdo.errors import RunError
from fdo.net import measure, netns
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes.common import FAULT_LEASE_MS, LIFE_ENV, REALTIME_ENV
from fdo.net.protocol import ROUTER_PORT, Keys, ProtocolError, pack, unpack
from fdo.net.transport import Transport
from fdo.net.wiring import Wiring, served_wiring
from fdo.net.zygote import Forked, Zygote

#: Seconds a process gets to exit after SIGINT before it is killed.
STOP_GRACE = 2.0
#: Seconds a node that exited cleanly may wait for the recorder's "written" to arrive.
WRITTEN_GRACE = 2.0


@dataclass
class SwarmOptions:
    clock: str = "virtual"
    method: str = "kernel"
    router: bool = False
    run: str | None = None
    figures: bool = True
    up_timeout: float = 60.0
    #: A hard limit on the run (s, after start-up); None: the run may take as long as it
    #: needs, and fails only once nothing has progressed (plant time, any agent's newest
    #: estimate, the recorder's completion) for ``stall`` seconds. A virtual-clock run of
    #: 64 agents on two cores takes minutes: a limit in plant time would end it.
    run_timeout: float | None = None
    stall: float = 60.0  # seconds without progress that end a run without a run timeout
    python: str = sys.executable
    netns: bool = False  # each process in its own network namespace, all through one router
    secure: bool = False  # mutual TLS on every link, access control per process (security.py)
    rt_priority: int = 0  # wall clock: SCHED_FIFO priority the nodes ask for (0: none)
    fork: bool = True  # fork the nodes from one zygote (net/zygote.py); not with --netns


@dataclass
class Proc:
    role: str
    id: int
    argv: list[str]
    log: Path
    popen: subprocess.Popen[bytes] | Forked | None = None
    endpoints: list[str] = field(default_factory=list)  # where it listens
    #: A scheduled fault ended (``"killed"``) or froze (``"stopped"``) it: not a failure.
    fault: str | None = None
    exited_at: float | None = None  # when it was first seen gone with code 0

    @property
    def name(self) -> str:
        return (
            self.role if self.role in ("plant", "recorder", "router") else f"{self.role} {self.id}"
        )

    def last_line(self) -> str:
        try:
            lines = [ln for ln in self.log.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1].strip() if lines else ""


class Swarm:
    """A running swarm (use :func:`swarm_up`)."""

    def __init__(self, sc: Scenario, out: Path, opts: SwarmOptions) -> None:
        self.sc = sc
        self.out = out
        self.opts = opts
        self.run = opts.run or secrets.token_hex(4)
        self.keys = Keys(self.run)
        self.procs: list[Proc] = []
        self.status: dict[str, Any] = {}
        self.up: set[tuple[str, int]] = set()  # (role, id) of the nodes whose token is alive
        #: Every token change the launcher saw: (role, id, up, wall time).
        self.alive_log: list[tuple[str, int, bool, float]] = []
        self.written: str | None = None
        self.info_sent = False
        self.tr: Transport | None = None
        #: Called once with this swarm when its session is open, before the launcher's token
        #: lets the plant start: what it subscribes to then sees the run from its first sample.
        self.on_session: Callable[[Swarm], None] | None = None
        self.net: netns.Net | None = None
        self.zygote: Zygote | None = None
        self.env = dict(
            os.environ,
            FDO_PARENT_PID=str(os.getpid()),
            OPENBLAS_NUM_THREADS="1",
            OMP_NUM_THREADS="1",
            PYTHONUNBUFFERED="1",
        )
        if opts.clock == "wall" and opts.rt_priority > 0:  # each node asks, notes a refusal
            self.env[REALTIME_ENV] = str(opts.rt_priority)
        #: Wall clock with re-planning (set by :meth:`start`): an agent that dies outside the
        #: schedule once up is survived; ``died`` says which, how and when (plant time).
        self.failover = False
        #: The run's fault runner, for observers of a run (``on_status``): its ``t0`` is the
        #: plant's start. Set by the run loop; nothing here reads it.
        self.faults: Any = None
        self.died: list[dict[str, Any]] = []

    def open_netns(self) -> Wiring:
        """A network namespace per process (net/netns.py), all clients of one router."""
        roles = [("router", 0), ("plant", 0), ("recorder", 0)]
        roles += [("agent", i) for i in range(1, self.sc.system.N + 1)]
        self.net = netns.create(roles, self.run, note=lambda m: print(f"fdo: {m}", file=sys.stderr))
        (self.out / "netns.json").write_text(json.dumps(self.net.describe(), indent=1) + "\n")
        return served_wiring(self.sc.system.N, self.net.host("router", 0).address, ROUTER_PORT)

    def start_zygote(self) -> None:
        """Start the nodes' fork server now, so that its imports overlap the planning.

        Not with --netns (each node enters its own namespace). Fault runs fork too, restarts
        included (a fresh interpreter takes seconds to import on a loaded host, longer than a
        wall-clock rejoin can wait). The two failures once blamed on forking were races that
        fresh interpreters only made rarer: a re-plan announced before the one before it took
        over (agent/fixed_time.py), and a start message sent before the launcher subscribed.
        """
        if self.opts.netns or not self.opts.fork:
            return
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        try:  # not waited for here: Swarm.start does, after the planning
            self.zygote = Zygote(self.opts.python, self.env, self.out / "logs" / "zygote.log")
        except OSError as e:
            self._no_zygote(e)

    def _no_zygote(self, why: OSError) -> None:
        print(f"fdo: {why}; starting a fresh interpreter per process", file=sys.stderr)
        self.zygote = None

    def start(
        self,
        w: Wiring,
        na: NodeArgs,
        failover: bool = False,
        listeners: Sequence[Callable[[Transport], None]] = (),
    ) -> None:
        """Spawn every node, its command line ``na`` for its role, then open the launcher's
        session (plant and recorder wait for it).

        ``failover``: an agent lost outside the schedule is survived (wall-clock re-planning).
        ``listeners`` subscribe on the session before the launcher's token lets the plant
        start, so they see the run from its first sample (the fault runner).
        """
        self.failover = failover
        logs = self.out / "logs"
        fdo = [self.opts.python, "-m", "fdo"]
        if w.router is not None:
            argv = NodeArgs("router", zenoh=w.router).to_argv()
            self.procs.append(Proc("router", 0, fdo + argv, logs / "router.log"))
        for i, z in w.agents.items():
            argv = na.with_(role="agent", id=i, zenoh=z).to_argv()
            self.procs.append(Proc("agent", i, fdo + argv, logs / f"agent-{i}.log"))
        plant = na.with_(role="plant", expect_launcher=True, zenoh=w.plant)
        self.procs.append(Proc("plant", 0, fdo + plant.to_argv(), logs / "plant.log"))
        rec = na.with_(role="recorder", out=self.out.resolve(), expect_launcher=True)
        argv = rec.with_(zenoh=w.recorder).to_argv()
        self.procs.append(Proc("recorder", 0, fdo + argv, logs / "recorder.log"))
        listens = w.by_process()
        for p in self.procs:
            p.endpoints = list(listens[(p.role, p.id)].listen)
        if self.net is not None:
            for p in self.procs:
                p.argv = self.net.exec_prefix(p.role, p.id) + p.argv
        if self.zygote is not None:
            try:
                self.zygote.wait_ready()
            except OSError as e:
                self._no_zygote(e)
        for p in self.procs:
            self.spawn(p, "wb")
            if self.net is not None and p.role == "router":
                self._wait_listening(p)
        # Only now, with every child started, may this process hold a session.
        if self.sc.faults:
            w.launcher.lease_ms = min(w.launcher.lease_ms, FAULT_LEASE_MS)
        self.tr = Transport(w.launcher)
        self.ctl = self.tr.publisher(self.keys.ctl)
        self.tr.subscribe(self.keys.status, self._on_status)
        self.tr.watch(self.keys.base + "/alive/**", self._on_alive)
        for subscribe in listeners:
            subscribe(self.tr)
        if self.on_session is not None:
            self.on_session(self)
        # Last: the plant starts once it sees this token, and the start message (t0, which a
        # wall-clock fault schedule runs on) must find the subscriptions declared.
        self.tr.token(self.keys.alive("launcher", 0))

    def spawn(self, p: Proc, mode: str, extra: dict[str, str] | None = None) -> None:
        """Start ``p``'s process in its own session, logging to its log: forked from the
        zygote where there is one (net/zygote.py), else a fresh interpreter. ``extra``: more
        environment for this process alone."""
        env = self.env if extra is None else {**self.env, **extra}
        if self.zygote is not None and p.argv[:3] == [self.opts.python, "-m", "fdo"]:
            p.popen = self.zygote.spawn(p.argv[3:], p.log, mode == "ab", env)
            return
        with p.log.open(mode) as fh:
            p.popen = subprocess.Popen(
                p.argv,
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                stdin=subprocess.DEVNULL,
            )

    def procs_by_name(self, name: str) -> Proc:
        return next(p for p in self.procs if p.name == name)

    def find(self, name: str) -> Proc | None:
        """The process called ``name`` (``"agent 3"``, ``"plant"``), if the swarm has one."""
        return next((p for p in self.procs if p.name == name), None)

    def respawn(self, p: Proc, k: int) -> None:
        """A scheduled restart at sample ``k``: the same command line again, appending to the
        same log; an agent is told ``k`` (:data:`~fdo.net.nodes.common.LIFE_ENV`)."""
        self.spawn(p, "ab", {LIFE_ENV: str(k)} if p.role == "agent" else None)

    def signal(self, p: Proc, sig: int, fault: str | None) -> None:
        """Send ``sig`` to ``p``'s process group; ``fault`` says what that made of it
        (``"killed"``, ``"stopped"``, or ``None``: running again), so that :meth:`dead` does
        not take the schedule's doing for a failure."""
        assert p.popen is not None
        signal_group(p.popen, sig)
        p.fault = fault

    def replace(self, p: Proc, k: int) -> None:
        """A new process for ``p`` at sample ``k``, the old one killed first if it runs.

        A new recorder reports from scratch and needs the launcher's measurements again.
        """
        assert p.popen is not None
        if p.popen.poll() is None:
            signal_group(p.popen, signal.SIGKILL)
            p.popen.wait(timeout=5)
        self.respawn(p, k)
        p.fault = None
        if p.role == "recorder":
            self.status, self.info_sent, self.written = {}, False, None

    def _on_alive(self, key: str, up: bool) -> None:  # on a Zenoh thread: no Zenoh calls
        role, ident = Keys.tail(key, 2)
        if role != "launcher":
            (self.up.add if up else self.up.discard)((role, int(ident)))
            self.alive_log.append((role, int(ident), up, time.time()))

    def _wait_listening(self, p: Proc) -> None:
        """Hold the nodes back until the router listens (--netns).

        Clients that find no router retry with a growing back-off, and the launcher's own
        session, opened last, could then join after a short run is already complete (and
        the recorder would not wait for its info).
        """
        assert p.popen is not None
        t_end = time.time() + self.opts.up_timeout
        while "listening on" not in p.last_line():
            if p.popen.poll() is not None:
                raise RunError(describe_exit(p))
            if time.time() > t_end:
                raise RunError(f"the router did not listen within {self.opts.up_timeout:g} s")
            time.sleep(0.02)

    def _on_status(self, key: str, data: bytes) -> None:  # on a Zenoh thread: no Zenoh calls
        try:
            d = unpack(data, "status")
        except ProtocolError:
            return
        self.status = d
        if d.get("written"):
            self.written = str(d["written"])

    def dead(self, t0: float | None = None) -> Proc | None:
        """The first process that failed (exited outside the schedule), or None.

        ``t0``: the plant's start (wall time), to say when a survived loss was noticed.
        """
        for p in self.procs:
            assert p.popen is not None
            code = p.popen.poll()
            if p.fault is not None:  # the schedule's doing (or a loss already survived)
                continue
            if code is not None and self._survived(p, t0):
                continue
            if code == 0 and self.written is None:
                # Told to stop by the recorder: its "written" status (batched) may come just
                # after its stop (express) on a loaded host.
                p.exited_at = p.exited_at or time.time()
                if time.time() < p.exited_at + WRITTEN_GRACE:
                    continue
            if code is not None and (code != 0 or self.written is None):
                return p
        return None

    def _survived(self, p: Proc, t0: float | None) -> bool:
        """Wall clock: agent ``p``, up once and now exited before the run was written, is
        lost: the others see its token go and re-plan without it, and the recorder completes
        without it. Said once here; the run goes on."""
        if not (self.failover and p.role == "agent" and self.written is None):
            return False
        if not any(r == "agent" and i == p.id and up for r, i, up, _ in self.alive_log):
            return False  # it never came up: a failed start, not a failed node
        p.fault = "died"
        why = describe_exit(p)
        # When the launcher noticed (it polls every 50 ms), in plant time.
        seen = time.time() - t0 if t0 is not None else None
        self.died.append({"agent": p.id, "exit": why, "noticed_at": seen})
        print(f"fdo: {why}; the others go on without it (wall clock)", file=sys.stderr)
        return True

    def all_exited(self, include_router: bool = False) -> bool:
        """Whether every node has exited (a router serves until it is stopped)."""
        return all(
            p.popen is not None and p.popen.poll() is not None
            for p in self.procs
            if (include_router or p.role != "router") and p.fault != "stopped"
        )

    def send_info(self, faults: list[dict[str, Any]] | None = None) -> None:
        """The recorder has everything: measure the links now and hand over the results
        (net/measure.py) with ``faults``, what the fault runner carried out
        (:meth:`FaultRunner.carried_out`), once."""
        assert self.tr is not None
        info = measure.info(self.sc, self.opts, self.procs, self.net)
        self.ctl.put(pack("ctl", cmd="info", **info, faults=faults or [], died=self.died))
        self.info_sent = True

    def stop(self) -> None:
        """SIGINT every process group, SIGKILL what is left after the grace period."""
        for p in self.procs:
            if p.popen is not None and p.popen.poll() is None:
                signal_group(p.popen, signal.SIGINT)
        t_end = time.time() + STOP_GRACE
        while time.time() < t_end and not self.all_exited(include_router=True):
            time.sleep(0.02)
        for p in self.procs:
            if p.popen is not None and p.popen.poll() is None:
                signal_group(p.popen, signal.SIGKILL)
                p.popen.wait(timeout=5)
        if self.tr is not None:
            self.tr.close()
            self.tr = None
        if self.zygote is not None:
            self.zygote.close()
            self.zygote = None
        if self.net is not None:
            self.net.destroy()
        if self.opts.secure:
            # The run is over: its private keys are of no further use (the certificates stay).
            for key in self.out.glob("secure/*.key"):
                key.unlink(missing_ok=True)


def signal_group(popen: subprocess.Popen[bytes] | Forked, sig: int) -> None:
    """Send ``sig`` to the process group ``popen`` leads (a node and whatever it started)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(popen.pid, sig)


def describe_exit(p: Proc) -> str:
    """``"agent 3 (pid 123) was killed by SIGKILL; its last output: ..."``."""
    assert p.popen is not None
    code = p.popen.returncode
    if code is None:
        how = "stopped responding"
    elif code < 0:
        how = f"was killed by {signal.Signals(-code).name}"
    elif code == 0:
        how = "exited before the run was complete"
    else:
        how = f"exited with code {code}"
    last = p.last_line()
    pid = p.popen.pid
    return f"{p.name} (pid {pid}) {how}" + (f"; its last output: {last}" if last else "")
