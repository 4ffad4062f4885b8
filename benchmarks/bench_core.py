"""Speed of the kernel core: one channel step, one agent step, and a whole in-process run.

``python -m benchmarks.bench_core`` prints

- the cost of one :class:`~agent.kernel.KernelChannel` step (``update`` + ``z_hat``) for
  channels of order 1, 2 and 5 (target for order 5: < 20 us);
- the cost of one ``observe`` + ``estimate`` of every :class:`~agent.fixed_time.KernelAgent`
  of the paper example, replayed alone on the inputs it gets in a full run (and checked to
  give bit for bit the estimates of the full run: an agent's arithmetic must not depend on
  who else runs in the process);
- the wall time of the in-process run of ``examples/paper.toml`` over 10 s at 1 kHz, split
  into set-up (plan, plant, sensors) and the engine loop (target: < 1 s in all).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from fdo.agent.core import Message
from fdo.agent.fixed_time import KernelAgent, KernelMethod
from fdo.agent.kernel import KernelChannel
from fdo.config.design import design
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_method
from fdo.types import Array

EXAMPLE = "examples/paper.toml"
DURATION = 10.0


def best_of(f: Any, repeat: int = 5) -> float:
    """The least wall time of ``repeat`` calls of ``f`` (s): the least disturbed by others."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def channel_step(r: int, steps: int = 20_000, interpolation: str = "cubic") -> float:
    """Microseconds per ``update`` + ``z_hat`` of an order-``r`` channel."""
    a = np.array([-1.0, 0.5, -0.2, 0.1, -0.3, 0.05, 0.02][:r])
    ys = np.sin(1.3 * np.arange(steps + 8) * 1e-3).tolist()

    def run() -> None:
        ch = KernelChannel(a, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0][:r], 2.0, 1e-3, interpolation)
        for y in ys[:4]:
            ch.update(y)
        for y in ys[4 : steps + 4]:
            ch.update(y)
            ch.z_hat()

    return best_of(run) / steps * 1e6


class _Recorder:
    """Wraps a core and records its inputs (the replay then runs the agent alone)."""

    def __init__(self, core: KernelAgent) -> None:
        self.core = core
        self.id = core.id
        self.stats = core.stats
        self.inputs: list[tuple[int, Array, list[Message]]] = []
        self.out: list[Array] = []

    def observe(self, k: int, y: Array) -> list[Message]:
        self.inputs.append((k, y, []))
        return self.core.observe(k, y)

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        self.inputs[-1] = (k, self.inputs[-1][1], list(inbox))
        x = self.core.estimate(k, inbox)
        self.out.append(x)
        return x


class _RecordingMethod:
    def __init__(self, inner: KernelMethod) -> None:
        self.inner = inner
        self.name = inner.name
        self.recorders: list[_Recorder] = []

    def flows(self) -> Any:
        return self.inner.flows()

    def core(self, i: int) -> _Recorder:
        rec = _Recorder(self.inner.core(i))
        self.recorders.append(rec)
        return rec


def scenario(duration: float = DURATION) -> Scenario:
    return load_scenario(EXAMPLE).with_duration(duration)


def agent_steps(sc: Scenario) -> list[tuple[int, float]]:
    """Per agent: microseconds per observe + estimate when it runs alone on recorded inputs."""
    plan = design(sc)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    meth = _RecordingMethod(KernelMethod(sc.system, plan))
    run_method(meth, X, Y, sc.netem, sc.system.dt, sc.system.adjacency)
    out = []
    for rec in meth.recorders:
        inputs = rec.inputs
        alone: list[Array] = []

        def replay(
            rec: _Recorder = rec,
            alone: list[Array] = alone,
            inputs: list[tuple[int, Array, list[Message]]] = inputs,
        ) -> None:
            core = KernelMethod(sc.system, plan).core(rec.id)
            alone.clear()
            for k, y, inbox in inputs:
                core.observe(k, y)
                alone.append(core.estimate(k, inbox))

        t = best_of(replay, 3)
        if not np.array_equal(np.array(alone), np.array(rec.out), equal_nan=True):
            raise AssertionError(f"agent {rec.id}: estimates alone differ from the full run")
        out.append((rec.id, t / len(inputs) * 1e6))
    return out


def whole_run(sc: Scenario) -> dict[str, float]:
    """Wall seconds of the in-process run (set-up split out), best of 3."""
    parts: dict[str, float] = {}

    def run() -> None:
        t0 = time.perf_counter()
        plan = design(sc)
        X = sc.plant().trajectory(sc.K)
        Y = sc.sensors().record(X)
        t1 = time.perf_counter()
        meth = KernelMethod(sc.system, plan)
        run = run_method(meth, X, Y, sc.netem, sc.system.dt, sc.system.adjacency)
        t2 = time.perf_counter()
        if not parts or t2 - t0 < parts["total"]:
            parts.update(setup=t1 - t0, engine=run.wall_seconds, total=t2 - t0)

    for _ in range(3):
        run()
    return parts


def main() -> None:
    print("KernelChannel step (update + z_hat), dt = 1 ms, cubic:")
    for r in (1, 2, 5):
        print(f"  order {r}: {channel_step(r):7.2f} us")
    print(f"  order 5, linear: {channel_step(5, interpolation='linear'):7.2f} us")
    sc = scenario()
    print(f"KernelAgent observe + estimate, {EXAMPLE} over {sc.duration:g} s, replayed alone:")
    plan = design(sc)
    for i, us in agent_steps(sc):
        orders = [len(ch.a) for ch in plan.agent(i).channels]
        print(f"  agent {i} (channel orders {orders}): {us:7.2f} us per sample")
    parts = whole_run(sc)
    print(
        f"in-process run of {EXAMPLE}, {sc.duration:g} s at {1 / sc.system.dt:g} Hz ({sc.K} "
        "samples):"
    )
    print(f"  set-up (plan, plant, sensors): {parts['setup']:.3f} s")
    print(f"  engine (fdo.engine.inprocess.run_method): {parts['engine']:.3f} s")
    print(f"  total: {parts['total']:.3f} s   (target < 1 s)")


if __name__ == "__main__":
    main()
