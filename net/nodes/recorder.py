"""The recorder process: collects truth, estimates and counters, writes the run directory.

It publishes a live status (sample time, each agent's progress and current error, per-edge
message counts) twice a second. When every sample of every agent and every node's final
counters are in, it says so; if a launcher is up (liveliness) it waits for the launcher's
measurements (per-link wire bytes, the process list), then writes exactly what
``fdo simulate`` writes (trace.npz, metrics.json, figures) and tells every node to stop.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import load_plan_for, method_for
from fdo.config.faults import lifetimes
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.faults import fault_events, schedule_for
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.traffic import EdgeCount, NetemLog, NetemRow
from fdo.net import wirebytes
from fdo.net.nodes.common import (
    Events,
    NodeConfig,
    declare_alive,
    die_with_parent,
    fault_lease,
    log,
    process_stats,
    realtime_start,
    realtime_stop,
)
from fdo.net.prom import NodeMetrics
from fdo.net.protocol import ProtocolError, pack, unarr, unpack
from fdo.net.transport import Transport, ZenohOptions
from fdo.study.outputs import write_run
from fdo.topology.routes import edges as graph_edges

STATUS_EVERY = 0.5
#: How long to wait for the launcher's measurements once everything else is in.
INFO_TIMEOUT = 15.0


class Collector:
    """What the recorder has received so far (pure bookkeeping, no network)."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        K, n, N = sc.K, sc.n, sc.N
        self.x = np.full((K, n), np.nan)
        self.x_have = 0
        self.xhat = np.full((N, K, n), np.nan)
        self.xhat_have = np.zeros(N, dtype=np.int64)
        self.agents: dict[int, AgentRecord] = {}
        self.edges_in: dict[int, dict[str, dict[str, int]]] = {}
        self.netem: dict[int, list[NetemRow]] = {}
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

    def on(self, kind: str, key: str, data: bytes) -> dict[str, Any] | None:
        """Take one message; returns a control message when it is one."""
        sc = self.sc
        if kind == "truth":
            d = unpack(data, "truth")
            k0, n = int(d["k0"]), int(d["n"])
            block = unarr(d["x"], (-1, n))
            self.x[k0 : k0 + block.shape[0]] = block
            self.x_have += block.shape[0]
        elif kind == "est":
            d = unpack(data, "est")
            i, k0 = int(d["i"]), int(d["k0"])
            block = unarr(d["x"], (-1, int(d["n"])))
            self.xhat[i - 1, k0 : k0 + block.shape[0]] = block
            self.xhat_have[i - 1] += block.shape[0]
        elif kind == "stats":
            d = unpack(data, "stats")
            if d["role"] == "agent":
                i = int(d["id"])
                rec = AgentRecord.from_dict(d["stats"])
                rows = [
                    (int(r[0]), int(r[1]), int(r[2]), float(r[3]), bool(r[4]))
                    for r in unarr(d["netem"], (-1, 5))
                ]
                self.reports[i - 1] += 1
                if i in self.agents and self.sc.faults:  # a restarted process: one more life
                    rec = _lives(self.agents[i], rec)
                    for src, c in self.edges_in[i].items():
                        now = d["edges_in"].setdefault(src, dict.fromkeys(c, 0))
                        for f, v in c.items():
                            now[f] = int(now[f]) + int(v)
                    rows = self.netem[i] + rows
                self.agents[i] = rec
                self.edges_in[i] = d["edges_in"]
                self.netem[i] = rows
            else:
                self.plant_stats = d["stats"]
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

    @property
    def complete(self) -> bool:
        need = self.needed
        return (
            self.x_have >= self.sc.K
            and bool(np.all(self.xhat_have[need - 1] >= self.steps[need - 1]))
            and all(self.reports[i - 1] >= self.lives[i - 1] for i in need)
            and self.plant_stats is not None
        )

    @property
    def needed(self) -> np.ndarray:
        """The agents whose every estimate and final counters must come (1-based ids).

        Wall clock: an agent the schedule kills is killed wherever it is, so what it had not
        sent is lost; the others all. Virtual time: every agent (a dying one hands over
        everything before its end first).
        """
        N, K = self.sc.N, self.sc.K
        if not self.wall:
            return np.arange(1, N + 1)
        return np.array([i for i in range(1, N + 1) if self.ends[i - 1] == K], dtype=np.int64)

    def status(self) -> dict[str, Any]:
        """A compact live summary (what the launcher shows)."""
        sc = self.sc
        agents = {}
        for i in range(1, sc.N + 1):
            k = int(self.xhat_have[i - 1]) - 1
            err = None
            if 0 <= k < self.x_have:
                e = self.xhat[i - 1, k] - self.x[k]
                err = None if np.isnan(e).any() else float(np.linalg.norm(e))
            agents[str(i)] = {"k": k, "err": err}
        return {
            "t": max(self.x_have - 1, 0) * sc.dt,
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
            netem=NetemLog.merged([self.netem[i] for i in sorted(self.netem)]),
            wall_seconds=wall,
            y=sc.sensors().record(X),
            faults=self.faults,
        )


