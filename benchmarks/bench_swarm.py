"""Swarm benchmarks: virtual-time speed against simulate, wall-clock latency, scale.

Run: ``.venv/bin/python -m benchmarks.bench_swarm [--quick]``. Prints three tables:

1. the paper example, 10 s at 1 kHz, virtual clock: the whole ``swarm up`` (start-up
   included), the run itself (plant start to last estimate), and ``fdo simulate`` in this
   process, plus a bit-identity check;
2. the paper example in wall-clock time: deadline misses, plant-to-estimate latency (p50,
   p99, max), late messages, CPU seconds and peak RSS per process;
3. a generated 16-agent scenario in virtual time: wall time, CPU and memory per process.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.engine.inprocess import run_scenario
from fdo.net.launcher import SwarmOptions, swarm_up

ROOT = Path(__file__).resolve().parent.parent


def _scenario(tmp: Path, name: str, duration: float, text: str | None = None) -> Scenario:
    src = text if text is not None else (ROOT / "examples" / f"{name}.toml").read_text()
    p = tmp / f"{name}.toml"
    doc = tomllib.loads(src)
    doc["plant"]["duration"] = float(duration)  # a loaded value, not a text edit that may miss
    p.write_text(dumps(doc))
    return load_scenario(p)


def _run_seconds(out: Path) -> float:
    """Plant start to the last agent's last sample, from the processes' logs."""
    start = ""
    done: list[str] = []
    for log in (out / "logs").glob("*.log"):
        for line in log.read_text().splitlines():
            if "agents up" in line:
                start = line.split()[0]
            if "done:" in line:
                done.append(line.split()[0])

    def sec(s: str) -> float:
        h, m, rest = s.split(":")
        return int(h) * 3600 + int(m) * 60 + float(rest)

    return max(sec(d) for d in done) - sec(start)


def virtual_vs_simulate(tmp: Path, duration: float) -> None:
    sc = _scenario(tmp, "paper", duration)
    t0 = time.perf_counter()
    run = run_scenario(sc, "kernel")
    t_sim = time.perf_counter() - t0
    out = tmp / "virtual"
    t0 = time.perf_counter()
    m = swarm_up(sc, out, SwarmOptions(figures=False)).to_dict()
    t_swarm = time.perf_counter() - t0
    same = np.array_equal(
        np.load(out / "trace.npz")["xhat"].view(np.uint64), run.xhat.view(np.uint64)
    )
    print(f"\n1. paper example, {duration:g} s at 1 kHz ({sc.K} samples), virtual clock")
    print("| engine | wall time (s) |")
    print("|---|---|")
    print(f"| fdo simulate (in process) | {t_sim:.2f} |")
    print(f"| fdo swarm up, whole command ({len(m['processes'])} processes) | {t_swarm:.2f} |")
    print(f"| fdo swarm up, plant start to last estimate | {_run_seconds(out):.2f} |")
    print(f"estimates bit-identical: {same}")


def _per_process(m: dict[str, Any]) -> list[tuple[str, dict[str, float]]]:
    rows = [(f"agent {a['id']}", a["process"]) for a in m["agents"]]
    rows.append(("plant", m["plant"]["process"]))
    rows.append(("recorder", m["recorder"]["process"]))
    return rows


def wall_clock(tmp: Path, duration: float) -> None:
    sc = _scenario(tmp, "paper", duration)
    m = swarm_up(sc, tmp / "wall", SwarmOptions(clock="wall", figures=False)).to_dict()
    print(f"\n2. paper example, {duration:g} s, wall clock (dt = 1 ms)")
    print(
        "| agent | deadline misses | latency p50 (ms) | p99 (ms) | max (ms) | late messages | "
        "max error after 1.27 s |"
    )
    print("|---|---|---|---|---|---|---|")
    for a in m["agents"]:
        lat = a["latency_ms"]
        print(
            f"| {a['id']} | {a['deadline_misses']} / {m['samples']} | {lat['p50']:.2f} | "
            f"{lat['p99']:.2f} | {lat['max']:.1f} | {a['late_messages']} | "
            f"{a['max_error_after_fixed_time']:.1e} |"
        )
    tl = m["plant"]["tick_late_ms"]
    print(
        f"plant tick lateness: p50 {tl['p50']:.3f} ms, p99 {tl['p99']:.2f} ms, "
        f"max {tl['max']:.1f} ms"
    )
    print("| process | CPU s | CPU / run time | peak RSS (MB) |")
    print("|---|---|---|---|")
    for name, p in _per_process(m):
        print(
            f"| {name} | {p['cpu_seconds']:.2f} | {p['cpu_seconds'] / p['wall_seconds']:.0%} | "
            f"{p['max_rss_mb']:.0f} |"
        )


def scale(tmp: Path, N: int, duration: float) -> None:
    from fdo.config.generate import generate_scenario

    sc = _scenario(tmp, f"gen{N}", duration, generate_scenario(N, seed=1, duration=duration))
    t0 = time.perf_counter()
    m = swarm_up(sc, tmp / f"scale{N}", SwarmOptions(figures=False)).to_dict()
    t = time.perf_counter() - t0
    worst = max(a["max_error_after_fixed_time"] for a in m["agents"])
    rss = [p["max_rss_mb"] for _, p in _per_process(m)]
    cpu = [p["cpu_seconds"] for _, p in _per_process(m)]
    print(
        f"\n3. generated scenario: N = {N} agents, n = {sc.system.n}, {duration:g} s, virtual clock"
    )
    print(
        f"completed: {len(m['processes'])} processes, whole command {t:.1f} s, run "
        f"{_run_seconds(tmp / f'scale{N}'):.1f} s; largest error after the fixed time "
        f"{worst:.1e}"
    )
    print(
        f"per process: peak RSS {min(rss):.0f}-{max(rss):.0f} MB, CPU {min(cpu):.2f}-"
        f"{max(cpu):.2f} s; traffic {m['totals']['floats_per_sample']:.1f} floats/sample"
    )
    print(json.dumps({"N": N, "seconds": t}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        virtual_vs_simulate(tmp, 2.0 if args.quick else 10.0)
        wall_clock(tmp, 3.0 if args.quick else 10.0)
        scale(tmp, 16, 2.0 if args.quick else 5.0)


if __name__ == "__main__":
    main()
