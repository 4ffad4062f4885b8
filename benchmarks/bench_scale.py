"""Swarm scale in virtual time: generated N = 25, 32, 64, one process per agent.

Run: ``.venv/bin/python -m benchmarks.bench_scale [--sizes 25 32 64] [--duration 3]``.

For each size, ``fdo generate N --seed 0 --duration D`` run as a virtual-clock swarm
(N + 2 processes): the whole command's wall time, bundles per used edge per sample (at most
one), wire messages (the lookahead frames), payload and wire bytes (wire at most 1.3x
payload is issue 10's target at N = 25), peak RSS per process, the largest error after the
fixed time, and whether the estimates are bit-identical to ``fdo simulate``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.net.launcher import SwarmOptions, swarm_up


def one(tmp: Path, N: int, duration: float, check: bool) -> None:
    p = tmp / f"gen{N}.toml"
    p.write_text(generate_scenario(N, seed=0, duration=duration))
    sc = load_scenario(p)
    out = tmp / f"run{N}"
    t0 = time.perf_counter()
    m = swarm_up(sc, out, SwarmOptions(figures=False)).to_dict()
    wall = time.perf_counter() - t0
    edges = m["edges"]
    per_edge = max(e["messages"] for e in edges) / sc.K
    payload = sum(e["payload_bytes"] for e in edges)
    wire = [e.get("wire_bytes") for e in edges]
    wire_total = sum(w for w in wire if w is not None) if all(w is not None for w in wire) else None
    rss = [a["process"]["max_rss_mb"] for a in m["agents"]]
    worst = max(a["max_error_after_fixed_time"] for a in m["agents"])
    load = os.getloadavg()
    print(
        f"\n## N = {N}: {len(m['processes'])} processes, {sc.K} samples, {len(edges)} used "
        f"edges; load {load[0]:.1f}/{load[1]:.1f}"
    )
    print(f"whole command {wall:.1f} s; largest error after the fixed time {worst:.1e}")
    print(f"bundles per used edge per sample: at most {per_edge:.3f}")
    if wire_total is not None:
        print(
            f"payload {payload / 1e6:.2f} MB, wire {wire_total / 1e6:.2f} MB "
            f"(wire / payload {wire_total / payload:.2f})"
        )
    print(f"agents' peak RSS {min(rss):.0f}-{max(rss):.0f} MB")
    if check:
        ref = run_scenario(sc, "kernel")
        same = np.array_equal(
            np.load(out / "trace.npz")["xhat"].view(np.uint64), ref.xhat.view(np.uint64)
        )
        print(f"bit-identical to fdo simulate: {same}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 32, 64])
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--no-check", action="store_true", help="skip the in-process reference")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for N in args.sizes:
            one(Path(d), N, args.duration, not args.no_check)


if __name__ == "__main__":
    main()
