"""Key expressions and the node-level message schema (msgpack, versioned).

Key layout (``<run>`` is the run id; ``@v1`` is a verbatim chunk, so a v2 swarm never
matches a v1 subscriber)::

    fdo/@v1/<run>/y/<i>              plant -> agent i: y_i(t_k)
    fdo/@v1/<run>/link/<src>/<dst>   agent src -> agent dst, one hop of a route (agent.wire)
    fdo/@v1/<run>/est/<i>            agent i -> recorder: x_hat_i, in batches (held until acked)
    fdo/@v1/<run>/ack/<role>/<id>    recorder -> agent i / plant: a batch is journaled (k0)
    fdo/@v1/<run>/xhat/<i>           agent i -> any consumer: x_hat_i(t_k), every sample (wall)
    fdo/@v1/<run>/truth              plant -> recorder: x(t_k), in batches
    fdo/@v1/<run>/progress/<i>       agent i -> plant: samples done (flow control)
    fdo/@v1/<run>/stats/<role>/<id>  any node -> recorder: final counters
    fdo/@v1/<run>/status             recorder -> launcher: live summary, and "written"
    fdo/@v1/<run>/ctl                launcher -> all: start (with t0) / stop
    fdo/@v1/<run>/alive/<role>/<id>  liveliness tokens
    fdo/@v1/<run>/view/<i>           agent i -> agents: a membership change it saw (faults)

Every payload is a msgpack map with ``"v": 1``; arrays travel as raw little-endian float64.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from fdo.engine.wire import packer
from fdo.types import Array

VERSION = 1
PREFIX = "fdo/@v1"
#: The TCP port a swarm's router listens on (netns, compose and ``fdo node router``).
ROUTER_PORT = 7447


class Keys:
    """The key expressions of one run."""

    def __init__(self, run: str) -> None:
        if not run or "/" in run or any(c in run for c in "*$#?@"):
            raise ValueError(f"run id: expected a plain name, found {run!r}")
        self.run = run
        self.base = f"{PREFIX}/{run}"

    def y(self, i: int) -> str:
        return f"{self.base}/y/{i}"

    def link(self, src: int | str, dst: int | str) -> str:
        return f"{self.base}/link/{src}/{dst}"

    def est(self, i: int | str) -> str:
        return f"{self.base}/est/{i}"

    def ack(self, role: str, ident: int | str) -> str:
        """Recorder -> ``role ident``: a batch it sent is journaled (net/nodes/held.py)."""
        return f"{self.base}/ack/{role}/{ident}"

    def xhat(self, i: int | str) -> str:
        """Agent ``i``'s estimate, one message per sample (wall clock; docs/network.md)."""
        return f"{self.base}/xhat/{i}"

    @property
    def truth(self) -> str:
        return f"{self.base}/truth"

    def progress(self, i: int | str) -> str:
        return f"{self.base}/progress/{i}"

    def stats(self, role: str, ident: int | str) -> str:
        return f"{self.base}/stats/{role}/{ident}"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def ctl(self) -> str:
        return f"{self.base}/ctl"

    def view(self, i: int | str) -> str:
        return f"{self.base}/view/{i}"

    def alive(self, role: str, ident: int | str) -> str:
        return f"{self.base}/alive/{role}/{ident}"

    @staticmethod
    def tail(key: str, n: int = 1) -> list[str]:
        return key.split("/")[-n:]


class ProtocolError(ValueError):
    """A node-level message that does not decode into the expected shape; ``kind`` says how
    (see :mod:`engine.badmsg`)."""

    def __init__(self, message: str, kind: str = "schema") -> None:
        super().__init__(message)
        self.kind = kind


def pack(kind: str, **fields: Any) -> bytes:
    out: bytes = packer().pack({"v": VERSION, "m": kind, **fields})
    return out


