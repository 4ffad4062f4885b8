"""Cost of checking every bundle, and of dropping junk, on the v2 wire.

``python -m benchmarks.bench_badmsg`` prints, for ``examples/paper.toml`` (constant delays,
fixed lags) and ``examples/ring-multihop.toml`` (uniform delays over 2-3 hops):

- ``decode`` per real bundle, and ``AgentRuntime.on_link`` per real bundle with its checks
  (``_valid``) and with the checks switched off: the difference is what the checks cost;
- the cost of dropping one junk bundle, per kind: what a flood costs an agent.

Real traffic is every bundle of a 3 s run at 1 kHz, replayed in the order it was sent into
fresh runtimes. Times are the least of 5 passes (the least disturbed by other load).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from functools import partial

import msgpack
import numpy as np

from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.engine.driver import AgentDriver
from fdo.engine.runtime import AgentRuntime
from fdo.engine.wire import Bundle, WireError, decode, encode

DURATION = 3.0


def best_of(f: Callable[[], int], repeat: int = 5) -> tuple[float, int]:
    """The least wall time of ``repeat`` calls of ``f`` (s), and what ``f`` counted."""
    best, n = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = f()
        best = min(best, time.perf_counter() - t0)
    return best, n


def _traffic(
    runtimes: Callable[[], dict[int, AgentRuntime]], Y: list[np.ndarray], K: int
) -> list[tuple[int, int, bytes]]:
    """Every bundle of a virtual-clock run, ``(src, dst, bytes)`` in the order delivered."""
    drv = {i: AgentDriver(rt, K) for i, rt in runtimes().items()}
    q: deque[tuple[int, int, bytes]] = deque()
    out = []
    fed = dict.fromkeys(drv, 0)
    while not all(d.done for d in drv.values()):
        for i, d in drv.items():
            if fed[i] < K and d.rt.observed < d.rt.k + 50:
                d.on_y(fed[i], Y[i - 1][fed[i]])
                fed[i] += 1
            q.extend((i, f.dst, encode(f.msg)) for f in d.sends())
        while q:
            src, dst, raw = q.popleft()
            out.append((src, dst, raw))
            drv[dst].on_link(src, decode(raw), len(raw))
            q.extend((dst, f.dst, encode(f.msg)) for f in drv[dst].sends())
        for i, d in drv.items():
            d.steps()
            q.extend((i, f.dst, encode(f.msg)) for f in d.sends())
    return out


def _decode_all(sent: list[tuple[int, int, bytes]]) -> int:
    for _, _, raw in sent:
        decode(raw)
    return len(sent)


def _replay(
    runtimes: Callable[[], dict[int, AgentRuntime]],
    sent: list[tuple[int, int, Bundle, int]],
    checks: bool,
) -> int:
    rts = runtimes()
    if not checks:
        for rt in rts.values():
            rt._valid = lambda src, b: None  # type: ignore[method-assign]
    for src, dst, b, n in sent:
        rts[dst].on_link(src, b, n)
    return len(sent)


def _drop(rt: AgentRuntime, src: int, data: bytes, times: int = 5000) -> int:
    """Hand ``data`` to ``rt`` ``times`` times, as the agent node does: bundles handled."""
    for _ in range(times):
        try:
            rt.on_link(src, decode(data), len(data))
        except WireError as e:
            rt.bad_kinds["link." + e.kind] += 1
    return times


def bench(name: str) -> None:
    sc = load_scenario(f"examples/{name}.toml").with_duration(DURATION)
    m = make_method("kernel", sc.system, design(sc))
    flows = m.flows()
    Y = sc.sensors().record(sc.plant().trajectory(sc.K))

    def runtimes() -> dict[int, AgentRuntime]:
        return {
            i: AgentRuntime(m.core(i), flows, sc.netem, sc.system.dt)
            for i in range(1, sc.system.N + 1)
        }

    sent = _traffic(runtimes, Y, sc.K)
    t, n = best_of(partial(_decode_all, sent))
    print(f"{name}: decode: {t / n * 1e6:.2f} us per bundle ({n} bundles)")
    decoded = [(s, d, decode(raw), len(raw)) for s, d, raw in sent]
    on, _ = best_of(partial(_replay, runtimes, decoded, True))
    off, _ = best_of(partial(_replay, runtimes, decoded, False))
    print(
        f"{name}: on_link: {on / n * 1e6:.2f} us per bundle with the checks, "
        f"{off / n * 1e6:.2f} us without (checks {(on - off) / n * 1e6:.2f} us)"
    )
    src, dst, raw = sent[-1]
    rt = runtimes()[dst]
    b = decode(raw)
    rt.on_link(src, b, len(raw))  # the original, so that the copy is a duplicate
    x = b.blocks[0]
    d = msgpack.unpackb(raw)
    junk = {
        "malformed": raw[:-3],
        "oversized": raw + bytes(1 << 20),
        "version": msgpack.packb({**d, "v": 1}),
        "non_finite": encode(replace(b, blocks=(replace(x, values=x.values * np.nan),))),
        "duplicate": raw,
        "future": msgpack.packb({**d, "k": 2**40}),
        "unknown_origin": encode(replace(b, sample=b.sample + 1, blocks=(replace(x, origin=99),))),
        "shape": encode(
            replace(b, sample=b.sample + 1, blocks=(replace(x, rows=(99,) * len(x.rows)),))
        ),
    }
    for kind, data in junk.items():
        t, n = best_of(partial(_drop, rt, src, data))
        print(f"{name}: drop one {kind} bundle: {t / n * 1e6:.2f} us")
    print(f"{name}: counted {dict(sorted(rt.bad_kinds.items()))}")


def main() -> None:
    for name in ("paper", "ring-multihop"):
        bench(name)


if __name__ == "__main__":
    main()
