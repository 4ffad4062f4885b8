"""The noisy paper example, 20 s, window [10, 20] s, against the centralised Kalman.

``python -m benchmarks.bench_beyond [TUNED.toml] [--seeds N]`` prints a markdown table
(docs/accuracy.md quotes it): per kernel parameters (shipped, tuned), plan (minimal, fused)
and reconstruction (fixed-lag, fresh), each agent's expected RMS (noise part from the exact
noise map, disturbance part from a run without output noise) and the RMS measured over
``N`` noise seeds (pooled), both over the Kalman reference's RMS pooled over the same seeds,
and the floats per sample the plan puts on the edges.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from fdo.config.design import design
from fdo.config.noise import expected_noise_rms
from fdo.config.scenario import OutputNoise, Scenario, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.study.metrics import kalman_run

NOISY = "examples/paper-noisy.toml"
TUNED = "examples/paper-noisy-tuned.toml"


def _half_ms(a: np.ndarray, x: np.ndarray) -> float:
    h = x.shape[0] // 2
    return float(np.mean((a[h:] - x[h:]) ** 2))


def kalman_ms(sc: Scenario, seeds: list[int]) -> float:
    out = []
    for s in seeds:
        X, xk, _ = kalman_run(
            dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s))
        )
        out.append(_half_ms(xk, X))
    return float(np.mean(out))


def row(sc: Scenario, seeds: list[int], k: float) -> str:
    plan = design(sc)
    nz = expected_noise_rms(sc, plan)
    det = run_scenario(dataclasses.replace(sc, output_noise=OutputNoise()), "kernel")
    exp = [np.sqrt(n * n + _half_ms(det.xhat[i], det.x)) / np.sqrt(k) for i, n in enumerate(nz)]
    ms = np.zeros(sc.system.N)
    for s in seeds:
        run = run_scenario(
            dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s)), "kernel"
        )
        ms += [_half_ms(run.xhat[i], run.x) for i in range(sc.system.N)]
    got = np.sqrt(ms / len(seeds) / k)
    cells = " | ".join(f"{e:.2f} / {g:.2f}" for e, g in zip(exp, got, strict=True))
    return f"{cells} | {max(got):.2f} | {plan.proposed_floats_per_sample} |"


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    n = int(sys.argv[sys.argv.index("--seeds") + 1]) if "--seeds" in sys.argv else 4
    if args and args[0].isdigit():
        args = args[1:]
    seeds = list(range(n))
    t0 = time.perf_counter()
    shipped = dataclasses.replace(load_scenario(NOISY), duration=20.0)
    tuned = dataclasses.replace(load_scenario(args[0] if args else TUNED), duration=20.0)
    k = kalman_ms(shipped, seeds)
    print(f"Kalman RMS over [10, 20] s, pooled over seeds {seeds}: {np.sqrt(k):.3e}\n")
    print("Each cell: expected / measured RMS over the Kalman RMS.\n")
    print("| parameters | plan | reconstruction | agent 1 | 2 | 3 | 4 | worst measured | floats |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, sc in (("shipped", shipped), ("tuned", tuned)):
        for fuse in (False, True):
            for rec in ("fixed-lag", "fresh"):
                s = dataclasses.replace(
                    sc, fuse=fuse, system=dataclasses.replace(sc.system, reconstruction=rec)
                )
                plan = "fused" if fuse else "minimal"
                print(f"| {label} | {plan} | {rec} | {row(s, seeds, k)}", flush=True)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
