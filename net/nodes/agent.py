"""The agent process: its output key in, its estimate out, link messages relayed along routes.

The loop only moves bytes between Zenoh and :class:`agent.runtime.AgentRuntime`, which owns
every decision (what to send, relay, wait for). Virtual clock: a step runs as soon as its
inputs are in. Wall clock: a step runs when its sample has arrived and its messages are in,
or a grace period after the sample's time; relays hold messages until their netem delay has
passed; deadline misses, late messages and plant-to-estimate latency are counted.
"""

from __future__ import annotations

import heapq
import time
from typing import Any

import numpy as np

from fdo.config.design import load_plan_for, method_for
from fdo.config.scenario import load_scenario
from fdo.engine.badmsg import kind_of
from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.wire import WireError, decode, encode
from fdo.net.nodes.common import (
    Events,
    NodeConfig,
    declare_alive,
    die_with_parent,
    log,
    process_stats,
)
from fdo.net.protocol import Keys, ProtocolError, arr, finite, pack, uint, unarr, unpack
from fdo.net.transport import Transport, ZenohOptions, wait_matched
from fdo.topology.routes import out_neighbours

#: Estimates per batch sent to the recorder.
EST_BATCH = 100
#: Progress reports to the plant, every so many samples (virtual-clock flow control).
PROGRESS_EVERY = 25
#: Wall clock: how long after its sample time a step waits for messages still due.
GRACE = 0.001
#: Wall clock: a step processed later than this after its sample time is a deadline miss.
DEADLINE = 0.002


def main(cfg: NodeConfig, i: int, zopts: ZenohOptions) -> int:
    """Run agent ``i`` until told to stop. Returns the process exit code."""
    die_with_parent()
    t_start = time.time()
    sc = load_scenario(cfg.scenario)
    plan = load_plan_for(sc, cfg.plan)
    if not 1 <= i <= sc.N:
        raise ValueError(f"--id: expected an agent id in 1..{sc.N}, found {i}")
    method = method_for(sc, plan, cfg.method)
    flows = method.flows()
    keys = cfg.keys
    wall = cfg.clock == "wall"
    rt = AgentRuntime(method.core(i), flows, sc.netem, sc.dt, outputs=sc.C[i - 1].shape[0])
    K = sc.K
    ev = Events()
    ev.install_signals()
    with Transport(zopts) as tr:
        # Wall clock: every message leaves at once. Virtual: let Zenoh batch (throughput).
        pubs = {
            j: tr.publisher(keys.link(i, j), express=wall)
            for j in out_neighbours(plan.adjacency, i)
        }
        est_pub = tr.publisher(keys.est(i), express=False)
        prog_pub = tr.publisher(keys.progress(i), express=wall)
        stats_pub = tr.publisher(keys.stats("agent", i), express=False)
        tr.subscribe(keys.y(i), ev.handler("y"))
        tr.subscribe(keys.link("*", i), ev.handler("link"))
        tr.subscribe(keys.ctl, ev.handler("ctl"))
        # Up only once everyone this agent publishes to listens: the first message counts.
        wait_matched(
            [pubs[j] for j in rt.out_links] + [est_pub, prog_pub, stats_pub], lambda: ev.stopping
        )
        declare_alive(tr, keys.alive("agent", i))
        log(f"agent {i}", f"up: {len(rt.inbound)} inbound flows, relays {sorted(rt.next_hop)}")
        loop = _Loop(i, rt, K, wall, pubs, est_pub, prog_pub, stats_pub, keys, t_start)
        loop.run(ev)
    return 0


