"""What the recorder has received so far: pure bookkeeping of one run, no network.

:class:`Collector` takes each message (truth, estimates, final counters, progress), says what
the recording still waits for, which samples are lost, and turns it all into the
:class:`~fdo.engine.record.RunRecord` the in-process engine would have recorded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fdo.config.faults import lifetimes
from fdo.config.scenario import Scenario
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.traffic import EdgeCount, NetemLog, NetemRow
from fdo.net import wirebytes
from fdo.net.nodes.held import Range, add_range, ranges_of
from fdo.net.protocol import ProtocolError, uint, unarr, unpack
from fdo.topology.routes import edges as graph_edges
from fdo.types import Array

__all__ = ["Collector"]


class Collector:
    """What the recorder has received so far (pure bookkeeping, no network)."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        K, n, N = sc.K, sc.system.n, sc.system.N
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
        self.faults: list[Any] = []  # the run's fault events (engine/fault_record.py)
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
        if n != self.sc.system.n:
            raise ProtocolError(
                f"field 'n': expected {self.sc.system.n} states, found {n!r}", "shape"
            )
        block = unarr(d.get("x"), (-1, self.sc.system.n))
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
            if not 1 <= i <= sc.system.N:
                raise ValueError(f"field 'i': expected an agent id in 1..{sc.system.N}, found {i}")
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
        if not self.wall or not 1 <= i <= self.sc.system.N:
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
        N = self.sc.system.N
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
            for i in range(1, self.sc.system.N + 1)
            if i not in need and self.ends[i - 1] == K and self.reports[i - 1] == 0
        ]

    def status(self) -> dict[str, Any]:
        """A compact live summary (what the launcher shows)."""
        sc = self.sc
        agents = {}
        for i in range(1, sc.system.N + 1):
            k = int(self.newest[i])
            err = None
            if k >= 0 and self.x_mask[k] and self.xhat_mask[i - 1, k]:
                e = self.xhat[i - 1, k] - self.x[k]
                err = None if np.isnan(e).any() else float(np.linalg.norm(e))
            agents[str(i)] = {"k": k, "err": err}
        return {
            "t": max(int(self.newest[0]), 0) * sc.system.dt,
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
        edges = {e: EdgeCount() for e in graph_edges(sc.system.adjacency)}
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
            t=np.arange(sc.K, dtype=np.float64) * sc.system.dt,
            x=X,
            xhat=self.xhat,
            # An agent killed in wall time sends no final counters: only its estimates count.
            agents=[self.agents.get(i, AgentRecord(i)) for i in range(1, sc.system.N + 1)],
            edges=edges,
            netem=NetemLog.merged([rs for _, rs in sorted(self.netem_parts.items())]),
            wall_seconds=wall,
            y=sc.sensors().record(X),
            faults=self.faults,
        )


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
