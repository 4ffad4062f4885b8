"""What survives a recorder restart: batches held until journaled, the recorder's journal.

**Held batches (agents, plant).** A node keeps every batch it sent to the recorder (estimates,
true states) until the recorder acknowledges it, and sends them all again whenever the
recorder's liveliness token comes up (a restarted recorder, or one reached again after a router
loss), and (wall clock) any batch unacknowledged for ``RESEND_AFTER`` seconds (then twice as
long, and so on): a batch sent again just as the recorder came back can be lost too. The buffer
is bounded: at most ``bound`` samples are held; beyond it the oldest batch is dropped and its
sample range is remembered as *given up* (a few integers per range), which the node tells the
recorder with every later batch and its final counters. The recorder can then stop waiting for
those samples, and metrics.json names every range it never got.

**The journal (recorder).** The recorder appends every batch and final-counter message it
accepts to ``<out>/recorder.journal`` *before* it acknowledges it, and a recorder started
again on the same run directory replays it. A SIGKILL loses nothing written (the data is in
the kernel's page cache; a power cut could lose the tail, which the recorder would then ask
for again only if the node still holds it). A record cut short by a kill is ignored.

**Histograms (streaming percentiles).** Per-step latencies are counted in fixed bins instead
of kept (memory independent of the run's length): 0.01 ms bins up to 100 ms, 1 ms bins up to
10 s, 0.1 s bins up to 1000 s (a host that cannot keep up); the exact maximum is kept. A
percentile is the midpoint of the bin holding it, so it is within half a bin (0.005 ms below
100 ms) of the sample percentile (nearest rank).
"""

from __future__ import annotations

import bisect
import os
import struct
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from fdo.engine.record import Latency

#: Samples a node holds unacknowledged by default (10 s at 1 kHz, 100 s at 100 Hz).
HOLD_SAMPLES = 10_000
#: A batch unacknowledged this long is sent again unasked (s); the wait then doubles, up to
#: ``RESEND_MAX``.
RESEND_AFTER = 2.0
RESEND_MAX = 16.0
#: Overrides the agents' bound (samples); a test makes it small to see samples given up.
HOLD_ENV = "FDO_HOLD_SAMPLES"

Range = list[int]


def hold_bound() -> int:
    """The agents' bound (samples): ``$FDO_HOLD_SAMPLES`` if set, else :data:`HOLD_SAMPLES`."""
    raw = os.environ.get(HOLD_ENV, "")
    return max(0, int(raw)) if raw.strip().isdigit() else HOLD_SAMPLES


def add_range(ranges: list[Range], a: int, b: int) -> None:
    """Add samples ``[a, b)`` to sorted, disjoint ``ranges`` (merging neighbours), in place."""
    out: list[Range] = []
    for lo, hi in sorted([*ranges, [a, b]]):
        if out and lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    ranges[:] = out


