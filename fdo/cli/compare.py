"""``fdo compare``: every method on the same plant, noise, graph and delays, and the report."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from fdo.config.design import checked_method
from fdo.config.scenario import load_scenario, warn
from fdo.errors import InputError
from fdo.study import figures


def compare_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Directory for the report.")],
    methods: Annotated[str, typer.Option(help="Comma-separated methods to compare.")] = (
        "kernel,luenberger,finite-time"
    ),
    swarm: Annotated[
        bool,
        typer.Option(
            "--swarm", help="Run every method as a real swarm (also measures wire bytes)."
        ),
    ] = False,
    variants: Annotated[
        bool,
        typer.Option(
            "--variants",
            help=(
                "Run the paper's cases: delay-free, delayed, delayed and noisy, and a random "
                "delay uniform in [0, tau_bar]."
            ),
        ),
    ] = False,
    noisy_duration: Annotated[
        float,
        typer.Option(help="Least duration (s) of the noisy case; RMS over its last half."),
    ] = 20.0,
    rates: Annotated[
        bool,
        typer.Option(
            "--rates",
            help=(
                "Also run the rate study: the kernel method at send_every = 1, 2, 5, 10, 20, "
                "50 and event-triggered, payload bytes against steady-state RMS on the noisy "
                "case (--noisy-duration)."
            ),
        ),
    ] = False,
) -> None:
    """Compare methods side by side: report.md with the paper's figures, bandwidth.json."""
    from fdo.study.compare import in_process, run_variant, variants_of
    from fdo.study.engines import Engine
    from fdo.study.report import write_report

    names = [m.strip() for m in methods.split(",") if m.strip()]
    for m in names:
        checked_method(m, "--methods")
    sc = load_scenario(scenario)
    warn(sc.warnings)
    con = Console(stderr=True)
    t0 = time.perf_counter()
    if not noisy_duration > 0:
        raise InputError(
            f"expected a number > 0, found {noisy_duration:g}", field="--noisy-duration"
        )
    if not figures.available():  # the slim install: the report's tables, not its PNGs
        print(f"fdo: figures {figures.NO_MATPLOTLIB}", file=sys.stderr)
    cases = variants_of(sc, out, noisy_duration) if variants else [("scenario", sc.name, sc)]
    engine: Engine = in_process
    if swarm:
        from fdo.net.engine import SwarmEngine

        engine = SwarmEngine()
    runs = []
    for key, title, vsc in cases:
        runs.append(
            run_variant(
                key,
                title,
                vsc,
                names,
                out,
                engine,
                progress=lambda s: con.print(
                    f"[dim]running {s}" + (" (swarm)" if swarm else "") + "[/dim]"
                ),
            )
        )
    study = None
    if rates:
        from fdo.study.rates import run_rates

        study = run_rates(
            sc,
            out,
            engine,
            noisy_duration,
            progress=lambda s: con.print(
                f"[dim]running {s}" + (" (swarm)" if swarm else "") + "[/dim]"
            ),
        )
    bw = write_report(out, runs, swarm, study)
    (out / "bandwidth.json").write_text(json.dumps(bw, indent=1) + "\n")
    con.print(
        f"compared {', '.join(names)} on {len(runs)} case(s) in {time.perf_counter() - t0:.1f} s"
    )
    Console().print(
        f"report in [bold]{out / 'report.md'}[/bold], bandwidth in "
        f"[bold]{out / 'bandwidth.json'}[/bold]"
    )
