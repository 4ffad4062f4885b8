"""Shared relays on generated networks: floats per sample against Luenberger and the bound.

For each size and seed (``fdo generate N --seed S``) and both objectives, prints the floats
per sample the swarm sends with shared delivery (each origin's rows cross an edge once), the
first version's unicast relaying, a Luenberger-type observer (n on every edge) and the
inflow bound ``sum_i (n - n_i)`` below which no delivery of every sample can go; also the
edges in use (at most one bundle each per sample) and the planner's time.

    python -m benchmarks.bench_sharing [--sizes 25 50 100 200] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fdo.config.design import design
from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario

HEADER = (
    "|   N | seed | objective | shared | unicast | Luenberger | bound | shared/bound "
    "| shared/Luenberger | unicast/Luenberger | edges used / all | plan s |"
)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = ap.parse_args(argv)
    print(HEADER)
    print("|" + "|".join("-" * len(c) for c in HEADER.split("|")[1:-1]) + "|")
    with tempfile.TemporaryDirectory() as tmp:
        for N in args.sizes:
            for seed in args.seeds:
                path = Path(tmp) / f"g{N}-{seed}.toml"
                path.write_text(generate_scenario(N, seed))
                sc = load_scenario(path)
                for obj in ("paper", "bandwidth"):
                    t0 = time.perf_counter()
                    p = design(sc, obj)
                    dt = time.perf_counter() - t0
                    sh, uni = p.proposed_floats_per_sample, p.unicast_floats_per_sample
                    lu, lb = p.luenberger_floats_per_sample, p.inflow_bound
                    loads = p.edge_loads()
                    used = sum(1 for v in loads.values() if v)
                    print(
                        f"| {N:3d} | {seed:4d} | {obj:9s} | {sh:6d} | {uni:7d} | {lu:10d} "
                        f"| {lb:5d} | {sh / lb:12.3f} | {sh / lu:17.3f} | {uni / lu:18.3f} "
                        f"| {used:5d} / {len(loads):4d} | {dt:6.2f} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
