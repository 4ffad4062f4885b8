"""The agent process: its output key in, its estimate out, link messages relayed along routes.

The loop only moves bytes between Zenoh and an :class:`~fdo.engine.driver.AgentDriver`,
which owns every decision (what to send, relay, wait for, when to step, when a held relay
leaves): the same code the in-process engine runs, here fed from Zenoh and a real clock.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from fdo.config.design import load_plan_for, method_for
from fdo.config.scenario import load_scenario
from fdo.engine.driver import AgentDriver, WallPolicy
from fdo.engine.record import AgentRecord
from fdo.engine.runtime import AgentRuntime
from fdo.engine.wire import WireError, decode, encode
from fdo.net.lookahead import Holder, decode_frame, lookahead, wall_cap
from fdo.net.nodes.common import (
    Events,
    NodeConfig,
    declare_alive,
    die_with_parent,
    log,
    process_stats,
    realtime_start,
    settle,
)
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import Keys, ProtocolError, arr, pack, uint, unarr, unpack
from fdo.net.transport import Handler, Publisher, Transport, ZenohOptions, wait_matched
from fdo.topology.observability import Array
from fdo.topology.routes import out_neighbours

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


def main(cfg: NodeConfig, i: int, zopts: ZenohOptions) -> int:
    """Run agent ``i`` until told to stop. Returns the process exit code."""
    die_with_parent()
    t_start = time.time()
    sc = load_scenario(cfg.scenario)
    plan = load_plan_for(sc, cfg.plan)
    if not 1 <= i <= sc.N:
        raise ValueError(f"--id: expected an agent id in 1..{sc.N}, found {i}")
    method = method_for(sc, plan, cfg.method)
    wall = cfg.clock == "wall"
    rt = AgentRuntime(method.core(i), method.flows(), sc.netem, sc.dt)
    drv = AgentDriver(rt, sc.K, WallPolicy() if wall else None)
    keys = cfg.keys
    ev = Events()
    ev.install_signals()
    if wall:
        realtime_start(f"agent {i}")
    with Transport(zopts) as tr:
        # Wall clock: every message leaves at once. Virtual: let Zenoh batch (throughput).
        pubs = {
            j: tr.publisher(keys.link(i, j), express=wall)
            for j in out_neighbours(plan.adjacency, i)
        }
        est_pub = tr.publisher(keys.est(i), express=False)
        # Wall clock: the estimate of every sample for consumers (nobody listening costs a put).
        xhat_pub = tr.publisher(keys.xhat(i), express=True) if wall else None
        prog_pub = tr.publisher(keys.progress(i), express=wall)
        stats_pub = tr.publisher(keys.stats("agent", i), express=False)
        loop = _Loop(i, drv, pubs, est_pub, prog_pub, stats_pub, t_start)
        loop.xhat_pub = xhat_pub
        # Each link's bundles leave in frames, held within the link's delay (net/lookahead.py).
        caps = {j: lookahead(sc.netem, i, j, sc.dt) for j in rt.out_links}
        if wall:
            caps = {j: wall_cap(D, sc.dt) for j, D in caps.items()}
        loop.holder = Holder(caps, sc.K - 1, first_alone=wall)
        # Wall clock: inputs are handled in their subscriber callbacks (no hand-over to main).
        mode = os.environ.get(INPUTS_ENV, "callback") if wall else "queue"
        inputs = ev.handler if mode == "queue" else loop.direct
        net_thread = mode == "network"
        loop.direct_inputs = mode != "queue"
        tr.subscribe(keys.y(i), inputs("y"), net_thread)
        tr.subscribe(keys.link("*", i), inputs("link"), net_thread)
        tr.subscribe(keys.ctl, ev.handler("ctl"))
        # Up only once everyone this agent publishes to listens: the first message counts.
        wait_matched(
            [pubs[j] for j in rt.out_links] + [est_pub, prog_pub, stats_pub], lambda: ev.stopping
        )
        declare_alive(tr, keys.alive("agent", i))
        log(f"agent {i}", f"up: receives from {sorted(rt.inbound)}, relays {sorted(rt.relays)}")
        loop.metrics = NodeMetrics(cfg.metrics_port, "agent", i)
        settle()
        loop.run(ev)
        loop.metrics.close()
    return 0


class _Loop:
    """Moves bytes between Zenoh and the driver; every decision is the driver's."""

    def __init__(
        self,
        i: int,
        drv: AgentDriver,
        pubs: dict[int, Publisher],
        est_pub: Publisher,
        prog_pub: Publisher,
        stats_pub: Publisher,
        t_start: float,
    ) -> None:
        self.i, self.drv, self.rt = i, drv, drv.rt
        self.pubs, self.est_pub, self.prog_pub, self.stats_pub = pubs, est_pub, prog_pub, stats_pub
        self.t_start = t_start
        self.est_k0 = 0
        self.est_rows: list[Array] = []
        self.bad_inputs = 0
        self.expected: dict[int, int] | None = None
        self.reported = False
        self.done_at: float | None = None
        self.metrics = NodeMetrics(None, "agent")  # main's, with --metrics-port
        self.xhat_pub: Publisher | None = None  # main's, in wall clock
        self.xhat_on = False  # whether a consumer listens to xhat_pub (asked every so often)
        self.holder: Holder | None = None  # main's: frames per link (net/lookahead.py)
        self.lock = threading.Lock()  # the driver's state: Zenoh threads and the main thread
        self.stop = threading.Event()
        self.direct_inputs = False  # main's: inputs handled in their callbacks (wall clock)
        self.progress_every = PROGRESS_EVERY if drv.wall is None else PROGRESS_EVERY_WALL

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
        self.publish(now)
        self.advance(now)
        self.maybe_report()
        self.metrics.agent(self.rt, self.drv.deadline_misses)

    def run(self, ev: Events) -> None:
        drv, dt = self.drv, self.rt.dt
        # Inputs handled in callbacks: wake only for steps that no input will trigger.
        watchdog = self.direct_inputs and drv.wall is not None and dt <= drv.wall.grace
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
        for f in self.drv.sends():
            holder.add(f.dst, f.msg.sample, encode(f.msg))
        for dst, frame in holder.due(self.rt.flushed):
            self.pubs[dst].put(frame)

    def handle(self, kind: str, key: str, data: bytes) -> bool:
        drv = self.drv
        try:
            if kind == "y":
                d = unpack(data, "y")
                if drv.wall is not None:
                    drv.start(float(d["t0"]))
                k0, rows = uint(d, "k"), d.get("rows", 1)
                if type(rows) is not int or rows < 1:
                    raise ProtocolError(f"field 'rows': expected a positive count, found {rows!r}")
                y = unarr(d["y"], (rows, -1))
                for r in range(rows):  # the plant batches outputs in virtual time
                    drv.on_y(k0 + r, y[r])
            elif kind == "link":
                src = int(Keys.tail(key, 2)[0])
                for b in decode_frame(data) or (data,):  # a frame of bundles, or one
                    drv.on_link(src, decode(b), len(b))
            elif kind == "ctl":
                d = unpack(data, "ctl")
                if d.get("cmd") == "stop":
                    return True
                if d.get("cmd") == "start" and drv.wall is not None:
                    drv.start(float(d["t0"]))
            elif kind == "signal":
                return True
        except (WireError, ProtocolError, KeyError, ValueError, TypeError) as e:
            self.bad_inputs += 1
            self.metrics.bad(kind)
            if self.bad_inputs <= 5:
                log(f"agent {self.i}", f"dropped a bad {kind} message on {key}: {e}")
        return False

    def advance(self, now: float) -> None:
        K = self.drv.K
        xhat_pub, t0, dt = self.xhat_pub, self.drv.t0 or 0.0, self.rt.dt
        for k, x in self.drv.steps(now):
            if xhat_pub is not None and k % XHAT_RECHECK == 0:
                self.xhat_on = xhat_pub.matched()  # no consumer: skip the put (a wake-up)
            if xhat_pub is not None and self.xhat_on:
                xhat_pub.put(pack("xhat", i=self.i, k=k, t=t0 + k * dt, x=arr(x)))
            self.est_rows.append(x)
            if len(self.est_rows) >= EST_BATCH or k == K - 1:
                self.flush_est()
            if k % self.progress_every == 0 or k == K - 1:
                edges = {str(s): e.messages for s, e in self.rt.edges.items()}
                self.prog_pub.put(pack("progress", i=self.i, k=k, edges=edges))
        self.publish(now)  # what the steps produced (lock-step cores)

    def flush_est(self) -> None:
        block = np.array(self.est_rows)
        self.est_pub.put(pack("est", i=self.i, k0=self.est_k0, x=arr(block), n=block.shape[1]))
        self.est_k0 += len(self.est_rows)
        self.est_rows = []

    def maybe_report(self) -> None:
        """Once every sample is stepped and every expected message is in, report the counters."""
        rt, drv = self.rt, self.drv
        if self.reported or not drv.done:
            return
        if self.done_at is None:
            self.done_at = time.time()
        if self.expected is None:
            self.expected = rt.expected_in(drv.K)
        got = {s: e.messages for s, e in rt.edges.items()}
        drained = all(got.get(s, 0) >= n for s, n in self.expected.items())
        # Wall clock: what has not come within 1 s of the end is not coming.
        if not drained and not (drv.wall is not None and time.time() > self.done_at + 1.0):
            return
        self.reported = True
        rows = np.array(rt.netem_rows, dtype=np.float64).reshape(-1, 5)
        # (Not the per-sample estimates: they reach the wire only if a consumer listens.)
        pubs = [*self.pubs.values(), self.est_pub, self.prog_pub, self.stats_pub]
        rec = AgentRecord.of(drv)
        rec.bad_messages += self.bad_inputs
        # What this agent handed to Zenoh: messages (+1, this stats message) and payload bytes.
        rec.published = (sum(p.sent for p in pubs) + 1, sum(p.bytes for p in pubs))
        rec.process = process_stats(self.t_start)
        edges_in = {
            str(s): {
                "messages": e.messages,
                "floats": e.floats,
                "payload_bytes": e.payload_bytes,
                "lost": e.lost,
            }
            for s, e in rt.edges.items()
        }
        self.stats_pub.put(
            pack(
                "stats",
                role="agent",
                id=self.i,
                stats=rec.to_dict(),
                edges_in=edges_in,
                netem=arr(rows),
            )
        )
        log(f"agent {self.i}", f"done: {drv.K} samples, {rt.relayed} relayed, {rt.late} late")
