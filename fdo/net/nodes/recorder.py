"""The recorder process: collects truth, estimates and counters, writes the run directory.

Every batch and final-counter message it accepts goes to its journal before it is
acknowledged (net/nodes/held.py): a recorder started again on the same run directory replays
the journal, and the agents and the plant send again whatever they still hold, so a restart
loses no sample they held; metrics.json's ``lost_samples`` names every sample that is missing.

It publishes a live status (sample time, each agent's progress and current error, per-edge
message counts) twice a second. When every sample of every agent and every node's final
counters are in, it says so; if a launcher is up (liveliness) it waits for the launcher's
measurements (per-link wire bytes, the process list), then writes exactly what
``fdo simulate`` writes (trace.npz, metrics.json, figures) and tells every node to stop.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import load_plan_for, method_for
from fdo.config.faults import lifetimes
from fdo.config.runspec import spec_for
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.faults import fault_events, schedule_for
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.traffic import EdgeCount, NetemLog, NetemRow
from fdo.net import wirebytes
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes.common import (
    ROUTER_SETTLE,
    Events,
    declare_alive,
    die_with_parent,
    fault_lease,
    log,
    process_stats,
    realtime_start,
    realtime_stop,
)
from fdo.net.nodes.held import Journal, Range, add_range, ranges_of
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import Keys, ProtocolError, pack, uint, unarr, unpack
from fdo.net.transport import Transport, ZenohOptions
from fdo.study.figures import available
from fdo.study.outputs import write_run
from fdo.study.painter import Painter
from fdo.topology.routes import edges as graph_edges
from fdo.types import Array

STATUS_EVERY = 0.5
#: The recorder's journal, in the run directory until the run is written.
JOURNAL = "recorder.journal"
#: Seconds between log lines that say what an incomplete recording still waits for, once
#: the plant has sent its final counters (a run that hangs says why in recorder.log).
WAITING_EVERY = 10.0
#: How long to wait for the launcher's measurements once everything else is in.
INFO_TIMEOUT = 15.0
#: Wall clock: once the rest is in, how long to wait for a restarted agent's counters (s).
LATE_REPORTS = 3.0


class Collector:
    """What the recorder has received so far (pure bookkeeping, no network)."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        K, n, N = sc.K, sc.n, sc.N
        self.x = np.full((K, n), np.nan)
        self.x_mask = np.zeros(K, dtype=bool)  # samples held (a batch sent again is one)
        self.xhat = np.full((N, K, n), np.nan)
        self.xhat_mask = np.zeros((N, K), dtype=bool)
        self.newest = np.full(N + 1, -1, dtype=np.int64)  # newest sample held (0: the truth)
        #: Samples a node dropped unacknowledged (it said so): not worth waiting for.
        self.given_up: dict[int, list[Range]] = {}  # 0: the plant's truth; i: agent i
        self.agents: dict[int, AgentRecord] = {}
        self.edges_in: dict[int, dict[str, dict[str, int]]] = {}
        #: Each process of an agent (``life``: its start time) reports once (maybe twice, to a
        #: restarted recorder): its counters, kept per life and summed over lives.
        self.lives_seen: dict[int, dict[float, tuple[AgentRecord, dict[str, Any]]]] = {}
        #: Netem rows as they come: (agent, life, first sample of the batch; -1: final).
        self.netem_parts: dict[tuple[int, float, int], list[NetemRow]] = {}
        self.ack: tuple[str, int, int] | None = None  # what the last message asks to ack
        #: Per process: ``[lost, back]`` plant times of each router loss it saw (its report).
        self.router_lost: dict[str, list[Any]] = {}
        #: Bundles that never came, per edge ``"src->dst"`` (the agents' reports).
        self.undelivered: dict[str, int] = {}
        self.plant_stats: dict[str, Any] | None = None
        self.edges_now: dict[tuple[int, int], int] = {}
        self.progress: dict[int, int] = {}
        self.bad = 0
        #: Estimates each agent publishes: every sample of the run, bar those of the
        #: scheduled faults in which its process is gone.
        self.steps = np.array(
            [sum(b - a for a, b in lifetimes(sc.faults, i, K)) for i in range(1, N + 1)]
        )
        self.faults: list[Any] = []  # the run's fault events (engine/faults.py)
        self.wall = False
        self.reports = np.zeros(N, dtype=np.int64)  # final counters received, per agent
        # Every life of an agent's process reports its own (virtual time: a dying one too).
        self.lives = np.array([max(1, len(lifetimes(sc.faults, i, K))) for i in range(1, N + 1)])
        # The sample each agent's process runs to: K unless the schedule ends it for good.
        self.ends = np.array(
            [max((b for _, b in lifetimes(sc.faults, i, K)), default=0) for i in range(1, N + 1)]
        )
        #: Wall clock: agents whose token went before their final report (a process that
        #: died outside the schedule), with the wall time it went; its return takes it out.
        self.gone: dict[int, float] = {}
        self.life_mask = np.zeros((N, K), dtype=bool)  # the samples of each agent's lives
        for i in range(1, N + 1):
            for a, b in lifetimes(sc.faults, i, K):
                self.life_mask[i - 1, a:b] = True

    @property
    def x_have(self) -> int:
        return int(self.x_mask.sum())

    def _given(self, who: int, d: dict[str, Any]) -> None:
        for a, b in d.get("given_up") or ():
            add_range(self.given_up.setdefault(who, []), int(a), int(b))

    def _mask(self, who: int) -> np.ndarray:
        m = np.zeros(self.sc.K, dtype=bool)
        for a, b in self.given_up.get(who, ()):
            m[a:b] = True
        return m

    def _span(self, d: dict[str, Any]) -> tuple[int, Array]:
        """A batch's first sample and its rows, checked to lie within the run: a slice past
        the end would be cut short without an error (a one-row block even broadcasts into an
        empty one), and a negative start would count from the end."""
        k0, n = uint(d, "k0"), d.get("n")
        if n != self.sc.n:
            raise ProtocolError(f"field 'n': expected {self.sc.n} states, found {n!r}", "shape")
        block = unarr(d.get("x"), (-1, self.sc.n))
        if k0 + block.shape[0] > self.sc.K:
            raise ProtocolError(
                f"samples {k0}..{k0 + block.shape[0] - 1} outside the run's 0..{self.sc.K - 1}",
                "future",
            )
        return k0, block

    def on(self, kind: str, key: str, data: bytes) -> dict[str, Any] | None:
        """Take one message; returns a control message when it is one."""
        sc = self.sc
        self.ack = None
        if kind == "truth":
            d = unpack(data, "truth")
            k0, block = self._span(d)
            self.x[k0 : k0 + block.shape[0]] = block
            self.x_mask[k0 : k0 + block.shape[0]] = True
            self.newest[0] = max(self.newest[0], k0 + block.shape[0] - 1)
            self._given(0, d)
            self.ack = ("plant", 0, k0)
        elif kind == "est":
            d = unpack(data, "est")
            i = int(d["i"])
            if not 1 <= i <= sc.N:
                raise ValueError(f"field 'i': expected an agent id in 1..{sc.N}, found {i}")
            k0, block = self._span(d)
            self.xhat[i - 1, k0 : k0 + block.shape[0]] = block
            self.xhat_mask[i - 1, k0 : k0 + block.shape[0]] = True
            self.newest[i] = max(self.newest[i], k0 + block.shape[0] - 1)
            if "netem" in d:
                self.netem_parts[(i, float(d["life"]), k0)] = _rows(d["netem"])
            self._given(i, d)
            self.ack = ("agent", i, k0)
        elif kind == "stats":
            d = unpack(data, "stats")
            if d["role"] == "agent":
                i = int(d["id"])
                life = float(d.get("life", 0.0))
                rec = AgentRecord.from_dict(d["stats"])
                self.lives_seen.setdefault(i, {})[life] = (rec, d["edges_in"])
                if d.get("router_lost"):
                    self.router_lost[f"agent {i}"] = list(d["router_lost"])
                for src, n in (d.get("undelivered") or {}).items():
                    self.undelivered[f"{int(src)}->{i}"] = int(n)
                self.netem_parts[(i, life, -1)] = _rows(d["netem"])
                self._given(i, d)
                self._combine(i)
            else:
                self.plant_stats = d["stats"]
                if d["stats"].get("router_lost"):
                    self.router_lost["plant"] = list(d["stats"]["router_lost"])
                self._given(0, d)
        elif kind == "progress":
            d = unpack(data, "progress")
            i = int(d["i"])
            self.progress[i] = int(d["k"])
            for s, m in d["edges"].items():
                self.edges_now[(int(s), i)] = int(m)
        elif kind == "ctl":
            return unpack(data, "ctl")
        _ = sc
        return None

    def _combine(self, i: int) -> None:
        """Agent ``i``'s counters over the lives reported so far (in start order)."""
        lives = [v for _, v in sorted(self.lives_seen[i].items())]
        rec, edges = lives[0][0], {s: dict(c) for s, c in lives[0][1].items()}
        for r, e in lives[1:]:  # a restarted process: one more life
            rec = _lives(rec, r)
            for src, c in e.items():
                now = edges.setdefault(src, dict.fromkeys(c, 0))
                for f, v in c.items():
                    now[f] = int(now[f]) + int(v)
        self.agents[i], self.edges_in[i] = rec, edges
        self.reports[i - 1] = len(lives)

    def token(self, i: int, up: bool, when: float) -> bool:
        """Agent ``i``'s liveliness token came up or went (wall clock); whether that makes it
        gone or back. An agent leaves only after the recorder's stop, so a token that goes
        before its final report is its process lost: the run completes without it (what it
        had not sent is lost with it, as with a scheduled kill)."""
        if not self.wall or not 1 <= i <= self.sc.N:
            return False
        if up:
            return self.gone.pop(i, None) is not None
        if self.reports[i - 1] >= self.lives[i - 1] or i in self.gone:
            return False
        self.gone[i] = when
        return True

    def _pending(self) -> tuple[np.ndarray, dict[int, np.ndarray], list[int]]:
        """What is neither held nor given up yet: the truth's samples, each needed agent's
        samples of its lives, and the needed agents whose final counters are not all in."""
        need = self.needed
        truth = ~(self.x_mask | self._mask(0))
        gaps = {
            int(i): self.life_mask[i - 1] & ~(self.xhat_mask[i - 1] | self._mask(i)) for i in need
        }
        reports = [int(i) for i in need if self.reports[i - 1] < self.lives[i - 1]]
        return truth, gaps, reports

    @property
    def complete(self) -> bool:
        """Every sample is held or given up, every expected report is in."""
        truth, gaps, reports = self._pending()
        return (
            not truth.any()
            and not any(g.any() for g in gaps.values())
            and not reports
            and self.plant_stats is not None
        )

    def waiting(self) -> str:
        """What the recording still waits for, in words (``""`` when complete): the samples
        of the truth and of each needed agent not held or given up, and the final counters
        not in."""
        truth, gaps, reports = self._pending()
        parts = [f"true states {_spans(ranges_of(truth))}"] if truth.any() else []
        for i, g in gaps.items():
            if g.any():
                parts.append(f"agent {i}'s estimates {_spans(ranges_of(g))}")
        if reports:
            parts.append(f"the final counters of agents {reports}")
        if self.plant_stats is None:
            parts.append("the plant's final counters")
        return "; ".join(parts)

    def lost(self) -> dict[str, Any]:
        """The samples missing from the recording (``[a, b)`` ranges) and what the nodes said
        they gave up: ``truth`` (the plant's), and per agent that the run needs (its lives'
        samples; wall clock: agents the schedule kills are left out, what they had not sent
        is lost with them)."""
        agents = {
            str(i): ranges_of(self.life_mask[i - 1] & ~self.xhat_mask[i - 1]) for i in self.needed
        }
        truth = ranges_of(~self.x_mask)
        count = sum(b - a for rs in [truth, *agents.values()] for a, b in rs)
        given = {("truth" if w == 0 else str(w)): r for w, r in sorted(self.given_up.items())}
        return {"samples": count, "truth": truth, "agents": agents, "given_up": given}

    @property
    def needed(self) -> np.ndarray:
        """The agents whose every estimate and final counters must come (1-based ids).

        Wall clock: an agent the schedule kills, stops or restarts is signalled wherever it
        is, so what it had not sent is lost, and a new process starts when it is up; an agent
        :attr:`gone` outside the schedule neither; the others all (:attr:`late` are waited
        for a little). Virtual time: every agent (a dying one hands over everything before
        its end first).
        """
        N = self.sc.N
        if not self.wall:
            return np.arange(1, N + 1)
        hit = {f.agent for f in self.sc.faults if f.agent is not None} | set(self.gone)
        return np.array([i for i in range(1, N + 1) if i not in hit], dtype=np.int64)

    @property
    def late(self) -> list[int]:
        """Wall clock: restarted agents running at the end whose final counters are not in
        yet (their new process reports once, and may have come up too late to run at all)."""
        if not self.wall:
            return []
        need = set(self.needed.tolist())
        K = self.sc.K
        return [
            i
            for i in range(1, self.sc.N + 1)
            if i not in need and self.ends[i - 1] == K and self.reports[i - 1] == 0
        ]

    def status(self) -> dict[str, Any]:
        """A compact live summary (what the launcher shows)."""
        sc = self.sc
        agents = {}
        for i in range(1, sc.N + 1):
            k = int(self.newest[i])
            err = None
            if k >= 0 and self.x_mask[k] and self.xhat_mask[i - 1, k]:
                e = self.xhat[i - 1, k] - self.x[k]
                err = None if np.isnan(e).any() else float(np.linalg.norm(e))
            agents[str(i)] = {"k": k, "err": err}
        return {
            "t": max(int(self.newest[0]), 0) * sc.dt,
            "agents": agents,
            "edges": {f"{s}->{d}": m for (s, d), m in sorted(self.edges_now.items())},
            "complete": self.complete,
        }

    def estimate_wire(self, run: RunRecord, sent: dict[int, int], clock: str) -> dict[str, Any]:
        """Per-edge wire bytes where links do not separate edges (all through a router).

        Each edge gets its payload plus the framing per message; the check compares, per agent,
        everything it published (estimated the same way, plus one session's overhead) with the
        bytes its socket to the router really sent.
        """
        for (s, _d), ec in run.edges.items():
            ec.wire_bytes = (
                round(wirebytes.estimate(ec.payload_bytes, ec.messages, clock))
                if (s in self.agents)
                else None
            )
        agents = {}
        for i, rec in self.agents.items():
            msgs, nbytes = rec.published or (0, 0)
            est = wirebytes.estimate(int(nbytes), int(msgs), clock) + wirebytes.SESSION_BYTES
            meas = sent.get(i)
            agents[str(i)] = {
                "estimated": round(est),
                "measured": meas,
                "relative_error": (est - meas) / meas if meas else None,
            }
        errs = [
            abs(a["relative_error"]) for a in agents.values() if a["relative_error"] is not None
        ]
        return {"agents": agents, "max_relative_error": max(errs) if errs else None}

    def run_record(self, method: str, wire: dict[str, int] | None, wall: float) -> RunRecord:
        """The run as the in-process engine records it, from what the agents reported."""
        sc = self.sc
        edges = {e: EdgeCount() for e in graph_edges(sc.adjacency)}
        for i, per_src in self.edges_in.items():
            for src, c in per_src.items():
                ec = edges[(int(src), i)]
                ec.messages, ec.floats = int(c["messages"]), int(c["floats"])
                ec.payload_bytes, ec.lost = int(c["payload_bytes"]), int(c["lost"])
        if wire is not None:
            for key, b in wire.items():
                s, d = (int(v) for v in key.split("->"))
                if (s, d) in edges:
                    edges[(s, d)].wire_bytes = int(b)
        X = self.x
        return RunRecord(
            method=method,
            t=np.arange(sc.K, dtype=np.float64) * sc.dt,
            x=X,
            xhat=self.xhat,
            # An agent killed in wall time sends no final counters: only its estimates count.
            agents=[self.agents.get(i, AgentRecord(i)) for i in range(1, sc.N + 1)],
            edges=edges,
            netem=NetemLog.merged([rs for _, rs in sorted(self.netem_parts.items())]),
            wall_seconds=wall,
            y=sc.sensors().record(X),
            faults=self.faults,
        )


