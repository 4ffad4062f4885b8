"""The in-memory bus of the in-process engine: one FIFO of link messages, no bytes encoded.

Zenoh keeps every link in order (FIFO per publisher); one global FIFO does too. Payload
sizes are counted as the encoder would produce them (:class:`PayloadSizes`), so the
receivers count exactly what a networked run counts, without encoding every message.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from fdo.agent.core import Message
from fdo.engine.runtime import Forward
from fdo.engine.wire import LinkMessage, encode

__all__ = ["Bus", "PayloadSizes"]


class PayloadSizes:
    """``len(encode(LinkMessage(m, delay, seq)))`` without encoding every message.

    For a given stream (kind, origin, dest, rows, number of values) the encoded size depends
    only on how msgpack encodes the two growing integers, the sample and the sequence number
    (fixint, uint8, 16, 32 or 64: a function of their bit lengths): the values are raw bytes
    of a fixed length and the delay is always a float64. So a message is encoded once per
    (stream, bit lengths) and the length remembered.
    """

    def __init__(self) -> None:
        self._size: dict[tuple[object, ...], int] = {}

    def __call__(self, m: Message, delay: float, seq: int) -> int:
        key = (
            m.kind,
            m.origin,
            m.dest,
            m.rows,
            m.values.size,
            m.sample.bit_length(),
            seq.bit_length(),
        )
        size = self._size.get(key)
        if size is None:
            size = self._size[key] = len(encode(LinkMessage(m, delay, seq)))
        return size


class Bus:
    """Link messages in flight between the agents of one process, in the order they were sent."""

    def __init__(self) -> None:
        self._q: deque[tuple[int, int, LinkMessage, int]] = deque()
        self._size = PayloadSizes()

    def post(self, src: int, fwds: Sequence[Forward]) -> None:
        """Put ``src``'s forwards on their links."""
        if not fwds:
            return
        size = self._size
        for f in fwds:
            lm = f.msg
            self._q.append((src, f.dst, lm, size(lm.msg, lm.delay, lm.seq)))

    def pop(self) -> tuple[int, int, LinkMessage, int] | None:
        """The oldest message in flight ``(src, dst, message, encoded size)``, or ``None``."""
        return self._q.popleft() if self._q else None
