"""``fdo compose SCENARIO``: a docker compose file for the scenario (stdout, or --out FILE)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from fdo.config.scenario import load_scenario, warn
from fdo.net.compose import compose_yaml


def compose_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Write the compose file here (default: stdout). Host paths in it are relative "
            "to this file's directory (to the current directory for stdout).",
        ),
    ] = None,
) -> None:
    """Docker compose: a plan job, a router, one service per agent, the plant, the recorder."""
    sc = load_scenario(scenario)
    warn(sc.warnings)
    text = compose_yaml(sc, out.parent if out is not None else Path.cwd())
    if out is None:
        typer.echo(text, nl=False)
        return
    out.write_text(text)
    Console(stderr=True).print(f"compose file written to [bold]{out}[/bold]")
