"""When an agent steps and when its messages leave: the clock policy both engines use.

An :class:`AgentDriver` owns one :class:`~fdo.engine.runtime.AgentRuntime` and a clock:

- ``virtual``: a step runs as soon as its output and every message due by then are in;
  messages leave at once (delays are accounted in sample time by the receivers);
- ``wall``: sample ``k`` belongs to wall time ``t0 + k dt``. A step runs once its output is in
  and either every due message is in or the grace period after its sample time has passed
  (what comes later is counted late and used at the next step). Relayed messages are held
  until ``t0 + release`` (the netem delay, for real). A step later than ``deadline`` after its
  sample time is a deadline miss; the lag of every step is the plant-to-estimate latency.

The driver never reads a clock itself: callers pass ``now`` (seconds, the same clock as
``t0``), so the wall policy is testable with a fake clock and the in-process engine and the
agent process run the very same code.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.wire import LinkMessage
from fdo.topology.observability import Array

__all__ = ["DEADLINE", "GRACE", "AgentDriver", "WallPolicy"]

#: Wall clock: how long after its sample time a step waits for messages still due (s).
GRACE = 0.001
#: Wall clock: a step processed later than this after its sample time is a deadline miss (s).
DEADLINE = 0.002


@dataclass(frozen=True)
class WallPolicy:
    """The wall clock's two tolerances (seconds after a sample's time)."""

    grace: float = GRACE
    deadline: float = DEADLINE


@dataclass
class _Held:
    """Forwards not yet due (wall clock): a heap of (release wall time, order, forward)."""

    heap: list[tuple[float, int, Forward]] = field(default_factory=list)
    n: int = 0

    def push(self, at: float, f: Forward) -> None:
        self.n += 1
        heapq.heappush(self.heap, (at, self.n, f))

    def pop_due(self, now: float) -> list[Forward]:
        out = []
        while self.heap and self.heap[0][0] <= now:
            out.append(heapq.heappop(self.heap)[2])
        return out

    def next_at(self) -> float | None:
        return self.heap[0][0] if self.heap else None


class AgentDriver:
    """One agent under a clock: feed it inputs, poll it, publish what it returns.

    Parameters
    ----------
    rt
        The agent's runtime.
    K
        Samples in the run (the driver stops stepping after ``K``).
    wall
        The wall-clock policy, or ``None`` for virtual time.
    """

    def __init__(self, rt: AgentRuntime, K: int, wall: WallPolicy | None = None) -> None:
        self.rt = rt
        self.K = K
        self.wall = wall
        self.t0: float | None = None
        self._held = _Held()
        self._out: list[Forward] = []
        self.deadline_misses = 0
        self.latency: list[float] = []

    @property
    def done(self) -> bool:
        return self.rt.k >= self.K

    def start(self, t0: float) -> None:
        """Wall clock: sample ``k`` is due at ``t0 + k dt`` (the first ``t0`` announced wins)."""
        if self.t0 is None:
            self.t0 = t0

    # --- inputs: both queue what they produce until the next poll ---

    def on_y(self, k: int, y: Array) -> None:
        self._send(self.rt.on_y(k, y))

    def on_link(self, src: int, lm: LinkMessage, nbytes: int) -> None:
        self._send(self.rt.on_link(src, lm, nbytes))

    def _send(self, fwds: list[Forward]) -> None:
        if not fwds:
            return
        if self.wall is None:
            self._out.extend(fwds)
            return
        t0 = self.t0 or 0.0  # t0 is known before any output (it comes with the first y)
        for f in fwds:
            self._held.push(t0 + f.release, f)

    # --- polling ---

    def sends(self, now: float = 0.0) -> list[Forward]:
        """Messages to publish now (virtual: everything produced; wall: what is due)."""
        if self.wall is not None:
            self._out.extend(self._held.pop_due(now))
        out = self._out
        if out:
            self._out = []
        return out

    def steps(self, now: float = 0.0) -> list[tuple[int, Array]]:
        """Run every step that may run now; returns ``(k, x_hat_i(t_k))`` for each."""
        rt, out = self.rt, []
        while rt.k < self.K and self._may_step(now):
            k, x = rt.step()
            if rt.lockstep:  # a lock-step core observes the next sample only now
                self._send(rt.observe_ready())
            if self.wall is not None:
                assert self.t0 is not None
                lag = now - (self.t0 + k * rt.dt)
                self.latency.append(lag)
                if lag > self.wall.deadline:
                    self.deadline_misses += 1
            out.append((k, x))
        return out

    def _may_step(self, now: float) -> bool:
        rt = self.rt
        if self.wall is None:
            return rt.ready()
        if rt.observed < rt.k or self.t0 is None:
            return False
        return rt.missing(rt.k) == 0 or now >= self.t0 + rt.k * rt.dt + self.wall.grace

    def timeout(self, now: float, idle: float = 0.05) -> float:
        """Seconds until the driver has something to do without a new input (at most ``idle``)."""
        if self.wall is None or self.t0 is None:
            return idle
        t = now + idle
        nxt = self._held.next_at()
        if nxt is not None:
            t = min(t, nxt)
        rt = self.rt
        if rt.k < self.K and rt.observed >= rt.k:
            t = min(t, self.t0 + rt.k * rt.dt + self.wall.grace)
        return max(0.0, t - now)
