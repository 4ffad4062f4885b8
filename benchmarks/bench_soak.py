"""Soak: a wall-clock swarm of generated N = 8 for minutes, memory and losses watched.

Run: ``.venv/bin/python -m benchmarks.bench_soak [--minutes 10] [--rate 100] [--lossy 2]``.
Five minutes show the trend: every per-run structure of a node is bounded and fills within the
first minute at 100 Hz (the netem hop table, engine/hops.py, after 2 x 2048 samples), so the
growth after the warm-up is what is left unbounded.

Three runs of ``fdo generate 8 --seed 0``, wall clock, at ``--rate`` samples per second:

1. no loss, ``--minutes`` long: every process's resident memory sampled every 10 s; the
   growth is measured from the end of the first minute (start-up, imports and the first
   buffers) to the end, per process -- target under 5 % for the agents and the plant (the
   recorder holds the whole trace until it writes it, so it grows with the run by design);
   late messages and deadline misses;
2. 10 % random loss on every edge, ``--lossy`` minutes;
3. bursty loss: 10 % of the windows of 100 samples lost whole (netem ``burst``), ``--lossy``
   minutes.

For the lossy runs the benchmark checks that every loss is counted: each agent's per-edge
``lost`` counter against a recount of the netem log (every bundle that crossed the edge,
its loss drawn again from the scenario's netem model, independently of the agents), and
that the error stays bounded after the fixed time (the prediction from the newest complete
set is exact without noise). The tables print the load the machine was under.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from fdo.config.generate import generate_scenario
from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.net.launcher import SwarmOptions, swarm_up

#: Resident memory is sampled this often (s).
EVERY = 10.0
#: Growth is measured from here on (s after the first sample): start-up is not a leak.
WARM = 60.0


def _scenario(tmp: Path, name: str, rate: float, minutes: float, net: dict[str, Any]) -> Scenario:
    doc = tomllib.loads(generate_scenario(8, seed=0, duration=2.0))
    dt = 1.0 / rate
    doc["plant"]["dt"] = dt
    doc["plant"]["duration"] = round(round(minutes * 60 * rate) * dt, 12)
    tau = doc["network"]["tau_bar"]
    doc["network"]["tau_bar"] = round(float(np.ceil(tau / dt - 1e-9)) * dt, 12)
    doc["network"].update(net)
    p = tmp / f"{name}.toml"
    p.write_text(dumps(doc))
    return load_scenario(p)


@dataclass
class Memory:
    """Resident set size (MB) of every child process, sampled in a thread."""

    series: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    stop: threading.Event = field(default_factory=threading.Event)

    def watch(self) -> None:
        me, t0 = psutil.Process(), time.time()
        while not self.stop.wait(EVERY):
            for p in me.children(recursive=True):
                try:
                    cmd = p.cmdline()
                    rss = p.memory_info().rss / 2**20
                except psutil.Error:
                    continue
                if "fdo" not in cmd:
                    continue
                role = " ".join(cmd[cmd.index("fdo") + 1 :][:1] + _id(cmd))
                self.series.setdefault(role, []).append((time.time() - t0, rss))

    def growth(self) -> dict[str, tuple[float, float, float]]:
        """Per process: (RSS after the warm-up, RSS at the end, relative growth)."""
        out = {}
        for role, s in sorted(self.series.items()):
            warm = [r for t, r in s if t >= WARM]
            if len(warm) >= 2:
                out[role] = (warm[0], warm[-1], warm[-1] / warm[0] - 1.0)
        return out


def _id(cmd: list[str]) -> list[str]:
    return [cmd[cmd.index("--id") + 1]] if "--id" in cmd else []


def _recount(sc: Scenario, out: Path, m: dict[str, Any]) -> tuple[int, int, int]:
    """(losses the agents counted, losses in the run's netem log, losses the scenario's netem
    model draws again for every logged bundle)."""
    tr = np.load(out / "trace.npz")
    logged = int(tr["netem_lost"].sum())
    drawn = 0
    for s, d, k in zip(tr["netem_src"], tr["netem_dst"], tr["netem_sample"], strict=True):
        s, d, k = int(s), int(d), int(k)
        drawn += sc.netem.hop(s, d, k * sc.system.dt, (s, d, k)).lost
    return sum(e["lost"] for e in m["edges"]), logged, drawn


def soak(tmp: Path, name: str, sc: Scenario) -> None:
    mem = Memory()
    th = threading.Thread(target=mem.watch, daemon=True)
    th.start()
    out = tmp / name
    t0 = time.time()
    m = swarm_up(sc, out, SwarmOptions(clock="wall", figures=False)).to_dict()
    wall = time.time() - t0
    mem.stop.set()
    load = os.getloadavg()
    print(
        f"\n## {name}: N = {sc.system.N}, {sc.duration:g} s at {1 / sc.system.dt:g} Hz ({sc.K} "
        "samples), "
        f"whole command {wall:.0f} s, load {load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}"
    )
    late = [a["late_messages"] for a in m["agents"]]
    miss = [a["deadline_misses"] for a in m["agents"]]
    err = max(a["max_error_after_fixed_time"] for a in m["agents"])
    print(
        f"late messages per agent {late}; deadline misses per agent {miss} of {m['samples']}; "
        f"largest error after the fixed time {err:.1e}"
    )
    # The deadline is absolute (engine/driver.DEADLINE, 2 ms after the sample time, whatever
    # dt is): a step's latency says how far from it the host keeps the agents.
    lat = [a["latency_ms"] for a in m["agents"] if a.get("latency_ms")]
    if lat:
        p50 = ", ".join(f"{x['p50']:.2f}" for x in lat)
        p99 = ", ".join(f"{x['p99']:.1f}" for x in lat)
        print(f"step latency per agent (ms, 0.01 ms bins): p50 [{p50}]; p99 [{p99}]")
    plant = (m.get("plant") or {}).get("tick_late_ms")
    if plant:
        print(f"plant tick late (ms): p50 {plant['p50']:.2f}, p99 {plant['p99']:.2f}")
    lost = m.get("lost_samples") or {}
    print(f"samples missing from the recording: {lost.get('samples')}")
    counted, logged, drawn = _recount(sc, out, m)
    verdict = "all counted" if counted == logged == drawn else "MISMATCH"
    print(
        f"losses: counted by the agents {counted}, in the netem log {logged}, drawn again "
        f"from the scenario's netem model {drawn} ({verdict})"
    )
    g = mem.growth()
    if g:
        print("| process | RSS after 1 min (MB) | RSS at the end (MB) | growth |")
        print("|---|---|---|---|")
        for role, (a, b, r) in g.items():
            print(f"| {role} | {a:.1f} | {b:.1f} | {r:+.1%} |")
        # The recorder keeps the run's trace until it writes trace.npz: it grows by design.
        nodes = [r for role, (_, _, r) in g.items() if role != "recorder"]
        first = {role: s[0][1] for role, s in mem.series.items() if s}
        firsts = ", ".join(f"{r} {v:.1f}" for r, v in first.items())
        print(f"first RSS sample (10 s in, MB): {firsts}")
        if nodes:
            print(f"largest growth of an agent or the plant {max(nodes):+.1%} (target < 5 %)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0, help="the loss-free soak")
    ap.add_argument("--lossy", type=float, default=2.0, help="each lossy run")
    ap.add_argument("--rate", type=float, default=100.0, help="samples per second")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        runs = [
            ("no-loss", args.minutes, {}),
            ("random-10pct", args.lossy, {"loss": 0.1}),
            ("bursty-10pct-x100", args.lossy, {"loss": 0.1, "burst": 100}),
        ]
        for name, minutes, net in runs:
            if minutes > 0:
                soak(tmp, name, _scenario(tmp, name, args.rate, minutes, net))


if __name__ == "__main__":
    main()
