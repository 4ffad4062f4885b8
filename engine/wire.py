"""The message schema on the wire (msgpack), versioned, with strict decoding.

Link message (agent to agent, one hop of a route)::

    {"v": 1, "t": "z" | "x", "o": origin, "d": dest, "k": sample,
     "r": [row indices], "x": <float64 little-endian bytes>, "dl": accumulated delay (s),
     "q": per-link sequence number}

``x`` carries the values as raw IEEE-754 doubles, so they cross the network bit for bit.
Anything that does not decode into exactly this shape raises :class:`WireError` with the
kind of fault (:mod:`engine.badmsg`); receivers count such messages by kind and drop them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from fdo.agent.core import KIND_X, KIND_Z, Message
from fdo.engine.badmsg import MAX_MESSAGE_BYTES

WIRE_VERSION = 1


class WireError(ValueError):
    """A message that is not a valid fdo message; ``kind`` says how (see :mod:`engine.badmsg`)."""

    def __init__(self, message: str, kind: str = "schema") -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class LinkMessage:
    """A message in flight: the payload plus what the network added (delay so far, sequence)."""

    msg: Message
    delay: float = 0.0
    seq: int = 0


def encode(lm: LinkMessage) -> bytes:
    m = lm.msg
    return msgpack.packb(
        {
            "v": WIRE_VERSION,
            "t": m.kind,
            "o": m.origin,
            "d": m.dest,
            "k": m.sample,
            "r": list(m.rows),
            "x": np.ascontiguousarray(m.values, dtype="<f8").tobytes(),
            "dl": float(lm.delay),
            "q": lm.seq,
        },
        use_bin_type=True,
    )


#: The fields of a link message, exactly (anything else is a schema error).
FIELDS = frozenset({"v", "t", "o", "d", "k", "r", "x", "dl", "q"})


def _int(d: dict[str, Any], key: str) -> int:
    v = d.get(key)
    if type(v) is not int or v < 0:  # bool is an int subclass, and not a sample index
        raise WireError(f"field {key!r}: expected a non-negative integer, found {v!r}")
    return v


def decode(data: bytes) -> LinkMessage:
    """Decode one link message strictly, or raise :class:`WireError` with the kind of fault.

    Parameters
    ----------
    data : the payload as it came off the link.

    Returns
    -------
    The message and what the network added so far (accumulated delay, sequence number).
    The values are a read-only view of ``data``; they are checked finite.
    """
    if len(data) > MAX_MESSAGE_BYTES:  # before msgpack allocates anything for it
        raise WireError(f"{len(data)} bytes > {MAX_MESSAGE_BYTES}", "oversized")
    try:
        d = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated types
        raise WireError(f"not msgpack: {e}", "malformed") from None
    if not isinstance(d, dict):
        raise WireError(f"expected a map, found {type(d).__name__}", "malformed")
    v = d.get("v")
    if type(v) is not int or v != WIRE_VERSION:
        raise WireError(f"field 'v': expected {WIRE_VERSION}, found {v!r}", "version")
    if d.keys() != FIELDS:
        raise WireError(f"expected the fields {sorted(FIELDS)}, found {sorted(map(str, d))}")
    kind = d["t"]
    if kind not in (KIND_Z, KIND_X):
        raise WireError(f"field 't': expected 'z' or 'x', found {kind!r}")
    x = d["x"]
    if not isinstance(x, bytes) or len(x) % 8:
        raise WireError("field 'x': expected float64 bytes")
    rows = d["r"]
    if not isinstance(rows, list) or not all(type(r) is int and r >= 0 for r in rows):
        raise WireError(f"field 'r': expected a list of row indices, found {rows!r}")
    values = np.frombuffer(x, dtype="<f8")  # read-only view: nobody writes received values
    if kind == KIND_Z and len(rows) != values.size:
        raise WireError(f"{len(rows)} rows but {values.size} values", "shape")
    # Elementwise: a sum would also catch NaN and Inf, but overflows on large finite values.
    if not np.isfinite(values).all():
        raise WireError("field 'x': non-finite values", "non_finite")
    dl = d["dl"]
    if not isinstance(dl, float):
        raise WireError(f"field 'dl': expected a delay >= 0, found {dl!r}")
    if not math.isfinite(dl):
        raise WireError(f"field 'dl': expected a finite delay, found {dl!r}", "non_finite")
    if dl < 0:
        raise WireError(f"field 'dl': expected a delay >= 0, found {dl!r}")
    return LinkMessage(
        Message(kind, _int(d, "o"), _int(d, "d"), _int(d, "k"), tuple(rows), values),
        delay=dl,
        seq=_int(d, "q"),
    )
