"""Membership: who is in which epoch, from a fault schedule or from liveliness.

**Views and epochs.** A membership view is the set of agents taken to be alive. Each view
change starts an *epoch* at an agreed sample ``k_e``; the plan of the view is
:meth:`fdo.topology.replan.Replanner.view`, a pure function of the view, so every agent that
holds the same view runs the same plan. An agent runs one runtime per epoch around its one
core (:class:`fdo.engine.epoch_driver.EpochDriver`): a bundle belongs to the epoch of its
sample, so the delivery logic of :mod:`fdo.engine.runtime` is untouched and every engine
still agrees to the last bit.

**The schedule** (``[[fault]]``, config/faults.py) gives the views in virtual time: agent
``j`` killed (or stopped) at sample ``k_f`` sends its bundles of samples ``< k_f`` and none
after; the survivors' view drops it at ``k_f`` (detection at the scheduled sample). A
restarted (or continued) agent starts fresh kernel filters at ``k_r``; they are exact from
``k_r + k_delta``, and it rejoins the view there: the others return to its plan only then.

**Wall clock** (:class:`Views`): the views come from liveliness, in every run whose method can
re-plan (:func:`failover`), with or without a schedule.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from fdo.agent.core import Method, MethodFlow
from fdo.agent.fixed_time import KernelMethod
from fdo.config.faults import Fault
from fdo.config.scenario import Scenario
from fdo.engine.clock import Clock
from fdo.errors import InputError
from fdo.netem import Netem
from fdo.netem.model import route_ticks
from fdo.topology.replan import Replanner, ViewPlan

__all__ = [
    "EPOCH_GUARD",
    "EPOCH_QUANTUM",
    "Epoch",
    "EpochHost",
    "Schedule",
    "Views",
    "epoch_start",
    "failover",
    "replan_refusal",
    "schedule_for",
]


@dataclass(frozen=True)
class Epoch:
    """Samples ``[start, next epoch's start)`` run the plan of the view ``vp.alive``."""

    start: int
    vp: ViewPlan
    flows: tuple[MethodFlow, ...]
    #: Lag bound (samples) of every (destination, member) whose route exceeds tau_bar.
    bounds: dict[tuple[int, int], int] = field(default_factory=dict)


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
    if sc.system.reconstruction != "fresh":
        return InputError(
            'expected reconstruction = "fresh" with a [[fault]] schedule (a re-plan swaps the '
            f"rows each agent stacks), found {sc.system.reconstruction!r}",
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


def failover(sc: Scenario, method: Method, clock: Clock) -> bool:
    """Whether agents keep a view from liveliness and re-plan around a peer lost outside the
    schedule: in wall clock, when ``method`` can re-plan (:func:`replan_refusal`). Every
    process of a run decides by this one rule (docs/network.md, "Unscheduled deaths")."""
    return clock.is_wall and replan_refusal(sc, method) is None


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
    rp = Replanner(sc.system.A, sc.system.C, sc.system.adjacency, method.plan.objective)
    fs = sc.faults if faults is None else faults
    return Schedule(method, fs, rp, sc.netem, sc.system.tau_bar, sc.system.dt)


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


class EpochHost(Protocol):
    """What :class:`Views` needs of the agent's driver: its epochs, to read and to extend.

    :class:`~fdo.engine.epoch_driver.EpochDriver` is the one implementation; the protocol
    keeps this module below it (the driver holds epochs of this module).
    """

    id: int
    K: int

    @property
    def newest_epoch(self) -> Epoch: ...

    @property
    def flushed(self) -> int: ...

    def replace_last_ok(self) -> bool: ...

    def replace_last(self, ep: Epoch) -> None: ...

    def add_epoch(self, ep: Epoch) -> None: ...

    def log_views(self, log: Sequence[tuple[int, bool, float, int]]) -> None: ...


H = TypeVar("H", bound=EpochHost)


class Views(Generic[H]):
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

    def __init__(self, sched: Schedule, drv: H) -> None:
        self.sched = sched
        self.drv = drv
        self.alive = set(range(1, sched.replanner.N + 1))
        #: ``(agent, up, plant time seen, first sample of the new epoch)`` per change.
        self.log: list[tuple[int, bool, float, int]] = []

    def _start(self, t: float) -> int:
        """The first sample of the epoch of a change seen at plant time ``t``."""
        drv = self.drv
        return epoch_start(
            t, self.sched.dt, drv.flushed, drv.newest_epoch.start, drv.replace_last_ok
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
            last = self.drv.newest_epoch
            if mine is None or t >= mine[2] or last.start != mine[3]:
                return None
            k = self._start(t)
            if k >= last.start or not self.drv.replace_last_ok():
                return None
            ep = self.sched.epoch(k, last.vp.alive)
            self.drv.replace_last(ep)
            self.log[self.log.index(mine)] = (j, up, t, k)
            self.drv.log_views(self.log)
            return ep
        (self.alive.add if up else self.alive.discard)(j)
        k = self._start(t)
        self.log.append((j, up, t, k))
        if k >= self.drv.K:  # the run ends first: the view changes, the plan need not
            self.drv.log_views(self.log)
            return None
        ep = self.sched.epoch(k, frozenset(self.alive))
        if k == self.drv.newest_epoch.start:  # two changes in one quantum: the later wins
            self.drv.replace_last(ep)
        else:
            self.drv.add_epoch(ep)
        self.drv.log_views(self.log)
        return ep
