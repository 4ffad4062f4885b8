"""``fdo swarm up``: plan, start every process, watch them, collect the run, tear down.

Every node is ``fdo <role> ...`` in a session of its own, forked from one zygote that
imported the node code once and never opens a Zenoh session (net/zygote.py; with --netns,
or ``SwarmOptions(fork=False)``, a fresh interpreter each). The launcher
opens its own session only after they are started.

Wiring (peer mode, no multicast, no gossip): every process listens on its own loopback
endpoint; agent ``i`` connects to each graph neighbour ``j > i``; the plant connects
to every agent; the recorder to the plant and every agent; the launcher to everyone. So the
agent-to-agent TCP links are exactly the graph's edges. With ``--router`` every process is a
client of one ``fdo router`` instead. With ``--netns`` (Linux, root) every process, the router
included, runs in a network namespace of its own with its own address (net/netns.py), a
client of the router over TCP across a bridge, with the command lines of the compose services.

Any process dying, or Ctrl-C, stops all of them (SIGINT, then SIGKILL after a grace period)
and the launcher exits non-zero naming the process and its last output line.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.design import design, method_for, save_plan
from fdo.config.faults import Fault
from fdo.config.scenario import Scenario
from fdo.engine.clock import Clock
from fdo.engine.membership import failover
from fdo.errors import InputError, Interrupted, RunError
from fdo.net import netns, security, wirebytes
from fdo.net.nodes.common import FAULT_LEASE_MS, LIFE_ENV, REALTIME_ENV
from fdo.net.protocol import ROUTER_PORT, Keys, ProtocolError, pack, unpack
from fdo.net.transport import Transport, ZenohOptions
from fdo.net.zygote import Forked, Zygote
from fdo.study.metrics import RunMetrics
from fdo.topology.routes import edges as graph_edges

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


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on loopback (held open together, then released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


def tls_endpoint(ep: str) -> str:
    """The same address over TLS: ``tcp/h:p`` -> ``tls/h:p``."""
    return "tls/" + ep.split("/", 1)[1]


@dataclass
class Wiring:
    """Who listens where and connects to whom (one ZenohOptions per process)."""

    agents: dict[int, ZenohOptions] = field(default_factory=dict)
    plant: ZenohOptions = field(default_factory=ZenohOptions)
    recorder: ZenohOptions = field(default_factory=ZenohOptions)
    launcher: ZenohOptions = field(default_factory=ZenohOptions)
    router: ZenohOptions | None = None

    def by_process(self) -> dict[tuple[str, int], ZenohOptions]:
        """Every process's options, keyed by (role, id); the launcher's own included."""
        out = {("agent", i): z for i, z in self.agents.items()}
        out |= {("plant", 0): self.plant, ("recorder", 0): self.recorder}
        out[("launcher", 0)] = self.launcher
        if self.router is not None:
            out[("router", 0)] = self.router
        return out


def peer_wiring(adjacency: Any, ports: list[int], host: str = "127.0.0.1") -> Wiring:
    N = adjacency.shape[0]
    ep = {i: endpoint(ports[i - 1], host) for i in range(1, N + 1)}
    ep_plant, ep_rec = endpoint(ports[N], host), endpoint(ports[N + 1], host)
    w = Wiring()
    for i in range(1, N + 1):
        nbrs = [
            j for j in range(i + 1, N + 1) if adjacency[i - 1, j - 1] or adjacency[j - 1, i - 1]
        ]
        w.agents[i] = ZenohOptions(listen=[ep[i]], connect=[ep[j] for j in nbrs])
    w.plant = ZenohOptions(listen=[ep_plant], connect=list(ep.values()))
    w.recorder = ZenohOptions(listen=[ep_rec], connect=[ep_plant, *ep.values()])
    w.launcher = ZenohOptions(connect=[ep_plant, ep_rec, *ep.values()])
    return w


def router_wiring(N: int, port: int, host: str = "127.0.0.1") -> Wiring:
    ep = endpoint(port, host)
    client = ZenohOptions(mode="client", connect=[ep])
    w = Wiring(
        agents={i: ZenohOptions(mode="client", connect=[ep]) for i in range(1, N + 1)},
        plant=ZenohOptions(mode="client", connect=[ep]),
        recorder=ZenohOptions(mode="client", connect=[ep]),
        launcher=client,
        router=ZenohOptions(mode="router", listen=[endpoint(port, "127.0.0.1")]),
    )
    return w


def served_wiring(N: int, router_host: str, port: int = ROUTER_PORT) -> Wiring:
    """Every node a client of one router at ``router_host``, which listens on all interfaces.

    The wiring of hosts that do not share a loopback: ``--netns`` and ``fdo compose``.
    """
    ep = endpoint(port, router_host)
    return Wiring(
        agents={i: ZenohOptions(mode="client", connect=[ep]) for i in range(1, N + 1)},
        plant=ZenohOptions(mode="client", connect=[ep]),
        recorder=ZenohOptions(mode="client", connect=[ep]),
        launcher=ZenohOptions(mode="client", connect=[ep]),
        router=ZenohOptions(mode="router", listen=[endpoint(port, "0.0.0.0")]),
    )


@dataclass(frozen=True)
class NodeArgs:
    """What every node's command line shares."""

    python: str
    scenario: Path
    plan: Path | None  # None: each node designs the plan from the scenario itself
    run: str
    clock: str
    method: str
    figures: bool = True
    launcher: bool = False  # started by swarm_up (not by compose): plant and recorder wait for it

    def argv(
        self, role: str, zopts: ZenohOptions, ident: int | None = None, out: Path | None = None
    ) -> list[str]:
        """``python -m fdo <role> SCENARIO --plan ... <zenoh flags>`` (``fdo <role> ...``)."""
        argv = [self.python, "-m", "fdo", role]
        if role != "router":
            argv += [str(self.scenario)]
            if self.plan is not None:
                argv += ["--plan", str(self.plan)]
            argv += [
                "--run",
                self.run,
                "--clock",
                self.clock,
                "--method",
                self.method,
            ]
        if ident is not None:
            argv += ["--id", str(ident)]
        if out is not None:
            argv += ["--out", str(out)]
        if role == "recorder" and not self.figures:
            argv += ["--no-figures"]
        if role in ("plant", "recorder") and self.launcher:
            argv += ["--expect-launcher"]
        return argv + zopts.to_args()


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
        self.faults = FaultRunner(self)
        #: Wall clock with re-planning (:meth:`plan_and_wire`): an agent that dies outside the
        #: schedule once up is survived; ``died`` says which, how and when (plant time).
        self.failover = False
        self.died: list[dict[str, Any]] = []

    def plan_and_wire(self) -> Wiring:
        sc, out = self.sc, self.out
        out.mkdir(parents=True, exist_ok=True)
        (out / "logs").mkdir(exist_ok=True)
        plan = design(sc)
        self.plan_path = out / "plan.json"
        save_plan(sc, plan, self.plan_path)
        # Wall clock: the agents re-plan around a peer lost outside the schedule too.
        method = method_for(sc, plan, self.opts.method)
        self.failover = failover(sc, method, Clock.parse(self.opts.clock))
        if self.opts.netns:
            w = self._netns_wiring()
        elif self.opts.router:
            w = router_wiring(sc.N, free_ports(1)[0])
        else:
            w = peer_wiring(sc.adjacency, free_ports(sc.N + 2))
        return self._secure(w) if self.opts.secure else w

    def _secure(self, w: Wiring) -> Wiring:
        """Certificates for every process, ``tls/`` endpoints, the run's access control."""
        procs = w.by_process()
        cn = {p: security.common_name(*p) for p in procs}
        hosts = {}
        if self.net is not None:  # a listener's certificate must name the address it is reached at
            hosts = {cn[p]: [self.net.host(*p).address] for p in procs if p[0] != "launcher"}
        ids = security.make_pki(self.out / "secure", list(cn.values()), hosts, run=self.run)
        acl = security.access_control(self.keys, self.sc.adjacency)
        acl_file = security.write_acl(self.out / "secure" / "acl.json", acl)
        for p, z in procs.items():
            ident = ids[cn[p]]
            z.listen = [tls_endpoint(e) for e in z.listen]
            z.connect = [tls_endpoint(e) for e in z.connect]
            z.tls_ca, z.tls_cert, z.tls_key, z.acl_file = ident.ca, ident.cert, ident.key, acl_file
        return w

    def _netns_wiring(self) -> Wiring:
        roles = [("router", 0), ("plant", 0), ("recorder", 0)]
        roles += [("agent", i) for i in range(1, self.sc.N + 1)]
        self.net = netns.create(roles, self.run, note=lambda m: print(f"fdo: {m}", file=sys.stderr))
        (self.out / "netns.json").write_text(json.dumps(self.net.describe(), indent=1) + "\n")
        return served_wiring(self.sc.N, self.net.host("router", 0).address, ROUTER_PORT)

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

    def start(self, w: Wiring) -> None:
        o, sc = self.opts, self.sc
        na = NodeArgs(
            o.python,
            sc.path.resolve(),
            self.plan_path.resolve(),
            self.run,
            o.clock,
            o.method,
            o.figures,
            launcher=True,
        )
        logs = self.out / "logs"
        if w.router is not None:
            self.procs.append(Proc("router", 0, na.argv("router", w.router), logs / "router.log"))
        for i, z in w.agents.items():
            self.procs.append(
                Proc("agent", i, na.argv("agent", z, ident=i), logs / f"agent-{i}.log")
            )
        self.procs.append(Proc("plant", 0, na.argv("plant", w.plant), logs / "plant.log"))
        self.procs.append(
            Proc(
                "recorder",
                0,
                na.argv("recorder", w.recorder, out=self.out.resolve()),
                logs / "recorder.log",
            )
        )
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
        if self.sc.faults or self.failover:  # failover: the plant time of a loss (died)
            self.faults.subscribe(self.tr)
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

    def respawn(self, p: Proc, k: int) -> None:
        """A scheduled restart at sample ``k``: the same command line again, appending to the
        same log; an agent is told ``k`` (:data:`~fdo.net.nodes.common.LIFE_ENV`)."""
        self.spawn(p, "ab", {LIFE_ENV: str(k)} if p.role == "agent" else None)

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

    def dead(self) -> Proc | None:
        for p in self.procs:
            assert p.popen is not None
            code = p.popen.poll()
            if p.fault is not None:  # the schedule's doing (or a loss already survived)
                continue
            if code is not None and self._survived(p):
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

    def _survived(self, p: Proc) -> bool:
        """Wall clock: agent ``p``, up once and now exited before the run was written, is
        lost: the others see its token go and re-plan without it, and the recorder completes
        without it. Said once here; the run goes on."""
        if not (self.failover and p.role == "agent" and self.written is None):
            return False
        if not any(r == "agent" and i == p.id and up for r, i, up, _ in self.alive_log):
            return False  # it never came up: a failed start, not a failed node
        p.fault = "died"
        why = describe_exit(p)
        t0 = self.faults.t0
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

    def send_info(self) -> None:
        """The recorder has everything: measure the links now and hand over the results."""
        assert self.tr is not None
        wire: dict[str, int] | None = None
        links: list[list[int]] | None = None
        if not (self.opts.router or self.opts.netns) and wirebytes.available():
            pids = {p.popen.pid: p.id for p in self.procs if p.role == "agent" and p.popen}
            socks = wirebytes.snapshot()
            per = wirebytes.per_edge(socks, pids)
            wire = {f"{s}->{d}": per.get((s, d), 0) for s, d in graph_edges(self.sc.adjacency)}
            links = [list(p) for p in sorted(wirebytes.agent_links(socks, pids))]
        agent_sent: dict[str, int] | None = None
        if self.opts.router and wirebytes.available():
            pids = {p.popen.pid: p.id for p in self.procs if p.role == "agent" and p.popen}
            sent = wirebytes.sent_per_process(wirebytes.snapshot(), pids)
            agent_sent = {str(i): b for i, b in sent.items()}
        if self.net is not None and wirebytes.available():
            agent_sent = {str(i): b for i, b in self._netns_sent().items()}
        processes: list[dict[str, Any]] = [
            {"role": p.role, "id": p.id, "pid": p.popen.pid if p.popen else None}
            | {"endpoints": p.endpoints}
            for p in self.procs
        ]
        if self.net is not None:
            for d in processes:
                h = self.net.host(d["role"], d["id"])
                d.update(netns=h.netns, address=h.address)
        self.ctl.put(
            pack(
                "ctl",
                cmd="info",
                secure=self.opts.secure,
                wire=wire,
                processes=processes,
                links=links,
                agent_sent=agent_sent,
                faults=self.faults.carried_out(),
                died=self.died,
                wire_method=wirebytes.METHOD
                if wire is not None
                else "not measured (all traffic through one router: links do not separate edges)",
            )
        )
        self.info_sent = True

    def _netns_sent(self) -> dict[int, int]:
        """Bytes each agent's socket to the router sent (``ss`` run inside its namespace).

        A namespace's sockets are invisible from the root namespace, where this runs.
        """
        assert self.net is not None
        socks: list[wirebytes.Socket] = []
        for p in self.procs:
            if p.role == "agent":
                r = subprocess.run(
                    [*self.net.exec_prefix("agent", p.id), "ss", "-tinpH", "state", "established"],
                    capture_output=True,
                    text=True,
                    timeout=10,
                )
                socks += wirebytes.parse_ss(r.stdout)
        pids = {p.popen.pid: p.id for p in self.procs if p.role == "agent" and p.popen}
        return wirebytes.sent_per_process(socks, pids)

    def stop(self) -> None:
        """SIGINT every process group, SIGKILL what is left after the grace period."""
        for p in self.procs:
            if p.popen is not None and p.popen.poll() is None:
                _signal_group(p.popen, signal.SIGINT)
        t_end = time.time() + STOP_GRACE
        while time.time() < t_end and not self.all_exited(include_router=True):
            time.sleep(0.02)
        for p in self.procs:
            if p.popen is not None and p.popen.poll() is None:
                _signal_group(p.popen, signal.SIGKILL)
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


