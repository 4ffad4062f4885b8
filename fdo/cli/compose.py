"""``fdo compose SCENARIO``: a compose file (or ``--stack``: a swarm stack file), or a run.

Without ``--run`` it writes the file (stdout, or ``--out FILE``). With ``--run --out DIR`` it
runs the scenario in containers from start to finish (net/dockerrun.py) and exits with the
recorder's code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from fdo.config.scenario import load_scenario, warn
from fdo.errors import InputError
from fdo.net.compose import compose_yaml, stack_yaml
from fdo.net.nodeargs import CLOCKS


def compose_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Without --run: write the file here (default: stdout); host paths in it are "
            "relative to its directory. With --run: the run directory to copy the outputs to.",
        ),
    ] = None,
    stack: Annotated[
        bool, typer.Option("--stack", help="A stack file for docker stack deploy (swarm mode).")
    ] = False,
    run: Annotated[
        bool,
        typer.Option(
            "--run", help="Run it: build if needed, up, wait for the recorder, copy out, down."
        ),
    ] = False,
    image: Annotated[str, typer.Option("--image", help="The image every service runs.")] = (
        "fdo:0.1.0"
    ),
    base: Annotated[
        str | None, typer.Option("--base", help="Base image to build on (--build-arg BASE).")
    ] = None,
    wheels: Annotated[
        Path | None,
        typer.Option("--wheels", help="A wheelhouse (pip wheel . -w DIR): build offline."),
    ] = None,
    rebuild: Annotated[
        bool, typer.Option("--rebuild", help="Build the image even if it exists.")
    ] = False,
    run_id: Annotated[str | None, typer.Option("--run-id", help="Run id (FDO_RUN).")] = None,
    clock: Annotated[str, typer.Option("--clock", help="virtual or wall.")] = "virtual",
    method: Annotated[str, typer.Option("--method", help="Estimator of the agents.")] = "kernel",
    timeout: Annotated[
        float, typer.Option("--timeout", help="Give up on the recorder after so many seconds.")
    ] = 600.0,
) -> None:
    """Containers: a router, one service per agent, the plant and the recorder (one image)."""
    sc = load_scenario(scenario)
    warn(sc.warnings)
    if sc.faults:
        # The nodes plan by the schedule, and only fdo swarm up's launcher carries it out:
        # under compose nobody would kill or restart anything (in virtual time a restart's
        # sample would wait for a new process forever).
        raise InputError(
            "expected no [[fault]] schedule in a container deployment: only fdo swarm up "
            "carries one out (it sends the signals and restarts the processes)",
            source=str(scenario),
            field="fault[1]",
        )
    if not run:
        make = stack_yaml if stack else compose_yaml
        text = make(sc, out.parent if out is not None else Path.cwd())
        if out is None:
            typer.echo(text, nl=False)
            return
        out.write_text(text)
        Console(stderr=True).print(f"{'stack' if stack else 'compose'} file written to {out}")
        return
    from fdo.net import dockerrun

    if out is None:
        raise InputError("--run needs --out DIR for the outputs", field="--out")
    if clock not in CLOCKS:
        raise InputError(f"expected one of {', '.join(CLOCKS)}, found {clock!r}", field="--clock")
    if wheels is not None and not wheels.is_dir():
        raise InputError("no such directory", field="--wheels", source=str(wheels))
    opts = dockerrun.RunOptions(
        image=image,
        base=base,
        wheels=wheels,
        rebuild=rebuild,
        run=run_id,
        clock=clock,
        method=method,
        timeout=timeout,
    )
    go = dockerrun.stack_run if stack else dockerrun.compose_run
    raise typer.Exit(go(sc, out, opts))
