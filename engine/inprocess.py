"""The in-process engine: every agent's runtime in one process, over an in-memory bus.

Sample by sample: every agent gets its output and emits its messages; the bus delivers them
hop by hop to the agents' runtimes, which apply netem, relay and count exactly as they do in
an agent process; then every agent steps with the messages due at that sample. It is the
same code an agent process runs (:mod:`fdo.engine.runtime`, :mod:`fdo.engine.driver`), only
the bytes stay in memory, so a virtual-time swarm agrees with it to the last bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from fdo.agent.core import Method
from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario
from fdo.engine.bus import Bus
from fdo.engine.driver import AgentDriver
from fdo.engine.hops import HopTable
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.runtime import AgentRuntime
from fdo.engine.traffic import EdgeCount, NetemLog
from fdo.netem import Netem
from fdo.topology.observability import Array
from fdo.topology.routes import Adjacency
from fdo.topology.routes import edges as graph_edges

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
    """
    t_start = time.perf_counter()
    K, n = X.shape
    N = len(Y)
    flows = method.flows()
    hops = HopTable(netem, dt)  # one table for all: each hop's netem hash is computed once
    drivers = [
        AgentDriver(AgentRuntime(method.core(i), flows, netem, dt, hops), K)
        for i in range(1, N + 1)
    ]
    by_id = {d.rt.id: d for d in drivers}
    bus = Bus()
    est = np.full((N, K, n), np.nan)
    # Each agent's output rows and estimates as rows of its own: a 2-D index per agent and
    # sample costs more than the bookkeeping around it.
    order = list(zip(drivers, [list(Yi) for Yi in Y], list(est), strict=True))
    post, pop = bus.post, bus.pop
    for k in range(K):
        for d, y, _ in order:
            d.on_y(k, y[k])
            if d.pending:
                post(d.rt.id, d.sends())
        while (item := pop()) is not None:
            src, dst, lm, nbytes = item
            d = by_id[dst]
            d.on_link(src, lm, nbytes)
            if d.pending:
                post(dst, d.sends())
        for d, _, xhat in order:
            for kk, x in d.steps():
                xhat[kk] = x
            if d.pending:
                post(d.rt.id, d.sends())
        if progress is not None and (k % 100 == 0 or k == K - 1):
            progress(k)
    stuck = [d.rt.id for d in drivers if not d.done]
    if stuck:  # every message due by k was sent by k: an agent that cannot step is a bug
        raise RuntimeError(f"agents {stuck} could not step every sample")
    edges = {e: EdgeCount() for e in graph_edges(adjacency)}
    for d in drivers:
        for src, c in d.rt.edges.items():
            edges[(src, d.rt.id)] = c
    return RunRecord(
        method=method.name,
        t=np.arange(K, dtype=np.float64) * dt,
        x=X,
        xhat=est,
        agents=[AgentRecord.of(d) for d in drivers],
        edges=edges,
        netem=NetemLog.merged([d.rt.netem_rows for d in drivers]),
        wall_seconds=time.perf_counter() - t_start,
        y=Y,
    )


def run_scenario(
    sc: Scenario, method: str = "kernel", progress: Progress | None = None
) -> RunRecord:
    """Design the plan, record the plant and its outputs, and run ``method`` in process."""
    m = method_for(sc, design(sc), method)
    if sc.faults:  # epochs and re-planning (engine/faults.py)
        from fdo.engine.faults import run_faults

        return run_faults(sc, m, progress)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    return run_method(m, X, Y, sc.netem, sc.dt, sc.adjacency, progress)
