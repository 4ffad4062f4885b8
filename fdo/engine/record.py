"""What a run produced, typed: the same record from the in-process engine and from a swarm.

A :class:`RunRecord` holds the trajectory, every agent's estimates, what each agent's runtime
counted (:class:`AgentRecord`), the per-edge traffic counted by each edge's receiver and the
netem log. :mod:`fdo.study.metrics` turns it into metrics; nothing in it is a string key.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from fdo.engine.traffic import EdgeCount, NetemLog
from fdo.types import Array

__all__ = ["AgentRecord", "Latency", "ProcessStats", "RunRecord"]


@dataclass(frozen=True)
class Latency:
    """Plant-to-estimate latency of an agent's steps (wall clock), in milliseconds."""

    p50: float
    p99: float
    max: float

    @classmethod
    def of(cls, lags: list[float]) -> Latency:
        a = np.asarray(lags if lags else [0.0]) * 1e3
        return cls(float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max()))


@dataclass(frozen=True)
class ProcessStats:
    """Resources of one OS process: CPU seconds, peak and final RSS (MiB), wall seconds.

    ``uss_mb`` is the memory this process alone holds at the end (its unique set size): a
    node forked from the zygote shares the imported code's pages, which RSS counts in full.
    """

    cpu_seconds: float
    max_rss_mb: float
    rss_mb: float
    wall_seconds: float
    uss_mb: float | None = None
    #: The scheduling the process ran with: ``"fifo:<priority>"`` (real time) or ``"other"``.
    scheduling: str = "other"
    #: Why real-time scheduling was refused when it was asked for (``None``: not refused).
    refused: str | None = None
    #: The per-sample modules it ran: ``"compiled"`` (:mod:`fdo.compiled`) or ``"python"``.
    core: str = "python"


@dataclass
class AgentRecord:
    """What one agent's runtime and core counted during a run."""

    id: int
    messages_received: int = 0
    floats_received: int = 0
    bad_messages: int = 0
    stale_estimates: int = 0
    late_messages: int = 0
    relayed: int = 0
    deadline_misses: int = 0
    latency_ms: Latency | None = None
    #: Wall clock, a networked agent: how long after its sample time each output was taken up
    #: (the plant's put, the network, the wake-up, a wait behind the agent's earlier samples).
    arrival_ms: Latency | None = None
    #: Messages and payload bytes handed to the transport (a networked agent only).
    published: tuple[int, int] | None = None
    process: ProcessStats | None = None
    #: ``bad_messages`` by ``channel.kind`` (:mod:`fdo.engine.badmsg`); the values sum to it.
    bad_messages_by_kind: dict[str, int] = field(default_factory=dict)
    #: Re-plans (engine/membership.py): ``(first sample of the plan, first step rebuilt with it)``.
    switched: list[tuple[int, int]] = field(default_factory=list)
    #: Wall clock: membership changes seen, ``(agent, up, plant time, first epoch sample)``.
    views: list[tuple[int, bool, float, int]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if self.switched:  # only a run with faults re-plans
            d["switched"] = [list(p) for p in self.switched]
        else:
            del d["switched"]
        if self.views:
            d["views"] = [list(v) for v in self.views]
        else:
            del d["views"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentRecord:
        """Inverse of :meth:`to_dict` (what an agent process sends the recorder)."""
        lat, proc, pub = d.get("latency_ms"), d.get("process"), d.get("published")
        came = d.get("arrival_ms")
        return cls(
            id=int(d["id"]),
            messages_received=int(d["messages_received"]),
            floats_received=int(d["floats_received"]),
            bad_messages=int(d["bad_messages"]),
            stale_estimates=int(d["stale_estimates"]),
            late_messages=int(d["late_messages"]),
            relayed=int(d["relayed"]),
            deadline_misses=int(d["deadline_misses"]),
            latency_ms=Latency(**lat) if lat else None,
            arrival_ms=Latency(**came) if came else None,
            published=(int(pub[0]), int(pub[1])) if pub else None,
            process=ProcessStats(**proc) if proc else None,
            bad_messages_by_kind={
                str(k): int(n) for k, n in d.get("bad_messages_by_kind", {}).items()
            },
            switched=[(int(a), int(b)) for a, b in d.get("switched", [])],
            views=[(int(j), bool(u), float(t), int(k)) for j, u, t, k in d.get("views", [])],
        )

    def __repr__(self) -> str:
        return (
            f"AgentRecord(agent {self.id}: {self.messages_received} messages, "
            f"{self.floats_received} floats received, {self.bad_messages} bad, "
            f"{self.late_messages} late, {self.relayed} relayed)"
        )


@dataclass
class RunRecord:
    """Everything one run produced (the same shape for both engines)."""

    method: str
    t: Array
    x: Array  # (K, n) true states
    xhat: Array  # (N, K, n) estimates, NaN where none
    agents: list[AgentRecord]
    edges: dict[tuple[int, int], EdgeCount]
    netem: NetemLog
    wall_seconds: float
    y: list[Array] = field(default_factory=list)  # each agent's outputs (K, m_i)
    #: The fault schedule as it happened (engine/fault_record.py FaultEvent), in time order.
    faults: list[Any] = field(default_factory=list)

    def __repr__(self) -> str:
        K, n = self.x.shape
        span = f", {self.t[0]:g}-{self.t[-1]:g} s" if K else ""
        faults = f", {len(self.faults)} fault event(s)" if self.faults else ""
        return (
            f"RunRecord({self.method}, {len(self.agents)} agents, {K} samples of n = {n}"
            f"{span}, {len(self.edges)} edges{faults})"
        )

    def _repr_html_(self) -> str:
        from html import escape

        cols = ("agent", "messages received", "floats received", "bad", "late", "relayed")
        head = "".join(f"<th>{c}</th>" for c in cols)
        body = "".join(
            "<tr>"
            + "".join(
                f"<td>{v}</td>"
                for v in (
                    a.id,
                    a.messages_received,
                    a.floats_received,
                    a.bad_messages,
                    a.late_messages,
                    a.relayed,
                )
            )
            + "</tr>"
            for a in self.agents
        )
        cap = escape(repr(self))
        return (
            f"<table><caption>{cap}</caption><thead><tr>{head}</tr></thead>"
            f"<tbody>{body}</tbody></table>"
        )
