"""Faults in the one delivery engine: membership views, epochs and online re-planning.

**Views and epochs.** A membership view is the set of agents taken to be alive. Each view
change starts an *epoch* at an agreed sample ``k_e``; the plan of the view is
:meth:`fdo.topology.replan.Replanner.view`, a pure function of the view, so every agent that
holds the same view runs the same plan. An agent keeps one
:class:`~fdo.engine.runtime.AgentRuntime` per epoch around its one core: the runtime of the
epoch ``[k_e, k_{e+1})`` makes, relays and expects the bundles of exactly those samples (a
bundle belongs to the epoch of its sample), so the delivery logic of
:mod:`fdo.engine.runtime` is untouched and every engine still agrees to the last bit.
Blocks of an old epoch still in flight when it ends are not used: the new flows start at
``k_e`` and, until every new member's rows are in, the core keeps predicting from the old
members' newest rows (:meth:`fdo.agent.fixed_time.KernelAgent.retarget`).

**The schedule** (``[[fault]]``, config/faults.py) gives the views in virtual time: agent
``j`` killed (or stopped) at sample ``k_f`` sends its bundles of samples ``< k_f`` and none
after; the survivors' view drops it at ``k_f`` (detection at the scheduled sample). A
restarted (or continued) agent starts fresh kernel filters at ``k_r``; they are exact from
``k_r + k_delta``, and it rejoins the view there: the others return to its plan only then.

**Wall clock** (:class:`Views`): the views come from liveliness, in every run whose method can
re-plan (:func:`failover`), with or without a schedule; a loss no scheduled fault explains
is recorded as ``action = "died"`` (:func:`unscheduled_losses`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdo.agent.core import CoreStats, Method, MethodFlow
from fdo.agent.fixed_time import KernelAgent, KernelMethod
from fdo.config.faults import Fault, alive_at
from fdo.config.scenario import Scenario
from fdo.engine.badmsg import by_kind_of
from fdo.engine.bus import Bus
from fdo.engine.driver import AgentDriver, WallPolicy
from fdo.engine.record import AgentRecord, Latency, RunRecord
from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.traffic import EdgeCount, NetemLog, NetemRow
from fdo.engine.wire import Bundle
from fdo.errors import InputError
from fdo.netem import Netem
from fdo.netem.model import route_ticks
from fdo.topology.replan import Replanner, ViewPlan
from fdo.topology.routes import edges as graph_edges
from fdo.types import Array

Progress = Callable[[int], None]

__all__ = [
    "Epoch",
    "EpochDriver",
    "FaultEvent",
    "Schedule",
    "driver_for",
    "drivers_for",
    "epoch_start",
    "failover",
    "fault_events",
    "replan_refusal",
    "run_faults",
    "schedule_for",
    "unscheduled_losses",
]


@dataclass(frozen=True)
class Epoch:
    """Samples ``[start, next epoch's start)`` run the plan of the view ``vp.alive``."""

    start: int
    vp: ViewPlan
    flows: tuple[MethodFlow, ...]
    #: Lag bound (samples) of every (destination, member) whose route exceeds tau_bar.
    bounds: dict[tuple[int, int], int] = field(default_factory=dict)


@dataclass
class FaultEvent:
    """One scheduled fault as it happened (plant time, s; ``None``: never).

    ``survivors``: the agents that must be exact again for the fault to count as recovered
    (alive after it and able to complete their state in the new view).
    """

    at: float
    action: str
    target: str
    detected_at: float | None
    survivors: tuple[int, ...] = ()
    #: Agents that cannot complete their state in the new view, and what they cannot see.
    partial: dict[int, list[list[float]]] = field(default_factory=dict)
    #: Routes of the new view longer than tau_bar: ``"j -> .. -> i": bound (s)``.
    long_routes: dict[str, float] = field(default_factory=dict)
    #: When every survivor rebuilds with the new plan (its new members' rows are in), s.
    replanned_at: float | None = None
    #: The sample the view change starts at (the new plan's first sample).
    k_view: int = 0
    #: A swarm: when the launcher sent the signal (plant time, s); ``None`` in process.
    signalled_at: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """As metrics.json holds it (lists, string keys)."""
        d = dataclasses.asdict(self)
        d["survivors"] = list(self.survivors)
        d["partial"] = {str(i): u for i, u in self.partial.items()}
        return d


class Schedule:
    """The epochs a fault schedule makes, for every agent of one scenario (virtual time).

    Parameters
    ----------
    method : the kernel method of the offline plan.
    faults : the scenario's schedule (agent faults; the plant's and others' are the
        engines' business).
    replanner : plans each view.
    netem, tau_bar, dt : for each route's delay bound.
    """

    def __init__(
        self,
        method: KernelMethod,
        faults: Sequence[Fault],
        replanner: Replanner,
        netem: Netem,
        tau_bar: float,
        dt: float,
    ) -> None:
        self.method = method
        self.spec = method.spec
        self.replanner = replanner
        self.netem = netem
        self.tau_bar = tau_bar
        self.dt = dt
        N = replanner.N
        alive = set(range(1, N + 1))
        changes: dict[int, set[int]] = {}
        self.deaths: dict[int, list[int]] = {}  # agent -> samples it stops at
        self.births: dict[int, list[int]] = {}  # agent -> samples it restarts at
        self.events: list[tuple[Fault, int]] = []  # (fault, sample its view change starts)
        k_delta = self.spec.k_delta
        for f in faults:
            if f.agent is None:
                continue
            if f.leaves:
                self.deaths.setdefault(f.agent, []).append(f.k)
                self.events.append((f, f.k))
            else:  # restart / cont: fresh filters, back in the view once exact
                self.births.setdefault(f.agent, []).append(f.k)
                self.events.append((f, f.k + k_delta))
        timeline: list[tuple[int, int, bool]] = sorted(
            (k, f.agent, f.leaves) for f, k in self.events if f.agent is not None
        )
        for k, j, leaves in timeline:
            if leaves:
                alive.discard(j)
            else:
                alive.add(j)
            changes[k] = set(alive)
        self.epochs = [self.epoch(0, frozenset(range(1, N + 1)))]
        for k in sorted(changes):
            self.epochs.append(self.epoch(k, frozenset(changes[k])))

    def epoch(self, start: int, alive: frozenset[int]) -> Epoch:
        """The epoch that runs the plan of the view ``alive`` from sample ``start`` on."""
        # The first epoch is the offline plan itself (a run without faults is unchanged).
        vp = ViewPlan(alive, self.method.plan, {}) if start == 0 else self.replanner.view(alive)
        k_delta = self.spec.k_delta
        flows = tuple(
            dataclasses.replace(f, start=max(k_delta, start))
            for f in KernelMethod(self.spec, vp.plan).flows()
        )
        D = self.spec.D
        bounds = {}
        for f in vp.plan.flows:
            ticks = route_ticks(self.netem, f.route, self.dt)
            if ticks > D:
                bounds[(f.dest, f.origin)] = ticks
        return Epoch(start, vp, flows, bounds)

    def event(self, f: Fault, k: int) -> FaultEvent:
        """The record of fault ``f`` whose view change starts at sample ``k`` (virtual)."""
        ep = next(e for e in reversed(self.epochs) if e.start <= k)
        detected = f.k * self.dt if f.agent is not None else None
        return self.record(ep, f.at, f.action, f.target, detected, k)

    def record(
        self, ep: Epoch, at: float, action: str, target: str, detected: float | None, k: int
    ) -> FaultEvent:
        """The record of a fault whose view change starts epoch ``ep`` at sample ``k``."""
        dt = self.dt
        long_routes = {
            " -> ".join(map(str, fl.route)): route_ticks(self.netem, fl.route, dt) * dt
            for fl in ep.vp.plan.flows
            if (fl.dest, fl.origin) in ep.bounds
        }
        return FaultEvent(
            at=at,
            action=action,
            target=target,
            detected_at=detected,
            survivors=tuple(sorted(ep.vp.complete)),
            partial={i: u.tolist() for i, u in sorted(ep.vp.unseen.items())},
            long_routes=long_routes,
            k_view=k,
        )


class EpochDriver:
    """One agent across epochs: an :class:`AgentDriver` per epoch around one core.

    The driver interface (``on_y``, ``on_link``, ``sends``, ``steps``, ``done``, ``start``,
    ``timeout``) is :class:`AgentDriver`'s, so an engine drives either the same way.

    Parameters
    ----------
    core : the agent's kernel core (kept across epochs).
    netem, dt, K : as for :class:`AgentRuntime` and :class:`AgentDriver`.
    epochs : the epochs known in advance (virtual time: the whole schedule).
    wall : the wall-clock policy, or ``None``.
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
        wall: WallPolicy | None = None,
        dead: Sequence[int] = (),
        births: Sequence[int] = (),
    ) -> None:
        self.core = core
        self.id = core.id
        self.netem = netem
        self.dt = dt
        self.K = K
        self.wall = wall
        self.epochs: list[tuple[Epoch, AgentDriver]] = []
        self.ignored = 0  # bundles of a sender outside the view of their epoch
        self._switched: list[tuple[int, int]] = []  # earlier lives' re-plans
        #: Wall clock: the membership changes this agent saw (:class:`Views`).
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
        d = AgentDriver(rt, self.K, self.wall)
        if self.t0 is not None:
            d.start(self.t0)
        self.epochs.append((ep, d))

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
        return self.wall is None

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
            latency_ms=Latency.of(lat) if self.wall is not None else None,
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


def replan_refusal(sc: Scenario, method: Method) -> InputError | None:
    """Why the views of ``sc`` cannot re-plan with ``method`` (``None``: they can).

    Re-planning designs minimal plans of the kernel method with the ``fresh``
    reconstruction; the other methods and a fused plan have no re-plan.
    """
    src = str(sc.path)
    if not isinstance(method, KernelMethod):
        return InputError(
            f"expected --method kernel with a [[fault]] schedule, found {method.name}",
            source=src,
            field="fault",
        )
    if sc.reconstruction != "fresh":
        return InputError(
            'expected reconstruction = "fresh" with a [[fault]] schedule (a re-plan swaps the '
            f"rows each agent stacks), found {sc.reconstruction!r}",
            source=src,
            field="observer.reconstruction",
        )
    if sc.fuse:
        return InputError(
            "expected no [plan] fuse with a [[fault]] schedule (re-planning designs minimal plans)",
            source=src,
            field="plan.fuse",
        )
    return None


def failover(sc: Scenario, method: Method, wall: bool) -> bool:
    """Whether agents keep a view from liveliness and re-plan around a peer lost outside the
    schedule: in wall clock, when ``method`` can re-plan (:func:`replan_refusal`). Every
    process of a run decides by this one rule (docs/network.md, "Unscheduled deaths")."""
    return wall and replan_refusal(sc, method) is None


def schedule_for(sc: Scenario, method: Method, faults: Sequence[Fault] | None = None) -> Schedule:
    """The epochs of ``sc``'s fault schedule (or of ``faults``) for the kernel method.

    Raises
    ------
    InputError
        If the method is not the kernel method, the reconstruction is not ``fresh`` or the
        plan is fused (:func:`replan_refusal`).
    """
    refusal = replan_refusal(sc, method)
    if refusal is not None:
        raise refusal
    assert isinstance(method, KernelMethod)
    rp = Replanner(sc.A, sc.C, sc.adjacency, method.plan.objective)
    fs = sc.faults if faults is None else faults
    return Schedule(method, fs, rp, sc.netem, sc.tau_bar, sc.dt)


#: Wall clock: a view change starts at a multiple of this much plant time (s), so that
#: agents that see a loss within a few milliseconds of each other pick the same sample.
EPOCH_QUANTUM = 0.25
#: Wall clock: and at least this far (s) after the sample being processed at detection.
EPOCH_GUARD = 0.05


def epoch_start(
    t: float, dt: float, flushed: int, last: int, replace_last_ok: Callable[[], bool]
) -> int:
    """The first sample of the epoch of a change seen at plant time ``t``.

    ``flushed``: the newest sample this agent has sent; ``last``: the first sample of its
    newest epoch, which the new one may replace only where ``replace_last_ok()`` says so.
    """
    q = max(1, round(EPOCH_QUANTUM / dt))
    guard = round(EPOCH_GUARD / dt)
    # From t alone, which every agent shares (the first detector's time travels with the
    # news): an agent's own progress only decides whether it can still start there. A rule
    # taking max(t, progress) split the views whenever t fell just before quantum - guard.
    k = -(-(int(t / dt) + guard) // q) * q
    if k <= flushed:  # the news came later than the guard: too late for that quantum
        k = -(-(flushed + 1 + guard) // q) * q
    if k < last or (k == last and not replace_last_ok()):
        k = -(-(last + 1) // q) * q  # an epoch has begun there: the next quantum
    return k


class Views:
    """One agent's membership view in wall time, from liveliness, and the epochs it starts.

    A loss seen at plant time ``t`` starts the epoch of the new view at the first multiple
    of :data:`EPOCH_QUANTUM` at least :data:`EPOCH_GUARD` after ``t``. Every agent applies
    the same rule to its own detection time, so agents that see the loss within the same
    quantum (liveliness goes within milliseconds of a SIGKILL) run the same plan from the
    same sample; an agent that has already sent that sample when the news reaches it (more
    than the guard late) takes the next quantum. Where two straddle a boundary, the bundles
    of the one quantum between their epochs do not fit the receiver's plan and are counted
    as bad and dropped, while both keep predicting from the newest rows they hold.

    Parameters
    ----------
    sched : the schedule of the scenario without faults (epoch 0: the offline plan); its
        :meth:`Schedule.epoch` plans each new view.
    drv : the agent's driver, to which each new epoch is added.
    """

    def __init__(self, sched: Schedule, drv: EpochDriver) -> None:
        self.sched = sched
        self.drv = drv
        self.alive = set(range(1, sched.replanner.N + 1))
        #: ``(agent, up, plant time seen, first sample of the new epoch)`` per change.
        self.log: list[tuple[int, bool, float, int]] = []

    def _start(self, t: float) -> int:
        """The first sample of the epoch of a change seen at plant time ``t``."""
        last_ep, last_drv = self.drv.epochs[-1]
        return epoch_start(
            t, self.sched.dt, last_drv.rt.flushed, last_ep.start, self.drv.replace_last_ok
        )

    def change(self, j: int, up: bool, t: float) -> Epoch | None:
        """Agent ``j``'s token appeared (``up``) or went, first seen at plant time ``t`` (by
        this agent, or by another that says so); the new epoch, or ``None`` if the view
        already holds it.

        Told of an earlier sighting of a change it already made, the agent moves its epoch
        to that sighting's quantum while that epoch has not begun: the first detector's
        time decides, so the views agree wherever the news travels within a quantum.
        """
        if j == self.drv.id:
            return None
        newest = next((e for e in reversed(self.log) if e[0] == j), None)
        if newest is not None and t < newest[2] and up != newest[1]:
            return None  # news of an older change that a newer one has overtaken
        if up == (j in self.alive):
            mine = next((e for e in reversed(self.log) if e[0] == j and e[1] == up), None)
            last = self.drv.epochs[-1][0]
            if mine is None or t >= mine[2] or last.start != mine[3]:
                return None
            k = self._start(t)
            if k >= last.start or not self.drv.replace_last_ok():
                return None
            self.drv.epochs.pop()
            self.drv.epochs[-1][1].K = self.drv.K
            ep = self.sched.epoch(k, last.vp.alive)
            self.drv.add_epoch(ep)
            self.log[self.log.index(mine)] = (j, up, t, k)
            self.drv.views = list(self.log)
            return ep
        (self.alive.add if up else self.alive.discard)(j)
        k = self._start(t)
        if k >= self.drv.K:  # the run ends first: the view changes, the plan need not
            self.log.append((j, up, t, k))
            self.drv.views = list(self.log)
            return None
        if k == self.drv.epochs[-1][0].start:  # two changes in one quantum: the later wins
            self.drv.epochs.pop()
            self.drv.epochs[-1][1].K = self.drv.K
        ep = self.sched.epoch(k, frozenset(self.alive))
        self.drv.add_epoch(ep)
        self.log.append((j, up, t, k))
        self.drv.views = list(self.log)
        return ep


def driver_for(sched: Schedule, i: int, K: int, wall: WallPolicy | None = None) -> EpochDriver:
    """Agent ``i``'s :class:`EpochDriver`, every epoch of the schedule known in advance."""
    return EpochDriver(
        sched.method.core(i),
        sched.netem,
        sched.dt,
        K,
        sched.epochs,
        wall,
        dead=sched.deaths.get(i, ()),
        births=sched.births.get(i, ()),
    )