class FaultRunner:
    """Carries out the scenario's ``[[fault]]`` schedule on the swarm's processes.

    Virtual clock: an agent to be killed or stopped at sample ``k`` first hands over every
    sample before ``k`` and says so (a ``parked`` progress message with the bundles it sent
    per out-link); once its out-neighbours report (progress) that they hold every one, it
    gets SIGKILL (SIGSTOP), so what it sent is a function of the schedule alone and the run
    stays bit-identical to ``fdo simulate``. Wall clock: the signal goes at plant time ``at``
    (``t0 + at``, from the plant's start message).
    """

    def __init__(self, sw: Swarm) -> None:
        self.sw = sw
        self.pending = list(sw.sc.faults)
        self.parked: dict[int, int] = {}  # agent -> the sample it is parked at
        self.sent: dict[int, dict[int, int]] = {}  # parked agent -> bundles sent per out-link
        self.got: dict[tuple[int, int], int] = {}  # (src, dst) -> bundles dst has received
        #: The newest sample any agent reports stepped (virtual: plant time without the
        #: recorder's status, which a stopped or restarting recorder does not send).
        self.k_stepped = -1
        self.t0: float | None = None
        self.done: list[dict[str, Any]] = []  # what was carried out, when (wall time)

    def subscribe(self, tr: Transport) -> None:
        tr.subscribe(self.sw.keys.progress("*"), self._on_progress)
        tr.subscribe(self.sw.keys.ctl, self._on_ctl)

    def _on_progress(self, key: str, data: bytes) -> None:  # Zenoh thread: no Zenoh calls
        try:
            d = unpack(data, "progress")
            i = int(d["i"])
            self.k_stepped = max(self.k_stepped, int(d["k"]))
            for src, n in d["edges"].items():
                self.got[(int(src), i)] = int(n)
            if "parked" in d:
                self.sent[i] = {int(v): int(n) for v, n in d["sent"].items()}
                self.parked[i] = int(d["parked"])
        except (ProtocolError, KeyError, ValueError, TypeError):
            return

    def _on_ctl(self, key: str, data: bytes) -> None:  # Zenoh thread: no Zenoh calls
        try:
            d = unpack(data, "ctl")
            if d.get("cmd") == "start" and self.t0 is None:
                self.t0 = float(d["t0"])
        except (ProtocolError, KeyError, ValueError, TypeError):
            return

    def carried_out(self) -> list[dict[str, Any]]:
        """What was done and when, in plant time (``signalled_at``; ``None`` before t0).

        For the plant, recorder and router also what the launcher's own session saw (wall
        clock): ``detected_at``, its first token change after the signal (a router loss
        takes every token), and ``back_at``, the first token back after a restart.
        """
        t0 = self.t0 if self.sw.opts.clock == "wall" else None  # virtual: no plant time
        out = []
        for d in self.done:
            e = {k: v for k, v in d.items() if k != "t"}
            e["signalled_at"] = d["t"] - t0 if t0 is not None else None
            if t0 is not None and d["target"] in ("plant", "recorder", "router"):
                role = None if d["target"] == "router" else d["target"]
                up = d["action"] not in ("kill", "stop")
                seen = [
                    t
                    for r, _, u, t in self.sw.alive_log
                    if t >= d["t"] and u == up and r in (role or r,) and r != "launcher"
                ]
                e["detected_at" if not up else "back_at"] = min(seen) - t0 if seen else None
            out.append(e)
        return out

    def nap(self, idle: float) -> float:
        """How long the launcher may sleep: up to the next wall-clock fault (1 ms early)."""
        if self.pending and self.t0 is not None and self.sw.opts.clock == "wall":
            return max(0.0005, min(idle, self.t0 + self.pending[0].at - time.time()))
        return idle

    def poll(self) -> None:
        """Carry out every fault that is due now."""
        while self.pending and self._due(self.pending[0]):
            self._apply(self.pending.pop(0))

    def ended(self) -> str | None:
        """Why the run cannot go on after a scheduled fault of a process it needs, or None.

        The plant is the clock: its loss ends the run. The recorder writes the run and in
        router mode every link goes through the router: their loss ends it unless the
        schedule restarts them (a restarted recorder replays its journal and is sent what the
        nodes still hold; clients reconnect to a restarted router).
        """
        back = {f.target for f in self.pending if f.action == "restart"}
        for d in self.done:
            if d["target"] in back or self.sw.procs_by_name(d["target"]).fault != "killed":
                continue
            if d["action"] == "kill" and d["target"] in ("plant", "recorder", "router"):
                at = d["at"]
                return {
                    "plant": f"the plant was killed at plant time {at:g} s as scheduled: the "
                    "run ends there (no plant, no samples; nothing is written)",
                    "recorder": f"the recorder was killed at plant time {at:g} s as scheduled "
                    "and not restarted: the run ends there (nothing is written)",
                    "router": f"the router was killed at plant time {at:g} s as scheduled and not "
                    "restarted: every link went through it, so the run ends there",
                }[d["target"]]
        return None

    def _due(self, f: Fault) -> bool:
        p = next((p for p in self.sw.procs if p.name == f.target), None)
        if f.agent is None and f.action == "restart" and p is not None and p.fault == "killed":
            # Virtual: at once (no plant time without a recorder); wall: not before ``at``.
            gone = p.popen is not None and p.popen.poll() is not None
            if not gone or self.sw.opts.clock == "virtual":
                return gone
        if self.sw.opts.clock == "virtual" and f.agent is None:
            # Plant time from the recorder's status, or from the agents' progress (the plant
            # has published every sample an agent has stepped) while the recorder is frozen.
            t = max(float(self.sw.status.get("t", 0.0)), self.k_stepped * self.sw.sc.dt)
            return t >= f.at
        if self.sw.opts.clock == "virtual" and f.agent is not None and not f.leaves:
            # A new process as soon as the old one is gone: the plant holds sample k for it.
            # A stopped one is ended first (below): the schedule restarts its filters anyway.
            p = next(p for p in self.sw.procs if p.name == f.target)
            if p.fault == "stopped":
                return True
            return p.fault == "killed" and p.popen is not None and p.popen.poll() is not None
        if self.sw.opts.clock == "virtual" and f.agent is not None and f.leaves:
            # Parked, and every bundle it sent is in: killing it now loses nothing it sent.
            j = f.agent
            return self.parked.get(j) == f.k and all(
                self.got.get((j, v), 0) >= n for v, n in self.sent[j].items()
            )
        return self.t0 is not None and time.time() >= self.t0 + f.at

    def _apply(self, f: Fault) -> None:
        p = next((p for p in self.sw.procs if p.name == f.target), None)
        if p is None or p.popen is None:
            return
        sig = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}.get(f.action)
        if f.action == "cont" and f.agent is not None and self.sw.opts.clock == "virtual":
            # Virtual time: the schedule gives a continued agent fresh filters at its sample,
            # as a restart (config/faults.py); the plant waits for a new process's token.
            _signal_group(p.popen, signal.SIGKILL)
            p.popen.wait(timeout=5)
            self.sw.respawn(p, f.k)
            p.fault = None
        elif sig is not None:
            _signal_group(p.popen, sig)
            p.fault = {"kill": "killed", "stop": "stopped", "cont": None}[f.action]
        elif f.action == "restart":
            if p.popen.poll() is None:  # a restart of a running process: kill it first
                _signal_group(p.popen, signal.SIGKILL)
                p.popen.wait(timeout=5)
            self.sw.respawn(p, f.k)
            p.fault = None
            if p.role == "recorder":  # the new one reports from scratch and needs the info
                self.sw.status, self.sw.info_sent, self.sw.written = {}, False, None
        self.done.append({"at": f.at, "action": f.action, "target": f.target, "t": time.time()})