def main(cfg: NodeConfig, out: Path, zopts: ZenohOptions, figures: bool = True) -> int:
    die_with_parent()
    t_start = time.time()
    sc = load_scenario(cfg.scenario, kernels_of=())
    plan = load_plan_for(sc, cfg.plan)
    keys = cfg.keys
    ev = Events()
    ev.install_signals()
    col = Collector(sc)
    col.wall = cfg.clock == "wall"
    metrics = NodeMetrics(cfg.metrics_port, "recorder")
    if cfg.clock == "wall":  # a starved recorder would back-pressure every agent's estimates
        realtime_start("recorder")
    launcher_up = False
    with Transport(fault_lease(sc, zopts)) as tr:
        status_pub = tr.publisher(keys.status, express=False)
        ctl_pub = tr.publisher(keys.ctl)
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
        declare_alive(tr, keys.alive("recorder", 0))
        next_status = time.time()
        t_complete: float | None = None
        info: dict[str, Any] | None = None
        t_first: float | None = None
        while True:
            item = ev.get(0.1)
            while item is not None:
                kind, key, data = item
                if kind == "signal":
                    return 0
                if kind == "launcher":
                    launcher_up = bool(data)
                else:
                    try:
                        ctl = col.on(kind, key, data)
                        if ctl and ctl.get("cmd") == "info":
                            info = ctl
                        elif ctl and ctl.get("cmd") == "start":
                            t_first = time.time()
                        elif ctl and ctl.get("cmd") == "stop":
                            return 0
                    except (ProtocolError, KeyError, ValueError, TypeError) as e:
                        col.bad += 1
                        metrics.bad(kind)
                        log("recorder", f"dropped a bad {kind} message on {key}: {e}")
                item = ev.get(0.0)
            now = time.time()
            if now >= next_status:
                status_pub.put(pack("status", **(st := col.status())))
                metrics.count(col.x_have)
                metrics.errors(st)
                next_status = now + STATUS_EVERY
            if col.complete:
                if t_complete is None:
                    t_complete = now
                    status_pub.put(pack("status", **col.status()))
                waiting = launcher_up or cfg.expect_launcher
                if waiting and info is None and now < t_complete + INFO_TIMEOUT:
                    continue
                break
        realtime_stop()  # writing the outputs is long work: not at real-time priority
        wall = (t_complete or time.time()) - (t_first or t_start)
        if sc.faults:  # the schedule in virtual time; the agents' records say when they re-planned
            sched = schedule_for(sc, method_for(sc, plan, cfg.method))
            col.faults = fault_events(
                sc, sched, [col.agents[i] for i in sorted(col.agents)], wall=col.wall
            )
            done = list(info.get("faults") or []) if info else []
            for fe in col.faults:  # when the launcher really sent each signal
                what = (fe.target, fe.action)
                d = next((d for d in done if (d["target"], d["action"]) == what), None)
                if d is not None:
                    done.remove(d)
                    fe.signalled_at = d.get("signalled_at")
        run = col.run_record(cfg.method, info.get("wire") if info else None, wall)
        check = None
        if info and info.get("agent_sent"):
            check = col.estimate_wire(
                run, {int(i): int(b) for i, b in info["agent_sent"].items()}, cfg.clock
            )
        extra: dict[str, Any] = {
            "clock": cfg.clock,
            "run": cfg.run,
            "plant": col.plant_stats,
            "recorder": {"bad_messages": col.bad, "process": asdict(process_stats(t_start))},
            # Told by the launcher; without one (compose), this node's own links say it.
            "secure": bool(info.get("secure", zopts.secure)) if info else zopts.secure,
        }
        if info:
            extra["processes"] = info.get("processes", [])
            extra["wire"] = info.get("wire_method")
            extra["agent_links"] = info.get("links")
        if check is not None:
            extra["wire"] = wirebytes.ESTIMATE.format(c=wirebytes.FRAMING[cfg.clock])
            extra["wire_check"] = check
        write_run(out, sc, run, "swarm", extra, figures=figures)
        status_pub.put(pack("status", **col.status(), written=str(out)))
        log("recorder", f"wrote {out}")
        ctl_pub.put(pack("ctl", cmd="stop"))
        metrics.count(col.x_have)
        metrics.errors(col.status())
        time.sleep(0.2)  # let the stop leave before the session closes
        metrics.close()
    return 0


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