class _Loop:
    def __init__(
        self,
        i: int,
        rt: AgentRuntime,
        K: int,
        wall: bool,
        pubs: dict[int, Any],
        est_pub: Any,
        prog_pub: Any,
        stats_pub: Any,
        keys: Keys,
        t_start: float,
    ) -> None:
        self.i, self.rt, self.K, self.wall = i, rt, K, wall
        self.pubs, self.est_pub, self.prog_pub, self.stats_pub = pubs, est_pub, prog_pub, stats_pub
        self.keys = keys
        self.t_start = t_start
        self.t0: float | None = None
        self.held: list[tuple[float, int, Forward]] = []  # wall clock: forwards not yet due
        self.n_held = 0
        self.est_k0 = 0
        self.est_rows: list[np.ndarray[Any, np.dtype[np.float64]]] = []
        self.deadline_misses = 0
        self.latency: list[float] = []
        self.bad_inputs = 0
        self.expected: dict[int, int] | None = None
        self.reported = False
        self.done_at: float | None = None

    # --- sending ---

    def send(self, fwds: list[Forward]) -> None:
        for f in fwds:
            if self.wall:  # held until t0 + release (t0 is known before any output arrives)
                self.n_held += 1
                heapq.heappush(self.held, (f.release + (self.t0 or 0.0), self.n_held, f))
            else:
                self.pubs[f.dst].put(encode(f.msg))

    def release_held(self) -> float:
        """Publish held forwards whose time has come; seconds until the next one (or 0.05)."""
        now = time.time()
        while self.held and self.held[0][0] <= now:
            _, _, f = heapq.heappop(self.held)
            self.pubs[f.dst].put(encode(f.msg))
        return min(0.05, self.held[0][0] - now) if self.held else 0.05

    # --- the loop ---

    def run(self, ev: Events) -> None:
        rt = self.rt
        while True:
            timeout = self.release_held() if self.wall else 0.05
            if self.wall and rt.k < self.K and self.t0 is not None and rt.observed >= rt.k:
                timeout = min(timeout, self.t0 + rt.k * rt.dt + GRACE - time.time())
            item = ev.get(timeout)
            while item is not None:  # drain what is queued, then step
                if self.handle(*item):
                    return
                item = ev.get(0.0)
            self.advance()
            self.maybe_report()

    def handle(self, kind: str, key: str, data: bytes) -> bool:
        rt = self.rt
        try:
            if kind == "y":
                d = unpack(data, "y")
                if self.wall and self.t0 is None:
                    self.t0 = finite(d, "t0")
                self.send(rt.on_y(uint(d, "k"), unarr(d["y"], (-1,))))
            elif kind == "link":
                src = int(Keys.tail(key, 2)[0])
                self.send(rt.on_link(src, decode(data), len(data)))
            elif kind == "ctl":
                d = unpack(data, "ctl")
                if d.get("cmd") == "stop":
                    return True
                if d.get("cmd") == "start" and self.wall and self.t0 is None:
                    self.t0 = finite(d, "t0")
            elif kind == "signal":
                return True
        except (WireError, ProtocolError, KeyError, ValueError, TypeError) as e:
            self.bad_inputs += 1
            rt.bad_messages.add(kind, kind_of(e))
            if self.bad_inputs <= 5:
                log(f"agent {self.i}", f"dropped a bad {kind} message on {key}: {e}")
        return False

    def advance(self) -> None:
        rt = self.rt
        while rt.k < self.K:
            if self.wall:
                if rt.observed < rt.k or self.t0 is None:
                    return
                due_t = self.t0 + rt.k * rt.dt
                if rt.missing(rt.k) and time.time() < due_t + GRACE:
                    return
            elif not rt.ready():
                return
            k, x = rt.step()
            self.send(rt.observe_ready())
            if self.wall:
                assert self.t0 is not None
                lag = time.time() - (self.t0 + k * rt.dt)
                self.latency.append(lag)
                if lag > DEADLINE:
                    self.deadline_misses += 1
            self.est_rows.append(x)
            if len(self.est_rows) >= EST_BATCH or k == self.K - 1:
                self.flush_est()
            if k % PROGRESS_EVERY == 0 or k == self.K - 1:
                edges = {str(s): e.messages for s, e in rt.edges.items()}
                self.prog_pub.put(pack("progress", i=self.i, k=k, edges=edges))

    def flush_est(self) -> None:
        block = np.array(self.est_rows)
        self.est_pub.put(pack("est", i=self.i, k0=self.est_k0, x=arr(block), n=block.shape[1]))
        self.est_k0 += len(self.est_rows)
        self.est_rows = []

    def maybe_report(self) -> None:
        """Once every sample is stepped and every expected message is in, report the counters."""
        rt = self.rt
        if self.reported or rt.k < self.K:
            return
        if self.done_at is None:
            self.done_at = time.time()
        if self.expected is None:
            self.expected = rt.expected_in(self.K)
        got = {s: e.messages for s, e in rt.edges.items()}
        drained = all(got.get(s, 0) >= n for s, n in self.expected.items())
        # Wall clock: what has not come within tau_bar + 1 s of the end is not coming.
        if not drained and not (self.wall and time.time() > self.done_at + 1.0):
            return
        self.reported = True
        rows = np.array(rt.netem_rows, dtype=np.float64).reshape(-1, 7)
        lat = np.array(self.latency) if self.latency else np.zeros(1)
        core = rt.core.stats.as_dict()
        pubs = [*self.pubs.values(), self.est_pub, self.prog_pub, self.stats_pub]
        stats = {
            "id": self.i,
            **core,
            # What this agent handed to Zenoh (messages, payload bytes), stats message excluded.
            "published": [sum(p.sent for p in pubs) + 1, sum(p.bytes for p in pubs)],
            "bad_messages": core["bad_messages"] + rt.bad,  # rt.bad: the node's drops too
            "bad_messages_by_kind": rt.bad_messages.as_dict(),
            "late_messages": rt.late,
            "relayed": rt.relayed,
            "deadline_misses": self.deadline_misses,
            "latency_ms": {
                "p50": float(np.percentile(lat, 50) * 1e3),
                "p99": float(np.percentile(lat, 99) * 1e3),
                "max": float(lat.max() * 1e3),
            }
            if self.wall
            else None,
            "edges_in": {
                str(s): {
                    "messages": e.messages,
                    "floats": e.floats,
                    "payload_bytes": e.payload_bytes,
                    "lost": e.lost,
                }
                for s, e in rt.edges.items()
            },
            "process": process_stats(self.t_start),
        }
        self.stats_pub.put(pack("stats", role="agent", id=self.i, stats=stats, netem=arr(rows)))
        log(f"agent {self.i}", f"done: {self.K} samples, {rt.relayed} relayed, {rt.late} late")
