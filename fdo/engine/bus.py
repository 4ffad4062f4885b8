"""The in-memory bus of the in-process engine: one FIFO of bundles, no bytes encoded.

Zenoh keeps every link in order (FIFO per publisher); one global FIFO does too. Payload
sizes are counted as the encoder would produce them (:class:`PayloadSizes`), so the
receivers count exactly what a networked run counts, without encoding every message.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from fdo.engine.runtime import Forward
from fdo.engine.wire import Bundle, encode

__all__ = ["Bus", "PayloadSizes"]


class PayloadSizes:
    """``len(encode(bundle))`` without encoding every bundle.

    The encoded size depends on the blocks' shapes (kind, origin, rows, number of values)
    and on how msgpack encodes the growing integers (the samples and the sequence number:
    fixint, uint8, 16, 32 or 64, a function of their bit lengths); the values are raw bytes
    of a fixed length. So a bundle is encoded once per such key and the length remembered.
    """

    def __init__(self) -> None:
        self._size: dict[tuple[object, ...], int] = {}

    def __call__(self, b: Bundle) -> int:
        blocks = b.blocks
        if len(blocks) == 1:  # the usual bundle: one flat key
            x = blocks[0]
            key: tuple[object, ...] = (
                b.sample.bit_length(),
                b.seq.bit_length(),
                x.kind,
                x.origin,
                x.rows,
                x.values.size,
                x.sample.bit_length(),
            )
        else:
            key = (
                b.sample.bit_length(),
                b.seq.bit_length(),
                *[(x.kind, x.origin, x.rows, x.values.size, x.sample.bit_length()) for x in blocks],
            )
        size = self._size.get(key)
        if size is None:
            size = self._size[key] = len(encode(b))
        return size


class Bus:
    """Bundles in flight between the agents of one process, in the order they were sent."""

    def __init__(self) -> None:
        self._q: deque[tuple[int, int, Bundle, int]] = deque()
        self._size = PayloadSizes()

    def post(self, src: int, fwds: Sequence[Forward]) -> None:
        """Put ``src``'s bundles on their links."""
        if not fwds:
            return
        size = self._size
        for f in fwds:
            self._q.append((src, f.dst, f.msg, size(f.msg)))

    def arrived(self, src: int, dst: int, b: Bundle, nbytes: int) -> None:
        """Put a bundle that came from another process (``nbytes``: its encoded length)."""
        self._q.append((src, dst, b, nbytes))

    def __len__(self) -> int:
        return len(self._q)

    def pop(self) -> tuple[int, int, Bundle, int] | None:
        """The oldest bundle in flight ``(src, dst, bundle, encoded size)``, or ``None``."""
        return self._q.popleft() if self._q else None
