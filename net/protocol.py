"""Key expressions and the node-level message schema (msgpack, versioned).

Key layout (``<run>`` is the run id; ``@v1`` is a verbatim chunk, so a v2 swarm never
matches a v1 subscriber)::

    fdo/@v1/<run>/y/<i>              plant -> agent i: y_i(t_k)
    fdo/@v1/<run>/link/<src>/<dst>   agent src -> agent dst, one hop of a route (agent.wire)
    fdo/@v1/<run>/est/<i>            agent i -> recorder: x_hat_i, in batches
    fdo/@v1/<run>/truth              plant -> recorder: x(t_k), in batches
    fdo/@v1/<run>/progress/<i>       agent i -> plant: samples done (flow control)
    fdo/@v1/<run>/stats/<role>/<id>  any node -> recorder: final counters
    fdo/@v1/<run>/status             recorder -> launcher: live summary, and "written"
    fdo/@v1/<run>/ctl                launcher -> all: start (with t0) / stop
    fdo/@v1/<run>/alive/<role>/<id>  liveliness tokens

Every payload is a msgpack map with ``"v": 1``; arrays travel as raw little-endian float64.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from fdo.topology.observability import Array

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

    def alive(self, role: str, ident: int | str) -> str:
        return f"{self.base}/alive/{role}/{ident}"

    @staticmethod
    def tail(key: str, n: int = 1) -> list[str]:
        return key.split("/")[-n:]


class ProtocolError(ValueError):
    """A node-level message that does not decode into the expected shape."""


def pack(kind: str, **fields: Any) -> bytes:
    out: bytes = msgpack.packb({"v": VERSION, "m": kind, **fields}, use_bin_type=True)
    return out


def unpack(data: bytes, kind: str) -> dict[str, Any]:
    try:
        d = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as e:  # msgpack raises several unrelated types
        raise ProtocolError(f"not msgpack: {e}") from None
    if not isinstance(d, dict) or d.get("v") != VERSION or d.get("m") != kind:
        got = (d.get("v"), d.get("m")) if isinstance(d, dict) else type(d).__name__
        raise ProtocolError(f"expected a v{VERSION} {kind!r} message, found {got}")
    return d


def arr(a: Array) -> bytes:
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def unarr(b: object, shape: tuple[int, ...]) -> Array:
    if not isinstance(b, bytes):
        raise ProtocolError("expected float64 bytes")
    if len(b) % 8:
        raise ProtocolError(f"expected float64 bytes, found {len(b)} bytes")
    a = np.frombuffer(b, dtype="<f8").astype(np.float64)
    try:
        return a.reshape(shape)
    except ValueError:
        raise ProtocolError(f"expected {shape} values, found {a.size}") from None
