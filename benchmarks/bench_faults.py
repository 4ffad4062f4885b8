"""Fault benchmarks: how fast a wall-clock swarm sees a killed and a frozen agent.

Run: ``nice -n 19 .venv/bin/python -m benchmarks.bench_faults [--runs 3]``. For each action
(kill, stop) it runs the paper example in wall time with agent 2 hit at 1.6 s and prints,
per run, the detection delay (the first survivor's liveliness callback minus the launcher's
signal, plant time), when the survivors re-planned and recovered, how far the agents fell
behind real time (max plant-to-estimate latency) and the host's load average: detection
needs the CPU, so a loaded host's numbers measure the host.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import tomllib
from pathlib import Path

from fdo.config.scenario import load_scenario
from fdo.config.tomlwrite import dumps
from fdo.net.launcher import SwarmOptions, swarm_up

ROOT = Path(__file__).resolve().parent.parent


def one(tmp: Path, action: str, duration: float) -> dict[str, float | None]:
    """One wall-clock run with agent 2 hit by ``action`` at 1.6 s; its fault numbers."""
    doc = tomllib.loads((ROOT / "examples" / "paper.toml").read_text())
    doc["plant"]["duration"] = duration
    doc["fault"] = [{"at": 1.6, "action": action, "target": "agent 2"}]
    p = tmp / f"{action}.toml"
    p.write_text(dumps(doc))
    sc = load_scenario(p)
    m = swarm_up(sc, tmp / f"run-{action}", SwarmOptions(clock="wall", figures=False)).to_dict()
    (f,) = m["faults"]
    seen = f["detected_at"] - f["signalled_at"] if f["detected_at"] is not None else None
    behind = max(a["latency_ms"]["max"] for a in m["agents"] if a.get("latency_ms"))
    return {
        "detected_ms": None if seen is None else seen * 1e3,
        "replanned_at": f["replanned_at"],
        "recovered_at": f["recovered_at"],
        "behind_ms": behind,
        "load": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    print("action  run  detected (ms)  re-planned (s)  recovered (s)  behind (ms)  load")
    for action, duration in (("kill", 2.6), ("stop", 3.2)):
        for r in range(args.runs):
            with tempfile.TemporaryDirectory() as d:
                t = time.time()
                x = one(Path(d), action, duration)
                print(
                    f"{action:6}  {r:3}  {_f(x['detected_ms'], '.1f'):>13}  "
                    f"{_f(x['replanned_at'], '.3f'):>14}  {_f(x['recovered_at'], '.3f'):>13}  "
                    f"{_f(x['behind_ms'], '.0f'):>11}  {x['load']:.1f}  ({time.time() - t:.0f} s)"
                )


def _f(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


if __name__ == "__main__":
    main()
