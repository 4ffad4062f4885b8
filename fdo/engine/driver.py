"""When an agent steps and when its bundles leave: the clock policy both engines use.

An :class:`AgentDriver` owns one :class:`~fdo.engine.runtime.AgentRuntime` and a clock:

- ``virtual``: an agent sends its bundles of sample ``a`` as soon as its own rows of ``a``
  are made and every block it relays at ``a`` is in; a step runs as soon as its output and
  every block due by then are in. Delays are accounted in sample time by the receivers.
- ``wall``: sample ``k`` belongs to wall time ``t0 + k dt``. An agent sends its bundles of
  sample ``a`` when its output of ``a`` arrives (with whatever relayed blocks are in: a block
  that comes later leaves with the next bundle). A step runs once its output is in and either
  every due block is in or the grace period after its sample time has passed (what comes
  later is counted late and used at the next step). A step later than ``deadline`` after its
  sample time is a deadline miss; the lag of every step is the plant-to-estimate latency.

Event-triggered rows (``[rate] trigger = "event"``): a receiver cannot know which samples
come, so it waits for the in-link's watermark (:mod:`fdo.engine.runtime`): in virtual time
always, on the wall clock until the grace period ends (a block that comes later is used at
the next step). The driver tells the runtime the last sample, at which every such link
carries a bundle, so the last step never waits on a sample nobody sends.

The netem delay needs no holding in either clock: a receiver uses a block from the sample
its delay makes it due, and relays it from then on.

The driver never reads a clock itself: callers pass ``now`` (seconds, the same clock as
``t0``), so the wall policy is testable with a fake clock and the in-process engine and the
agent process run the very same code.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from fdo.engine.badmsg import by_kind
from fdo.engine.clock import VIRTUAL, Clock
from fdo.engine.record import AgentRecord, Latency
from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.traffic import EdgeCount, NetemRow
from fdo.engine.wire import Bundle
from fdo.types import Array

__all__ = ["AgentDriver", "Driver"]


class Driver(Protocol):
    """What an engine or an agent process drives: one agent under a clock.

    :class:`AgentDriver` is one runtime; :class:`fdo.engine.epoch_driver.EpochDriver` is one
    runtime per epoch of a membership view around one core. A caller feeds inputs, polls
    sends and steps, and reads the counts through this interface alone, whichever it holds.
    """

    K: int
    t0: float | None
    clock: Clock

    @property
    def rt(self) -> AgentRuntime:
        """The runtime that steps next."""
        ...

    @property
    def pending(self) -> bool:
        """Whether :meth:`sends` has bundles to publish."""
        ...

    @property
    def done(self) -> bool:
        """Whether every sample this agent steps is stepped."""
        ...

    @property
    def reports_idle(self) -> bool:
        """Whether an idle agent must report the bundles it took in (a virtual-time fault
        schedule: a parked sender's kill waits for its receivers' counts)."""
        ...

    def start(self, t0: float) -> None:
        """Wall clock: sample ``k`` is due at ``t0 + k dt``."""
        ...

    def on_y(self, k: int, y: Array) -> None:
        """This agent's output of sample ``k``."""
        ...

    def on_link(self, src: int, b: Bundle, nbytes: int) -> None:
        """A bundle from in-neighbour ``src`` (``nbytes`` on the wire)."""
        ...

    def sends(self) -> list[Forward]:
        """Bundles to publish now."""
        ...

    def steps(self, now: float = 0.0) -> list[tuple[int, Array]]:
        """Every step that may run now, ``(k, x_hat_i(t_k))`` each."""
        ...

    def timeout(self, now: float, idle: float = 0.05) -> float:
        """Seconds until there is something to do without a new input."""
        ...

    def rt_at(self, k: int) -> AgentRuntime:
        """The runtime in force at sample ``k``."""
        ...

    def parts(self) -> Sequence[AgentDriver]:
        """The one-runtime drivers this driver is made of, oldest first."""
        ...

    def edges(self) -> dict[int, EdgeCount]:
        """Traffic per in-link, counted by this receiver."""
        ...

    def expected_in(self, K: int) -> dict[int, int]:
        """Bundles each in-link brings over samples ``< K``."""
        ...

    def sent(self) -> dict[int, int]:
        """Bundles sent on each out-link."""
        ...

    def netem_rows(self) -> list[NetemRow]:
        """The netem log of every in-link."""
        ...

    def parked_at(self) -> int | None:
        """The sample at which this process is to leave once all before it is sent."""
        ...

    def record(self) -> AgentRecord:
        """What this agent counted."""
        ...


