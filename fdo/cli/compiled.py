"""``fdo compiled``: build, check or remove the optional compiled per-sample path (mypyc)."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer

from fdo import compiled
from fdo.cli.app import debug
from fdo.errors import RunError


class Action(StrEnum):
    build = "build"
    status = "status"
    clean = "clean"


def compiled_cmd(
    action: Annotated[
        Action,
        typer.Argument(help="build: compile it (about a minute); status: is it used; clean."),
    ] = Action.status,
) -> None:
    """The per-sample modules compiled with mypyc: the same bits, less interpreter per call.

    Optional: without a build, or with one made from other sources, fdo runs pure Python.
    Building needs a C compiler, Python's headers, mypy and setuptools (the fast extra).
    """
    if action is Action.build:
        typer.echo(f"compiling {len(compiled.MODULES)} modules into {compiled.build_dir()} ...")
        try:
            b = compiled.build()
        except compiled.BuildError as e:
            if debug() and e.detail:
                typer.echo(e.detail, err=True)
            raise RunError(f"compiled build: {e}") from None
        typer.echo(f"done: {b.reason}; new processes use it")
    elif action is Action.status:
        b = compiled.status()
        typer.echo(("used: " if b.usable else "not used: ") + b.reason)
    else:
        typer.echo(f"removed {compiled.build_dir()}" if compiled.clean() else "no build to remove")