def ranges_of(mask: np.ndarray) -> list[Range]:
    """The ``[a, b)`` runs of True in a boolean vector."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return [
        [int(a), int(b)]
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
    ]


class Held:
    """Batches sent and not yet acknowledged, oldest first; at most ``bound`` samples.

    Parameters
    ----------
    bound : samples held at most; adding a batch beyond it drops the oldest batches (the
        one just added too, if it alone exceeds the bound) into :attr:`given_up`.
    """

    def __init__(self, bound: int) -> None:
        self.bound = bound
        #: k0 -> (samples, payload, when to send it again unasked, the wait after that), in
        #: order (:meth:`overdue`).
        self.batches: dict[int, tuple[int, bytes, float, float]] = {}
        self.samples = 0
        #: Sample ranges dropped unacknowledged: the recorder may never get them.
        self.given_up: list[Range] = []

    def add(self, k0: int, n: int, payload: bytes, now: float | None = None) -> None:
        """Hold batch ``[k0, k0 + n)`` (as sent: ``payload``, at ``now``) until :meth:`ack`."""
        t = time.monotonic() if now is None else now
        self.batches[k0] = (n, payload, t + RESEND_AFTER, RESEND_AFTER)
        self.samples += n
        while self.samples > self.bound and self.batches:
            old = next(iter(self.batches))
            m = self.batches.pop(old)[0]
            self.samples -= m
            add_range(self.given_up, old, old + m)

    def ack(self, k0: int) -> None:
        """The recorder journaled the batch starting at ``k0`` (unknown: nothing happens)."""
        got = self.batches.pop(k0, None)
        if got is not None:
            self.samples -= got[0]

    def overdue(self, now: float | None = None) -> list[bytes]:
        """The batches unacknowledged for their wait, oldest first, to send again now; each
        one's next wait doubles (up to :data:`RESEND_MAX`).

        A batch sent again because the recorder's token came up can still be lost: a
        recorder reached again through a router may not have its subscription back at the
        router yet. Nothing else would send it again, and the recorder would wait for it
        to the end; asking with :meth:`overdue` now and then closes that gap.
        """
        t = time.monotonic() if now is None else now
        out = []
        for k0, (n, payload, when, wait) in self.batches.items():
            if t >= when:
                nxt = min(2.0 * wait, RESEND_MAX)
                self.batches[k0] = (n, payload, t + nxt, nxt)
                out.append(payload)
        return out

    def pending(self) -> list[bytes]:
        """Every held batch, oldest first (to send again)."""
        return [b[1] for b in self.batches.values()]


class Journal:
    """The recorder's append-only log of accepted messages, ``(kind, key, payload)`` records.

    Each record is a 4-byte little-endian length and a msgpack array; the first record
    names the run, so a journal of another run in the same directory is discarded.
    """

    def __init__(self, path: Path, run: str) -> None:
        self.path = path
        self.replayed: list[tuple[str, str, bytes]] = []
        good = 0
        if path.exists():
            recs, good = _read(path.read_bytes())
            if recs and recs[0] == ("run", run, b""):
                self.replayed = recs[1:]
            else:
                good = 0
        self._fh = path.open("r+b" if good else "wb")
        self._fh.truncate(good)  # a record cut short by a kill
        self._fh.seek(good)
        if not good:
            self.append("run", run, b"")

    def append(self, kind: str, key: str, data: bytes) -> None:
        """Write one record through to the kernel (it survives a SIGKILL of this process)."""
        rec: bytes = msgpack.packb([kind, key, data], use_bin_type=True)
        self._fh.write(struct.pack("<I", len(rec)) + rec)
        self._fh.flush()

    def close(self, remove: bool = False) -> None:
        self._fh.close()
        if remove:
            self.path.unlink(missing_ok=True)


def _read(buf: bytes) -> tuple[list[tuple[str, str, bytes]], int]:
    """The whole records of a journal and the byte offset after the last one."""
    out, at = [], 0
    for rec, end in _records(buf):
        out.append(rec)
        at = end
    return out, at


def _records(buf: bytes) -> Iterator[tuple[tuple[str, str, bytes], int]]:
    at = 0
    while at + 4 <= len(buf):
        (n,) = struct.unpack_from("<I", buf, at)
        if at + 4 + n > len(buf):
            return
        try:
            kind, key, data = msgpack.unpackb(buf[at + 4 : at + 4 + n], raw=False)
        except (ValueError, TypeError, msgpack.ExtraData):
            return
        at += 4 + n
        yield (str(kind), str(key), bytes(data)), at


#: Latency bin edges (s): 0.01 ms up to 100 ms, 1 ms up to 10 s, 0.1 s up to 1000 s (values
#: beyond: the last bin).
_EDGES = np.concatenate(
    (
        np.arange(0, 10_001) * 1e-5,
        0.1 + np.arange(1, 9_901) * 1e-3,
        10.0 + np.arange(1, 9_901) * 0.1,
    )
)
_EDGE_LIST = _EDGES.tolist()


class Histogram:
    """Counts of lags (s) in fixed bins (:data:`_EDGES`), the exact maximum kept."""

    def __init__(self) -> None:
        self.counts = np.zeros(len(_EDGES), dtype=np.int64)  # bin b: [edge b-1, edge b)
        self.n = 0
        self.max = -np.inf

    def add(self, lags: list[float]) -> None:
        """Count ``lags`` (seconds); negative ones fall in the first bin."""
        if len(lags) == 1:  # a wall-clock plant adds one per tick: no numpy round trip
            v = float(lags[0])
            self.counts[min(bisect.bisect_right(_EDGE_LIST, v), len(_EDGE_LIST) - 1)] += 1
            self.n += 1
            if v > self.max:
                self.max = v
            return
        if not lags:
            return
        a = np.asarray(lags, dtype=np.float64)
        b = np.minimum(np.searchsorted(_EDGES, a, side="right"), len(_EDGES) - 1)
        np.add.at(self.counts, b, 1)
        self.n += a.size
        self.max = max(self.max, float(a.max()))

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (s): the midpoint of the bin of the nearest-rank sample."""
        if self.n == 0:
            return 0.0
        rank = max(1, int(np.ceil(q / 100.0 * self.n)))
        b = int(np.searchsorted(np.cumsum(self.counts), rank))
        lo = _EDGES[b - 1] if b > 0 else 0.0
        return float(min((lo + _EDGES[b]) / 2.0, self.max))

    def latency(self) -> Latency:
        """As :class:`~fdo.engine.record.Latency` (milliseconds)."""
        if self.n == 0:
            return Latency(0.0, 0.0, 0.0)
        return Latency(self.percentile(50) * 1e3, self.percentile(99) * 1e3, self.max * 1e3)


