"""``fdo tune``: per-agent kernel parameters from the exact noise map, as a tuned scenario."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from fdo.config.scenario import load_scenario, warn
from fdo.config.tomlwrite import dumps
from fdo.config.tuning import GRID, tune, tuned_doc


def tune_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Where to write the tuned scenario.")],
    sweeps: Annotated[int, typer.Option(help="Passes of coordinate descent over the agents.")] = 1,
) -> None:
    """Choose omega_h, omega_bar per agent minimising the expected steady-state noise RMS.

    The expected RMS is computed from the exact linear noise map over the 10-20 s window (no
    trial runs); Gamma(t_delta) stays well conditioned, so the estimate stays exact without
    noise. The row weights of a fused plan ([plan] fuse) follow from the parameters.
    """
    from fdo.errors import InputError

    if sweeps < 1:
        raise InputError(f"expected at least 1, found {sweeps}", field="--sweeps")
    sc = load_scenario(scenario)
    warn(sc.warnings)
    if sc.output_noise.bound <= 0:
        raise InputError("expected output noise to tune against, found none", field="noise.output")
    res = tune(sc, GRID, sweeps)
    text = (
        f"# Tuned by `fdo tune {scenario}`: expected steady-state noise RMS (10-20 s) per agent\n"
        f"# before {', '.join(f'{v:.3g}' for v in res.before)}\n"
        f"# after  {', '.join(f'{v:.3g}' for v in res.after)}\n" + dumps(tuned_doc(sc, res))
    )
    out.write_text(text)
    t = Table(title=f"{sc.name}: expected noise RMS over 10-20 s ({res.evaluations} evaluations)")
    for col in ("agent", "omega_h", "omega_bar", "before", "after"):
        t.add_column(col, justify="left" if col == "omega_h" else "right")
    for i, (om, wb, b, a) in enumerate(
        zip(res.omega, res.omega_bar, res.before, res.after, strict=True), 1
    ):
        t.add_row(str(i), ", ".join(f"{w:g}" for w in om), f"{wb:g}", f"{b:.3g}", f"{a:.3g}")
    con = Console()
    con.print(t)
    con.print(f"tuned scenario written to [bold]{out}[/bold]")
