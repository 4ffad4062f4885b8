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
from itertools import pairwise
from typing import Any

import numpy as np

from fdo.agent.core import Message, Method
from fdo.engine.traffic import EdgeCount, NetemLog
from fdo.engine.wire import LinkMessage, encode
from fdo.netem import Constant, Hop, Netem, due_sample
from fdo.topology.observability import Array
from fdo.topology.routes import edges as graph_edges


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


class PayloadSizes:
    """``len(encode(LinkMessage(m, delay, seq)))`` without encoding every message.

    For a given stream (kind, origin, dest, rows, number of values) the encoded size depends
    only on how msgpack encodes the two growing integers, the sample and the sequence number
    (fixint, uint8, 16, 32 or 64: a function of their bit lengths): the values are raw bytes
    of a fixed length and the delay is always a float64. So a message is encoded once per
    (stream, bit lengths) and the length remembered.
    """

    def __init__(self) -> None:
        self._size: dict[tuple[object, ...], int] = {}

    def __call__(self, m: Message, delay: float, seq: int) -> int:
        key = (
            m.kind,
            m.origin,
            m.dest,
            m.rows,
            m.values.size,
            m.sample.bit_length(),
            seq.bit_length(),
        )
        size = self._size.get(key)
        if size is None:
            size = self._size[key] = len(encode(LinkMessage(m, delay, seq)))
        return size


def _fixed_transit(netem: Netem, route: tuple[int, ...]) -> bool:
    """True when every edge of ``route`` has a constant delay and no loss: the transit is
    then the same for every sample (delay and loss are pure functions of the message)."""
    for src, dst in pairwise(route):
        em = netem.model(src, dst)
        if not (isinstance(em.profile, Constant) and em.loss == 0.0):
            return False
    return True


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
    size = PayloadSizes()
    # Per flow: the route, and for time-invariant routes the (hops, offset in samples) computed
    # once from the netem model itself (a message sent at 0 fares like one sent at any k).
    fixed: dict[tuple[int, int], tuple[list[tuple[EdgeCount, Hop]], int, bool]] = {}
    for key, route in routes.items():
        if _fixed_transit(netem, route):
            tr = netem.transit(route, 0, dt, key[1])
            hops = [(edges[(h.src, h.dst)], h) for h in tr.hops]
            fixed[key] = (hops, due_sample(0, tr.delay, dt), tr.lost)
    # pending[due sample][dest] -> messages, in the order they were sent.
    pending: dict[int, dict[int, list[Message]]] = defaultdict(lambda: defaultdict(list))
    est: list[list[Array]] = [[] for _ in range(N)]
    ids = [(i, i + 1, core) for i, core in enumerate(cores)]
    nothing: list[Message] = []
    sort_key = Message.sort_key
    for k in range(K):
        for i, _, core in ids:
            for m in core.observe(k, Y[i][k]):
                fx = fixed.get((m.origin, m.dest))
                if fx is not None:
                    hops, offset, lost = fx
                    for c, h in hops:
                        c.add(m.values.size, size(m, h.delay, c.messages), h.lost)
                        log.add(h.src, h.dst, m.origin, m.dest, k, h.delay, h.lost)
                    if not lost:
                        pending[k + offset][m.dest].append(m)
                    continue
                tr = netem.transit(routes[(m.origin, m.dest)], k, dt, m.dest)
                for h in tr.hops:
                    c = edges[(h.src, h.dst)]
                    c.add(m.values.size, size(m, h.delay, c.messages), h.lost)
                    log.add(h.src, h.dst, m.origin, m.dest, k, h.delay, h.lost)
                if not tr.lost:
                    pending[due_sample(k, tr.delay, dt)][m.dest].append(m)
        due = pending.pop(k, None)
        for i, dest, core in ids:
            box = due.get(dest, nothing) if due is not None else nothing
            inbox = sorted(box, key=sort_key) if len(box) > 1 else box
            est[i].append(core.estimate(k, inbox))
        if progress is not None and (k % 100 == 0 or k == K - 1):
            progress(k)
    xhat = np.empty((N, K, n))
    for i, rows in enumerate(est):
        xhat[i] = rows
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
