"""Writing a run directory: trace.npz, metrics.json, PNG figures, and the terminal summary."""

from __future__ import annotations

import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from fdo.config.scenario import Scenario
from fdo.engine.clock import DEADLINE
from fdo.engine.record import RunRecord
from fdo.study import figures as figs
from fdo.study.metrics import RunMetrics, error_norms, evaluate
from fdo.study.painter import FIGURE_JOBS, Painter
from fdo.types import Array

#: The figures of a run directory (``figures=True`` and matplotlib installed).
FIGURES = ("states.png", "errors.png")


def write_run(
    out: Path,
    sc: Scenario,
    run: RunRecord,
    engine: str = "simulate",
    extra: dict[str, Any] | None = None,
    figures: bool = True,
    reference: tuple[Array, dict[str, float]] | None = None,
    steady: tuple[float, float] | None = None,
    painter: Painter | None = None,
) -> RunMetrics:
    """Evaluate ``run`` and write every output into ``out``; returns the metrics.

    ``engine`` names the engine in metrics.json; ``extra`` adds top-level keys (what only a
    swarm knows); ``reference`` is the centralised Kalman reference when the caller has it
    already (a comparison runs several methods on one trajectory); ``steady`` the
    steady-state window in seconds. With a ``painter`` (:mod:`fdo.study.painter`) the
    figures are drawn by its process while the metrics are computed here.
    """
    out.mkdir(parents=True, exist_ok=True)
    skipped = figures and not figs.available()  # the slim image: everything but the PNGs
    if skipped:
        figures = False
        print(f"fdo: figures {figs.NO_MATPLOTLIB}", file=sys.stderr)
    draw = painter.draw if painter is not None else _draw_here
    fixed = sc.system.t_delta + sc.system.tau_bar
    if figures:  # needs nothing of the metrics: drawn while they are computed
        title = f"{sc.name} ({run.method}): true states and every agent's estimate"
        draw("states", out / FIGURES[0], run.t, run.x, run.xhat, fixed, title)
    # zlib lets go of the GIL: the trace compresses (0.4-0.8 s at N = 32) while the metrics run,
    # and while the errors figure is drawn (it needs the metrics' Kalman curve, not the trace).
    with ThreadPoolExecutor(1) as pool:
        trace = pool.submit(
            np.savez_compressed,
            out / "trace.npz",
            t=run.t,
            x=run.x,
            xhat=run.xhat,
            **run.netem.arrays(),
        )
        metrics = evaluate(sc, run, reference=reference, steady=steady)
        if figures:
            curves = {f"agent {i + 1}": e for i, e in enumerate(error_norms(run.xhat, run.x))}
            if metrics.kalman is not None:
                curves["centralised Kalman"] = np.linalg.norm(metrics.kalman.xhat - run.x, axis=1)
            draw(
                "errors",
                out / FIGURES[1],
                run.t,
                curves,
                fixed,
                f"{sc.name} ({run.method}): estimation error norms",
                # The run's faults as they happened (a loss outside the schedule too).
                [(f.at, f"{f.action} {f.target}") for f in (run.faults or sc.faults)] or None,
            )
        trace.result()
    metrics.engine = engine
    metrics.extra.update(extra or {})
    if skipped:
        metrics.extra["figures"] = figs.NO_MATPLOTLIB
    (out / "metrics.json").write_text(
        json.dumps(metrics.to_dict(), indent=1, allow_nan=False, default=_jsonable) + "\n"
    )
    if painter is not None and figures:
        painter.wait()
    return metrics


def _draw_here(name: str, *args: Any) -> None:
    FIGURE_JOBS[name](*args)


def _jsonable(v: object) -> object:
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _g(v: float | None, fmt: str = ".2e") -> str:
    return "-" if v is None else format(v, fmt)


