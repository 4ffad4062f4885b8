"""The link message on the wire (msgpack), versioned, with strict decoding.

One *bundle* per link per sample: everything the sender puts on the edge ``src -> dst`` at
sample ``k``, its own rows and the rows it relays, each block naming its origin and the
sample it belongs to::

    {"v": 2, "k": sample sent at, "q": per-link sequence number,
     "b": [[kind ("z" | "x"), origin, sample, [row indices], <float64 little-endian bytes>], ...]}

Values travel as raw IEEE-754 doubles, so they cross the network bit for bit. Anything that
does not decode into exactly this shape (another version included) raises
:class:`WireError`; receivers count such messages and drop them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from fdo.agent.core import KIND_X, KIND_Z
from fdo.topology.observability import Array

__all__ = ["WIRE_VERSION", "Block", "Bundle", "WireError", "decode", "encode"]

WIRE_VERSION = 2


class WireError(ValueError):
    """A message that is not a valid fdo message."""


@dataclass(slots=True)  # not frozen: a frozen __init__ costs 4x; nothing changes a block
class Block:
    """Rows ``rows`` of origin ``origin``'s message for ``sample``: a part of a bundle."""

    kind: str
    origin: int
    sample: int
    rows: tuple[int, ...]
    values: Array


@dataclass(slots=True)  # not frozen, as Block
class Bundle:
    """What one link carries for one sample: blocks sorted by (origin, sample)."""

    sample: int
    seq: int
    blocks: tuple[Block, ...]

    @property
    def floats(self) -> int:
        return sum(b.values.size for b in self.blocks)


def encode(b: Bundle) -> bytes:
    blocks = [
        [x.kind, x.origin, x.sample, list(x.rows), np.ascontiguousarray(x.values, "<f8").tobytes()]
        for x in b.blocks
    ]
    out: bytes = msgpack.packb(
        {"v": WIRE_VERSION, "k": b.sample, "q": b.seq, "b": blocks}, use_bin_type=True
    )
    return out


def _nonneg(v: object, what: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise WireError(f"{what}: expected a non-negative integer, found {v!r}")
    return v


def _block(x: object, i: int) -> Block:
    if not isinstance(x, list) or len(x) != 5:
        raise WireError(f"block {i}: expected [kind, origin, sample, rows, values]")
    kind, origin, sample, rows, raw = x
    if kind not in (KIND_Z, KIND_X):
        raise WireError(f"block {i}: kind: expected 'z' or 'x', found {kind!r}")
    if not isinstance(rows, list) or not all(
        isinstance(r, int) and not isinstance(r, bool) and r >= 0 for r in rows
    ):
        raise WireError(f"block {i}: rows: expected a list of row indices, found {rows!r}")
    if not isinstance(raw, bytes) or len(raw) % 8:
        raise WireError(f"block {i}: values: expected float64 bytes")
    values = np.frombuffer(raw, dtype="<f8")  # read-only view: nobody writes received values
    if kind == KIND_Z and len(rows) != values.size:
        raise WireError(f"block {i}: {len(rows)} rows but {values.size} values")
    if not math.isfinite(float(values.sum())):  # NaN and Inf propagate through the sum
        raise WireError(f"block {i}: values: non-finite")
    return Block(
        kind,
        _nonneg(origin, f"block {i}: origin"),
        _nonneg(sample, f"block {i}: sample"),
        tuple(rows),
        values,
    )


def decode(data: bytes) -> Bundle:
    """The bundle in ``data``; raises :class:`WireError` for anything else."""
    try:
        d: Any = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated types
        raise WireError(f"not msgpack: {e}") from None
    if not isinstance(d, dict):
        raise WireError(f"expected a map, found {type(d).__name__}")
    if d.get("v") != WIRE_VERSION:
        raise WireError(f"field 'v': expected {WIRE_VERSION}, found {d.get('v')!r}")
    blocks = d.get("b")
    if not isinstance(blocks, list):
        raise WireError("field 'b': expected a list of blocks")
    return Bundle(
        _nonneg(d.get("k"), "field 'k'"),
        _nonneg(d.get("q"), "field 'q'"),
        tuple(_block(x, i) for i, x in enumerate(blocks)),
    )
