"""Swarm scale in virtual time: generated N = 25, 32, 64, one process per agent.

Run: ``.venv/bin/python -m benchmarks.bench_scale [--sizes 25 32 64] [--duration 3]``.

For each size, ``fdo generate N --seed 0 --duration D`` run as a virtual-clock swarm
(N + 2 processes): the whole command's wall time, bundles per used edge per sample (at most
one), wire messages (the lookahead frames), payload and wire bytes (wire at most 1.3x
payload is the target at N = 25), peak RSS per process, the largest error after the
fixed time, and whether the estimates are bit-identical to ``fdo simulate``; the CPU of
every process (nodes are forked from one zygote unless ``--no-fork``).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.net.launcher import SwarmOptions, swarm_up


def _cpu() -> float:
    """CPU seconds of this process and of every child it has waited for."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def one(tmp: Path, N: int, duration: float, check: bool, fork: bool, timeout: float | None) -> None:
    p = tmp / f"gen{N}.toml"
    p.write_text(generate_scenario(N, seed=0, duration=duration))
    sc = load_scenario(p)
    out = tmp / f"run{N}"
    t0, c0 = time.perf_counter(), _cpu()
    m = swarm_up(sc, out, SwarmOptions(figures=False, fork=fork, run_timeout=timeout)).to_dict()
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    edges = m["edges"]
    per_edge = max(e["messages"] for e in edges) / sc.K
    payload = sum(e["payload_bytes"] for e in edges)
    wire = [e.get("wire_bytes") for e in edges]
    wire_total = sum(w for w in wire if w is not None) if all(w is not None for w in wire) else None
    procs = [a["process"] for a in m["agents"]]
    rss = [p["max_rss_mb"] for p in procs]
    uss = [p["uss_mb"] for p in procs if p.get("uss_mb") is not None]
    agent_cpu = [p["cpu_seconds"] for p in procs]
    worst = max(a["max_error_after_fixed_time"] for a in m["agents"])
    load = os.getloadavg()
    print(
        f"\n## N = {N}: {len(m['processes'])} processes, {sc.K} samples, {len(edges)} used "
        f"edges; load {load[0]:.1f}/{load[1]:.1f}"
    )
    print(
        f"whole command {wall:.1f} s wall, {cpu:.1f} s CPU (every process, the zygote's "
        f"imports included); largest error after the fixed time {worst:.1e}"
    )
    print(
        f"agents' CPU s: median {statistics.median(agent_cpu):.2f}, sum {sum(agent_cpu):.1f}; "
        f"plant {m['plant']['process']['cpu_seconds']:.2f}, "
        f"recorder {m['recorder']['process']['cpu_seconds']:.2f}"
    )
    print(f"bundles per used edge per sample: at most {per_edge:.3f}")
    if wire_total is not None:
        print(
            f"payload {payload / 1e6:.2f} MB, wire {wire_total / 1e6:.2f} MB "
            f"(wire / payload {wire_total / payload:.2f})"
        )
    print(f"agents' peak RSS {min(rss):.0f}-{max(rss):.0f} MB", end="")
    print(f", unique (USS) {min(uss):.0f}-{max(uss):.0f} MB" if uss else "")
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
    ap.add_argument("--no-fork", action="store_true", help="a fresh interpreter per process")
    ap.add_argument("--timeout", type=float, default=None, help="run timeout, s")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for N in args.sizes:
            one(Path(d), N, args.duration, not args.no_check, not args.no_fork, args.timeout)


if __name__ == "__main__":
    main()
