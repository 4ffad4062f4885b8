"""The in-process engine: every agent's core in one loop, messages through the netem model.

Sample by sample: every agent observes its output and emits its messages; each message
crosses its route's edges through the netem model (delay in sample time, possible loss);
then every agent estimates with the messages due at that sample. The networked swarm makes
the same core calls with the same inputs, so its estimates are bit-identical to these.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agent.core import Message, Method
from agent.wire import LinkMessage, encode
from netem import Netem, due_sample
from swarm.traffic import EdgeCount, NetemLog
from topology.observability import Array
from topology.routes import edges as graph_edges


@dataclass
class RunData:
    """Everything a run produced (the same shape for both engines)."""

    method: str
    t: Array
    x: Array  # (K, n) true states
    xhat: Array  # (N, K, n) estimates, NaN where none
    agent_stats: list[dict[str, Any]]
    edges: dict[tuple[int, int], EdgeCount]
    netem: NetemLog
    wall_seconds: float
    y: list[Array] = field(default_factory=list)  # each agent's outputs (K, m_i)
    extra: dict[str, Any] = field(default_factory=dict)


def route_table(method: Method) -> dict[tuple[int, int], tuple[int, ...]]:
    return {(f.origin, f.dest): f.route for f in method.flows()}


def simulate(
    method: Method,
    X: Array,
    Y: list[Array],
    netem: Netem,
    dt: float,
    adjacency: Any,
    progress: Callable[[int], None] | None = None,
) -> RunData:
    """Run ``method`` on the recorded trajectory ``X`` with outputs ``Y`` (one array per agent)."""
    t0 = time.perf_counter()
    K, n = X.shape
    N = len(Y)
    cores = [method.core(i + 1) for i in range(N)]
    routes = route_table(method)
    edges = {e: EdgeCount() for e in graph_edges(adjacency)}
    log = NetemLog()
    pending: dict[int, list[Message]] = defaultdict(list)
    xhat = np.full((N, K, n), np.nan)
    for k in range(K):
        for i, core in enumerate(cores):
            for m in core.observe(k, Y[i][k]):
                route = routes[(m.origin, m.dest)]
                tr = netem.transit(route, k, dt, m.dest)
                for h in tr.hops:
                    c = edges[(h.src, h.dst)]
                    c.add(m.values.size, len(encode(LinkMessage(m, h.delay, c.messages))), h.lost)
                    log.add(h.src, h.dst, m.origin, m.dest, k, h.delay, h.lost)
                if not tr.lost:
                    pending[due_sample(k, tr.delay, dt)].append(m)
        due = pending.pop(k, [])
        by_dest: dict[int, list[Message]] = defaultdict(list)
        for m in due:
            by_dest[m.dest].append(m)
        for i, core in enumerate(cores):
            inbox = sorted(by_dest.get(i + 1, []), key=Message.sort_key)
            xhat[i, k] = core.estimate(k, inbox)
        if progress is not None and (k % 100 == 0 or k == K - 1):
            progress(k)
    return RunData(
        method=method.name,
        t=np.arange(K, dtype=np.float64) * dt,
        x=X,
        xhat=xhat,
        agent_stats=[{"id": c.id, **c.stats.as_dict()} for c in cores],
        edges=edges,
        netem=log,
        wall_seconds=time.perf_counter() - t0,
        y=Y,
    )
