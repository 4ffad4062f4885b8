"""Planner benchmark: ``fdo plan``'s work on generated scenarios of growing size.

For each N the scenario text comes from :func:`fdo.config.generate.generate_scenario` (seed 0 by
default) and is written to a temporary file; a *fresh* Python process then does what
``fdo plan`` does before printing: ``load_scenario`` and ``design`` for both objectives
(``fdo plan`` always designs the other one for its comparison line; the bandwidth design
includes the per-agent float-hops plan its joint search starts from). Floats are per sample
with shared delivery, as the swarm sends them, beside the inflow bound. That child reports
wall and CPU seconds per phase and ``ru_maxrss`` (the process's peak resident set, which
includes the interpreter and numpy: the ``base`` column is the same figure taken after the
imports, before loading) plus the CN-set statistics.

A second table runs the command itself, ``fdo plan FILE --json --objective X --out plan.json``,
once per objective, as its own process: wall seconds, its peak resident set (GNU
``/usr/bin/time -f %M``) and the size of the plan file it wrote.

Run: ``.venv/bin/python -m benchmarks.bench_plan [--sizes 100,200,500,1000] [--seed 0]
[--budget N] [--threads K] [--no-cli]``. ``--threads`` sets ``OPENBLAS_NUM_THREADS`` (and the
OpenMP/MKL equivalents) in the children; the default leaves the environment as it is, as
``fdo plan`` would run. Targets: N = 100 in under 5 s (load + both designs); ``fdo plan`` of
N = 1000 under 60 s and 2 GB for either objective, its plan file under 50 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGET_N, TARGET_S = 100, 5.0
CLI_N, CLI_S, CLI_MIB, FILE_MIB = 1000, 60.0, 2048.0, 50.0


def _env(threads: int | None) -> dict[str, str]:
    env = dict(os.environ)
    if threads is not None:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(threads)
    return env


#: GNU time reports the peak RSS of a process it starts; ``wait4`` from this process would count
#: the pages of the fork (this interpreter, after generating N = 1000) before the exec.
TIME = Path("/usr/bin/time")


def measure_cli(path: Path, objective: str, threads: int | None, tmp: Path) -> dict[str, Any]:
    """``fdo plan path --json --objective objective --out plan.json`` in a process of its own:
    wall seconds, that process's peak RSS (``/usr/bin/time -f %M``) and the plan file's size."""
    out = tmp / f"{path.stem}.{objective}.plan.json"
    fdo = Path(sys.executable).with_name("fdo")
    cmd = [str(fdo), "plan", str(path), "--json", "--objective", objective, "--out", str(out)]
    if not TIME.exists():
        raise SystemExit(f"{TIME} is needed for the peak RSS of fdo plan (or pass --no-cli)")
    t0 = time.perf_counter()
    r = subprocess.run(
        [str(TIME), "-f", "%M", *cmd],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(threads),
        check=False,
    )
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr}")
    return {
        "objective": objective,
        "wall": wall,
        "peak_mib": int(r.stderr.strip().splitlines()[-1]) / 1024,
        "file_mib": out.stat().st_size / 2**20,
    }


def _child(path: str, budget: int | None) -> None:
    """Measure one scenario in this (fresh) process and print one JSON line."""
    from fdo.config.design import design
    from fdo.config.scenario import load_scenario
    from fdo.topology.cnsets import DEFAULT_BUDGET

    b = DEFAULT_BUDGET if budget is None else budget
    base_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    marks = [(time.perf_counter(), time.process_time())]
    sc = load_scenario(path)
    marks.append((time.perf_counter(), time.process_time()))
    paper = design(sc, "paper", b)
    marks.append((time.perf_counter(), time.process_time()))
    bw = design(sc, "bandwidth", b)
    marks.append((time.perf_counter(), time.process_time()))
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    wall = [marks[k + 1][0] - marks[k][0] for k in range(3)]
    cpu = [marks[k + 1][1] - marks[k][1] for k in range(3)]
    consumers = [a for a in paper.agents if not a.full_state]
    out = {
        "N": sc.system.N,
        "n": sc.system.n,
        "edges": int(sc.system.adjacency.sum()),
        "budget": b,
        "wall": wall,
        "cpu": cpu,
        "base_mib": base_kib / 1024,
        "peak_mib": peak_kib / 1024,
        "full_state": sc.system.N - len(consumers),
        "exact": sum(a.exact for a in consumers),
        "greedy": sum(not a.exact for a in consumers),
        "max_cn": max((len(a.cn) for a in consumers), default=0),
        "max_P": max((a.P for a in consumers), default=0),
        "paper_floats": paper.proposed_floats_per_sample,
        "bandwidth_floats": bw.proposed_floats_per_sample,
        "luenberger_floats": paper.luenberger_floats_per_sample,
        "bound_floats": paper.inflow_bound,
        "bandwidth_optimal": all(a.exact for a in bw.agents),
        "paper_float_hops": paper.float_hops,
        "bandwidth_float_hops": bw.float_hops,
    }
    print(json.dumps(out))


def measure(
    N: int, seed: int, budget: int | None, threads: int | None, tmp: Path
) -> dict[str, Any]:
    from fdo.config.generate import generate_scenario

    t0 = time.perf_counter()
    text = generate_scenario(N, seed)
    gen_s = time.perf_counter() - t0
    path = tmp / f"generated-N{N}-seed{seed}.toml"
    path.write_text(text)
    env = _env(threads)
    cmd = [sys.executable, "-m", "benchmarks.bench_plan", "--child", str(path)]
    if budget is not None:
        cmd += ["--budget", str(budget)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if r.returncode != 0:
        raise SystemExit(f"N = {N}: the child failed:\n{r.stderr}")
    res: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    res["generate_s"] = gen_s
    res["toml_kib"] = len(text.encode()) / 1024
    res["path"] = str(path)
    return res


CLI_HEADER = "|    N | objective | fdo plan s | peak MiB | plan file MiB |"


def cli_row(N: int, c: dict[str, Any]) -> str:
    return (
        f"| {N:4d} | {c['objective']:>9} | {c['wall']:10.1f} | {c['peak_mib']:8.0f} "
        f"| {c['file_mib']:13.2f} |"
    )


HEADER = (
    "|   N |   n | edges | load s | paper s | bandwidth s | total s (cpu) | peak MiB (base) "
    "| CN exact/greedy/full | max CN, P | floats/sample paper / bandwidth / Luenberger / bound |"
)


def row(r: dict[str, Any]) -> str:
    w, c = r["wall"], r["cpu"]
    return (
        f"| {r['N']:3d} | {r['n']:3d} | {r['edges']:5d} | {w[0]:6.2f} | {w[1]:7.2f} "
        f"| {w[2]:11.2f} | {sum(w):6.2f} ({sum(c):5.2f}) "
        f"| {r['peak_mib']:6.1f} ({r['base_mib']:5.1f}) "
        f"| {r['exact']:3d} / {r['greedy']:3d} / {r['full_state']:2d} "
        f"| {r['max_cn']:3d}, {r['max_P']} "
        f"| {r['paper_floats']} / {r['bandwidth_floats']} / {r['luenberger_floats']} "
        f"/ {r['bound_floats']} |"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,200,500,1000", help="comma-separated agent counts")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=None, help="CN search budget (default: ours)")
    ap.add_argument("--threads", type=int, default=None, help="BLAS threads in the child")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help="print the raw results as JSON lines")
    ap.add_argument("--no-cli", action="store_true", help="skip the fdo plan command table")
    args = ap.parse_args(argv)
    if args.child is not None:
        _child(args.child, args.budget)
        return
    sizes = [int(x) for x in args.sizes.split(",")]
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    print(
        f"fdo plan work (load + paper + bandwidth design), generated scenarios, seed "
        f"{args.seed}, BLAS threads {args.threads if args.threads is not None else threads}, "
        f"{os.cpu_count()} CPUs"
    )
    print(HEADER)
    print("|" + "|".join("-" * (len(c)) for c in HEADER.split("|")[1:-1]) + "|")
    results = []
    cli: list[tuple[int, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as td:
        for N in sizes:
            r = measure(N, args.seed, args.budget, args.threads, Path(td))
            results.append(r)
            print(json.dumps(r) if args.json else row(r), flush=True)
        if not args.no_cli:
            print()
            print(CLI_HEADER)
            print("|" + "|".join("-" * (len(c)) for c in CLI_HEADER.split("|")[1:-1]) + "|")
            for r in results:
                for obj in ("paper", "bandwidth"):
                    c = measure_cli(Path(r["path"]), obj, args.threads, Path(td))
                    cli.append((r["N"], c))
                    print(json.dumps({"N": r["N"], **c}) if args.json else cli_row(r["N"], c))
    for N, c in cli:
        if N == CLI_N:
            ok = c["wall"] < CLI_S and c["peak_mib"] < CLI_MIB and c["file_mib"] < FILE_MIB
            print(
                f"target fdo plan N = {CLI_N} ({c['objective']}) under {CLI_S:g} s, "
                f"{CLI_MIB:g} MiB, file under {FILE_MIB:g} MiB: {'met' if ok else 'MISSED'} "
                f"({c['wall']:.1f} s, {c['peak_mib']:.0f} MiB, {c['file_mib']:.1f} MiB)"
            )
    load = os.getloadavg()[0]
    for r in results:
        if r["N"] == TARGET_N:
            total, cpu = sum(r["wall"]), sum(r["cpu"])
            verdict = "met" if total < TARGET_S else "MISSED"
            print(
                f"target N = {TARGET_N} under {TARGET_S:g} s: {verdict} ({total:.2f} s wall, "
                f"{cpu:.2f} s CPU, load average {load:.1f}: on a busy machine the wall time is "
                f"the CPU time plus the wait for a core)"
            )


if __name__ == "__main__":
    main()
