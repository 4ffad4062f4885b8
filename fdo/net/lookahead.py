"""Conservative lookahead for the virtual clock: many samples' bundles in one wire message.

A bundle sent at sample ``a`` on a link ``u -> v`` whose delay is at least ``d_min`` arrives
at sample ``A = a + ceil(d / dt) >= a + D`` with ``D = ceil(d_min / dt)`` (the netem rule,
:func:`fdo.netem.due_sample`): nothing at ``v`` can use it, nor relay it, before sample
``a + D``. So ``u`` may hold it until it has made its bundles up to ``a + D - 1`` and send them
all in one *frame*. With the paper's constant 0.27 s at 1 kHz, ``D = 270``: one wire message
per 270 samples on every link. A delay-free link (``D = 0``) is lock-step: every bundle leaves
as soon as it is made. The plant's outputs travel the same way, ``Y_BATCH`` samples per
message, but without a delay to lean on (see the argument below for why that is safe).

The frame is a wrapper, not a new bundle format: ``{"v": 2, "f": [<bundle>, ...]}`` where
each ``<bundle>`` is the exact bytes :func:`fdo.engine.wire.encode` made. The receiver hands
each one to its driver with its own length, so the logical per-edge counts (bundles, floats,
payload bytes) are those of ``fdo simulate`` to the byte; only the wire messages get fewer.
The virtual-time estimates do not depend on when bytes arrive at all (every step uses exactly
the blocks due by then), so they stay bit-identical.

**Why this cannot deadlock.** Write ``s`` for the smallest next step over all agents and
``P >= s - 1 - PROGRESS_EVERY`` for what the plant knows of it (agents report progress every
``PROGRESS_EVERY`` samples). The plant sends every output sample up to ``P + WINDOW`` before
it waits: it holds outputs only while it has more to make and ships its partial batch before
every wait for progress. A link sender ships bundle ``a`` at the latest once it has made its
bundles up to ``a + max(D, 1) - 1`` (and everything once it has made sample ``K - 1``). Making
the bundles of sample ``t`` needs the agent's output of ``t`` and the relayed blocks that
leave at ``t``; those came in bundles sent at ``t - D`` or earlier, shipped once their sender
made ``t - 1`` -- for ``D = 0`` at once, as without frames. By induction on ``t``, every agent
makes its bundles of every ``t <= P + WINDOW``. (A lock-step baseline also needs its step
``t - 1`` first, whose blocks were shipped once their senders made ``t - 2``: the induction
still goes down.) The agent that is at step ``s`` needs its output of ``s`` (sent, since
``s <= P + WINDOW`` when ``WINDOW > PROGRESS_EVERY + 1``) and bundles sent at ``s - D`` or
earlier on each in-link, shipped once their senders made ``s - 1 <= P + WINDOW``: it steps.
So some agent can always move, and the run ends. What bounds how long a sender holds: its link's
minimum delay ``D`` (and the plant's window, through which it makes samples). A receiver on a
constant-delay link therefore never waits for a held bundle; on a variable one it may, at most
until the sender makes ``a + D - 1``.

**The wall clock leans on each bundle's own delay.** There a bundle of sample ``a`` is used
at step ``A = a + h`` at the earliest, ``h`` its hop's samples (the netem draw is a function
of edge and sample, so the sender knows it: :meth:`fdo.engine.hops.HopTable.lag`), and that
step runs at wall time ``t0 + A dt``. A sender may hold it until it has made sample
``a + H - 1`` with ``H = min(h - M, h // 2)`` and ``M = ceil(WALL_MARGIN / dt)``: the frame
leaves at about ``t0 + (a + H) dt``, at least half the delay and ``WALL_MARGIN`` before that
bundle is due, so a block becomes late by being held only if the sender lags by that much
(then the run is lost anyway). A frame leaves when its most urgent bundle must; a bundle
with ``H <= 1`` leaves at once, and everything held with it. On the paper example (constant
0.27 s) that turns one message per edge per sample into one per 135 samples, with 135 ms to
spare; on the ring example's uniform 10-50 ms into about one per 3 samples, each bundle
leaving at least 10 ms before it is due, as a 10 ms one does unheld. The per-message cost of
zenoh-python (about 0.1 ms of CPU per side, docs/benchmarks.md) is what the frames save.
(A margin of 5 ms, tried first, made blocks late whenever a loaded host delayed a sender
by more: the late blocks then left estimates undefined until the next frame.)
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import msgpack

from fdo.engine.wire import WIRE_VERSION, WireError, packer
from fdo.netem import Constant, Netem, due_sample
from fdo.netem.profiles import RandomWalk, Sine, Trace, Uniform

__all__ = [
    "WALL_MARGIN",
    "Y_BATCH",
    "Holder",
    "Pacer",
    "decode_frame",
    "encode_frame",
    "lookahead",
    "max_lag",
    "min_delay",
    "wall_cap",
    "wall_margin",
]

#: Virtual clock: output samples per plant message.
Y_BATCH = 100
#: Wall clock: how long before it is due a held bundle must leave, at least (s).
WALL_MARGIN = 0.02


def min_delay(netem: Netem, src: int, dst: int) -> float:
    """The smallest delay the edge ``src -> dst`` can ever give a bundle (s).

    A profile's lower bound: a constant's value, a uniform's or random walk's ``low``, a sine's
    ``mean - amplitude``, a trace's smallest entry; 0 for any other profile (no lookahead).
    """
    p = netem.model(src, dst).profile
    if isinstance(p, Constant):
        return float(p.value)
    if isinstance(p, Uniform | RandomWalk):
        return float(p.low)
    if isinstance(p, Sine):
        return max(0.0, float(p.mean - p.amplitude))
    if isinstance(p, Trace):
        return float(min(p.delays))
    return 0.0


def lookahead(netem: Netem, src: int, dst: int, dt: float) -> int:
    """``D = ceil(d_min / dt)``: samples before anything sent on ``src -> dst`` can be used."""
    d = min_delay(netem, src, dst)
    return due_sample(0, d, dt) if math.isfinite(d) else 0


def max_lag(netem: Netem, src: int, dst: int, dt: float) -> int:
    """``ceil(d_max / dt)``: samples within which anything sent on ``src -> dst`` arrives
    (the profile's bound)."""
    return due_sample(0, netem.model(src, dst).profile.bound, dt)


def wall_margin(dt: float) -> int:
    """``M = ceil(WALL_MARGIN / dt)``: samples a held bundle leaves before it is due, at least."""
    return math.ceil(WALL_MARGIN / dt - 1e-9)


def _hold(h: int, M: int) -> int:
    return max(1, min(h - M, h // 2))


def wall_cap(D: int, dt: float) -> int:
    """Wall clock: the samples a bundle due ``D`` samples after it is sent may be held,
    ``min(D - ceil(WALL_MARGIN / dt), D // 2)`` (at least 1)."""
    return _hold(D, wall_margin(dt))


def encode_frame(bundles: list[bytes]) -> bytes:
    """One wire message holding ``bundles`` (each as :func:`fdo.engine.wire.encode` made it)."""
    out: bytes = packer().pack({"v": WIRE_VERSION, "f": bundles})
    return out


def decode_frame(data: bytes) -> list[bytes] | None:
    """The bundles in a frame, or ``None`` if ``data`` is not a frame (a lone bundle).

    Raises :class:`~fdo.engine.wire.WireError` for a frame that does not hold a list of byte
    strings (the receiver counts it and drops it). A frame is a two-entry map and a bundle a
    four-entry one, so the first byte tells them apart without decoding a lone bundle twice.
    """
    if data[:1] != b"\x82":  # msgpack fixmap of 2 entries
        return None
    try:
        d: Any = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated types
        raise WireError(f"not msgpack: {e}") from None
    if not isinstance(d, dict) or "f" not in d:
        return None
    if d.get("v") != WIRE_VERSION:
        raise WireError(f"field 'v': expected {WIRE_VERSION}, found {d.get('v')!r}")
    f = d["f"]
    if not isinstance(f, list) or not all(isinstance(b, bytes) for b in f):
        raise WireError("field 'f': expected a list of bundles")
    return f


@dataclass
class _Held:
    cap: int  # the samples a bundle of unknown delay is held: max(D, 1) (virtual clock)
    ship: int = -1  # ship once the sender has made this sample (while bundles are held)
    bundles: list[bytes] = field(default_factory=list)


class Holder:
    """Per out-link bundles held back under the lookahead rule.

    Parameters
    ----------
    caps
        Per destination, the samples a bundle may be held when its own delay is not given:
        ``max(D, 1)`` with ``D`` the link's :func:`lookahead` (virtual clock), or
        :func:`wall_cap` of it.
    last
        The run's last sample ``K - 1``: once it is made, everything leaves.
    first_alone
        Send each link's first bundle at once (wall clock): until a member's first rows are
        in, the receiver has no estimate at all, whereas a later block that is late only
        makes an estimate a prediction.
    margin
        Wall clock: :func:`wall_margin`. A bundle added with its hop's samples ``h`` is then
        held ``min(h - margin, h // 2)`` samples at most (at least 1), not its link's cap.
    """

    def __init__(
        self,
        caps: dict[int, int],
        last: int,
        first_alone: bool = False,
        margin: int | None = None,
    ) -> None:
        self.links = {dst: _Held(max(1, c)) for dst, c in caps.items()}
        self.last = last
        self.first_alone = set(caps) if first_alone else set()
        self.margin = margin

    def add(self, dst: int, sample: int, data: bytes, lag: int | None = None) -> None:
        """Hold the encoded bundle of ``sample`` for ``dst``, due ``lag`` samples later
        (``None``: unknown or lost, so the link's cap holds)."""
        h = self.links[dst]
        if dst in self.first_alone:
            self.first_alone.discard(dst)
            at = sample  # at once
        elif lag is None or self.margin is None:
            at = sample + h.cap - 1
        else:
            at = sample + _hold(lag, self.margin) - 1
        if not h.bundles or at < h.ship:
            h.ship = at
        h.bundles.append(data)

    def due(self, made: int) -> list[tuple[int, bytes]]:
        """Frames to send now that the bundles of samples ``<= made`` are made."""
        out = []
        for dst, h in self.links.items():
            if h.bundles and (made >= h.ship or made >= self.last):
                out.append((dst, encode_frame(h.bundles)))
                h.bundles = []
        return out


class Pacer:
    """Wall clock, receiver side: a frame's bundles go to the runtime over the next ticks.

    A frame holds up to ``H`` samples of one link, and handing them to the runtime in the
    callback that receives it is a burst of ``H`` bundle decodes (3-6 ms of CPU on the paper
    example, every 135 samples on every link at once, so every agent stalls together: the
    deadline misses came in bursts at that period). Here the frame's first bundle goes at
    once (the caller hands it over and says its sample ``s``) and the rest wait (all of it
    waits if an earlier frame still does: a link's bundles stay in order); each tick
    takes ``ceil(len / (H // 2))`` of a link's waiting bundles, first in first out, so the
    queue is empty long before the next frame, and also every bundle that may be due at the
    next step. A frame's samples increase, so bundle ``j`` (counted from the first) carries
    sample ``>= s + j`` and is due at step ``>= s + j + D`` (``D``: the link's
    :func:`lookahead`): whatever a step may need is handed over before it runs, on time or
    behind, as it would have been without pacing.

    Parameters
    ----------
    links
        Per source, ``(H, D)``: the samples its frames hold at most (:func:`wall_cap` of
        its :func:`max_lag`) and the in-link's :func:`lookahead`.
    """

    def __init__(self, links: dict[int, tuple[int, int]]) -> None:
        self.per_tick = {src: max(1, H // 2) for src, (H, _) in links.items()}
        self.D = {src: D for src, (_, D) in links.items()}
        #: Per source, ``(earliest step it may be due at, bundle)`` in arrival order.
        self.waiting: dict[int, deque[tuple[int, bytes]]] = {src: deque() for src in links}

    def add(self, src: int, first: int, frame: list[bytes]) -> bool | None:
        """Queue a frame from ``src`` whose first bundle has sample ``first``.

        Returns ``True`` when the caller is to hand the first bundle over now (nothing of
        ``src`` waits; the rest is queued), ``False`` when all of it is queued behind what
        waits (a link's bundles reach the runtime in the order they came), ``None`` when
        ``src`` is no known in-link (the caller hands everything over itself).
        """
        q = self.waiting.get(src)
        if q is None:
            return None
        due = first + self.D[src]
        now = not q
        q.extend((due + j, b) for j, b in enumerate(frame) if j or not now)
        return now

    def take(self, k: int, everything: bool = False) -> Iterator[tuple[int, bytes]]:
        """``(src, bundle)`` to hand over before step ``k`` runs (``everything``: all)."""
        for src, q in self.waiting.items():
            n = len(q) if everything else -(-len(q) // self.per_tick[src])
            while q and (n > 0 or q[0][0] <= k):
                n -= 1
                yield src, q.popleft()[1]

    def __len__(self) -> int:
        return sum(len(q) for q in self.waiting.values())

    def __bool__(self) -> bool:  # asked every tick: no sum
        return any(self.waiting.values())
