"""``fdo simulate``: every agent in one process, messages through the netem model."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from fdo.agent.methods import METHODS
from fdo.config.design import checked_method
from fdo.config.scenario import Scenario, load_scenario, warn
from fdo.engine.record import RunRecord
from fdo.study.engines import InProcess
from fdo.study.figures import available
from fdo.study.outputs import print_summary, write_run
from fdo.study.painter import Painter

#: Runs with more agent-steps than this get a progress bar.
PROGRESS_ABOVE = 20_000


def _run_with_progress(
    sc: Scenario, method: str, show_progress: bool = True, workers: int = 1
) -> RunRecord:
    """Run ``method`` in process, with a progress bar on stderr for long runs."""
    checked_method(method)
    if not show_progress or sc.K * sc.system.N < PROGRESS_ABOVE:
        return InProcess(workers=workers).run(sc, method)
    with Progress(
        TextColumn("[bold]simulate[/bold] {task.description}"),
        BarColumn(),
        TextColumn("t = {task.fields[t]:.2f} s"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as prog:
        task = prog.add_task(f"{sc.name} ({method})", total=sc.K, t=0.0)

        def tick(k: int) -> None:
            prog.update(task, completed=k + 1, t=k * sc.system.dt)

        return InProcess(workers=workers, progress=tick).run(sc, method)


def simulate_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run directory for the outputs.")],
    method: Annotated[str, typer.Option(help=f"Estimator: {', '.join(METHODS)}.")] = "kernel",
    figures: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    workers: Annotated[
        int,
        typer.Option(
            min=1,
            help=(
                "Processes to spread the agents over (the same estimates for any number); "
                "on 2 cores it pays from about 16 agents, below that start-up costs more."
            ),
        ),
    ] = 1,
) -> None:
    """Run every agent in one process (virtual time) and write trace, metrics and figures.

    ``--workers W`` spreads the agents over W processes (the same estimates and counts)."""
    sc = load_scenario(scenario)
    warn(sc.warnings)
    if workers > 1 and sc.faults:
        warn(["--workers: a run with [[faults]] runs in one process (its epochs re-plan all)"])
    # Figures: matplotlib is imported by the painter's process while the run goes on.
    with Painter() if figures and available() else nullcontext() as painter:
        run = _run_with_progress(sc, method, workers=workers)
        metrics = write_run(out, sc, run, "simulate", figures=figures, painter=painter)
    print_summary(metrics, out)
