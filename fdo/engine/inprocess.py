"""The in-process engine: every agent's runtime in one process, over an in-memory bus.

Sample by sample: every agent gets its output and emits its messages; the bus delivers them
hop by hop to the agents' runtimes, which apply netem, relay and count exactly as they do in
an agent process; then every agent steps with the messages due at that sample. It is the
same code an agent process runs (:mod:`fdo.engine.runtime`, :mod:`fdo.engine.driver`), only
the bytes stay in memory, so a virtual-time swarm agrees with it to the last bit. The loop
itself is :meth:`fdo.engine.parallel.Group.run`: one group of every agent, or the agents
split among worker processes with the same result. A run with a fault schedule is the same
loop over epoch drivers (:mod:`fdo.engine.epoch_driver`) in one group; its faults as they
happened are :func:`fdo.engine.fault_record.fault_events`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from fdo.agent.core import Method
from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario
from fdo.engine.fault_record import fault_events
from fdo.engine.membership import Schedule, schedule_for
from fdo.engine.parallel import run_groups
from fdo.engine.record import RunRecord
from fdo.engine.traffic import EdgeCount, NetemLog
from fdo.netem import Netem
from fdo.topology.routes import Adjacency
from fdo.topology.routes import edges as graph_edges
from fdo.types import Array

__all__ = ["run_method", "run_scenario"]

Progress = Callable[[int], None]


def run_method(
    method: Method,
    X: Array,
    Y: list[Array],
    netem: Netem,
    dt: float,
    adjacency: Adjacency,
    progress: Progress | None = None,
    workers: int = 1,
    schedule: Schedule | None = None,
    end: int | None = None,
) -> RunRecord:
    """Run ``method`` on the recorded trajectory ``X`` with outputs ``Y`` (one array per agent).

    Parameters
    ----------
    method
        The estimation method (its flows and one core per agent).
    X, Y
        The true states ``(K, n)`` and each agent's outputs ``(K, m_i)``.
    netem, dt, adjacency
        The network model, the sample period and the graph.
    progress
        Called with the sample index every 100 samples and at the end.
    workers
        Processes to spread the agents over (:mod:`fdo.engine.parallel`); the estimates and
        counts are the same for any number.
    schedule
        A fault schedule's epochs (:mod:`fdo.engine.membership`): an agent that is gone gets
        no outputs and sends nothing. Such a run stays in one process.
    end
        The samples run (the plant's end): every estimate from there on is NaN.
    """
    t_start = time.perf_counter()
    K, n = X.shape
    res = run_groups(method, Y, netem, dt, K, n, workers, progress, schedule, end)
    ids = sorted(res.xhat)
    edges = {e: EdgeCount() for e in graph_edges(adjacency)}
    for i in ids:
        for src, c in res.edges[i].items():
            edges[(src, i)] = c
    return RunRecord(
        method=method.name,
        t=np.arange(K, dtype=np.float64) * dt,
        x=X,
        xhat=np.stack([res.xhat[i] for i in ids]),
        agents=[res.agents[i] for i in ids],
        edges=edges,
        netem=NetemLog.merged([res.netem_rows[i] for i in ids]),
        wall_seconds=time.perf_counter() - t_start,
        y=Y,
    )


def run_scenario(
    sc: Scenario, method: str = "kernel", progress: Progress | None = None, workers: int = 1
) -> RunRecord:
    """Design the plan, record the plant and its outputs, and run ``method`` in process
    (over ``workers`` processes, :mod:`fdo.engine.parallel`; a run with faults in one).

    Raises
    ------
    InputError
        If ``sc`` has a fault schedule that ``method`` cannot re-plan for
        (:func:`fdo.engine.membership.replan_refusal`).
    """
    m = method_for(sc, design(sc), method)
    sched = schedule_for(sc, m) if sc.faults else None
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    if sched is None:
        return run_method(m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency, progress, workers)
    plant_end = [f.k for f in sc.faults if f.target == "plant" and f.action == "kill"]
    end = min(plant_end, default=sc.K)
    run = run_method(m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency, progress, 1, sched, end)
    run.faults = fault_events(sc, sched, run.agents)
    return run
