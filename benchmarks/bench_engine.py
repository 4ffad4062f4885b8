"""Speed of the in-process engine (``fdo simulate``), phase by phase.

``python -m benchmarks.bench_engine`` prints, with the load average beside them (the machine
is shared: compare medians, and runs taken at the same load):

- the paper example (``examples/paper.toml``) over 10 s at 1 kHz: the engine's wall and CPU
  seconds (``run_method``, what metrics.json calls ``wall_seconds``) and the CPU microseconds
  per agent step (one sample of one agent: its core, its runtime and its share of the bus);
- ``fdo generate 32 --duration 3``: every phase of ``fdo simulate`` in this process (load,
  design, plant and sensors, engine, metrics and files, figures), then the outputs once more
  as ``fdo simulate`` writes them, with the figures drawn by a process of their own
  (:mod:`fdo.study.painter`, started with the run), in wall seconds; the target is the
  whole command under 6 s (add the CLI's imports, about 0.6 s, measured from outside).

- ``--only runtime``: the paper example again with every core replaced by a replay of its
  own messages and estimates, so what is left is the delivery engine alone (runtimes,
  drivers, bus).

``--repeat R`` runs each R times and prints the median and the least of each figure;
``--workers W`` also times the generated run's engine over W processes (``fdo simulate
--workers``), in wall seconds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # what the fdo CLI sets

from fdo.agent.core import EstimatorCore, Message, Method, MethodFlow
from fdo.config.design import design, method_for
from fdo.config.generate import generate_scenario
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_method
from fdo.engine.record import RunRecord
from fdo.study.outputs import write_run
from fdo.study.painter import Painter
from fdo.types import Array

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "paper.toml"

Clock = Callable[[], float]


def _load() -> str:
    return "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def engine_run(sc: Scenario) -> tuple[RunRecord, float, float]:
    """One run of the engine on ``sc``'s recording: the record, wall and CPU seconds."""
    m = method_for(sc, design(sc), "kernel")
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    c0 = time.process_time()
    run = run_method(m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency)
    return run, run.wall_seconds, time.process_time() - c0


def paper(repeat: int) -> None:
    sc = load_scenario(EXAMPLE).with_duration(10.0)
    walls, cpus = [], []
    for _ in range(repeat):
        _, w, c = engine_run(sc)
        walls.append(w)
        cpus.append(c)
    steps = sc.K * sc.system.N
    print(
        f"paper example, {sc.duration:g} s at {1 / sc.system.dt:g} Hz, {sc.system.N} agents "
        f"({_load()}):"
    )
    print(f"  engine wall s: median {statistics.median(walls):.3f}, least {min(walls):.3f}")
    print(f"  engine CPU s:  median {statistics.median(cpus):.3f}, least {min(cpus):.3f}")
    print(f"  CPU per agent step: {statistics.median(cpus) / steps * 1e6:.1f} us (median)")


class _Recorded:
    """A core that remembers what it said (to be replayed by :class:`_Replay`)."""

    def __init__(self, core: EstimatorCore) -> None:
        self.core, self.id, self.stats = core, core.id, core.stats
        self.lockstep = bool(getattr(core, "lockstep", False))
        self.said: dict[int, list[Message]] = {}
        self.est: dict[int, Array] = {}

    def observe(self, k: int, y: Array) -> list[Message]:
        self.said[k] = self.core.observe(k, y)
        return self.said[k]

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        self.est[k] = self.core.estimate(k, inbox)
        return self.est[k]


class _Replay:
    """A core that costs nothing: it says and estimates what a recorded core did."""

    def __init__(self, rec: _Recorded) -> None:
        self.id, self.stats, self.lockstep = rec.id, rec.stats, rec.lockstep
        self.said, self.est = rec.said, rec.est

    def observe(self, k: int, y: Array) -> list[Message]:
        return self.said[k]

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        return self.est[k]


class _Cores:
    """``method`` with its cores made by ``make`` (flows and name unchanged)."""

    def __init__(self, method: Method, make: Callable[[int], EstimatorCore]) -> None:
        self.method, self.make, self.name = method, make, method.name

    def flows(self) -> list[MethodFlow]:
        return self.method.flows()

    def core(self, i: int) -> EstimatorCore:
        return self.make(i)


