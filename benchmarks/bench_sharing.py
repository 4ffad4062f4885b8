"""Shared relays on generated networks: floats per sample against Luenberger and the bound.

For each size and seed (``fdo generate N --seed S``) and each objective -- ``paper``
(Algorithm 1), ``float-hops`` (per agent, fewest rows x hops, chosen agent by agent)
and ``bandwidth`` (joint: fewest floats on the edges as the swarm sends them) -- prints the
floats per sample the swarm sends with shared delivery (each origin's rows cross an edge
once), per-flow unicast relaying of the same rows, a Luenberger-type observer (n on every edge)
and the inflow bound ``sum_i (n - n_i)`` below which no delivery of every sample can go;
also the edges in use (at most one bundle each per sample), ``exact`` (paper: every CN set
proven minimum-size; float-hops: always; bandwidth: the joint plan proven optimal, by the
bound or a finished exhaustive search) and the planner's time.

    python -m benchmarks.bench_sharing [--sizes 25 50 100 200] [--seeds 0 1]

Target: the bandwidth objective within 2 % of the bound at every size.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fdo.config.design import design
from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario
from fdo.topology.cnsets import Objective

HEADER = (
    "|   N | seed | objective  | shared | unicast | Luenberger | bound | shared/bound "
    "| shared/Luenberger | unicast/Luenberger | edges used / all | exact | plan s |"
)
OBJECTIVES: tuple[Objective, ...] = ("paper", "float-hops", "bandwidth")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--objectives", nargs="+", default=list(OBJECTIVES), choices=OBJECTIVES)
    args = ap.parse_args(argv)
    worst = 0.0
    print(HEADER)
    print("|" + "|".join("-" * len(c) for c in HEADER.split("|")[1:-1]) + "|")
    with tempfile.TemporaryDirectory() as tmp:
        for N in args.sizes:
            for seed in args.seeds:
                path = Path(tmp) / f"g{N}-{seed}.toml"
                path.write_text(generate_scenario(N, seed))
                sc = load_scenario(path)
                for obj in args.objectives:
                    t0 = time.perf_counter()
                    p = design(sc, obj)
                    dt = time.perf_counter() - t0
                    sh, uni = p.proposed_floats_per_sample, p.unicast_floats_per_sample
                    lu, lb = p.luenberger_floats_per_sample, p.inflow_bound
                    loads = p.edge_loads()
                    used = sum(1 for v in loads.values() if v)
                    proven = "yes" if all(a.exact for a in p.agents) else "no"
                    if obj == "bandwidth":
                        worst = max(worst, sh / lb - 1.0)
                    print(
                        f"| {N:3d} | {seed:4d} | {obj:10s} | {sh:6d} | {uni:7d} | {lu:10d} "
                        f"| {lb:5d} | {sh / lb:12.4f} | {sh / lu:17.3f} | {uni / lu:18.3f} "
                        f"| {used:5d} / {len(loads):4d} | {proven:5s} | {dt:6.2f} |",
                        flush=True,
                    )
    if "bandwidth" in args.objectives:
        verdict = "met" if worst <= 0.02 else "MISSED"
        print(f"target bandwidth within 2 % of the bound: {verdict} (worst {100 * worst:.2f} %)")


if __name__ == "__main__":
    main()
