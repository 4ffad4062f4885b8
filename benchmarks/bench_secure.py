"""What ``--secure`` costs: latency and CPU with and without mutual TLS and access control.

Run: ``.venv/bin/python -m benchmarks.bench_secure [--quick] [--repeat R] [--router]``.
The paper example runs in wall-clock time (dt = 1 ms) with and without ``--secure``,
alternating, ``R`` times each (alternating spreads a busy machine's noise over both).
Prints two tables:

1. per run: plant-to-estimate latency p50 / p99 over the agents (the median of their
   p50s, the largest p99), deadline misses, the largest error after the fixed time, and
   the whole command's wall time (start-up, with its TLS handshakes, included);
2. per process: CPU seconds and CPU as a share of the run's wall time, averaged over the
   runs of each setting, and the secure/plain ratio.

A virtual-clock run of each setting (as fast as possible) gives the throughput cost too.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from fdo.config.scenario import load_scenario
from fdo.net.launcher import SwarmOptions, swarm_up

ROOT = Path(__file__).resolve().parent.parent


def _scenario(tmp: Path, duration: float) -> Any:
    p = tmp / "paper.toml"
    text = (ROOT / "examples" / "paper.toml").read_text()
    p.write_text(text.replace("duration = 5.0", f"duration = {duration}"))
    return load_scenario(p)


def _processes(m: dict[str, Any]) -> dict[str, dict[str, float]]:
    rows = {f"agent {a['id']}": a["process"] for a in m["agents"]}
    rows["plant"] = m["plant"]["process"]
    rows["recorder"] = m["recorder"]["process"]
    return rows


def _run(
    sc: Any, out: Path, clock: str, secure: bool, router: bool
) -> tuple[dict[str, Any], float]:
    t0 = time.perf_counter()
    m = swarm_up(sc, out, SwarmOptions(clock=clock, secure=secure, router=router, figures=False))
    return m, time.perf_counter() - t0


def wall(tmp: Path, duration: float, repeat: int, router: bool) -> None:
    sc = _scenario(tmp, duration)
    mode = "router" if router else "peer"
    print(f"\n1. paper example, {duration:g} s, wall clock (dt = 1 ms), {mode} mode")
    print(
        "| run | secure | latency p50 (ms, median of agents) | p99 (ms, worst agent) | "
        "deadline misses (all agents) | max error after 1.27 s | whole command (s) |"
    )
    print("|---|---|---|---|---|---|---|")
    cpu: dict[bool, dict[str, list[float]]] = {False: defaultdict(list), True: defaultdict(list)}
    share: dict[bool, dict[str, list[float]]] = {False: defaultdict(list), True: defaultdict(list)}
    for r in range(repeat):
        for secure in (False, True):
            m, t = _run(sc, tmp / f"wall-{r}-{secure}", "wall", secure, router)
            ag = m["agents"]
            p50 = statistics.median(a["latency_ms"]["p50"] for a in ag)
            p99 = max(a["latency_ms"]["p99"] for a in ag)
            miss = sum(a["deadline_misses"] for a in ag)
            errs = [a["max_error_after_fixed_time"] for a in ag]
            # None: an agent had no complete estimate after the fixed time (a loaded machine).
            err = "-" if None in errs else f"{max(errs):.1e}"
            print(
                f"| {r + 1} | {'yes' if secure else 'no'} | {p50:.2f} | {p99:.2f} | "
                f"{miss} / {len(ag) * m['samples']} | {err} | {t:.1f} |"
            )
            for name, p in _processes(m).items():
                cpu[secure][name].append(p["cpu_seconds"])
                share[secure][name].append(p["cpu_seconds"] / p["wall_seconds"])
    print(f"\n2. CPU per process (mean of {repeat} run(s) each)")
    print("| process | CPU s, plain | CPU s, secure | secure / plain | share of a core, secure |")
    print("|---|---|---|---|---|")
    for name in cpu[False]:
        a, b = statistics.mean(cpu[False][name]), statistics.mean(cpu[True][name])
        print(
            f"| {name} | {a:.2f} | {b:.2f} | {b / a:.2f} | "
            f"{statistics.mean(share[True][name]):.0%} |"
        )


def virtual(tmp: Path, duration: float, router: bool) -> None:
    sc = _scenario(tmp, duration)
    print(f"\n3. paper example, {duration:g} s, virtual clock (as fast as possible)")
    print("| secure | whole command (s) | agent CPU s (mean) |")
    print("|---|---|---|")
    for secure in (False, True):
        m, t = _run(sc, tmp / f"virtual-{secure}", "virtual", secure, router)
        agents = statistics.mean(a["process"]["cpu_seconds"] for a in m["agents"])
        print(f"| {'yes' if secure else 'no'} | {t:.2f} | {agents:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="4 s runs instead of 10 s")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each setting")
    ap.add_argument("--router", action="store_true", help="every process a client of a router")
    a = ap.parse_args()
    duration = 4.0 if a.quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        wall(Path(d), duration, a.repeat, a.router)
        virtual(Path(d), duration, a.router)


if __name__ == "__main__":
    main()