class AgentDriver:
    """One agent under a clock: feed it inputs, poll it, publish what it returns.

    Parameters
    ----------
    rt
        The agent's runtime.
    K
        Samples in the run (the driver stops sending and stepping after ``K``).
    clock
        Virtual time or the wall clock (:mod:`fdo.engine.clock`).
    """

    def __init__(self, rt: AgentRuntime, K: int, clock: Clock = VIRTUAL) -> None:
        self.rt = rt
        self.K = K
        rt.end = K - 1  # links of event-triggered rows carry a last bundle then (watermarks)
        self.clock = clock
        self._wall = clock.policy  # asked at every input and step: one attribute, not two
        self.t0: float | None = None
        self._out: list[Forward] = []
        self.deadline_misses = 0
        self.latency: list[float] = []

    @property
    def pending(self) -> bool:
        """Whether :meth:`sends` has bundles to publish."""
        return bool(self._out)

    @property
    def done(self) -> bool:
        return self.rt.k >= self.K

    def start(self, t0: float) -> None:
        """Wall clock: sample ``k`` is due at ``t0 + k dt`` (the first ``t0`` announced wins)."""
        if self.t0 is None:
            self.t0 = t0

    # --- inputs: both queue what they produce until the next poll ---

    def on_y(self, k: int, y: Array) -> None:
        self.rt.on_y(k, y)
        self._flush()

    def on_link(self, src: int, b: Bundle, nbytes: int) -> None:
        self.rt.on_link(src, b, nbytes)
        if self._wall is None and self.rt.relays:  # a relayed block may complete a bundle
            self._flush()

    def _flush(self) -> None:
        rt, last = self.rt, self.K - 1
        if self._wall is None:
            while rt.flushed < last and rt.can_flush():
                self._out.extend(rt.flush())
        else:
            while rt.flushed < min(rt.observed, last):
                self._out.extend(rt.flush())

    # --- polling ---

    def sends(self) -> list[Forward]:
        """Bundles to publish now."""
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
                rt.observe_ready()
                self._flush()
            if self._wall is not None:
                assert self.t0 is not None
                lag = now - (self.t0 + k * rt.dt)
                self.latency.append(lag)
                if lag > self._wall.deadline:
                    self.deadline_misses += 1
            out.append((k, x))
        return out

    def _may_step(self, now: float) -> bool:
        rt = self.rt
        if self._wall is None:
            return rt.ready()
        if rt.observed < rt.k or self.t0 is None:
            return False
        return rt.missing(rt.k) == 0 or now >= self.t0 + rt.k * rt.dt + self._wall.grace

    def timeout(self, now: float, idle: float = 0.05) -> float:
        """Seconds until the driver has something to do without a new input (at most ``idle``)."""
        if self._wall is None or self.t0 is None:
            return idle
        rt = self.rt
        t = now + idle
        if rt.k < self.K and rt.observed >= rt.k:
            t = min(t, self.t0 + rt.k * rt.dt + self._wall.grace)
        return max(0.0, t - now)

    # --- the counts (one runtime: its own) ---

    @property
    def reports_idle(self) -> bool:
        return False  # no schedule parks a sender

    def rt_at(self, k: int) -> AgentRuntime:
        return self.rt

    def parts(self) -> Sequence[AgentDriver]:
        return (self,)

    def edges(self) -> dict[int, EdgeCount]:
        return self.rt.edges

    def expected_in(self, K: int) -> dict[int, int]:
        return self.rt.expected_in(K)

    def sent(self) -> dict[int, int]:
        return dict(self.rt.seq)

    def netem_rows(self) -> list[NetemRow]:
        return self.rt.netem_rows

    def parked_at(self) -> int | None:
        return None

    def record(self) -> AgentRecord:
        """The counters of this agent (the same in every engine)."""
        rt, st = self.rt, self.rt.core.stats
        return AgentRecord(
            id=rt.id,
            messages_received=st.messages,
            floats_received=st.floats,
            bad_messages=st.bad_messages + rt.bad,
            stale_estimates=st.stale_estimates,
            late_messages=rt.late,
            relayed=rt.relayed,
            deadline_misses=self.deadline_misses,
            latency_ms=Latency.of(self.latency) if self._wall is not None else None,
            bad_messages_by_kind=by_kind(rt),
        )
