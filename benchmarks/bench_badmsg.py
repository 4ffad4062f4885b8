"""Cost of checking every link message, and of dropping junk.

``python -m benchmarks.bench_badmsg`` prints, for ``examples/paper.toml`` (constant delays:
the upstream delay check is one comparison) and ``examples/ring-multihop.toml`` (uniform
delays over 2-3 hops: every relay and receiver recomputes the earlier hops' netem):

- the cost of ``decode`` + ``AgentRuntime.on_link`` per hop of real traffic (3 s at 1 kHz);
- the cost of dropping one junk message, per kind: what a flood costs an agent.

Times are the least of 5 passes (the least disturbed by other load on the machine).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import msgpack
import numpy as np

from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.engine.badmsg import kind_of
from fdo.engine.runtime import AgentRuntime
from fdo.engine.wire import WireError, decode, encode

K = 3000


def best_of(f: Callable[[], int], repeat: int = 5) -> tuple[float, int]:
    """The least wall time of ``repeat`` calls of ``f`` (s), and what ``f`` counted."""
    best, n = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = f()
        best = min(best, time.perf_counter() - t0)
    return best, n


def _relay_all(
    runtimes: Callable[[], dict[int, AgentRuntime]], sent: list[tuple[int, int, bytes]]
) -> int:
    """Every sent message over every hop of its route, through fresh runtimes: hops done."""
    rts = runtimes()
    pend, n = sent, 0
    while pend:
        nxt = []
        for dst, src, raw in pend:
            fwd = rts[dst].on_link(src, decode(raw), len(raw))
            nxt += [(f.dst, dst, encode(f.msg)) for f in fwd]
            n += 1
        pend = nxt
    return n


def _drop(rt: AgentRuntime, src: int, data: bytes, times: int = 10_000) -> int:
    """Hand ``data`` to ``rt`` ``times`` times, as the agent node does: messages handled."""
    for _ in range(times):
        try:
            rt.on_link(src, decode(data), len(data))
        except WireError as e:
            rt.bad_messages.add("link", kind_of(e))
    return times


def bench(name: str) -> None:
    sc = load_scenario(f"examples/{name}.toml")
    m = make_method("kernel", sc.spec(), design(sc))
    flows = m.flows()
    Y = sc.sensors().record(sc.plant().trajectory(K))

    def runtimes() -> dict[int, AgentRuntime]:
        return {i: AgentRuntime(m.core(i), flows, sc.netem, sc.dt) for i in range(1, sc.N + 1)}

    sent: list[tuple[int, int, bytes]] = []
    for i, rt in runtimes().items():
        for k in range(K):
            sent += [(f.dst, i, encode(f.msg)) for f in rt.on_y(k, Y[i - 1][k])]
    t, n = best_of(partial(_relay_all, runtimes, sent))
    print(f"{name}: decode + on_link of real traffic: {t / n * 1e6:.2f} us per hop ({n} hops)")
    dst, src, raw = sent[0]
    d = msgpack.unpackb(raw)
    junk = {
        "malformed": raw[:-3],
        "version": msgpack.packb({**d, "v": 2}),
        "non_finite": msgpack.packb({**d, "x": np.full(len(d["r"]), np.nan).tobytes()}),
        "unknown_flow": msgpack.packb({**d, "o": 99}),
        "future": msgpack.packb({**d, "k": 2**40}),
        "duplicate": raw,
    }
    rt = runtimes()[dst]
    rt.on_link(src, decode(raw), len(raw))  # the original, so that the copy is a duplicate
    for kind, data in junk.items():
        t, n = best_of(partial(_drop, rt, src, data))
        print(f"{name}: drop one {kind} message: {t / n * 1e6:.2f} us")
    print(f"{name}: counted {rt.bad_messages.as_dict()}")


def main() -> None:
    for name in ("paper", "ring-multihop"):
        bench(name)


if __name__ == "__main__":
    main()