def main(cfg: NodeArgs) -> int:
    """Record one run into ``cfg.out`` until it is written or the recorder is told to stop."""
    assert cfg.out is not None  # NodeArgs.check: a recorder has its run directory
    out, zopts, figures = cfg.out, cfg.zenoh, cfg.figures
    die_with_parent()
    # Virtual clock: matplotlib is imported beside the run. Wall clock: only once it is over,
    # so that no import takes a core from the agents while they keep time.
    early = figures and available() and cfg.clock != "wall"
    with Painter() if early else nullcontext() as painter:
        rec = Recording(cfg, out)
        with Transport(fault_lease(rec.sc, zopts)) as tr:
            rec.open(tr, zopts)
            if not rec.receive():
                return 0
            realtime_stop()  # writing the outputs is long work: not at real-time priority
            rec.finish(figures, painter)
    return 0


class Recording:
    """One recorder's run: what it received (:class:`Collector`), its journal, its session.

    :meth:`open` replays the journal and subscribes; :meth:`receive` takes messages until the
    recording is complete; :meth:`finish` derives the run and writes the run directory.
    """

    def __init__(self, cfg: NodeArgs, out: Path) -> None:
        self.t_start = time.time()
        self.cfg, self.out = cfg, out
        self.sc = load_scenario(cfg.scenario, kernels_of=())
        self.plan = load_plan_for(self.sc, cfg.plan)
        self.spec = spec_for(self.sc, self.plan, cfg.spec, cfg.plan, cfg.run, cfg.clock, cfg.method)
        self.keys = cfg.keys
        self.ev = Events()
        self.ev.install_signals()
        self.col = Collector(self.sc)
        self.col.wall = self.spec.wall
        self.metrics = NodeMetrics(cfg.metrics_port, "recorder")
        if self.col.wall:  # a starved recorder would back-pressure every agent's estimates
            realtime_start("recorder")
        out.mkdir(parents=True, exist_ok=True)
        self.journal = Journal(out / JOURNAL, cfg.run)
        self.launcher_up = False
        #: The launcher's measurements (its ``info`` message), once they came.
        self.info: dict[str, Any] | None = None
        self.t_first: float | None = None  # the plant's start, as this recorder saw it
        self.t_complete: float | None = None
        self.losses: list[tuple[float, int]] = []  # (wall time, agent) of tokens gone
        self.zopts = ZenohOptions()

    def open(self, tr: Transport, zopts: ZenohOptions) -> None:
        """Replay the journal, declare the publishers and subscriptions, then the token."""
        col, keys, journal = self.col, self.keys, self.journal
        for kind, key, data in journal.replayed:  # a restart: what the last recorder accepted
            try:
                col.on(kind, key, data)
            except (ProtocolError, KeyError, ValueError, TypeError):
                continue
        if journal.replayed:
            log(
                "recorder",
                f"restarted: {len(journal.replayed)} messages replayed from {journal.path.name}; "
                f"holding {col.x_have} true states, {int(col.xhat_mask.sum())} estimates",
            )
        self.tr, self.zopts = tr, zopts
        self.status_pub = tr.publisher(keys.status, express=False)
        self.ctl_pub = tr.publisher(keys.ctl)
        self.acks = {
            ("agent", i): tr.publisher(keys.ack("agent", i)) for i in range(1, self.sc.N + 1)
        }
        self.acks[("plant", 0)] = tr.publisher(keys.ack("plant", 0))
        ev = self.ev
        for kind, key in (
            ("truth", keys.truth),
            ("est", keys.est("*")),
            ("stats", keys.stats("*", "*")),
            ("progress", keys.progress("*")),
            ("ctl", keys.ctl),
        ):
            tr.subscribe(key, ev.handler(kind))
        tr.watch(
            keys.alive("launcher", "*"), lambda k, up: ev.put("launcher", k, b"1" if up else b"")
        )
        if col.wall:  # an agent lost outside the schedule is not waited for (Collector.token)
            tr.watch(
                keys.base + "/alive/agent/*",
                lambda k, up: ev.put("alive", k, b"1" if up else b""),
            )
        declare_alive(tr, keys.alive("recorder", 0))

    def receive(self) -> bool:
        """Take messages until the recording is complete (True) or a stop came (False)."""
        next_status = time.time()
        next_waiting = 0.0
        while True:
            item = self.ev.get(0.1)
            while item is not None:
                if not self._take(*item):
                    return False
                item = self.ev.get(0.0)
            now = time.time()
            self._settle_losses(now)
            if now >= next_status:
                self._publish_status()
                next_status = now + STATUS_EVERY
            col = self.col
            if col.plant_stats is not None and now >= next_waiting and not col.complete:
                if next_waiting > 0:  # the first time is the plant's end: give it a while
                    log("recorder", f"still waiting for {col.waiting()}")
                next_waiting = now + WAITING_EVERY
            if col.complete and self._done_waiting(now):
                return True

    def _take(self, kind: str, key: str, data: bytes) -> bool:
        """One event; False when it tells the recorder to stop."""
        col = self.col
        if kind == "signal":
            return False
        if kind == "launcher":
            self.launcher_up = bool(data)
        elif kind == "alive":
            tail = Keys.tail(key, 1)[0]
            i = int(tail) if tail.isdigit() else 0  # a token of no agent: ignored
            if data:
                if col.token(i, True, time.time()):
                    log("recorder", f"agent {i} back")
            else:  # decided after a settle: the router's loss takes every token
                self.losses.append((time.time(), i))
            return True
        else:
            try:
                ctl = col.on(kind, key, data)
                if kind in ("truth", "est", "stats"):  # journaled, then acknowledged
                    self.journal.append(kind, key, data)
                if col.ack is not None:
                    role, ident, k0 = col.ack
                    self.acks[(role, ident)].put(pack("ack", k0=k0))
                cmd = ctl.get("cmd") if ctl else None
                if cmd == "info":
                    self.info = ctl
                elif cmd == "start":
                    self.t_first = time.time()
                elif cmd == "stop":
                    return False
            except (ProtocolError, KeyError, ValueError, TypeError) as e:
                col.bad += 1
                self.metrics.bad(kind)
                log("recorder", f"dropped a bad {kind} message on {key}: {e}")
        return True

    def _settle_losses(self, now: float) -> None:
        """Tokens gone long enough ago, with the router still there, are agents lost."""
        routed = self.zopts.mode == "client"  # through a router: its loss takes every token
        while self.losses and now >= self.losses[0][0] + ROUTER_SETTLE:
            when, i = self.losses.pop(0)
            if (not routed or self.tr.peers()) and self.col.token(i, False, when):
                log("recorder", f"agent {i} gone before its final report: not waited for")

    def _publish_status(self, **extra: Any) -> None:
        st = self.col.status()
        self.status_pub.put(pack("status", **st, **extra))
        self.metrics.count(self.col.x_have)
        self.metrics.errors(st)

    def _done_waiting(self, now: float) -> bool:
        """Complete: whether to write now, or wait a little for late reports and the
        launcher's measurements."""
        if self.t_complete is None:
            self.t_complete = now
            self.status_pub.put(pack("status", **self.col.status()))
        if self.col.late and now < self.t_complete + LATE_REPORTS:
            return False
        waiting = self.launcher_up or self.cfg.expect_launcher
        return not (waiting and self.info is None and now < self.t_complete + INFO_TIMEOUT)

    def finish(self, figures: bool, painter: Painter | None) -> None:
        """The run from what came in: fault events, the record, metrics and files, then stop."""
        col, out = self.col, self.out
        wall = (self.t_complete or time.time()) - (self.t_first or self.t_start)
        self._fault_events()
        info = self.info or {}
        run = col.run_record(self.spec.method, info.get("wire"), wall)
        extra = self._extra(run)
        if painter is None and figures and available():  # beside the metrics, all the same
            with Painter() as late:
                write_run(out, self.sc, run, "swarm", extra, figures=figures, painter=late)
        else:
            write_run(out, self.sc, run, "swarm", extra, figures=figures, painter=painter)
        self.journal.close(remove=True)  # the run is written: nothing left to replay
        self._publish_status(written=str(out))
        log("recorder", f"wrote {out}")
        self.ctl_pub.put(pack("ctl", cmd="stop"))
        time.sleep(0.2)  # let the stop leave before the session closes
        self.metrics.close()

    def _fault_events(self) -> None:
        """The schedule in virtual time, the views in wall clock (losses outside the schedule
        included), and when the launcher really sent each signal (its record, by the fault's
        place in the schedule)."""
        col, sc = self.col, self.sc
        if not (self.spec.scheduled or self.spec.failover):
            return
        method = method_for(sc, self.plan, self.spec.method)
        col.faults = fault_events(
            sc, schedule_for(sc, method), [col.agents[i] for i in sorted(col.agents)], col.wall
        )
        done = {int(d["fault"]): d for d in (self.info or {}).get("faults") or []}
        fault_of = {(f.at, f.action, f.target): n for n, f in enumerate(sc.faults)}
        for fe in col.faults:
            d = done.get(fault_of.get((fe.at, fe.action, fe.target), -1))
            if d is not None:
                fe.signalled_at = d.get("signalled_at")
                if fe.detected_at is None:  # plant, recorder, router: the launcher saw it
                    fe.detected_at = d.get("detected_at", d.get("back_at"))

    def _extra(self, run: RunRecord) -> dict[str, Any]:
        """What metrics.json holds besides the metrics: the processes, the wire, the losses."""
        col, info = self.col, self.info
        secure = self.zopts.secure
        extra: dict[str, Any] = {
            "clock": self.spec.clock,
            "run": self.spec.run,
            "plant": col.plant_stats,
            "recorder": {
                "bad_messages": col.bad,
                "process": asdict(process_stats(self.t_start)),
            },
            # Told by the launcher; without one (compose), this node's own links say it.
            "secure": bool(info.get("secure", secure)) if info else secure,
            "lost_samples": col.lost(),
        }
        if any(f.target == "router" for f in self.sc.faults):  # what each process saw of it
            extra["router_lost"] = col.router_lost
            extra["undelivered_bundles"] = {e: n for e, n in col.undelivered.items() if n}
        if not info:
            return extra
        if info.get("died"):  # agents lost outside the schedule: how they exited
            extra["died"] = info["died"]
        extra["processes"] = info.get("processes", [])
        extra["wire"] = info.get("wire_method")
        extra["agent_links"] = info.get("links")
        if info.get("agent_sent"):
            sent = {int(i): int(b) for i, b in info["agent_sent"].items()}
            extra["wire_check"] = col.estimate_wire(run, sent, self.spec.clock)
            extra["wire"] = wirebytes.ESTIMATE.format(c=wirebytes.FRAMING[self.spec.clock])
        return extra