def _signal_group(popen: subprocess.Popen[bytes] | Forked, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(popen.pid, sig)


def _waiting(out: Path) -> str:
    """``"; the recorder still waits for ..."``: its newest such log line, if it wrote one."""
    try:
        lines = (out / "logs" / "recorder.log").read_text(errors="replace").splitlines()
    except OSError:
        return ""
    said = [ln.split("still waiting for ", 1)[1] for ln in lines if "still waiting for " in ln]
    return f"; the recorder still waits for {said[-1]}" if said else ""


def describe_exit(p: Proc) -> str:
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


def swarm_up(
    sc: Scenario,
    out: Path,
    opts: SwarmOptions,
    on_status: Callable[[Swarm], None] | None = None,
    on_session: Callable[[Swarm], None] | None = None,
) -> RunMetrics:
    """Run the whole swarm; returns its metrics (metrics.json). Raises RunError when a process
    fails. ``on_status`` is called with the swarm every poll of the run, ``on_session`` once
    the launcher's session is open and before the plant may start (:attr:`Swarm.on_session`)."""
    if opts.netns:
        # Kernel objects outlive a killed launcher: make SIGTERM unwind (and tear down) too.
        with sigterm_interrupts():
            return _swarm_up(sc, out, opts, on_status, on_session)
    return _swarm_up(sc, out, opts, on_status, on_session)


def _swarm_up(
    sc: Scenario,
    out: Path,
    opts: SwarmOptions,
    on_status: Callable[[Swarm], None] | None = None,
    on_session: Callable[[Swarm], None] | None = None,
) -> RunMetrics:
    for n, f in enumerate(sc.faults, 1):
        if f.target == "router" and not (opts.router or opts.netns):
            raise InputError(
                "expected a router to fault: run with --router (or --netns), found a peer swarm",
                source=str(sc.path),
                field=f"fault[{n}].target",
            )
        if f.target == "router" and opts.clock == "virtual":
            raise InputError(
                "expected --clock wall for a router fault (what is in flight when the router "
                "goes is lost, and virtual time waits for every message)",
                source=str(sc.path),
                field=f"fault[{n}].target",
            )
    sw = Swarm(sc, out, opts)
    sw.on_session = on_session
    sw.start_zygote()
    try:
        wiring = sw.plan_and_wire()
    except BaseException:
        sw.stop()
        raise
    limit = opts.run_timeout
    t_end = time.time() + opts.up_timeout + (limit or 0.0)
    seen, t_seen = _progress(sw), time.time() + opts.up_timeout  # start-up has its own time
    try:
        sw.start(wiring)
        while sw.written is None or not sw.all_exited():
            time.sleep(sw.faults.nap(0.05))
            if on_status is not None:
                on_status(sw)
            if sw.status.get("complete") and not sw.info_sent:
                sw.send_info()
            sw.faults.poll()
            why = sw.faults.ended()
            if why is not None:
                raise RunError(why)
            bad = sw.dead()
            if bad is not None:
                raise RunError(describe_exit(bad))
            now, now_seen = time.time(), _progress(sw)
            if limit is not None and now > t_end:
                raise RunError(f"the run did not finish within {limit:g} s (see {out}/logs)")
            if now_seen != seen:
                seen, t_seen = now_seen, now
            elif limit is None and now > t_seen + opts.stall:
                raise RunError(
                    f"the run made no progress for {opts.stall:g} s (plant time "
                    f"{sw.status.get('t', 0.0):g} s of {sc.duration:g} s{_waiting(out)}; "
                    f"see {out}/logs)"
                )
            if sw.written is not None and not sw.all_exited():
                _wait_exit(sw, STOP_GRACE + 3.0)
    except KeyboardInterrupt:
        sw.stop()
        raise Interrupted(f"stopped all {len(sw.procs)} processes of run {sw.run}") from None
    finally:
        sw.stop()
    return RunMetrics.from_dict(json.loads((out / "metrics.json").read_text()))


def _progress(sw: Swarm) -> tuple[Any, ...]:
    """What moves while a run is alive: the plant's time, each agent's newest estimate, the
    recorder's completion and writing (from the recorder's status, every 0.5 s) and, with a
    fault schedule, the newest sample an agent reports stepped (the recorder may be down)."""
    st = sw.status
    agents = st.get("agents") or {}
    newest = tuple(sorted((str(a), v.get("k")) for a, v in agents.items() if isinstance(v, dict)))
    return st.get("t"), newest, st.get("complete"), sw.written, sw.faults.k_stepped


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt here (main thread only): both end in one teardown."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _wait_exit(sw: Swarm, timeout: float) -> None:
    t_end = time.time() + timeout
    while time.time() < t_end and not sw.all_exited():
        time.sleep(0.02)
