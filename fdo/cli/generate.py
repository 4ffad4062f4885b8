"""``fdo generate``: write a random valid scenario (see :mod:`fdo.config.generate`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from fdo.config.generate import generate_scenario
from fdo.errors import InputError


def generate_cmd(
    N: Annotated[int, typer.Argument(help="Number of agents (at least 2).")],
    seed: Annotated[int, typer.Option("--seed", help="Random seed (>= 0).")] = 0,
    duration: Annotated[
        float, typer.Option("--duration", help="Run length in seconds (plant.duration).")
    ] = 5.0,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Write the scenario here instead of to stdout."),
    ] = None,
) -> None:
    """Generate a random scenario: N agents, about N/2 states, out-degree 2-3, orders <= 4."""
    try:
        text = generate_scenario(N, seed, duration=duration)
    except ValueError as e:
        fld, _, msg = str(e).partition(": ")
        names = {"N": "N", "seed": "--seed", "duration": "--duration"}
        raise InputError(msg or str(e), field=names.get(fld, fld)) from None
    if out is None:
        sys.stdout.write(text)
        return
    try:
        out.write_text(text)
    except OSError as e:
        raise InputError(f"cannot write the file: {e.strerror}", source=str(out)) from None
    typer.echo(f"scenario written to {out}", err=True)