def unpack(data: bytes, kind: str) -> dict[str, Any]:
    try:
        d = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as e:  # msgpack raises several unrelated types
        raise ProtocolError(f"not msgpack: {e}", "malformed") from None
    if not isinstance(d, dict):
        raise ProtocolError(f"expected a map, found {type(d).__name__}", "malformed")
    if type(d.get("v")) is not int or d.get("v") != VERSION:
        raise ProtocolError(f"expected a v{VERSION} message, found v = {d.get('v')!r}", "version")
    if d.get("m") != kind:
        raise ProtocolError(f"expected a {kind!r} message, found {d.get('m')!r}")
    return d


def uint(d: dict[str, Any], key: str) -> int:
    """Field ``key`` of a node message as a non-negative integer (a sample index)."""
    v = d.get(key)
    if type(v) is not int or v < 0:
        raise ProtocolError(f"field {key!r}: expected a non-negative integer, found {v!r}")
    return v


def finite(d: dict[str, Any], key: str) -> float:
    """Field ``key`` of a node message as a finite number (a time)."""
    v = d.get(key)
    if not isinstance(v, int | float) or isinstance(v, bool):
        raise ProtocolError(f"field {key!r}: expected a number, found {v!r}")
    if not math.isfinite(v):
        raise ProtocolError(f"field {key!r}: expected a finite number, found {v!r}", "non_finite")
    return float(v)


#: The wire's float type as a dtype object (a dtype given as a string is parsed per call).
F8 = np.dtype("<f8")


def arr(a: Array) -> bytes:
    return np.ascontiguousarray(a, dtype=F8).tobytes()


def unarr(b: object, shape: tuple[int, ...]) -> Array:
    """Float64 bytes as an array of ``shape`` (a copy: its owner may write to it)."""
    if not isinstance(b, bytes):
        raise ProtocolError("expected float64 bytes")
    if len(b) % 8:
        raise ProtocolError(f"expected float64 bytes, found {len(b)} bytes")
    a = np.frombuffer(b, F8).astype(np.float64)
    try:
        return a.reshape(shape)
    except ValueError:
        raise ProtocolError(f"expected {shape} values, found {a.size}", "shape") from None


def y_message(data: bytes, wall: bool) -> tuple[float | None, int, list[Array]]:
    """A plant output message ``(t0, k, y)``: ``y`` holds the vectors ``y_i`` of samples
    ``k .. k + rows - 1`` (``rows`` 1 unless batched, virtual time), read-only views of
    ``data``; ``t0`` is read only on the wall clock (``None`` otherwise).

    The well-formed message is read in one pass (it comes every sample); anything else takes
    the field-by-field checks, which name what is wrong.

    Raises
    ------
    ProtocolError
        As :func:`unpack`, :func:`finite`, :func:`uint` and :func:`unarr` would.
    """
    try:
        d = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # msgpack raises several unrelated types; named below
        d = None
    if type(d) is dict:
        v, k, rows, raw, t0 = d.get("v"), d.get("k"), d.get("rows", 1), d.get("y"), d.get("t0")
        if (
            type(v) is int
            and v == VERSION
            and d.get("m") == "y"
            and type(k) is int
            and k >= 0
            and type(rows) is int
            and rows >= 1
            and type(raw) is bytes
            and len(raw) % (8 * rows) == 0
            and (not wall or (type(t0) is float and math.isfinite(t0)))
        ):
            y = np.frombuffer(raw, F8)
            return t0 if wall else None, k, [y] if rows == 1 else list(y.reshape(rows, -1))
    return y_message_checked(data, wall)


def y_message_checked(data: bytes, wall: bool) -> tuple[float | None, int, list[Array]]:
    """:func:`y_message` field by field (its values copies): what names a malformed one."""
    d = unpack(data, "y")
    t = finite(d, "t0") if wall else None
    k, rows = uint(d, "k"), d.get("rows", 1)
    if type(rows) is not int or rows < 1:
        raise ProtocolError(f"field 'rows': expected a positive count, found {rows!r}")
    return t, k, list(unarr(d.get("y"), (rows, -1)))
