"""Counting what crosses each edge (messages, floats, payload bytes, losses) and what the
netem layer did to every hop."""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np

__all__ = ["EdgeCount", "NetemLog", "NetemRow"]

#: One bundle's hop: (src, dst, sample it was sent at, delay, lost).
NetemRow = tuple[int, int, int, float, bool]


@dataclass
class EdgeCount:
    """Traffic on one edge, counted by its receiver: what crossed the wire, lost ones included."""

    messages: int = 0
    floats: int = 0
    payload_bytes: int = 0
    lost: int = 0
    wire_bytes: int | None = None

    def add(self, floats: int, nbytes: int, lost: bool) -> None:
        self.messages += 1
        self.floats += floats
        self.payload_bytes += nbytes
        self.lost += int(lost)


@dataclass
class NetemLog:
    """One row per bundle hop: what the netem layer did to it (in trace.npz as ``netem_*``)."""

    rows: list[NetemRow] = field(default_factory=list)

    @classmethod
    def merged(cls, per_agent: list[list[NetemRow]]) -> NetemLog:
        """The rows every receiver logged, in one canonical order: (sample, src, dst) (one
        bundle per link and sample, so the order is total and both engines give the same)."""
        rows = [r for rs in per_agent for r in rs]
        rows.sort(key=itemgetter(2, 0, 1))
        return cls(rows)

    def arrays(self) -> dict[str, Any]:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 5)
        out: dict[str, Any] = {
            f"netem_{k}": a[:, i].astype(np.int64) for i, k in enumerate(("src", "dst", "sample"))
        }
        out["netem_delay"] = a[:, 3]
        out["netem_lost"] = a[:, 4].astype(bool)
        return out
