"""The link message on the wire (msgpack), versioned, with strict decoding.

One *bundle* per link per sample: everything the sender puts on the edge ``src -> dst`` at
sample ``k``, its own rows and the rows it relays, each block naming its origin and the
sample it belongs to::

    {"v": 2, "k": sample sent at, "q": per-link sequence number,
     "b": [[kind ("z" | "x"), origin, sample, [row indices], <float64 little-endian bytes>], ...]}

Values travel as raw IEEE-754 doubles, so they cross the network bit for bit. Anything that
does not decode into exactly this shape (another version included) raises :class:`WireError`
with the kind of fault (:mod:`fdo.engine.badmsg`); receivers count such messages by kind and
drop them.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from fdo.agent.core import KIND_X, KIND_Z
from fdo.engine.badmsg import MAX_BUNDLE_BYTES
from fdo.types import Array

__all__ = [
    "WIRE_VERSION",
    "Block",
    "Bundle",
    "WireError",
    "block_fields",
    "decode",
    "encode",
    "packer",
]

WIRE_VERSION = 2

#: One packer per thread: ``msgpack.packb`` builds a new ``Packer`` per call, which costs
#: more than packing one sample's message; a ``Packer`` keeps a buffer, so threads do not
#: share one.
_local = threading.local()


def packer() -> msgpack.Packer:
    """This thread's reusable ``msgpack.Packer`` (``use_bin_type``, as every payload here)."""
    p: msgpack.Packer | None = _local.__dict__.get("packer")
    if p is None:
        p = _local.packer = msgpack.Packer(use_bin_type=True)
    return p


class WireError(ValueError):
    """A message that is not a valid fdo message; ``kind`` says how (:mod:`fdo.engine.badmsg`)."""

    def __init__(self, message: str, kind: str = "schema") -> None:
        super().__init__(message)
        self.kind = kind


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


_F8 = np.dtype("<f8")


def block_fields(b: Bundle) -> list[list[Any]]:
    """The bundle's blocks as msgpack takes them: ``[kind, origin, sample, rows, bytes]``."""
    return [
        [x.kind, x.origin, x.sample, list(x.rows), np.ascontiguousarray(x.values, _F8).tobytes()]
        for x in b.blocks
    ]


def encode(b: Bundle) -> bytes:
    blocks = block_fields(b)
    out: bytes = packer().pack({"v": WIRE_VERSION, "k": b.sample, "q": b.seq, "b": blocks})
    return out


#: The fields of a bundle, exactly (anything else is a schema error).
FIELDS = frozenset({"v", "k", "q", "b"})


def _nonneg(v: object, what: str) -> int:
    if type(v) is not int or v < 0:  # bool is an int subclass, and not an index
        raise WireError(f"{what}: expected a non-negative integer, found {v!r}")
    return v


_INT = {int}


def _rows(rows: object, i: int) -> tuple[int, ...]:
    # The types in one C-level pass (a bool is an int subclass, and equal to 0 or 1).
    if type(rows) is not list or (rows and (set(map(type, rows)) != _INT or min(rows) < 0)):
        raise WireError(f"block {i}: rows: expected a list of row indices, found {rows!r}")
    return tuple(rows)


def _block(x: object, i: int) -> Block:
    if type(x) is not list or len(x) != 5:
        raise WireError(f"block {i}: expected [kind, origin, sample, rows, values]")
    kind, origin, sample, rows, raw = x
    if kind != KIND_Z and kind != KIND_X:
        raise WireError(f"block {i}: kind: expected 'z' or 'x', found {kind!r}")
    t = _rows(rows, i)
    if type(raw) is not bytes or len(raw) % 8:
        raise WireError(f"block {i}: values: expected float64 bytes")
    values = np.frombuffer(raw, _F8)  # read-only view: nobody writes received values
    if kind == KIND_Z and len(t) != values.size:
        raise WireError(f"block {i}: {len(t)} rows but {values.size} values", "shape")
    # NaN and Inf propagate through the sum: a finite sum proves every value finite, and only
    # a sum that overflows needs the elementwise test. (Python's float sum: faster than numpy's
    # on a few values, and it overflows without a warning.)
    vals = values.tolist()
    if not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):
        raise WireError(f"block {i}: values: non-finite", "non_finite")
    if type(origin) is not int or origin < 0:  # bool is an int subclass, and not an index
        _nonneg(origin, f"block {i}: origin")
    if type(sample) is not int or sample < 0:
        _nonneg(sample, f"block {i}: sample")
    return Block(kind, origin, sample, t, values)


def decode(data: bytes) -> Bundle:
    """The bundle in ``data``, decoded strictly.

    Parameters
    ----------
    data
        The payload as it came off the link.

    Returns
    -------
    The bundle; its values are read-only views of ``data``, checked finite.

    Raises
    ------
    WireError
        For anything else, with its kind: ``oversized`` (more than :data:`MAX_BUNDLE_BYTES`,
        refused before msgpack allocates anything), ``malformed``, ``version``, ``schema``,
        ``shape`` (a ``z`` block whose rows and values differ in number), ``non_finite``.
    """
    if len(data) > MAX_BUNDLE_BYTES:
        raise WireError(f"{len(data)} bytes > {MAX_BUNDLE_BYTES}", "oversized")
    try:
        d: Any = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated types
        raise WireError(f"not msgpack: {e}", "malformed") from None
    if not isinstance(d, dict):
        raise WireError(f"expected a map, found {type(d).__name__}", "malformed")
    v = d.get("v")
    if type(v) is not int or v != WIRE_VERSION:
        raise WireError(f"field 'v': expected {WIRE_VERSION}, found {v!r}", "version")
    if d.keys() != FIELDS:
        raise WireError(f"expected the fields {sorted(FIELDS)}, found {sorted(map(str, d))}")
    blocks = d["b"]
    if not isinstance(blocks, list):
        raise WireError("field 'b': expected a list of blocks")
    return Bundle(
        _nonneg(d["k"], "field 'k'"),
        _nonneg(d["q"], "field 'q'"),
        tuple(_block(x, i) for i, x in enumerate(blocks)),
    )
