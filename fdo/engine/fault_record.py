"""The faults of a run as they happened: detection, the new view's plan, re-planning.

From the schedule (:class:`~fdo.engine.membership.Schedule`) and what the agents recorded
(their views and re-plans), the same for a run in process and for a swarm. In wall clock a
loss no scheduled fault explains is recorded as ``action = "died"``
(:func:`unscheduled_losses`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from fdo.config.faults import Fault, alive_at
from fdo.config.scenario import Scenario
from fdo.engine.clock import VIRTUAL, Clock
from fdo.engine.membership import Epoch, Schedule
from fdo.engine.record import AgentRecord
from fdo.netem.model import route_ticks

__all__ = [
    "FaultEvent",
    "event_of",
    "fault_events",
    "replanned_at",
    "scheduled_event",
    "unscheduled_losses",
]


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


def scheduled_event(sched: Schedule, f: Fault, k: int) -> FaultEvent:
    """The record of fault ``f`` whose view change starts at sample ``k`` (virtual)."""
    ep = next(e for e in reversed(sched.epochs) if e.start <= k)
    detected = f.k * sched.dt if f.agent is not None else None
    return event_of(sched, ep, f.at, f.action, f.target, detected, k)


def event_of(
    sched: Schedule, ep: Epoch, at: float, action: str, target: str, detected: float | None, k: int
) -> FaultEvent:
    """The record of a fault whose view change starts epoch ``ep`` at sample ``k``."""
    dt = sched.dt
    long_routes = {
        " -> ".join(map(str, fl.route)): route_ticks(sched.netem, fl.route, dt) * dt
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


def fault_events(
    sc: Scenario, sched: Schedule, agents: Sequence[AgentRecord], clock: Clock = VIRTUAL
) -> list[FaultEvent]:
    """The run's faults as they happened, in time order (other processes' included).

    Virtual time: detection at the scheduled sample. Wall clock (``clock``): ``detected_at``
    is the plant time at which the first survivor saw the target's liveliness token go (or
    come back), and the view change starts at the earliest epoch an agent started for it
    (:class:`~fdo.engine.membership.Views`). ``replanned_at`` comes from the agents' records
    in both.
    """
    wall = clock.is_wall
    events = []
    for f, k in sched.events:
        ev = scheduled_event(sched, f, k)
        if wall:
            seen = [
                (t, kk)
                for a in agents
                for j, up, t, kk in a.views
                if j == f.agent and up != f.leaves and t >= f.at - 0.01
            ]
            ev.detected_at = min(t for t, _ in seen) if seen else None
            ev.k_view = min(kk for _, kk in seen) if seen else k
        ev.replanned_at = replanned_at(ev, agents, sc.system.dt)
        events.append(ev)
    events += [
        FaultEvent(f.at, f.action, f.target, f.at if f.target == "plant" else None)
        for f in sc.faults
        if f.agent is None
    ]
    if wall:
        for ev in unscheduled_losses(sc, sched, agents):
            ev.replanned_at = replanned_at(ev, agents, sc.system.dt)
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
        out.append(event_of(sched, sched.epoch(k, alive), t, "died", f"agent {j}", t, k))
    return out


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
