"""The plant process: samples the plant and publishes each agent's output on its own key.

It waits until every agent and the recorder are up (liveliness) and subscribed, announces the
start time ``t0`` on the control key, then publishes ``y_i(t_k)`` for ``k = 0 .. K-1``:
in virtual time as fast as the agents keep up (at most ``WINDOW`` samples ahead of the
slowest), in wall time at ``t0 + k dt``. The true state goes to the recorder alone.

In virtual time the outputs leave in batches of ``Y_BATCH`` samples per agent (one message
``{"k": first sample, "rows": m, "y": m outputs}``), and every partial batch leaves before the
plant waits for progress (the lookahead argument of :mod:`fdo.net.lookahead`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict

import numpy as np

from fdo.config.design import load_plan_for
from fdo.config.faults import alive_at, lifetimes
from fdo.config.scenario import load_scenario
from fdo.engine.runspec import spec_for
from fdo.net.lookahead import Y_BATCH
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes.common import (
    Events,
    declare_alive,
    die_with_parent,
    fault_lease,
    log,
    process_stats,
    realtime_start,
    settle,
)
from fdo.net.nodes.held import HOLD_SAMPLES, RESEND_AFTER, Held, Histogram, Outage
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import ProtocolError, arr, pack, unpack
from fdo.net.transport import Publisher, Transport

#: Virtual clock: how many samples the plant may run ahead of the slowest agent (more than a
#: link's lookahead, 270 samples on the paper example, so that frames can fill).
WINDOW = 1000
#: True states per batch to the recorder.
TRUTH_BATCH = 250
#: Wall clock: the first sample is this far in the future when the start is announced.
LEAD_IN = 0.3


def main(cfg: NodeArgs, up_timeout: float = 60.0) -> int:
    """Run the plant until every sample is out and the recorder has them (exit code)."""
    zopts = cfg.zenoh
    die_with_parent()
    t_start = time.time()
    sc = load_scenario(cfg.scenario, kernels_of=())
    # The plant needs neither the plan nor the spec, but refuses a wrong one.
    spec = spec_for(
        sc, load_plan_for(sc, cfg.plan), cfg.spec, cfg.plan, cfg.run, cfg.clock, cfg.method
    )
    keys = cfg.keys
    ev = Events()
    ev.install_signals()
    wall = spec.wall
    if wall:
        realtime_start("plant", +1)
    with Transport(fault_lease(sc, zopts)) as tr:
        ypubs = {i: tr.publisher(keys.y(i), express=wall) for i in range(1, sc.system.N + 1)}
        truth_pub = tr.publisher(keys.truth, express=False)
        ctl_pub = tr.publisher(keys.ctl)
        stats_pub = tr.publisher(keys.stats("plant", 0), express=False)
        progress = dict.fromkeys(range(1, sc.system.N + 1), -1)
        alive = _Alive()
        # True states are held until the recorder journals them; a recorder (back) up gets
        # every batch still held and the final counters again (net/nodes/held.py).
        alive.held = Held(HOLD_SAMPLES)
        alive.recorder = keys.alive("recorder", 0)

        def resend() -> None:
            for p in alive.held.pending():
                truth_pub.put(p)
            for p in alive.stats:
                stats_pub.put(p)

        alive.resend = resend
        tr.subscribe(keys.ack("plant", 0), ev.handler("ack"))
        tr.subscribe(keys.progress("*"), ev.handler("progress"))
        tr.subscribe(keys.ctl, ev.handler("ctl"))
        # Wall clock through a router: outputs held while it is gone (net/nodes/held.py).
        outage = None
        if wall and zopts.mode == "client":
            token = {id(p): keys.alive("agent", i) for i, p in ypubs.items()}
            ups_at_loss: dict[str, int] = {}

            def reachable(pub: Publisher) -> bool:
                # Matched, and the agent's token back at the plant: its session is through
                # the router again (a put before the router routes to it is dropped, and the
                # agent would resume at a later output with fresh filters).
                key = token.get(id(pub))
                back = key is None or (key in alive and alive.ups[key] > ups_at_loss.get(key, 0))
                return back and pub.matched()

            outage = Outage(
                lambda: bool(tr.peers()),
                HOLD_SAMPLES,
                reachable,
                lambda: ups_at_loss.update(alive.ups),
            )

        def on_alive(k: str, up: bool) -> None:  # a Zenoh thread: no Zenoh calls
            if outage is not None and not up:
                outage.suspect = True
            ev.put("alive", k, b"1" if up else b"")

        tr.watch(keys.base + "/alive/**", on_alive)
        declare_alive(tr, keys.alive("plant", 0))
        need = {keys.alive("agent", i) for i in range(1, sc.system.N + 1)} | {
            keys.alive("recorder", 0)
        }
        if cfg.expect_launcher:  # so it sees the run from its first sample
            need.add(keys.alive("launcher", 0))
        t_end = time.time() + up_timeout
        pubs = [*ypubs.values(), truth_pub, stats_pub]
        while not (need <= alive and all(p.matched() for p in pubs)):
            if _drain(ev, progress, alive, 0.05) or time.time() > t_end:
                if not ev.stopping:
                    log("plant", f"not up after {up_timeout:g} s: {sorted(need - alive)}")
                return 0 if ev.stopping else 1
        t0 = time.time() + LEAD_IN
        ctl_pub.put(pack("ctl", cmd="start", t0=t0, clock=spec.clock))
        log("plant", f"all {sc.system.N} agents up; {sc.K} samples, {spec.clock} clock")
        plant, sensors = sc.plant(), sc.sensors()
        reborn: dict[int, list[int]] = {}  # sample -> agents whose new process starts there
        for f in sc.faults:
            if f.agent is not None and not f.leaves:
                reborn.setdefault(f.k, []).append(f.agent)
        metrics = NodeMetrics(cfg.metrics_port, "plant")
        settle()
        rows: list[np.ndarray] = []
        k0 = 0
        late = Histogram()  # wall clock: how late each tick woke (bounded memory)
        held: list[list[np.ndarray]] = [
            [] for _ in range(sc.system.N)
        ]  # virtual: outputs in batches
        yk0 = 0

        def ship_y() -> None:
            nonlocal yk0
            if held[0]:
                for i, ys in enumerate(held, 1):
                    ypubs[i].put(pack("y", k=yk0, rows=len(ys), y=arr(np.array(ys)), t0=t0))
                yk0 += len(held[0])
                for ys in held:
                    ys.clear()

        K = sc.K  # a property: not recomputed every tick
        for k in range(K):
            if wall:
                late.add([_sleep_until(t0 + k * sc.system.dt)])
            else:
                if reborn.get(k):
                    ship_y()  # never wait holding outputs
                for j in reborn.get(k, ()):  # a restarted agent: wait for its new process
                    lives = sum(1 for a, _ in lifetimes(sc.faults, j, sc.K) if a <= k)
                    key = keys.alive("agent", j)
                    while alive.ups.get(key, 0) < lives or not ypubs[j].matched():
                        if _drain(ev, progress, alive, 0.05):
                            return 0
                    progress[j] = max(progress[j], k - 1)
                # Only the agents the schedule runs at k hold the plant back.
                live = [i for i in progress if alive_at(sc.faults, i, k)] if sc.faults else None
                if k > min(progress[i] for i in live or progress) + WINDOW:
                    ship_y()  # never wait holding outputs
                while k > min(progress[i] for i in live or progress) + WINDOW:
                    if _drain(ev, progress, alive, 0.5):
                        return 0
            if ev.stopping:
                return 0
            x = plant.step()
            puts = []
            for i, y in enumerate(sensors.sample(k, x), 1):
                if wall:
                    puts.append((ypubs[i], pack("y", k=k, y=arr(y), t0=t0)))
                else:
                    held[i - 1].append(y)
            if outage is not None:
                try:
                    puts = outage.offer(k, k * sc.system.dt, puts)
                except OverflowError:
                    lost_at = outage.log[-1][0] or 0.0
                    log(
                        "plant",
                        f"the router has been gone since plant time {lost_at:.3f} s, longer "
                        f"than the {HOLD_SAMPLES} samples of outputs the plant holds: the run "
                        "cannot deliver them and ends here",
                    )
                    return 1
            for pub, msg in puts:
                pub.put(msg)
            if not wall and (len(held[0]) >= Y_BATCH or k == K - 1):
                ship_y()
            rows.append(x)
            metrics.count(k + 1)
            if len(rows) >= TRUTH_BATCH or k == K - 1:
                msg = pack(
                    "truth",
                    k0=k0,
                    x=arr(np.array(rows)),
                    n=sc.system.n,
                    given_up=alive.held.given_up,
                )
                truth_pub.put(msg)
                alive.held.add(k0, len(rows), msg)
                k0 += len(rows)
                rows = []
            if k % 64 == 0:  # wall clock too: the recorder's acks
                _drain(ev, progress, alive, 0.0)
                for p in alive.held.overdue() if wall else ():  # lost (net/nodes/held.py)
                    truth_pub.put(p)
                if outage is not None:
                    outage.done(min(progress.values()))
        while outage is not None and outage.held:  # the run ended while the router was gone
            if _drain(ev, progress, alive, 0.05):
                return 0
            if outage.connected():
                for pub, msg in outage.offer(sc.K, sc.K * sc.system.dt, []):
                    pub.put(msg)
        stats = {
            "samples": sc.K,
            # From 0.01 ms bins (net/nodes/held.py): within 0.005 ms of the sample percentiles.
            "tick_late_ms": asdict(late.latency()) if wall else None,
            "process": asdict(process_stats(t_start)),
            "router_lost": outage.log if outage is not None else [],
        }
        stats_msg = pack("stats", role="plant", id=0, stats=stats, given_up=alive.held.given_up)
        alive.stats = [stats_msg]
        stats_pub.put(stats_msg)
        log("plant", "all samples published")
        again = time.monotonic() + RESEND_AFTER
        while not _drain(ev, progress, alive, 0.5):
            if wall and time.monotonic() >= again:  # unacknowledged: again until the stop
                again = time.monotonic() + RESEND_AFTER
                for p in alive.held.overdue():
                    truth_pub.put(p)
                stats_pub.put(stats_msg)
        metrics.close()
    return 0


def _sleep_until(t: float) -> float:
    """Sleep until wall time ``t``; returns how late we woke (s).

    No spinning (it would cost the plant a tenth of a core at 1 kHz): with a 1 us timer slack
    and real-time scheduling (:func:`~fdo.net.nodes.common.realtime_start`) a sleep wakes
    within tens of microseconds of its target.
    """
    rem = t - time.time()
    if rem > 0:
        time.sleep(rem)
    return time.time() - t


class _Alive(set[str]):
    """The liveliness tokens up now, and how often each has come up (a restarted process's
    token comes up once more)."""

    def __init__(self) -> None:
        super().__init__()
        self.ups: dict[str, int] = {}
        # What a recorder that comes (back) up is sent again (main's).
        self.held = Held(0)
        self.stats: list[bytes] = []
        self.recorder = ""
        self.resend: Callable[[], None] = lambda: None

    def add(self, key: str) -> None:
        if key not in self:
            self.ups[key] = self.ups.get(key, 0) + 1
            if key == self.recorder:
                self.resend()
        super().add(key)


def _drain(ev: Events, progress: dict[int, int], alive: set[str], timeout: float) -> bool:
    """Handle queued events; True when the plant must stop."""
    item = ev.get(timeout)
    while item is not None:
        kind, key, data = item
        if kind == "signal":
            return True
        try:
            if kind == "progress":
                d = unpack(data, "progress")
                i = int(d["i"])
                if i in progress:
                    progress[i] = max(progress[i], int(d["k"]))
            elif kind == "ack" and isinstance(alive, _Alive):
                alive.held.ack(int(unpack(data, "ack")["k0"]))
            elif kind == "alive":
                (alive.add if data else alive.discard)(key)
            elif kind == "ctl" and unpack(data, "ctl").get("cmd") == "stop":
                return True
        except (ProtocolError, KeyError, ValueError, TypeError) as e:
            log("plant", f"dropped a bad {kind} message on {key}: {e}")
        item = ev.get(0.0)
    return False