def drivers_for(sched: Schedule, K: int, wall: WallPolicy | None = None) -> list[EpochDriver]:
    """One :class:`EpochDriver` per agent."""
    return [driver_for(sched, i, K, wall) for i in range(1, sched.replanner.N + 1)]


def fault_events(
    sc: Scenario, sched: Schedule, agents: Sequence[AgentRecord], wall: bool = False
) -> list[FaultEvent]:
    """The run's faults as they happened, in time order (other processes' included).

    Virtual time: detection at the scheduled sample. Wall clock (``wall``): ``detected_at``
    is the plant time at which the first survivor saw the target's liveliness token go (or
    come back), and the view change starts at the earliest epoch an agent started for it
    (:class:`Views`). ``replanned_at`` comes from the agents' records in both.
    """
    events = []
    for f, k in sched.events:
        ev = sched.event(f, k)
        if wall:
            seen = [
                (t, kk)
                for a in agents
                for j, up, t, kk in a.views
                if j == f.agent and up != f.leaves and t >= f.at - 0.01
            ]
            ev.detected_at = min(t for t, _ in seen) if seen else None
            ev.k_view = min(kk for _, kk in seen) if seen else k
        ev.replanned_at = replanned_at(ev, agents, sc.dt)
        events.append(ev)
    events += [
        FaultEvent(f.at, f.action, f.target, f.at if f.target == "plant" else None)
        for f in sc.faults
        if f.agent is None
    ]
    if wall:
        for ev in unscheduled_losses(sc, sched, agents):
            ev.replanned_at = replanned_at(ev, agents, sc.dt)
            events.append(ev)
    events.sort(key=lambda e: e.at)
    return events