def print_summary(metrics: RunMetrics, out: Path, console: Console | None = None) -> None:
    """The run's accuracy and traffic as a table on the terminal."""
    con = console or Console()
    t = Table(
        title=f"{metrics.scenario['name']} ({metrics.method}): "
        f"fixed time t_delta + tau_bar = {metrics.fixed_time:g} s"
    )
    for c in (
        "agent",
        "first estimate (s)",
        "max error after fixed time",
        "converged at (s)",
        "steady RMS",
        "messages in",
        "floats in",
    ):
        t.add_column(c, justify="right")
    for a in metrics.agents:
        acc = a.accuracy
        t.add_row(
            str(a.id),
            _g(acc.first_estimate_time, ".3f"),
            _g(acc.max_error_after_fixed_time),
            _g(acc.convergence_time, ".3f"),
            _g(acc.rms_steady),
            str(a.record.messages_received),
            str(a.record.floats_received),
        )
    if metrics.kalman is not None:
        k = metrics.kalman.accuracy
        t.add_row(
            "Kalman (centralised)",
            _g(k.first_estimate_time, ".3f"),
            _g(k.max_error_after_fixed_time),
            _g(k.convergence_time, ".3f"),
            _g(k.rms_steady),
            "-",
            "-",
        )
    con.print(t)
    tot = metrics.totals
    w0, w1 = metrics.steady_window
    con.print(
        f"traffic: {tot.messages} messages, {tot.floats_per_sending_sample:.3g} floats per "
        f"sample once sending ({tot.floats_per_sample:.3g} averaged over the run), "
        f"{tot.payload_bytes_per_second / 1e3:.1f} kB/s payload"
        + (f", {tot.lost} lost" if tot.lost else "")
        + f"; steady RMS over [{w0:g}, {w1:g}) s"
    )
    for f in metrics.extra.get("faults", []):
        con.print(
            f"fault: {f['action']} {f['target']} at {f['at']:g} s, detected at "
            f"{_g(f['detected_at'], 'g')} s, re-planned by {_g(f.get('replanned_at'), '.3f')} s, "
            f"recovered at {_g(f['recovered_at'], '.3f')} s"
            + (
                f"; cannot complete the state: agents {sorted(f['partial'])}"
                if f.get("partial")
                else ""
            )
            + (f"; routes beyond tau_bar: {f['long_routes']}" if f.get("long_routes") else "")
        )
    for line in realtime_lines(metrics):
        con.print(line, markup=False, highlight=False, soft_wrap=True)
    files = ["metrics.json", "trace.npz"] + [f for f in FIGURES if (out / f).exists()]
    con.print(f"outputs in [bold]{out}[/bold] ({', '.join(files)})")


def realtime_lines(metrics: RunMetrics) -> list[str]:
    """A wall-clock run's timing in the summary: deadline misses, latency, late messages, and
    the scheduling every process ran with (a refused ``--rt-priority`` named); none in
    virtual time, where a step waits for everything it needs."""
    if metrics.extra.get("clock") != "wall":
        return []
    recs = [a.record for a in metrics.agents]
    misses = [r.deadline_misses for r in recs]
    lat = [r.latency_ms for r in recs if r.latency_ms is not None]
    came = [r.arrival_ms for r in recs if r.arrival_ms is not None]
    pct = 100.0 * max(misses, default=0) / max(metrics.samples, 1)
    out = [
        f"real time: deadline misses (steps later than {DEADLINE * 1e3:g} ms) "
        f"{min(misses, default=0)}-{max(misses, default=0)} per agent of {metrics.samples} "
        f"samples (at most {pct:.2g} %)"
        + (
            f", latency p50 {max(x.p50 for x in lat):.3g} ms, p99 "
            f"{max(x.p99 for x in lat):.3g} ms (the worst agent's)"
            if lat
            else ""
        )
        + (
            f", of which the outputs' arrival p50 {max(x.p50 for x in came):.3g} ms, p99 "
            f"{max(x.p99 for x in came):.3g} ms"
            if came
            else ""
        )
        + f", {sum(r.late_messages for r in recs)} late messages"
    ]
    procs = [(f"agent {r.id}", r.process.scheduling, r.process.refused) for r in recs if r.process]
    for role in ("plant", "recorder"):
        p = (metrics.extra.get(role) or {}).get("process")
        if p:
            procs.append((role, str(p.get("scheduling", "other")), p.get("refused")))
    refused = [(name, why) for name, _, why in procs if why]
    fifo = [(name, s.split(":")[1]) for name, s, _ in procs if s.startswith("fifo:")]
    if fifo:
        by: dict[str, list[str]] = {}
        for name, prio in fifo:
            by.setdefault(prio, []).append(name)
        out.append(
            "scheduling: SCHED_FIFO "
            + "; ".join(
                f"{prio} ({', '.join(names)})"
                for prio, names in sorted(by.items(), key=lambda kv: int(kv[0]))
            )
        )
    if not fifo and not refused and max(misses, default=0) > 0.01 * metrics.samples:
        out.append(
            "hint: --rt-priority 10 (root or CAP_SYS_NICE) runs every node at SCHED_FIFO, so "
            "that other load on the host cannot delay a sample"
        )
    if refused:
        why = sorted({w for _, w in refused})
        out.append(
            f"note: real-time scheduling refused for {', '.join(n for n, _ in refused)} "
            f"({'; '.join(why)}): they ran with ordinary scheduling"
        )
    return out
