"""The baselines' tuning sweep on the noisy delayed paper example.

``python -m benchmarks.bench_baselines [--quick]`` runs each baseline for 20 s on
``examples/paper-noisy.toml`` (constant 0.27 s delay, the paper's noise, seed 0) over a small
grid of its ``[baselines.*]`` options and prints, per setting, every agent's RMS over the last
half (10-20 s), the worst agent's, and the kernel method's worst beside it (shipped and tuned
parameters), so that the advantage is stated against each baseline's best setting, not its
default. The default setting is marked.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any

import numpy as np

from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_scenario

NOISY = "examples/paper-noisy.toml"
TUNED = "examples/paper-noisy-tuned.toml"
#: (method, option sets); the first of each is the default.
SWEEP: dict[str, list[dict[str, Any]]] = {
    "luenberger": [
        {},
        {"poles": [-1.0, -3.0]},
        {"poles": [-4.0, -12.0]},
        {"gamma": 1.0},
        {"gamma": 0.2},
        {"gamma": 20.0},
        {"k": 2.0},
        {"gamma": 1.0, "poles": [-1.0, -3.0]},
        {"gamma": 0.2, "poles": [-1.0, -3.0]},
    ],
    "finite-time": [
        {},
        {"poles": [-1.0, -3.0]},
        {"poles": [-4.0, -12.0]},
        {"alpha": 0.9},
        {"gamma": 1.0},
        {"gamma": 0.2},
        {"gamma": 20.0},
        {"gamma": 1.0, "poles": [-1.0, -3.0]},
        {"gamma": 0.2, "poles": [-1.0, -3.0]},
    ],
}
SECTION = {"luenberger": "luenberger", "finite-time": "finite_time"}


def rms(sc: Scenario, method: str) -> list[float]:
    run = run_scenario(sc, method)
    h = sc.K // 2
    return [float(np.sqrt(np.mean((run.xhat[i, h:] - run.x[h:]) ** 2))) for i in range(sc.system.N)]


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    t0 = time.perf_counter()
    base = dataclasses.replace(load_scenario(NOISY), duration=20.0)
    tuned = dataclasses.replace(load_scenario(TUNED), duration=20.0)
    k_ship, k_tuned = max(rms(base, "kernel")), max(rms(tuned, "kernel"))
    print(f"kernel, worst agent over 10-20 s: shipped {k_ship:.3e}, tuned {k_tuned:.3e}\n")
    print("| method | options | RMS agent 1 | 2 | 3 | 4 | worst | worst / kernel tuned |")
    print("|---|---|---|---|---|---|---|---|")
    for method, grid in SWEEP.items():
        best: tuple[float, str] | None = None
        for n, opts in enumerate(grid[:2] if quick else grid):
            bl = {k: dict(v) for k, v in base.system.baselines.items()}
            bl[SECTION[method]] = {**bl.get(SECTION[method], {}), **opts}
            r = rms(
                dataclasses.replace(base, system=dataclasses.replace(base.system, baselines=bl)),
                method,
            )
            label = "default" if n == 0 else ", ".join(f"{k} = {v}" for k, v in opts.items())
            cells = " | ".join(f"{x:.2e}" for x in r)
            print(f"| {method} | {label} | {cells} | {max(r):.2e} | {max(r) / k_tuned:.1f} |")
            if best is None or max(r) < best[0]:
                best = (max(r), label)
        assert best is not None
        ratio = best[0] / k_tuned
        print(f"| {method} | **best: {best[1]}** | | | | | {best[0]:.2e} | {ratio:.1f} |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
