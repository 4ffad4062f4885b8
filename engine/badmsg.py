"""Bad messages, counted by kind: what an agent dropped, and why.

Every message an agent receives either does what the protocol says or is dropped and counted
here, never raised: a malformed or hostile message must not stop an agent. The kinds are
prefixed with the channel the message came on (``link`` from another agent, ``y`` from the
plant, ``ctl`` from the launcher), e.g. ``link.duplicate`` or ``y.shape``:

``oversized``     larger than :data:`MAX_MESSAGE_BYTES`, not even decoded
``malformed``     not msgpack, or not a msgpack map
``version``       a map without ``"v": 1`` (another protocol version, or none)
``schema``        a field missing or of the wrong type
``non_finite``    NaN or Inf among the values, the delay or the plant time
``shape``         well formed, but not the size, rows or kind of the flow it claims to be
``unknown_edge``  on a link this agent has no flow arriving over
``unknown_flow``  a flow ``(origin, dest)`` that is not routed over the link it came on
``delay``         an accumulated delay that the route's netem model did not produce
``stale``         a sample before the flow starts or older than the agent's window
``future``        a sample further ahead than the agent's window (no state is kept for it)
``duplicate``     a sample this agent already received on that flow (or already observed)

Well-formed messages forged with valid content cannot be told apart from real ones (the real
one is then the duplicate): keeping strangers out is the job of Zenoh's TLS and ACLs
(docs/deploy.md), this is the job of making sure nothing they send crashes an agent.
"""

from __future__ import annotations

from collections import Counter

#: Link messages above this size are dropped undecoded (the largest real one holds n floats).
MAX_MESSAGE_BYTES = 1 << 20

KINDS = (
    "oversized",
    "malformed",
    "version",
    "schema",
    "non_finite",
    "shape",
    "unknown_edge",
    "unknown_flow",
    "delay",
    "stale",
    "future",
    "duplicate",
)


class BadMessages:
    """Per-kind counters of dropped messages (``channel.kind`` -> count)."""

    def __init__(self) -> None:
        self._n: Counter[str] = Counter()

    def add(self, channel: str, kind: str) -> None:
        """Count one dropped message of ``kind`` (one of :data:`KINDS`) on ``channel``."""
        if kind not in KINDS:
            raise ValueError(f"bad-message kind: expected one of {KINDS}, found {kind!r}")
        self._n[f"{channel}.{kind}"] += 1

    @property
    def total(self) -> int:
        return sum(self._n.values())

    def get(self, channel: str, kind: str) -> int:
        return self._n[f"{channel}.{kind}"]

    def as_dict(self) -> dict[str, int]:
        """The non-zero counters, sorted by name (what metrics.json shows per agent)."""
        return dict(sorted(self._n.items()))


def kind_of(e: BaseException) -> str:
    """The bad-message kind an exception raised while reading a message stands for.

    Decoders raise errors carrying a ``kind`` (:class:`engine.wire.WireError`,
    :class:`net.protocol.ProtocolError`); any other error raised on a message's content
    (a missing key, a value of the wrong type) is a schema error.
    """
    kind = getattr(e, "kind", None)
    return kind if isinstance(kind, str) and kind in KINDS else "schema"