Puts = list[tuple[Any, bytes]]


class Outage:
    """Wall clock through a router: the plant's outputs held while the router is gone.

    A put with no router to take it is dropped silently, and an agent cannot step a sample
    whose output never came. So every tick's puts are offered here: while the session has
    no router (``connected()`` false, asked for :data:`SUSPECT_WATCH` after a liveliness
    token went, and while holding), they are held. When it is back, each agent's outputs
    leave, oldest first and before the new ones, once that agent can be reached again
    (``ready``; the plant asks for its publisher matched and the agent's liveliness token
    back: the clients reconnect one by one, and a put before that is dropped too), or
    :data:`MATCH_WAIT` after the router's return at the latest. The ticks after the newest
    sample every agent has reported done leave again too (they may have gone into the void
    before the loss showed, and a loaded host can take long to show it); an agent counts the
    copies it already has as duplicates and drops them.

    Parameters
    ----------
    connected : whether the session has a router now.
    bound : ticks held at most (and remembered for sending again); holding one more raises
        :class:`OverflowError` (the run cannot deliver every output, and says so).
    ready : whether a publisher's subscriber can be reached again (default: it is matched).
    on_loss : called once when a loss begins (what ``ready`` compares with comes from then).
    """

    def __init__(
        self,
        connected: Callable[[], bool],
        bound: int,
        ready: Callable[[Any], bool] | None = None,
        on_loss: Callable[[], None] | None = None,
    ) -> None:
        self.connected = connected
        self.ready = ready or _listened
        self.on_loss = on_loss
        self.recent: deque[tuple[int, Puts]] = deque(maxlen=max(1, bound))
        self.held: list[tuple[int, Puts]] = []
        self.bound = bound
        self.suspect = False  # set by a liveliness callback: a token went
        #: ``[lost, back]`` plant times (s) of every router loss this process saw.
        self.log: list[list[float | None]] = []
        self._lost = False
        self._back = 0.0  # time.monotonic() of the router's return
        self._watch = 0.0  # until when a token's loss has the router asked about (monotonic)

    def done(self, k: int) -> None:
        """Every agent has reported sample ``k`` done: no need to send it again."""
        while self.recent and self.recent[0][0] <= k:
            self.recent.popleft()

    def offer(self, k: int, t: float, puts: Puts) -> Puts:
        """What to put now of tick ``k``'s ``puts`` (plant time ``t``)."""
        if self.suspect:  # asked for a while: a token's loss can come before the session
            self.suspect = False  # drops the router from its peers (seen: 1 run in 25)
            self._watch = time.monotonic() + SUSPECT_WATCH
        if not self.held and (self._watch == 0.0 or time.monotonic() >= self._watch):
            self._watch = 0.0
            self.recent.append((k, puts))
            return puts
        if not self.connected():
            if not self._lost:
                self._lost = True
                self.log.append([t, None])
                if self.on_loss is not None:
                    self.on_loss()
                self.held = list(self.recent) + self.held
                self.recent.clear()
            if puts:
                self.held.append((k, puts))
            if len(self.held) > self.bound:
                raise OverflowError(len(self.held))
            return []
        if self._lost:
            self._lost = False
            self.log[-1][1] = t
            self._back = time.monotonic()
            self.recent.extend(self.held)
        if puts:
            self.recent.append((k, puts))
            self.held.append((k, puts))
        late = time.monotonic() > self._back + MATCH_WAIT
        ready: dict[int, bool] = {}
        out: Puts = []
        rest: list[tuple[int, Puts]] = []
        for kk, tick in self.held:
            keep: Puts = []
            for pub, msg in tick:
                r = ready.get(id(pub))
                if r is None:
                    r = ready[id(pub)] = late or self.ready(pub)
                (out if r else keep).append((pub, msg))
            if keep:
                rest.append((kk, keep))
        self.held = rest
        return out


#: Wall clock: after a liveliness token goes, how long the plant asks every tick whether its
#: session still has the router (s).
SUSPECT_WATCH = 0.5
#: Wall clock: after the router's return, how long held outputs wait for their agent's
#: subscriber to be known again before they leave anyway (s).
MATCH_WAIT = 5.0


def _listened(pub: Any) -> bool:
    matched = getattr(pub, "matched", None)
    return True if matched is None else bool(matched())
