"""What ``--secure`` costs: latency and CPU with and without mutual TLS and access control.

Run: ``.venv/bin/python -m benchmarks.bench_secure [--quick] [--repeat R] [--router]``.

0. one link, two processes: round-trip time of a 64-byte message (ping-pong, as agents'
   link messages travel: reliable, blocking, express) and CPU per round trip, over plain TCP,
   over mutual TLS, and over mutual TLS with the run's access control on both ends (agent 2
   and agent 3 of the paper graph, on their own link keys);

Then the paper example runs in wall-clock time (dt = 1 ms) with and without ``--secure``,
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
import queue
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.scenario import load_scenario
from fdo.net import security
from fdo.net.launcher import SwarmOptions, free_ports, swarm_up
from fdo.net.protocol import Keys
from fdo.net.transport import Transport, ZenohOptions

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
    opts = SwarmOptions(clock=clock, secure=secure, router=router, figures=False)
    m = swarm_up(sc, out, opts).to_dict()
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


#: Ping-pong: round trips measured, after this many unmeasured ones.
ROUND_TRIPS, WARM_UP = 3000, 300
PAPER_ADJ = np.array([[0, 0, 1, 1], [1, 0, 1, 0], [0, 1, 0, 0], [1, 0, 0, 0]])


def _cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _link_opts(variant: str, pki: Path, cn: str, **kw: list[str]) -> ZenohOptions:
    if variant == "tcp":
        return ZenohOptions(**kw)  # type: ignore[arg-type]
    return ZenohOptions(
        tls_ca=pki / "ca.pem",
        tls_cert=pki / f"{cn}.pem",
        tls_key=pki / f"{cn}.key",
        acl_file=pki / "acl.json" if variant == "tls+acl" else None,
        **kw,  # type: ignore[arg-type]
    )


def pong(variant: str, ep: str, pki: Path) -> None:
    """Agent 3's end: echo every ``link/2/3`` message on ``link/3/2`` (its own thread)."""
    keys = Keys("bench")
    q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    with Transport(_link_opts(variant, pki, "agent-3", listen=[ep])) as tr:
        pub = tr.publisher(keys.link(3, 2))
        tr.subscribe(keys.link(2, 3), lambda k, d: q.put(d))
        t0 = None
        for n in range(ROUND_TRIPS + WARM_UP):
            pub.put(q.get())
            if n == WARM_UP - 1:
                t0 = _cpu()
        assert t0 is not None
        print(_cpu() - t0, flush=True)
        time.sleep(0.5)  # let the last echo leave


def ping(variant: str, pki: Path) -> tuple[list[float], float, float]:
    """Round trips (us) and CPU seconds per round trip of each end."""
    ep = f"{'tcp' if variant == 'tcp' else 'tls'}/127.0.0.1:{free_ports(1)[0]}"
    other = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.bench_secure", "--pong", variant, ep, str(pki)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    keys = Keys("bench")
    q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    rtt: list[float] = []
    with Transport(_link_opts(variant, pki, "agent-2", connect=[ep])) as tr:
        pub = tr.publisher(keys.link(2, 3))
        tr.subscribe(keys.link(3, 2), lambda k, d: q.put(d))
        while not pub.matched():
            time.sleep(0.01)
        time.sleep(0.3)  # the echo's subscriber too
        data = bytes(64)
        for n in range(ROUND_TRIPS + WARM_UP):
            if n == WARM_UP:
                c0 = _cpu()
            t = time.perf_counter_ns()
            pub.put(data)
            q.get(timeout=10)
            rtt.append((time.perf_counter_ns() - t) / 1e3)
        mine = _cpu() - c0
        out, _ = other.communicate(timeout=30)
    return rtt[WARM_UP:], mine / ROUND_TRIPS, float(out.split()[-1]) / ROUND_TRIPS


def link(tmp: Path) -> None:
    pki = tmp / "pki"
    security.make_pki(pki, ["agent-2", "agent-3"])
    security.write_acl(pki / "acl.json", security.access_control(Keys("bench"), PAPER_ADJ))
    print(f"\n0. one link, ping-pong of 64 B, {ROUND_TRIPS} round trips after {WARM_UP}")
    print("| link | RTT p50 (us) | p99 (us) | CPU per round trip, ping / pong (us) |")
    print("|---|---|---|---|")
    for variant in ("tcp", "tls", "tls+acl"):
        rtt, a, b = ping(variant, pki)
        p50, p99 = np.percentile(rtt, [50, 99])
        print(f"| {variant} | {p50:.0f} | {p99:.0f} | {a * 1e6:.0f} / {b * 1e6:.0f} |")


def main() -> None:
    if sys.argv[1:2] == ["--pong"]:
        pong(sys.argv[2], sys.argv[3], Path(sys.argv[4]))
        return
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="4 s runs instead of 10 s")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each setting")
    ap.add_argument("--router", action="store_true", help="every process a client of a router")
    ap.add_argument("--link-only", action="store_true", help="only table 0 (one link)")
    a = ap.parse_args()
    duration = 4.0 if a.quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        link(Path(d))
        if a.link_only:
            return
        wall(Path(d), duration, a.repeat, a.router)
        virtual(Path(d), duration, a.router)


if __name__ == "__main__":
    main()
