"""Real-time benchmark: the wall-clock swarm at 1 kHz, and the highest rate each size keeps.

Run (as root, so the nodes get SCHED_FIFO; say the load, ``uptime``, with every number)::

    .venv/bin/python -m benchmarks.bench_realtime [--quick] [--only paper,ring,gen,consumer]

1. The paper example and examples/ring-multihop.toml at 1 kHz, wall clock: per agent the
   deadline misses (a step more than 2 ms after its sample time), the plant-to-estimate
   latency p50/p99/max and the late messages; per process the CPU share of a core (split
   into its Python threads and Zenoh's runtime threads, and the part spent in the kernel)
   and the wake-ups per sample (voluntary context switches of all its threads), all read
   from /proc by this script from the fixed time (when the agents start sending) to 0.7 of
   the run, or over its middle for a long run.
2. Generated N = 4, 8, 16 (``fdo generate``): the sample rates 1000, 500, 250, 100 Hz tried
   from the top; the first that meets the criteria (0 late messages, at most 1 % deadline
   misses per agent, latency p99 at most 2 ms) is the row of the table.
3. The per-sample estimate key: examples/consumer.py, a separate process beside a 1 kHz run
   of the paper example, its latency from the plant's sample time to its own receipt.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.errors import RunError
from fdo.net.launcher import Swarm, SwarmOptions, swarm_up

ROOT = Path(__file__).resolve().parent.parent
RATES = (1000, 500, 250, 100)
#: SCHED_FIFO priority for the nodes (--rt-priority; 0: none).
RT = {"priority": 10}


def scenario(tmp: Path, name: str, doc: dict[str, Any], duration: float, rate: float) -> Scenario:
    """``doc`` (a scenario's TOML) with its duration and sample period replaced, loaded."""
    doc = dict(doc)
    doc["plant"] = dict(doc["plant"], duration=float(duration), dt=1.0 / rate)
    p = tmp / f"{name}-{rate:g}.toml"
    p.write_text(dumps(doc))
    return load_scenario(p)


def example(name: str) -> dict[str, Any]:
    return tomllib.loads((ROOT / "examples" / f"{name}.toml").read_text())


#: Zenoh's runtime threads are named for their pool (rx-0, tx-0, acc-0, net-0, app-0 ...);
#: the others are the node's Python threads (main and zenoh-python's callback threads).
ZENOH_THREADS = ("rx-", "tx-", "acc-", "net-", "app-")


@dataclass
class Threads:
    """CPU seconds of a process's threads by kind, and its voluntary context switches."""

    python: float = 0.0
    zenoh: float = 0.0
    system: float = 0.0  # of both kinds, in the kernel
    switches: int = 0

    def __sub__(self, o: Threads) -> Threads:
        return Threads(
            self.python - o.python,
            self.zenoh - o.zenoh,
            self.system - o.system,
            self.switches - o.switches,
        )


def _running(pid: int) -> bool:
    """Whether ``pid`` still runs: an ended thread's CPU time leaves /proc with it."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _threads(pid: int) -> Threads:
    """Every thread of ``pid`` from /proc: CPU by kind; a voluntary switch is a wake-up."""
    tck = os.sysconf("SC_CLK_TCK")
    out = Threads()
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:  # the process is gone
        return out
    for task in tasks:
        base = f"/proc/{pid}/task/{task}"
        try:
            with open(f"{base}/comm") as fh:
                comm = fh.read().strip()
            with open(f"{base}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
            with open(f"{base}/status") as fh:
                vol = next(
                    (int(ln.split()[1]) for ln in fh if ln.startswith("voluntary_ctxt_switches")),
                    0,
                )
        except OSError:  # this thread ended between the listing and the reads
            continue
        user, system = int(f[11]) / tck, int(f[12]) / tck
        if comm.startswith(ZENOH_THREADS):
            out.zenoh += user + system
        else:
            out.python += user + system
        out.system += system
        out.switches += vol
    return out


def _snapshot(pids: dict[str, int]) -> tuple[float, dict[str, Threads]]:
    """Every node's threads now, stamped at the middle of the reads."""
    t0 = time.time()
    snap = {n: _threads(pid) for n, pid in pids.items()}
    return (t0 + time.time()) / 2, snap


@dataclass
class Sampler:
    """CPU time and wake-ups of every node process, between two instants of the run.

    The first snapshot is taken ``skip`` seconds (wall) after the recorder first reports plant
    time or an estimate, the second ``span`` seconds after it (start-up and the end left out),
    by a thread of its own at ordinary priority, so that its reads never delay a node.
    """

    skip: float
    span: float
    started: bool = False
    snaps: list[tuple[float, dict[str, Threads]]] = field(default_factory=list)

    def __call__(self, sw: Swarm) -> None:
        st = sw.status
        # Under way once the recorder has plant time or any estimate: at 100 Hz the first
        # truth batch (250 samples) comes after a 2 s try, and the table read nan.
        going = float(st.get("t", 0.0) or 0.0) > 0.0 or any(
            int(a.get("k", -1)) >= 0 for a in (st.get("agents") or {}).values()
        )
        if self.started or not going:
            return
        self.started = True
        pids = {p.name: p.popen.pid for p in sw.procs if p.popen is not None and p.role != "router"}
        threading.Thread(target=self._run, args=(pids,), daemon=True).start()

    def _run(self, pids: dict[str, int]) -> None:
        # At ordinary priority: a snapshot reads three files for each of about 100 threads
        # (a few ms of CPU). Taken every 50 ms at real-time priority above the nodes', it
        # would stall the nodes it measures: every agent's outputs came up to 20 ms late every
        # 60 ms, all through the window.
        time.sleep(self.skip)
        self.snaps.append(_snapshot(pids))
        end = time.time() + self.span
        # In between, only whether every node still runs (one small read per process): a
        # node that ended inside the window leaves no second snapshot, and the table nan.
        while time.time() < end:
            time.sleep(min(0.05, max(0.0, end - time.time())))
            if not all(_running(pid) for pid in pids.values()):
                return
        snap = _snapshot(pids)
        if all(_running(pid) for pid in pids.values()):
            self.snaps.append(snap)

    def per_process(self, rate: float) -> dict[str, tuple[float, float]]:
        """Per process: (CPU share of one core, wake-ups per sample)."""
        return {k: (t.python + t.zenoh, t.switches / rate) for k, t in self.per_second().items()}

    def per_second(self) -> dict[str, Threads]:
        """Per process, its threads' CPU seconds (and switches) per second of the window."""
        if len(self.snaps) < 2:
            return {}
        (w0, a), (w1, b) = self.snaps[0], self.snaps[-1]
        dw = w1 - w0
        out = {}
        for k in a.keys() & b.keys():
            d = b[k] - a[k]
            out[k] = Threads(d.python / dw, d.zenoh / dw, d.system / dw, round(d.switches / dw))
        return dict(sorted(out.items()))


@dataclass
class Result:
    rate: float
    samples: int
    misses: list[int]
    late: list[int]
    p50: float
    p99: float
    worst_max: float
    max_error: float
    procs: dict[str, tuple[float, float]]
    threads: dict[str, Threads] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return sum(self.late) == 0 and max(self.misses) <= 0.01 * self.samples and self.p99 <= 2.0


def run_wall(sc: Scenario, out: Path, rate: float) -> tuple[Result, dict[str, Any]]:
    """One wall-clock swarm run, measured."""
    # From the fixed time on: before it the agents send nothing, and a window that began at
    # 0.2 of a 3 s run took 40 % of its samples from that quieter part (13-19 % per agent in
    # the paper's 3 s runs, compiled, where 10 s runs, all past it, read 18-23 %).
    d = sc.duration
    skip = max(0.2 * d, sc.system.t_delta + sc.system.tau_bar)
    smp = Sampler(skip, max(0.1 * d, 0.7 * d - skip))
    m = swarm_up(
        sc,
        out,
        SwarmOptions(clock="wall", figures=False, rt_priority=RT["priority"]),
        on_status=smp,
    ).to_dict()
    ag = m["agents"]
    res = Result(
        rate=rate,
        samples=m["samples"],
        misses=[a["deadline_misses"] for a in ag],
        late=[a["late_messages"] for a in ag],
        p50=max(a["latency_ms"]["p50"] for a in ag),
        p99=max(a["latency_ms"]["p99"] for a in ag),
        worst_max=max(a["latency_ms"]["max"] for a in ag),
        # None: the run ended before the fixed time (short tries of large scenarios).
        max_error=max(
            (
                a["max_error_after_fixed_time"]
                for a in ag
                if a["max_error_after_fixed_time"] is not None
            ),
            default=float("nan"),
        ),
        procs=smp.per_process(rate),
        threads=smp.per_second(),
    )
    return res, m


def _load() -> str:
    return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def _procs_line(r: Result) -> str:
    return "; ".join(
        f"{name} {cpu:.0%} CPU, {wk:.1f} wake-ups/sample" for name, (cpu, wk) in r.procs.items()
    )


def examples_at_1khz(tmp: Path, duration: float) -> None:
    print(f"\n1. wall clock at 1 kHz, {duration:g} s")
    for name in ("paper", "ring-multihop"):
        before = _load()
        sc = scenario(tmp, name, example(name), duration, 1000)
        r, m = run_wall(sc, tmp / f"wall-{name}", 1000)
        print(
            f"\n{name}: N = {sc.system.N}, {r.samples} samples ({before} before, {_load()} after)"
        )
        print(
            "| agent | deadline misses | latency p50 (ms) | p99 (ms) | max (ms) | "
            "output arrival p50 / p99 (ms) | late |"
        )
        print("|---|---|---|---|---|---|---|")
        for a in m["agents"]:
            lat, came = a["latency_ms"], a.get("arrival_ms") or {"p50": math.nan, "p99": math.nan}
            print(
                f"| {a['id']} | {a['deadline_misses']} ({a['deadline_misses'] / r.samples:.2%}) "
                f"| {lat['p50']:.3f} | {lat['p99']:.3f} | {lat['max']:.1f} | "
                f"{came['p50']:.3f} / {came['p99']:.3f} | {a['late_messages']} |"
            )
        tl = m["plant"]["tick_late_ms"]
        print(f"plant tick lateness p50 {tl['p50']:.3f} ms, p99 {tl['p99']:.3f} ms")
        print(f"max error after the fixed time {r.max_error:.1e}; meets the criteria: {r.ok}")
        print(
            "| process | CPU (share of a core) | in Python threads | in Zenoh's threads | "
            "of which in the kernel | wake-ups per sample |"
        )
        print("|---|---|---|---|---|---|")
        for pname, (cpu, wk) in r.procs.items():
            t = r.threads[pname]
            print(
                f"| {pname} | {cpu:.1%} | {t.python:.1%} | {t.zenoh:.1%} | {t.system:.1%} | "
                f"{wk:.1f} |"
            )


def highest_rates(tmp: Path, sizes: list[int], duration: float) -> None:
    from fdo.config.generate import generate_scenario

    print(f"\n2. generated scenarios, wall clock, {duration:g} s per try, rates {RATES}")
    print(
        "| N | highest rate meeting the criteria (Hz) | max misses per agent | latency p50 / "
        "p99 (ms) | CPU per agent (max) | CPU plant | load |"
    )
    print("|---|---|---|---|---|---|---|")
    for N in sizes:
        doc = tomllib.loads(generate_scenario(N, seed=1, duration=duration))
        best: Result | None = None
        last: Result | None = None
        for rate in RATES:
            sc = scenario(tmp, f"gen{N}", doc, duration, rate)
            try:
                r, _ = run_wall(sc, tmp / f"gen{N}-{rate}", rate)
            except RunError as e:  # a run that falls far behind does not finish in time
                print(f"  (N = {N} at {rate} Hz: {e})", file=sys.stderr)
                continue
            print(
                f"  (N = {N} at {rate} Hz: misses {max(r.misses)}/{r.samples}, late {sum(r.late)}"
                f", p99 {r.p99:.2f} ms, ok {r.ok})",
                file=sys.stderr,
            )
            last = r
            if r.ok:
                best = r
                break
        if best is None and last is None:
            print(f"| {N} | none of {RATES} | | | | | {_load()} |")
            continue
        shown = best if best is not None else last
        assert shown is not None
        agents = [c for k, (c, _) in shown.procs.items() if k.startswith("agent")]
        plant = shown.procs.get("plant", (float("nan"), 0.0))[0]
        head = f"{best.rate:g}" if best is not None else f"none of {RATES}; at {shown.rate:g} Hz:"
        print(
            f"| {N} | {head} | {max(shown.misses)} / {shown.samples} | {shown.p50:.2f} / "
            f"{shown.p99:.2f} | {max(agents, default=float('nan')):.0%} | {plant:.0%} | "
            f"{_load()} |"
        )


def consumer_latency(tmp: Path, duration: float) -> dict[str, Any]:
    """examples/consumer.py beside a 1 kHz paper run; its own latency measurement."""
    sc = scenario(tmp, "paper", example("paper"), duration, 1000)
    run = f"consumer{os.getpid()}"
    proc: list[subprocess.Popen[str]] = []

    def start(sw: Swarm) -> None:
        if proc:
            return
        eps = [e for p in sw.procs if p.role == "agent" for e in p.endpoints]
        argv = [sys.executable, str(ROOT / "examples" / "consumer.py"), "--run", run]
        if RT["priority"] > 0 and os.geteuid() == 0:  # a consumer is a real-time process too
            argv = ["chrt", "-f", str(RT["priority"]), *argv]
        argv += [
            "--agents",
            str(sc.system.N),
            "--samples",
            str(sc.K),
            "--timeout",
            str(duration + 60),
        ]
        for e in eps:
            argv += ["--connect", e]
        proc.append(subprocess.Popen(argv, stdout=subprocess.PIPE, text=True))

    swarm_up(
        sc,
        tmp / "consumer",
        SwarmOptions(clock="wall", figures=False, run=run, rt_priority=RT["priority"]),
        start,
    )
    out, _ = proc[0].communicate(timeout=60)
    res: dict[str, Any] = json.loads(out)
    print(f"\n3. examples/consumer.py beside the paper example at 1 kHz ({_load()})")
    print("| agent | received | first | missing | latency p50 (ms) | p99 (ms) | max (ms) |")
    print("|---|---|---|---|---|---|---|")
    for i, v in res.items():
        lat = v["latency_ms"]
        print(
            f"| {i} | {v['received']} / {sc.K} | {v['first']} | {v['missing']} | "
            f"{lat['p50']:.3f} | {lat['p99']:.3f} | {lat['max']:.1f} |"
        )
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--only", default="paper,gen,consumer", help="parts: paper, gen, consumer")
    ap.add_argument("--sizes", default="4,8,16")
    ap.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO of the nodes; 0: none")
    args = ap.parse_args()
    RT["priority"] = args.rt_priority
    parts = set(args.only.split(","))
    print(f"start: {_load()}; pid {os.getpid()}; nice {os.nice(0)}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "paper" in parts:
            examples_at_1khz(tmp, 3.0 if args.quick else 10.0)
        if "gen" in parts:
            highest_rates(tmp, [int(s) for s in args.sizes.split(",")], 3.0 if args.quick else 5.0)
        if "consumer" in parts:
            consumer_latency(tmp, 3.0 if args.quick else 5.0)


if __name__ == "__main__":
    main()