def _spans(rs: list[list[int]]) -> str:
    """Sample ranges ``[a, b)`` as ``a..b-1``, the first few of them."""
    shown = ", ".join(f"{a}..{b - 1}" if b - a > 1 else f"{a}" for a, b in rs[:3])
    return f"samples {shown}" + (f" and {len(rs) - 3} more ranges" if len(rs) > 3 else "")


def _rows(b: object) -> list[NetemRow]:
    return [(int(r[0]), int(r[1]), int(r[2]), float(r[3]), bool(r[4])) for r in unarr(b, (-1, 5))]


def _lives(a: AgentRecord, b: AgentRecord) -> AgentRecord:
    """The counters of two lives of one agent (a restarted process reports its own), summed."""
    return AgentRecord(
        id=a.id,
        messages_received=a.messages_received + b.messages_received,
        floats_received=a.floats_received + b.floats_received,
        bad_messages=a.bad_messages + b.bad_messages,
        stale_estimates=a.stale_estimates + b.stale_estimates,
        late_messages=a.late_messages + b.late_messages,
        relayed=a.relayed + b.relayed,
        deadline_misses=a.deadline_misses + b.deadline_misses,
        latency_ms=b.latency_ms,
        published=b.published,
        process=b.process,
        switched=a.switched + b.switched,
        views=a.views + b.views,
    )
