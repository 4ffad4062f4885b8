"""The agent process: its output key in, its estimate out, link messages relayed along routes.

The loop only moves bytes between Zenoh and a :class:`~fdo.engine.driver.Driver` (one
runtime, or one per epoch of a membership view), which owns every decision (what to send,
relay, wait for, when to step, when a held relay leaves): the same code the in-process
engine runs, here fed from Zenoh and a real clock.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fdo.agent.core import TAG_BATCHES, Method, phase_of
from fdo.config.design import load_plan_for, method_for
from fdo.config.faults import alive_at
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.badmsg import y_fault
from fdo.engine.clock import Clock
from fdo.engine.driver import AgentDriver, Driver
from fdo.engine.epoch_driver import EpochDriver, driver_for
from fdo.engine.membership import Views, failover, schedule_for
from fdo.engine.runspec import spec_for
from fdo.engine.runtime import AgentRuntime
from fdo.engine.traffic import EdgeCount
from fdo.engine.wire import WireError, decode, encode
from fdo.net.lookahead import (
    Holder,
    Pacer,
    decode_frame,
    lookahead,
    max_lag,
    wall_cap,
    wall_margin,
)
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes.common import (
    LIFE_ENV,
    ROUTER_SETTLE,
    Events,
    ThreadProfiles,
    declare_alive,
    die_with_parent,
    fault_lease,
    log,
    process_stats,
    realtime_start,
    settle,
)
from fdo.net.nodes.held import RESEND_AFTER, Held, Histogram, add_range, hold_bound
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import Keys, ProtocolError, arr, finite, pack, uint, unpack, y_message
from fdo.net.transport import Handler, Publisher, Transport, wait_matched
from fdo.topology.routes import Adjacency, in_neighbours, out_neighbours
from fdo.types import Array

#: Estimates per batch sent to the recorder.
EST_BATCH = 100
#: Progress reports to the plant, every so many samples (virtual-clock flow control).
PROGRESS_EVERY = 25
#: Wall clock: progress only feeds the live status, so a report every so many samples.
PROGRESS_EVERY_WALL = 250
#: Wall clock, dt <= grace: the main thread's watchdog period (s). A sample's overdue step runs
#: when the next output lands (dt later, when the grace period is over); only when outputs
#: stop (the run's end) does the watchdog step it.
WATCHDOG = 0.005
#: Wall clock: where inputs are handled: "callback" (default) on zenoh-python's per-subscriber
#: thread, "network" on the Zenoh network thread (measured worse: a put that waits holds the
#: receiving thread, and the links back up), "queue" handed to the main thread
#: (docs/benchmarks.md compares the three).
INPUTS_ENV = "FDO_INPUTS"
#: Wall clock: how often (samples) to ask whether anybody listens to the per-sample estimates.
XHAT_RECHECK = 256


def main(cfg: NodeArgs) -> int:
    """Run agent ``cfg.id`` until told to stop. Returns the process exit code."""
    assert cfg.id is not None  # NodeArgs.check: an agent has its id
    i, zopts = cfg.id, cfg.zenoh
    die_with_parent()
    t_start = time.time()
    sc = load_scenario(cfg.scenario, kernels_of=(i,))
    plan = load_plan_for(sc, cfg.plan)
    if not 1 <= i <= sc.system.N:
        raise ValueError(f"--id: expected an agent id in 1..{sc.system.N}, found {i}")
    spec = spec_for(sc, plan, cfg.spec, cfg.plan, cfg.run, cfg.clock, cfg.method)
    method = method_for(sc, plan, spec.method)
    clock = Clock.parse(spec.clock)
    wall = clock.is_wall
    drv, views = driver_of(sc, method, i, clock, spec.failover)
    rt = drv.rt
    keys = cfg.keys
    ev = Events()
    ev.install_signals()
    if wall:
        realtime_start(f"agent {i}")
    with Transport(fault_lease(sc, zopts)) as tr:
        # Wall clock: every message leaves at once. Virtual: let Zenoh batch (throughput).
        outs = Publishers(
            links={
                j: tr.publisher(keys.link(i, j), express=wall)
                for j in out_neighbours(plan.adjacency, i)
            },
            est=tr.publisher(keys.est(i), express=False),
            progress=tr.publisher(keys.progress(i), express=wall),
            stats=tr.publisher(keys.stats("agent", i), express=False),
            # Wall clock: every sample's estimate for consumers (nobody listening costs a put).
            xhat=tr.publisher(keys.xhat(i), express=True) if wall else None,
            # What one agent sees, it tells the others (not every agent hears every token).
            view=tr.publisher(keys.view(i), express=True) if views is not None else None,
        )
        # Wall clock: inputs are handled in their subscriber callbacks (no hand-over to main).
        mode = os.environ.get(INPUTS_ENV, "callback") if wall else "queue"
        holder, pacer = frames(sc, plan.adjacency, i, clock)
        loop = _Loop(
            i,
            drv,
            outs,
            t_start,
            outputs=sc.system.C[i - 1].shape[0],
            holder=holder,
            pacer=pacer,
            views=views,
            direct_inputs=mode != "queue",
            lease=zopts.lease_ms / 1e3,
            # Through a router: its loss takes every token at once.
            connected=(lambda: bool(tr.peers())) if zopts.mode == "client" else None,
            metrics=NodeMetrics(cfg.metrics_port, "agent", i),
        )
        profiles = ThreadProfiles(f"agent-{i}")
        inputs = ev.handler if mode == "queue" else (lambda kind: profiles.wrap(loop.direct(kind)))
        net_thread = mode == "network"
        tr.subscribe(keys.y(i), inputs("y"), net_thread)
        tr.subscribe(keys.link("*", i), inputs("link"), net_thread)
        tr.subscribe(keys.ctl, ev.handler("ctl"))
        # Estimate batches are held until the recorder journals them; a recorder (back) up
        # gets every batch still held (net/nodes/held.py).
        tr.subscribe(keys.ack("agent", i), ev.handler("ack"))
        tr.watch(
            keys.alive("recorder", "*"), lambda k, up: ev.put("recorder", k, b"1" if up else b"")
        )
        if views is not None:
            # Stamped in the callback: when Zenoh told, not when this loop got round to it.
            tr.watch(
                keys.base + "/alive/agent/*",
                lambda k, up: ev.put("alive", k, f"{int(up)} {time.time()!r}".encode()),
            )
            tr.subscribe(keys.view("*"), ev.handler("view"))
        # Up only once everyone this agent publishes to listens: the first message counts. A
        # restarted process waits for the links of its new life's plan only (a peer gone by
        # then never listens), and in wall clock not once outputs flow: the run goes on, and
        # the others tell it who is gone (retell).
        wait_matched(
            [outs.links[j] for j in links_at(sc, drv, life_start())]
            + [outs.est, outs.progress, outs.stats],
            lambda: ev.stopping or (wall and drv.t0 is not None),
        )
        declare_alive(tr, keys.alive("agent", i))
        log(f"agent {i}", f"up: receives from {sorted(rt.inbound)}, relays {sorted(rt.relays)}")
        settle()
        loop.run(ev)
        loop.metrics.close()
        profiles.dump()
    return 0


def driver_of(
    sc: Scenario, method: Method, i: int, clock: Clock, replan: bool | None = None
) -> tuple[Driver, Views[EpochDriver] | None]:
    """Agent ``i``'s driver under its clock, and its view from liveliness (wall clock).

    Wall clock: an epoch per view change (engine/membership.py), also without a schedule, so a
    peer that dies on its own is planned around (docs/network.md, "Unscheduled deaths");
    without re-planning (another method, a fused plan) one runtime. Virtual time: one
    runtime per epoch of the schedule, or one runtime.
    """
    if replan is None:
        replan = failover(sc, method, clock)
    if replan:  # the run's failover (engine/runspec.py); else schedule_for refuses
        sched = schedule_for(sc, method, faults=())
        drv = EpochDriver(sched.method.core(i), sc.netem, sc.system.dt, sc.K, sched.epochs, clock)
        return drv, Views(sched, drv)
    if sc.faults:
        return driver_for(schedule_for(sc, method), i, sc.K), None
    rt = AgentRuntime(method.core(i), method.flows(), sc.netem, sc.system.dt)
    return AgentDriver(rt, sc.K, clock), None


def life_start() -> int:
    """The sample this process's life starts at: :data:`LIFE_ENV`, set by the launcher on a
    scheduled restart (0 when unset)."""
    raw = os.environ.get(LIFE_ENV, "") or "0"
    if not raw.isdigit():
        raise ValueError(f"${LIFE_ENV}: expected a sample index, found {raw!r}")
    return int(raw)


def links_at(sc: Scenario, drv: Driver, k: int) -> list[int]:
    """The out-links of the plan in force at sample ``k``, to agents alive then by the
    schedule."""
    return [j for j in drv.rt_at(k).out_links if alive_at(sc.faults, j, k)]


def frames(sc: Scenario, adjacency: Adjacency, i: int, clock: Clock) -> tuple[Holder, Pacer | None]:
    """Agent ``i``'s frames: out-links' bundles held within their delays, and (wall clock)
    in-links' frames handed to the runtime a few bundles a tick (net/lookahead.py).

    Every out-link of the graph: a re-plan (faults) may route over new ones.
    """
    dt = sc.system.dt
    caps = {j: lookahead(sc.netem, i, j, dt) for j in out_neighbours(adjacency, i)}
    if not clock.is_wall:
        return Holder(caps, sc.K - 1), None
    caps = {j: wall_cap(D, dt) for j, D in caps.items()}
    holder = Holder(caps, sc.K - 1, first_alone=True, margin=wall_margin(dt))
    ins = in_neighbours(adjacency, i)
    return holder, Pacer(
        {j: (wall_cap(max_lag(sc.netem, j, i, dt), dt), lookahead(sc.netem, j, i, dt)) for j in ins}
    )


@dataclass(frozen=True)
class Publishers:
    """Where an agent's messages go: its out-links, the recorder's, the plant's, the peers'."""

    links: dict[int, Publisher]
    est: Publisher
    progress: Publisher
    stats: Publisher
    #: Wall clock: every sample's estimate, for whoever listens.
    xhat: Publisher | None = None
    #: Wall clock with re-planning: the membership changes this agent tells the others.
    view: Publisher | None = None


class _Loop:
    """Moves bytes between Zenoh and the driver; every decision is the driver's.

    Parameters
    ----------
    i, drv : the agent and its driver.
    outs : its publishers.
    t_start : when the process started (wall time, s): names this life to the recorder.
    outputs : ``m_i``, the length of ``y_i`` (a message of another length is dropped).
    holder, pacer : out-links' frames and (wall clock) in-links' pacing (net/lookahead.py).
    views : wall clock with re-planning: the view from liveliness.
    direct_inputs : inputs are handled in their subscriber callbacks (wall clock).
    lease : the Zenoh lease (s).
    connected : through a router: whether this process has it now.
    metrics : the Prometheus endpoint (off by default).
    """

    def __init__(
        self,
        i: int,
        drv: Driver,
        outs: Publishers,
        t_start: float,
        *,
        outputs: int,
        holder: Holder | None = None,
        pacer: Pacer | None = None,
        views: Views[EpochDriver] | None = None,
        direct_inputs: bool = False,
        lease: float = 2.0,
        connected: Callable[[], bool] | None = None,
        metrics: NodeMetrics | None = None,
    ) -> None:
        self.i, self.drv = i, drv
        self.dt = drv.rt.dt
        self.pubs, self.est_pub = outs.links, outs.est
        self.prog_pub, self.stats_pub = outs.progress, outs.stats
        self.xhat_pub, self.view_pub = outs.xhat, outs.view
        self.t_start = t_start
        self.outputs = outputs
        self.holder = holder
        self.pacer = pacer
        self.views = views
        self.direct_inputs = direct_inputs
        self.lease = lease
        self.connected = connected
        self.metrics = metrics if metrics is not None else NodeMetrics(None, "agent")
        self.est_k0 = 0
        self.est_rows: list[Array] = []
        # Batches at this agent's own phase (a batch and the recorder's ack: 0.2-0.3 ms).
        self.est_phase = phase_of(TAG_BATCHES, i, period=EST_BATCH)
        #: Estimate batches the recorder has not journaled yet (bounded: $FDO_HOLD_SAMPLES).
        self.held = Held(hold_bound())
        self.stats_msg: bytes | None = None  # the final counters, sent again to a new recorder
        self.resend_at = time.time() + RESEND_AFTER  # when to look for unacknowledged batches
        self.lag = Histogram()  # per-step latencies, streamed (wall clock)
        #: Wall clock: how late after its sample time each output is taken up (s), streamed.
        self.arrivals: list[float] = []
        self.arrival = Histogram()
        self.bad_inputs = 0
        self.expected: dict[int, int] | None = None
        self.reported = False
        self.parked = False  # a scheduled death: everything before it is sent and reported
        #: Wall clock: when outputs last resumed after a gap (s).
        self.resumed = -float("inf")
        self.isolated_logged = False
        #: Wall clock, after a rejoin: the sample from which the fresh filters are exact,
        #: announced again when it is stepped.
        self.exact_from: int | None = None
        #: Link bundles have come in since the last progress report (virtual, with faults).
        self.unreported = False
        self.k_reported = -1
        self.done_at: float | None = None
        self.xhat_on = False  # whether a consumer listens to xhat_pub (asked every so often)
        self.lock = threading.Lock()  # the driver's state: Zenoh threads and the main thread
        self.stop = threading.Event()
        self.progress_every = PROGRESS_EVERY_WALL if drv.clock.is_wall else PROGRESS_EVERY
        #: Through a router: ``[lost, back]`` plant times of every router loss seen.
        self.router_lost: list[list[float | None]] = []
        self.gone: list[tuple[float, int, float]] = []  # (wall time told, agent, plant time)
        #: What each kind of input does; ``True`` from a handler ends the loop.
        self.handlers: dict[str, Callable[[str, bytes], bool]] = {
            "y": self.on_y,
            "link": self.on_link,
            "ack": self.on_ack,
            "recorder": self.on_recorder,
            "ctl": self.on_ctl,
            "signal": self.on_signal,
        }
        if views is not None:
            self.handlers |= {"alive": self.on_alive, "view": self.on_view}

    @property
    def rt(self) -> AgentRuntime:
        """The runtime that steps next (the current epoch's, with a fault schedule)."""
        return self.drv.rt

    def made(self) -> int:
        """The newest sample whose bundles are made, over every epoch's runtime."""
        return max(d.rt.flushed for d in self.drv.parts())

    def direct(self, kind: str) -> Handler:
        """A subscriber callback that handles ``kind`` where it lands, on the Zenoh thread.

        This saves a wake-up per message: no hand-over to the main thread through a queue.
        Publishing from a callback on an already declared publisher is what zenoh-python's
        own ``z_pong`` example does; what a callback must not do is declare, undeclare, close
        or wait for a reply, and it does none of these. The lock keeps two Zenoh threads (two
        links) from driving the runtime at once.
        """

        def on(key: str, data: bytes) -> None:
            with self.lock:
                if self.stop.is_set():
                    return
                if self.handle(kind, key, data):
                    self.stop.set()
                    return
                self.tick(time.time())

        return on

    def tick(self, now: float) -> None:
        # Wall clock: what the recorder may have missed (net/nodes/held.py). In virtual time
        # nothing is lost this way, and a recorder slow to acknowledge would get it all twice.
        if self.drv.clock.is_wall and now >= self.resend_at:
            self.resend_at = now + RESEND_AFTER
            for p in self.held.overdue():
                self.est_pub.put(p)
            if self.stats_msg is not None:  # not acknowledged: again until told to stop
                self.stats_pub.put(self.stats_msg)
        if self.pacer is not None and self.pacer:
            rt = self.rt
            for src, b in self.pacer.take(rt.observed + 1, rt.observed >= self.drv.K - 1):
                self.link(src, b)
        while self.gone and now >= self.gone[0][0] + ROUTER_SETTLE:
            _, j, t = self.gone.pop(0)
            if not self.router_change(False, t):
                self.seen(j, False, t, "seen")
        self.publish(now)
        self.advance(now)
        self.maybe_report()
        if self.metrics.on:
            self.metrics.agent(self.rt, self.misses())

    def run(self, ev: Events) -> None:
        drv, dt = self.drv, self.rt.dt
        # Inputs handled in callbacks: wake only for steps that no input will trigger.
        wall = drv.clock.policy
        watchdog = self.direct_inputs and wall is not None and dt <= wall.grace
        while not self.stop.is_set():
            timeout = drv.timeout(time.time())
            item = ev.get(max(timeout, WATCHDOG) if watchdog and drv.t0 is not None else timeout)
            with self.lock:
                while item is not None:  # drain what is queued, then step
                    if self.handle(*item):
                        self.stop.set()
                        return
                    item = ev.get(0.0)
                self.tick(time.time())

    def publish(self, now: float) -> None:
        holder = self.holder
        if holder is None:
            for f in self.drv.sends():
                self.pubs[f.dst].put(encode(f.msg))
            return
        # Wall clock: each bundle held within its own hop's delay (the runtime knows it).
        hops = None if holder.margin is None else self.rt.hops
        for f in self.drv.sends():
            a = f.msg.sample
            lag = None if hops is None else hops.lag(self.i, f.dst, a)
            holder.add(f.dst, a, encode(f.msg), lag)
        for dst, frame in holder.due(self.made()):
            self.pubs[dst].put(frame)

    def handle(self, kind: str, key: str, data: bytes) -> bool:
        """One input of ``kind``; whether it ends the loop. A bad one is counted and dropped."""
        on = self.handlers.get(kind)
        if on is None:
            return False
        try:
            return on(key, data)
        except (WireError, ProtocolError) as e:
            self.drop(kind, key, e.kind, str(e))
        except (KeyError, ValueError, TypeError) as e:
            self.drop(kind, key, "schema", str(e))
        return False

    def on_y(self, key: str, data: bytes) -> bool:
        """Outputs of this agent (the plant batches them in virtual time)."""
        drv = self.drv
        t0, k0, y = y_message(data, drv.clock.is_wall)
        if t0 is not None:
            if drv.t0 is None:
                drv.start(t0)
            self.arrivals.append(time.time() - (drv.t0 or t0) - k0 * self.dt)
        if self.views is not None:
            self.rejoin(self.views.drv, k0)
        rt = drv.rt
        for r, yr in enumerate(y, k0):
            fault = y_fault(rt, r, yr, self.outputs)
            if fault is not None:
                self.drop("y", key, fault, f"sample {r!r}")
                continue
            drv.on_y(r, yr)
        return False

    def on_link(self, key: str, data: bytes) -> bool:
        """A frame of bundles from an in-neighbour (or one bundle)."""
        drv = self.drv
        src = int(Keys.tail(key, 2)[0])
        frame = decode_frame(data) or [data]
        first = decode(frame[0])
        pacer = self.pacer
        now = None if pacer is None else pacer.add(src, first.sample, frame)
        if now is None:  # not paced: all of it at once
            drv.on_link(src, first, len(frame[0]))
            for b in frame[1:]:
                drv.on_link(src, decode(b), len(b))
        elif now:
            drv.on_link(src, first, len(frame[0]))
        self.unreported = True
        return False

    def on_ack(self, key: str, data: bytes) -> bool:
        """The recorder journaled a batch of estimates."""
        self.held.ack(uint(unpack(data, "ack"), "k0"))
        return False

    def on_recorder(self, key: str, data: bytes) -> bool:
        """A recorder's token came (``data``) or went: one (back) up gets what it may lack."""
        if data:
            for p in self.held.pending():
                self.est_pub.put(p)
            if self.stats_msg is not None:
                self.stats_pub.put(self.stats_msg)
        return False

    def on_ctl(self, key: str, data: bytes) -> bool:
        """The launcher's ``stop``, or (wall clock) its ``start`` with the plant's ``t0``."""
        d = unpack(data, "ctl")
        if d.get("cmd") == "stop":
            return True
        if d.get("cmd") == "start" and self.drv.clock.is_wall:
            self.drv.start(finite(d, "t0"))
        return False

    def on_signal(self, key: str, data: bytes) -> bool:
        """SIGTERM or SIGINT: stop."""
        return True

    def on_alive(self, key: str, data: bytes) -> bool:
        """An agent's liveliness token came or went (``"<up> <wall time>"``)."""
        drv = self.drv
        role, j = Keys.tail(key, 2)
        if role != "agent" or drv.t0 is None:
            return False
        up, when = data.split()
        t = float(when) - drv.t0
        # A token back is no rejoin: the agent says when it is exact (rejoin).
        if self.connected is not None and up != b"1":
            self.gone.append((time.time(), int(j), t))  # decided after a settle
        elif self.router_change(up == b"1", t):
            pass  # the router's loss or return (router mode), not an agent's
        elif up != b"1" and not self.cut_off(float(when)):
            self.seen(int(j), False, t, "seen")  # (cut off: this one was gone)
        elif up == b"1" and int(j) != self.i:
            self.retell()  # perhaps a new process: it saw no loss
        return False

    def on_view(self, key: str, data: bytes) -> bool:
        """Another agent's word of a membership change."""
        d = unpack(data, "view")
        teller, about = int(d["i"]), int(d["agent"])
        if teller != self.i:
            self.seen(about, bool(d["up"]), float(d["t"]), f"told by {teller}")
        if teller == about != self.i and d["up"]:  # an agent back: it knows of no loss
            self.retell()
        return False

    def link(self, src: int, b: bytes) -> None:
        """One bundle of a frame the pacer held (its frame was accepted as a whole)."""
        try:
            self.drv.on_link(src, decode(b), len(b))
        except WireError as e:
            self.drop("link", f"link {src}->{self.i}", e.kind, str(e))

    def drop(self, channel: str, key: str, fault: str, why: str) -> None:
        """Count a message dropped before the runtime (by ``channel.fault``) and say so."""
        self.bad_inputs += 1
        self.rt.bad_kinds[f"{channel}.{fault}"] += 1
        self.metrics.bad(channel)
        if self.bad_inputs <= 5:
            log(f"agent {self.i}", f"dropped a bad {channel} message ({fault}) on {key}: {why}")

    def seen(self, j: int, up: bool, t: float, how: str) -> None:
        """A membership change (``how``: seen in liveliness, or told by another agent)."""
        assert self.views is not None
        ep = self.views.change(j, up, t)
        if ep is None:
            return
        if self.view_pub is not None:
            self.view_pub.put(pack("view", i=self.i, agent=j, up=up, t=t))
        log(
            f"agent {self.i}",
            f"agent {j} {'back' if up else 'gone'} ({how}, plant time {t:.4f} s): "
            f"view {sorted(ep.vp.alive)} from sample {ep.start}",
        )

    def retell(self) -> None:
        """Tell the others again of every agent gone from this view, with the plant time of
        its first sighting: a restarted process starts with everyone in its view, and the
        news of a loss from before it started reached it from nobody. The others already
        hold these changes (:meth:`~fdo.engine.membership.Views.change` returns ``None``)."""
        if self.views is None or self.view_pub is None:
            return
        newest = {j: (up, t) for j, up, t, _ in self.views.log}
        for j, (up, t) in sorted(newest.items()):
            if not up and j not in self.views.alive:
                self.view_pub.put(pack("view", i=self.i, agent=j, up=False, t=t))

    def cut_off(self, when: float) -> bool:
        """Wall clock: whether a token loss seen at wall time ``when`` is this process's own
        isolation (it was frozen, or its links were): then every peer's lease runs out at
        once on its side, and its newest output is older than half a lease by then (by its
        sample time: outputs still buffered from before the freeze are no sign of life)."""
        drv = self.drv
        if drv.t0 is None or drv.done or self.views is None:
            return False
        if when < self.resumed + self.lease:  # just back: the peers' leases ran out here
            return True
        newest = max(d.rt.observed for d in drv.parts())
        quiet = when - (drv.t0 + newest * self.rt.dt)
        if newest >= 0 and quiet > self.lease / 2:
            if not self.isolated_logged:
                self.isolated_logged = True
                log(f"agent {self.i}", f"no output for {quiet:.2f} s: token losses not news")
            return True
        return False

    def rejoin(self, drv: EpochDriver, k: int) -> None:
        """Wall clock: outputs that resume after a gap (this process started late, or was
        frozen until its session dropped) restart the kernel filters at ``k``; the agent then
        tells the others from when it is exact, and they take it back into their view at the
        first quantum after that (:class:`~fdo.engine.membership.Views`)."""
        if k <= drv.rt.observed + 1 and k > 0:  # the common case, without the search below
            return
        newest = max(d.rt.observed for d in drv.parts())
        if k <= newest + 1 or (newest < 0 and k == 0):
            return
        self.resumed = time.time()
        if self.est_rows:  # a batch holds consecutive samples: the ones before the gap go now
            self.flush_est()
        first = drv.rt.k  # the first sample this process had not stepped
        exact = drv.reborn(k)
        if newest >= 0 and first < k:
            # Its own outputs skipped (a freeze, or a router's return whose held outputs were
            # lost on the way): never estimated, so the recorder must not wait for them.
            add_range(self.held.given_up, first, k)
        t = exact * self.rt.dt
        log(
            f"agent {self.i}",
            f"outputs resume at sample {k} (newest before: {newest}): fresh kernel filters, "
            f"exact from plant time {t:.4f} s",
        )
        self.exact_from = exact
        self.announce(t)

    def announce(self, t: float) -> None:
        """Tell the others this agent is (or will be) exact from plant time ``t``: now, and
        again once it is (a link to a neighbour may not be up again yet at the first)."""
        if self.view_pub is not None:
            self.view_pub.put(pack("view", i=self.i, agent=self.i, up=True, t=t))

    def router_change(self, up: bool, t: float) -> bool:
        """Whether a token change at plant time ``t`` is the router's loss or return, not an
        agent's: a token gone while this session has no router means the router went (every
        token goes with it; the agents may be fine), so the view stays as it is."""
        if self.connected is None:
            return False
        lost = bool(self.router_lost) and self.router_lost[-1][1] is None
        if not up and not self.connected():
            if not lost:
                self.router_lost.append([t, None])
                log(f"agent {self.i}", f"lost the router at plant time {t:.4f} s: view kept")
            return True
        if up and lost:
            self.router_lost[-1][1] = t
            log(f"agent {self.i}", f"the router is back at plant time {t:.4f} s")
            return True
        return False

    def misses(self) -> int:
        return sum(d.deadline_misses for d in self.drv.parts())

    def edges(self) -> dict[int, EdgeCount]:
        return self.drv.edges()

    def advance(self, now: float) -> None:
        K = self.drv.K
        xhat_pub, t0, dt = self.xhat_pub, self.drv.t0 or 0.0, self.rt.dt
        stepped = False
        for k, x in self.drv.steps(now):
            stepped = True
            if xhat_pub is not None and k % XHAT_RECHECK == 0:
                self.xhat_on = xhat_pub.matched()  # no consumer: skip the put (a wake-up)
            if xhat_pub is not None and self.xhat_on:
                xhat_pub.put(pack("xhat", i=self.i, k=k, t=t0 + k * dt, x=arr(x)))
            if not self.est_rows:  # a restarted process's first estimate is not sample 0
                self.est_k0 = k
            self.est_rows.append(x)
            if (
                (k + self.est_phase) % EST_BATCH == EST_BATCH - 1
                or len(self.est_rows) >= EST_BATCH
                or k == K - 1
            ):
                self.flush_est()
            if k % self.progress_every == 0 or k == K - 1:
                self.progress(k)
            if self.exact_from is not None and k >= self.exact_from:
                self.announce(self.exact_from * dt)
                self.exact_from = None
        if stepped and self.rt.lockstep:
            self.publish(now)  # what the steps produced (only a lock-step core's flush does)
        drv = self.drv
        if self.unreported and not stepped and drv.reports_idle:
            # Idle, with bundles in since the last report: a parked sender's kill waits for
            # this count (net/faultrun.py FaultRunner), and no step may come to carry it (the
            # plant holds the restart's sample until the sender is gone).
            self.progress(self.k_reported)
        if not self.parked:
            g = drv.parked_at()
            if g is not None:  # all of this life is sent: report, then wait to be killed
                self.parked = True
                if self.holder is not None:  # nothing of this life may stay held back
                    for dst, frame in self.holder.due(self.holder.last):
                        self.pubs[dst].put(frame)
                if self.est_rows:
                    self.flush_est()
                self.report()
                edges = {str(s): e.messages for s, e in self.edges().items()}
                sent = {str(v): n for v, n in drv.sent().items()}
                self.prog_pub.put(
                    pack("progress", i=self.i, k=g - 1, edges=edges, parked=g, sent=sent)
                )
                log(f"agent {self.i}", f"parked at sample {g}: its scheduled end")

    def progress(self, k: int) -> None:
        """Report the newest sample stepped and the bundles received per in-link."""
        edges = {str(s): e.messages for s, e in self.edges().items()}
        self.prog_pub.put(pack("progress", i=self.i, k=k, edges=edges))
        self.k_reported, self.unreported = max(self.k_reported, k), False

    def drain_logs(self) -> Array:
        """The per-run logs since the last call, taken out of the runtimes (bounded memory):
        latencies into the histogram, the netem rows returned (they go to the recorder)."""
        rows = []
        self.arrival.add(self.arrivals)
        self.arrivals.clear()
        for d in self.drv.parts():
            self.lag.add(d.latency)
            d.latency.clear()
            rows += d.rt.netem_rows
            d.rt.netem_rows.clear()
        return np.array(rows, dtype=np.float64).reshape(-1, 5)

    def flush_est(self) -> None:
        """Send the estimates stepped since the last batch (with the netem rows logged since)
        and hold the batch until the recorder acknowledges it."""
        block = np.array(self.est_rows)
        k0, n = self.est_k0, len(self.est_rows)
        # given_up: what this process dropped unacknowledged, so the recorder stops waiting.
        msg = pack(
            "est",
            i=self.i,
            k0=k0,
            x=arr(block),
            n=block.shape[1],
            life=self.t_start,
            netem=arr(self.drain_logs()),
            given_up=self.held.given_up,
        )
        self.est_pub.put(msg)
        self.held.add(k0, n, msg)
        self.est_k0 += n
        self.est_rows = []

    def maybe_report(self) -> None:
        """Once every sample is stepped and every expected message is in, report the counters."""
        drv = self.drv
        if self.reported or self.parked or not drv.done:
            return
        if self.done_at is None:
            self.done_at = time.time()
        if self.expected is None:
            self.expected = drv.expected_in(drv.K)
        got = {s: e.messages for s, e in self.edges().items()}
        drained = all(got.get(s, 0) >= n for s, n in self.expected.items())
        # Event-triggered links: the last watermark is in.
        drained = drained and all(d.rt.complete(drv.K) for d in drv.parts())
        # Wall clock: what has not come within 1 s of the end is not coming.
        if not drained and not (drv.clock.is_wall and time.time() > self.done_at + 1.0):
            return
        self.report()

    def report(self) -> None:
        """Send this agent's counters to the recorder (once)."""
        drv = self.drv
        self.reported = True
        rec = drv.record()
        rows = self.drain_logs()  # the netem rows not yet sent with an estimate batch
        if drv.clock.is_wall:
            rec.latency_ms = self.lag.latency()
            rec.arrival_ms = self.arrival.latency()
        # (Not the per-sample estimates: they reach the wire only if a consumer listens.)
        pubs = [*self.pubs.values(), self.est_pub, self.prog_pub, self.stats_pub]
        rec.bad_messages += self.bad_inputs
        # What this agent handed to Zenoh: messages (+1, this stats message) and payload bytes.
        rec.published = (sum(p.sent for p in pubs) + 1, sum(p.bytes for p in pubs))
        rec.process = process_stats(self.t_start)
        expected = drv.expected_in(drv.K)
        got = {s: e.messages for s, e in self.edges().items()}
        edges_in = {
            str(s): {
                "messages": e.messages,
                "floats": e.floats,
                "payload_bytes": e.payload_bytes,
                "lost": e.lost,
            }
            for s, e in self.edges().items()
        }
        self.stats_msg = pack(
            "stats",
            role="agent",
            id=self.i,
            stats=rec.to_dict(),
            edges_in=edges_in,
            netem=arr(rows),
            life=self.t_start,
            given_up=self.held.given_up,
            router_lost=self.router_lost,
            # Bundles that never came (a router loss drops what is in flight), per in-edge.
            undelivered={str(s): max(0, n - got.get(s, 0)) for s, n in expected.items()},
        )
        self.stats_pub.put(self.stats_msg)
        log(
            f"agent {self.i}",
            f"done: {drv.rt.k} samples, {rec.relayed} relayed, {rec.late_messages} late",
        )
