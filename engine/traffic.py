"""Counting what crosses each edge: messages, floats, payload bytes, losses, delays."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdo.engine.runtime import EdgeCount

__all__ = ["EdgeCount", "NetemLog", "edge_table"]


@dataclass
class NetemLog:
    """One row per hop a message crossed: what the netem layer did to it."""

    rows: list[tuple[int, int, int, int, int, float, bool]] = field(default_factory=list)

    def add(
        self, src: int, dst: int, origin: int, dest: int, sample: int, delay: float, lost: bool
    ) -> None:
        self.rows.append((src, dst, origin, dest, sample, delay, lost))

    def arrays(self) -> dict[str, Any]:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 7)
        names = ("src", "dst", "origin", "dest", "sample")
        out: dict[str, Any] = {f"netem_{k}": a[:, i].astype(np.int64) for i, k in enumerate(names)}
        out["netem_delay"] = a[:, 5]
        out["netem_lost"] = a[:, 6].astype(bool)
        return out

    def first_samples(self) -> dict[tuple[int, int], int]:
        """The first sample index each edge carried a message for."""
        out: dict[tuple[int, int], int] = {}
        for src, dst, _o, _d, k, _dl, _lost in self.rows:
            if k < out.get((src, dst), k + 1):
                out[(src, dst)] = k
        return out


def edge_table(
    edges: dict[tuple[int, int], EdgeCount],
    samples: int,
    duration: float,
    first: dict[tuple[int, int], int] | None = None,
) -> list[dict[str, Any]]:
    """Per-edge rows for metrics.json (per sample and per second as well as totals).

    ``floats_per_sample`` averages over the whole run; ``floats_per_active_sample`` over the
    samples from the edge's first message on (the kernel method sends from ``t_delta``).
    """
    out = []
    for (s, d), c in sorted(edges.items()):
        active = samples - (first or {}).get((s, d), 0)
        row: dict[str, Any] = {
            "src": s,
            "dst": d,
            "messages": c.messages,
            "lost": c.lost,
            "floats": c.floats,
            "payload_bytes": c.payload_bytes,
            "floats_per_sample": c.floats / samples,
            "floats_per_active_sample": c.floats / active if c.floats else 0.0,
            "messages_per_sample": c.messages / samples,
            "payload_bytes_per_sample": c.payload_bytes / samples,
            "messages_per_second": c.messages / duration,
            "payload_bytes_per_second": c.payload_bytes / duration,
        }
        if c.wire_bytes is not None:
            row["wire_bytes"] = c.wire_bytes
            row["wire_bytes_per_sample"] = c.wire_bytes / samples
            row["wire_bytes_per_second"] = c.wire_bytes / duration
        out.append(row)
    return out