def unscheduled_losses(
    sc: Scenario, sched: Schedule, agents: Sequence[AgentRecord]
) -> list[FaultEvent]:
    """Wall clock: the agents lost outside the schedule (``action = "died"``), from the views.

    A loss no scheduled kill or stop explains is an agent whose process died (or was cut
    off) on its own. Its ``at`` and ``detected_at`` are the plant time of the first sighting
    in any agent's view; its view change starts at the earliest epoch an agent started for
    it; the survivors are those that can complete the state in the view without it (and
    without every agent lost before). A loss seen after the run's last sample is none of the
    run's: no plan can change for it, and it is what a swarm behind real time sees of the
    first agents to finish and leave (a process lost before its final report is the
    recorder's to say: net/nodes/recorder.py ``token``).
    """

    def scheduled(j: int, t: float) -> bool:  # the schedule's last word on j by then: gone
        last = [f for f in sc.faults if f.agent == j and f.at - 0.01 <= t]
        return bool(last) and max(last, key=lambda f: f.at).leaves

    seen = [(j, up, t, k) for a in agents for j, up, t, k in a.views if k < sc.K]
    backs = [(j, t) for j, up, t, _ in seen if up]
    # One loss per agent and absence: sightings of the same loss by several agents merge.
    losses: dict[tuple[int, int], list[tuple[float, int]]] = {}
    for j, up, t, k in sorted(seen, key=lambda e: e[2]):
        if up or scheduled(j, t):
            continue
        n = sum(1 for jb, tb in backs if jb == j and tb < t)
        losses.setdefault((j, n), []).append((t, k))
    out = []
    gone: set[int] = set()
    for (j, _), sightings in sorted(losses.items(), key=lambda e: min(e[1])):
        t = min(t for t, _ in sightings)
        k = min(k for _, k in sightings)
        gone.add(j)
        alive = frozenset(
            i
            for i in range(1, sched.replanner.N + 1)
            if i not in gone and alive_at(sc.faults, i, min(k, sc.K - 1))
        )
        out.append(sched.record(sched.epoch(k, alive), t, "died", f"agent {j}", t, k))
    return out


