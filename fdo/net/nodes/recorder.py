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

from fdo.config.design import load_plan_for, method_for
from fdo.config.scenario import load_scenario
from fdo.engine.clock import Clock
from fdo.engine.fault_record import fault_events
from fdo.engine.membership import schedule_for
from fdo.engine.record import RunRecord
from fdo.engine.runspec import spec_for
from fdo.net import wirebytes
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes.collector import Collector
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
from fdo.net.nodes.held import Journal
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import Keys, ProtocolError, pack
from fdo.net.transport import Transport, ZenohOptions
from fdo.study.figures import available
from fdo.study.outputs import write_run
from fdo.study.painter import Painter

#: Collector is the recorder's bookkeeping (net/nodes/collector.py), named here as well.
__all__ = ["Collector", "Recording", "main"]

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
            ("agent", i): tr.publisher(keys.ack("agent", i)) for i in range(1, self.sc.system.N + 1)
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
        clock = Clock.parse(self.spec.clock)
        col.faults = fault_events(
            sc, schedule_for(sc, method), [col.agents[i] for i in sorted(col.agents)], clock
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
