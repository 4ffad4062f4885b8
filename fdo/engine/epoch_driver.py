"""One agent across epochs: a one-runtime driver per epoch of its membership view.

An agent keeps one :class:`~fdo.engine.runtime.AgentRuntime` per epoch
(:mod:`fdo.engine.membership`) around its one core: the runtime of the epoch
``[k_e, k_{e+1})`` makes, relays and expects the bundles of exactly those samples. Blocks of an
old epoch still in flight when it ends are not used: the new flows start at ``k_e`` and, until
every new member's rows are in, the core keeps predicting from the old members' newest rows
(:meth:`fdo.agent.fixed_time.KernelAgent.retarget`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from fdo.agent.core import CoreStats
from fdo.agent.fixed_time import KernelAgent
from fdo.engine.badmsg import by_kind_of
from fdo.engine.clock import VIRTUAL, Clock
from fdo.engine.driver import AgentDriver
from fdo.engine.membership import Epoch, Schedule
from fdo.engine.record import AgentRecord, Latency
from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.traffic import EdgeCount, NetemRow
from fdo.engine.wire import Bundle
from fdo.netem import Netem
from fdo.types import Array

__all__ = ["EpochDriver", "driver_for", "drivers_for"]


class EpochDriver:
    """One agent across epochs: an :class:`AgentDriver` per epoch around one core.

    It is a :class:`~fdo.engine.driver.Driver`, as :class:`AgentDriver` is, so an engine or
    an agent process drives either the same way.

    Parameters
    ----------
    core : the agent's kernel core (kept across epochs).
    netem, dt, K : as for :class:`AgentRuntime` and :class:`AgentDriver`.
    epochs : the epochs known in advance (virtual time: the whole schedule).
    clock : virtual time or the wall clock.
    dead : samples at which this agent's process stops (it sends nothing from there on).
    births : samples at which its process restarts with fresh kernel filters.
    """

    def __init__(
        self,
        core: KernelAgent,
        netem: Netem,
        dt: float,
        K: int,
        epochs: Sequence[Epoch],
        clock: Clock = VIRTUAL,
        dead: Sequence[int] = (),
        births: Sequence[int] = (),
    ) -> None:
        self.core = core
        self.id = core.id
        self.netem = netem
        self.dt = dt
        self.K = K
        self.clock = clock
        self.epochs: list[tuple[Epoch, AgentDriver]] = []
        self.ignored = 0  # bundles of a sender outside the view of their epoch
        self._switched: list[tuple[int, int]] = []  # earlier lives' re-plans
        #: Wall clock: the membership changes this agent saw (:mod:`fdo.engine.membership`).
        self.views: list[tuple[int, bool, float, int]] = []
        self._cur = 0  # the epoch that steps next
        self._retargeted = 0
        self.t0: float | None = None
        self._gone = sorted(dead)
        self._births = sorted(births)
        self._retired: list[CoreStats] = []  # the cores of earlier lives of the process
        self._life = 0  # the first sample of the process's current life
        for ep in epochs:
            self.add_epoch(ep)

    # --- epochs ---

    def add_epoch(self, ep: Epoch) -> None:
        """Run ``ep``'s plan from ``ep.start`` on (the last epoch ends there)."""
        if self.epochs:
            self.epochs[-1][1].K = ep.start
        rt = AgentRuntime(self.core, ep.flows, self.netem, self.dt)
        if ep.start > 0:
            rt.observed = rt.flushed = ep.start - 1
            rt.k = ep.start
        d = AgentDriver(rt, self.K, self.clock)
        if self.t0 is not None:
            d.start(self.t0)
        self.epochs.append((ep, d))

    def replace_last(self, ep: Epoch) -> None:
        """Run ``ep``'s plan instead of the newest epoch's (whose start it may move)."""
        self.epochs.pop()
        self.epochs[-1][1].K = self.K
        self.add_epoch(ep)

    @property
    def newest_epoch(self) -> Epoch:
        """The epoch that starts last."""
        return self.epochs[-1][0]

    @property
    def newest(self) -> AgentDriver:
        """The driver of the epoch that starts last."""
        return self.epochs[-1][1]

    @property
    def flushed(self) -> int:
        """The newest sample whose bundles the newest epoch's runtime has sent."""
        return self.epochs[-1][1].rt.flushed

    def log_views(self, log: Sequence[tuple[int, bool, float, int]]) -> None:
        """Wall clock: the membership changes seen so far, for the record."""
        self.views = list(log)

    def replace_last_ok(self) -> bool:
        """The newest epoch has not begun yet (its plan may still be replaced)."""
        return self._retargeted < len(self.epochs) - 1 and self.epochs[-1][1].rt.observed < (
            self.epochs[-1][0].start
        )

    def _epoch_of(self, k: int) -> int:
        e = len(self.epochs) - 1
        while e > 0 and self.epochs[e][0].start > k:
            e -= 1
        return e

    def rt_at(self, k: int) -> AgentRuntime:
        """The runtime of the epoch in force at sample ``k``."""
        return self.epochs[self._epoch_of(k)][1].rt

    def parts(self) -> Sequence[AgentDriver]:
        """Each epoch's driver, oldest first."""
        return [d for _, d in self.epochs]

    @property
    def reports_idle(self) -> bool:
        """Virtual time: the launcher kills a parked sender once its receivers count every
        bundle it sent, and no step may come to carry that count."""
        return not self.clock.is_wall

    def alive_at(self, k: int) -> bool:
        """This agent's process runs at sample ``k`` (by its own schedule)."""
        if not self._gone:  # every sample of a wall-clock run without a schedule: no search
            return True
        last_death = max((g for g in self._gone if g <= k), default=-1)
        last_birth = max((b for b in self._births if b <= k), default=-1)
        return last_death < 0 or last_birth > last_death

    def parked_at(self) -> int | None:
        """The sample ``g`` at which this process is to leave, once it has stepped and sent
        every sample before ``g`` (virtual time: only then may the launcher kill it, so that
        what it sent is a function of the schedule alone); ``None`` otherwise."""
        g = next((g for g in self._gone if g > self._life), None) if self._gone else None
        if g is None:
            return None
        for ep, d in self.epochs:
            if ep.start < g == d.K:
                rt = d.rt
                return g if rt.k >= g and rt.flushed >= g - 1 and not d.pending else None
        return None

    def expected_in(self, K: int) -> dict[int, int]:
        """Bundles every in-edge brings over all epochs (as :meth:`AgentRuntime.expected_in`)."""
        out: dict[int, int] = {}
        for _, d in self.epochs:
            end = min(d.K, K)
            if end <= self._life:  # an earlier life's: that process counted them
                continue
            for src, n in d.rt.expected_in(end).items():
                out[src] = out.get(src, 0) + n
        return out

    @property
    def done(self) -> bool:
        if not self._gone:  # asked every tick: the newest epoch ends last
            return self.epochs[-1][1].done and all(d.done for _, d in self.epochs)
        return all(d.done for _, d in self.epochs) or not self.alive_at(self.K - 1)

    @property
    def rt(self) -> AgentRuntime:
        """The runtime of the epoch that steps next."""
        return self.epochs[self._cur][1].rt

    def start(self, t0: float) -> None:
        if self.t0 is None:
            self.t0 = t0
        for _, d in self.epochs:
            d.start(t0)

    # --- inputs ---

    def on_y(self, k: int, y: Array) -> None:
        if len(self.epochs) == 1 and not self._gone and not self._births:
            self.epochs[0][1].on_y(k, y)  # a wall-clock run before any view change
            return
        if not self.alive_at(k):
            return
        e = self._epoch_of(k)
        if k in self._births:
            self._reborn(k, e)
        while self._retargeted < e:  # the core learns each new plan before its first sample
            self._retargeted += 1
            ep = self.epochs[self._retargeted][0]
            self._retarget(ep)
        self.epochs[e][1].on_y(k, y)

    def reborn(self, k: int) -> int:
        """Wall clock: this process's outputs resume at sample ``k`` after a gap (a fresh
        process, or one frozen until its session was dropped): fresh kernel filters from
        ``k``, as a scheduled restart has. Returns the first sample they are exact at."""
        self._reborn(k, self._epoch_of(k))
        return self.core.k_delta

    def _reborn(self, k: int, e: int) -> None:
        """A fresh process at sample ``k``: fresh kernel filters (exact ``k_delta`` later), the
        offline plan until the epoch that has it back in the view re-targets it."""
        old = self.core
        self._life = k
        self._retired.append(old.stats)
        self._switched += old.switched
        self.core = KernelAgent(old.spec, old.plan, self.id)
        self.core.k_delta = k + old.spec.k_delta
        for n, (_, d) in enumerate(self.epochs):
            d.rt.core = self.core
            if n < e:  # epochs it missed: nothing more to step there
                d.rt.k = max(d.rt.k, d.K)
        rt = self.epochs[e][1].rt
        rt.observed = rt.flushed = k - 1
        rt.k = k
        self._cur = max(self._cur, e)
        # A scheduled restart is born in an epoch whose view lacks it (the plan of the view
        # that has it back re-targets it later). A process that learnt of a view change before
        # its first output (wall clock) is born in that view, itself in it: its fresh core
        # must take that plan now, or it keeps the offline plan's members to the end.
        self._retargeted = e - 1 if e > 0 and self.id in self.epochs[e][0].vp.alive else e

    def _retarget(self, ep: Epoch) -> None:
        me = self.id
        bound = {j: b for (i, j), b in ep.bounds.items() if i == me}
        self.core.retarget(
            ep.vp.plan.agent(me),
            ep.vp.plan.flows,
            max(ep.start, self.core.k_delta),
            ep.vp.unseen.get(me),
            bound,
        )

    def on_link(self, src: int, b: Bundle, nbytes: int) -> None:
        e = self._epoch_of(b.sample)
        ep, d = self.epochs[e]
        if src not in ep.vp.alive:  # sent by an agent gone from this epoch's view
            self.ignored += 1
            return
        d.on_link(src, b, nbytes)

    # --- polling ---

    @property
    def pending(self) -> bool:
        """Whether :meth:`sends` has bundles to publish."""
        return any(d.pending for _, d in self.epochs)

    def sends(self) -> list[Forward]:
        if len(self.epochs) == 1:  # asked every tick
            return self.epochs[0][1].sends()
        out: list[Forward] = []
        for _, d in self.epochs:
            out.extend(d.sends())
        return out

    def steps(self, now: float = 0.0) -> list[tuple[int, Array]]:
        if len(self.epochs) == 1:  # asked every tick
            return self.epochs[0][1].steps(now)
        out: list[tuple[int, Array]] = []
        while True:
            d = self.epochs[self._cur][1]
            out.extend(d.steps(now))
            if d.done and self._cur + 1 < len(self.epochs):
                self._cur += 1
                continue
            return out

    def timeout(self, now: float, idle: float = 0.05) -> float:
        return self.epochs[self._cur][1].timeout(now, idle)

    # --- the record ---

    def record(self) -> AgentRecord:
        """The counters of every epoch, summed (the core's once)."""
        st = self.core.stats
        for old in self._retired:
            st = dataclasses.replace(
                st,
                messages=st.messages + old.messages,
                floats=st.floats + old.floats,
                bad_messages=st.bad_messages + old.bad_messages,
                stale_estimates=st.stale_estimates + old.stale_estimates,
            )
        rts = [d.rt for _, d in self.epochs]
        lat = [x for _, d in self.epochs for x in d.latency]
        return AgentRecord(
            id=self.id,
            messages_received=st.messages,
            floats_received=st.floats,
            bad_messages=st.bad_messages + sum(rt.bad for rt in rts),
            stale_estimates=st.stale_estimates,
            late_messages=sum(rt.late for rt in rts),
            relayed=sum(rt.relayed for rt in rts),
            deadline_misses=sum(d.deadline_misses for _, d in self.epochs),
            latency_ms=Latency.of(lat) if self.clock.is_wall else None,
            switched=self._switched + self.core.switched,
            views=list(self.views),
            bad_messages_by_kind=by_kind_of(rts, st.bad_messages),
        )

    def edges(self) -> dict[int, EdgeCount]:
        """Per in-link traffic over all epochs."""
        out: dict[int, EdgeCount] = {}
        for _, d in self.epochs:
            for src, c in d.rt.edges.items():
                t = out.setdefault(src, EdgeCount())
                t.messages += c.messages
                t.floats += c.floats
                t.payload_bytes += c.payload_bytes
                t.lost += c.lost
        return out

    def sent(self) -> dict[int, int]:
        """Bundles sent on each out-link over all epochs."""
        out: dict[int, int] = {}
        for _, d in self.epochs:
            for v, n in d.rt.seq.items():
                out[v] = out.get(v, 0) + n
        return out

    def netem_rows(self) -> list[NetemRow]:
        return [r for _, d in self.epochs for r in d.rt.netem_rows]


def driver_for(sched: Schedule, i: int, K: int, clock: Clock = VIRTUAL) -> EpochDriver:
    """Agent ``i``'s :class:`EpochDriver`, every epoch of the schedule known in advance."""
    return EpochDriver(
        sched.method.core(i),
        sched.netem,
        sched.dt,
        K,
        sched.epochs,
        clock,
        dead=sched.deaths.get(i, ()),
        births=sched.births.get(i, ()),
    )


def drivers_for(sched: Schedule, K: int, clock: Clock = VIRTUAL) -> list[EpochDriver]:
    """One :class:`EpochDriver` per agent."""
    return [driver_for(sched, i, K, clock) for i in range(1, sched.replanner.N + 1)]