def run_faults(sc: Scenario, method: Method, progress: Progress | None = None) -> RunRecord:
    """``fdo simulate`` of a scenario with a fault schedule (virtual time, in process).

    As :func:`fdo.engine.inprocess.run_method`, over :class:`EpochDriver`: an agent that is
    gone gets no outputs and sends nothing; the plant's end (``kill`` of the plant) ends
    every estimate there.
    """
    t_start = time.perf_counter()
    sched = schedule_for(sc, method)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    K, n = X.shape
    N = len(Y)
    end = min([f.k for f in sc.faults if f.target == "plant" and f.action == "kill"], default=K)
    drivers = drivers_for(sched, K)
    by_id = {d.id: d for d in drivers}
    bus = Bus()
    est = np.full((N, K, n), np.nan)
    post, pop = bus.post, bus.pop
    for k in range(end):
        for d in drivers:
            d.on_y(k, Y[d.id - 1][k])
            post(d.id, d.sends())
        while (item := pop()) is not None:
            src, dst, b, nbytes = item
            r = by_id[dst]
            r.on_link(src, b, nbytes)
            post(dst, r.sends())
        for d in drivers:
            for kk, x in d.steps():
                est[d.id - 1, kk] = x
            post(d.id, d.sends())
        if progress is not None and (k % 100 == 0 or k == end - 1):
            progress(k)
    edges = {e: EdgeCount() for e in graph_edges(sc.adjacency)}
    for d in drivers:
        for src, c in d.edges().items():
            edges[(src, d.id)] = c
    records = [d.record() for d in drivers]
    return RunRecord(
        method=method.name,
        t=np.arange(K, dtype=np.float64) * sc.dt,
        x=X,
        xhat=est,
        agents=records,
        edges=edges,
        netem=NetemLog.merged([d.netem_rows() for d in drivers]),
        wall_seconds=time.perf_counter() - t_start,
        y=Y,
        faults=fault_events(sc, sched, records),
    )


def replanned_at(ev: FaultEvent, agents: Sequence[AgentRecord], dt: float) -> float | None:
    """When the last survivor of ``ev`` first rebuilt with the plan of its view (s)."""
    ks = []
    back = ev.action in ("restart", "cont")
    for a in agents:
        if a.id not in ev.survivors:
            continue
        k = next((k for start, k in a.switched if start >= ev.k_view), None)
        if k is None and back and ev.target == f"agent {a.id}":
            continue  # wall clock: the rejoining process ran the offline plan from its start
        if k is None:
            return None
        ks.append(k)
    return max(ks) * dt if ks else None