def runtime_only(repeat: int) -> None:
    """The paper example's engine with replayed cores: the delivery engine's own CPU time."""
    sc = load_scenario(EXAMPLE).with_duration(10.0)
    m = method_for(sc, design(sc), "kernel")
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    recs: dict[int, _Recorded] = {}

    def record(i: int) -> EstimatorCore:
        recs[i] = _Recorded(m.core(i))
        return recs[i]

    c0 = time.process_time()
    run_method(_Cores(m, record), X, Y, sc.netem, sc.system.dt, sc.system.adjacency)
    full = time.process_time() - c0
    cpus = []
    for _ in range(repeat):
        c0 = time.process_time()
        run_method(
            _Cores(m, lambda i: _Replay(recs[i])), X, Y, sc.netem, sc.system.dt, sc.system.adjacency
        )
        cpus.append(time.process_time() - c0)
    print(f"paper example, 10 s at 1 kHz, delivery engine alone ({_load()}):")
    print(f"  with the cores (recording): {full:.3f} s CPU")
    print(f"  cores replayed: median {statistics.median(cpus):.3f}, least {min(cpus):.3f} s CPU")


def generated(repeat: int, N: int = 32, duration: float = 3.0, workers: int = 1) -> None:
    """Every phase of ``fdo simulate`` of ``fdo generate N --duration D`` in this process."""
    phases: dict[str, list[float]] = {}
    painted: list[float] = []  # wall s of the outputs as fdo simulate writes them
    spread: list[float] = []  # wall s of the engine over `workers` processes
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"generated-{N}.toml"
        path.write_text(generate_scenario(N, seed=0, duration=duration))
        for r in range(repeat):
            painter = Painter()  # started with the run, as fdo simulate starts it
            c: Clock = time.process_time
            t = [c()]
            sc = load_scenario(path)
            t.append(c())
            m = method_for(sc, design(sc), "kernel")
            t.append(c())
            X = sc.plant().trajectory(sc.K)
            Y = sc.sensors().record(X)
            t.append(c())
            run = run_method(m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency)
            t.append(c())
            write_run(Path(tmp) / f"run{r}", sc, run, figures=False)
            t.append(c())
            write_run(Path(tmp) / f"fig{r}", sc, run, figures=True)
            t.append(c() - (t[-1] - t[-2]))  # the figures alone: the metrics again subtracted
            names = ("load", "design", "plant + sensors", "engine", "metrics + files", "figures")
            for name, a, b in zip(names, t, t[1:], strict=False):
                phases.setdefault(name, []).append(b - a)
            with painter:
                w0 = time.perf_counter()
                write_run(Path(tmp) / f"painted{r}", sc, run, figures=True, painter=painter)
                painted.append(time.perf_counter() - w0)
            if workers > 1:  # wall seconds: the other groups' CPU is their processes'
                many = run_method(
                    m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency, workers=workers
                )
                spread.append(many.wall_seconds)
    steps = sc.K * sc.system.N
    print(f"fdo generate {N} --duration {duration:g}, fdo simulate's phases, CPU s ({_load()}):")
    for name, v in phases.items():
        print(f"  {name:16s} median {statistics.median(v):7.3f}, least {min(v):7.3f}")
    total = sum(statistics.median(v) for v in phases.values())
    eng = statistics.median(phases["engine"])
    print(f"  {'total':16s} median {total:7.3f}")
    outs = statistics.median(painted)
    ahead = (
        total - statistics.median(phases["metrics + files"]) - statistics.median(phases["figures"])
    )
    print(
        f"  outputs with the figure process (fdo simulate's way): wall median {outs:.3f},"
        f" least {min(painted):.3f}; total that way {ahead + outs:.3f}"
        " (target: the whole command < 6 s)"
    )
    print(
        f"  engine CPU per agent step: {eng / steps * 1e6:.1f} us ({sc.K} samples x {sc.system.N})"
    )
    if spread:
        print(
            f"  engine over {workers} worker processes (--workers): wall median"
            f" {statistics.median(spread):.3f}, least {min(spread):.3f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", choices=("paper", "generated", "runtime"))
    ap.add_argument("--workers", type=int, default=1, help="also time the engine over W processes")
    a = ap.parse_args()
    if a.only in (None, "paper"):
        paper(a.repeat)
    if a.only in (None, "runtime"):
        runtime_only(a.repeat)
    if a.only in (None, "generated"):
        generated(a.repeat, workers=a.workers)


if __name__ == "__main__":
    main()
