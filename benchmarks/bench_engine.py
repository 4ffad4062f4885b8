"""Speed of the in-process engine (``fdo simulate``), phase by phase.

``python -m benchmarks.bench_engine`` prints, with the load average beside them (the machine
is shared: compare medians, and runs taken at the same load):

- the paper example (``examples/paper.toml``) over 10 s at 1 kHz: the engine's wall and CPU
  seconds (``run_method``, what metrics.json calls ``wall_seconds``) and the CPU microseconds
  per agent step (one sample of one agent: its core, its runtime and its share of the bus);
- ``fdo generate 32 --duration 3``: every phase of ``fdo simulate`` in this process (load,
  design, plant and sensors, engine, metrics and files, figures), the target being the
  whole command under 6 s (add the CLI's imports, about 0.6 s, measured from outside).

``--repeat R`` runs each R times and prints the median and the least of each figure.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # what the fdo CLI sets

from fdo.config.design import design, method_for
from fdo.config.generate import generate_scenario
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_method
from fdo.engine.record import RunRecord
from fdo.study.outputs import write_run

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
    run = run_method(m, X, Y, sc.netem, sc.dt, sc.adjacency)
    return run, run.wall_seconds, time.process_time() - c0


def paper(repeat: int) -> None:
    sc = load_scenario(EXAMPLE).with_duration(10.0)
    walls, cpus = [], []
    for _ in range(repeat):
        _, w, c = engine_run(sc)
        walls.append(w)
        cpus.append(c)
    steps = sc.K * sc.N
    print(f"paper example, {sc.duration:g} s at {1 / sc.dt:g} Hz, {sc.N} agents ({_load()}):")
    print(f"  engine wall s: median {statistics.median(walls):.3f}, least {min(walls):.3f}")
    print(f"  engine CPU s:  median {statistics.median(cpus):.3f}, least {min(cpus):.3f}")
    print(f"  CPU per agent step: {statistics.median(cpus) / steps * 1e6:.1f} us (median)")


def generated(repeat: int, N: int = 32, duration: float = 3.0) -> None:
    """Every phase of ``fdo simulate`` of ``fdo generate N --duration D`` in this process."""
    phases: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"generated-{N}.toml"
        path.write_text(generate_scenario(N, seed=0, duration=duration))
        for r in range(repeat):
            c: Clock = time.process_time
            t = [c()]
            sc = load_scenario(path)
            t.append(c())
            m = method_for(sc, design(sc), "kernel")
            t.append(c())
            X = sc.plant().trajectory(sc.K)
            Y = sc.sensors().record(X)
            t.append(c())
            run = run_method(m, X, Y, sc.netem, sc.dt, sc.adjacency)
            t.append(c())
            write_run(Path(tmp) / f"run{r}", sc, run, figures=False)
            t.append(c())
            write_run(Path(tmp) / f"fig{r}", sc, run, figures=True)
            t.append(c() - (t[-1] - t[-2]))  # the figures alone: the metrics again subtracted
            names = ("load", "design", "plant + sensors", "engine", "metrics + files", "figures")
            for name, a, b in zip(names, t, t[1:], strict=False):
                phases.setdefault(name, []).append(b - a)
    steps = sc.K * sc.N
    print(f"fdo generate {N} --duration {duration:g}, fdo simulate's phases, CPU s ({_load()}):")
    for name, v in phases.items():
        print(f"  {name:16s} median {statistics.median(v):7.3f}, least {min(v):7.3f}")
    total = sum(statistics.median(v) for v in phases.values())
    eng = statistics.median(phases["engine"])
    print(f"  {'total':16s} median {total:7.3f}   (target: the whole command < 6 s)")
    print(f"  engine CPU per agent step: {eng / steps * 1e6:.1f} us ({sc.K} samples x {sc.N})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", choices=("paper", "generated"))
    a = ap.parse_args()
    if a.only in (None, "paper"):
        paper(a.repeat)
    if a.only in (None, "generated"):
        generated(a.repeat)


if __name__ == "__main__":
    main()
