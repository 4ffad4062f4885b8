"""The ``fdo`` command line: one typer app, one module per command."""

from __future__ import annotations

import functools
import importlib
import os
import sys
import traceback
from typing import Any

# One BLAS thread: fdo's matrices are tiny (threads only contend on 2 cores), and every
# process, in process or in a swarm, then runs the same single-threaded kernels.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import typer
import typer.main
from typer.core import TyperGroup

from fdo.errors import InputError, Interrupted, RunError

#: Every command, in the order of ``fdo --help``: its module under ``fdo.cli`` and the function
#: (or sub-app) there. A module is imported when its command runs or a help lists it, so that
#: ``fdo simulate`` does not import what only the network commands use (Zenoh, the launcher,
#: cryptography, psutil: 0.18 s of the CLI's 1.0 s start-up here).
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("plan", "plan"),
    "simulate": ("simulate", "simulate_cmd"),
    "swarm": ("swarm", "app"),
    "compare": ("compare", "compare_cmd"),
    "generate": ("generate", "generate_cmd"),
    "plant": ("nodes", "plant_cmd"),
    "agent": ("nodes", "agent_cmd"),
    "recorder": ("nodes", "recorder_cmd"),
    "router": ("nodes", "router_cmd"),
    "compose": ("compose", "compose_cmd"),
    "tune": ("tune", "tune_cmd"),
    "compiled": ("compiled", "compiled_cmd"),
}


@functools.cache
def load_command(name: str) -> Any:
    """The click command ``fdo NAME`` (typer's own click from 0.26 on), built once."""
    module, attr = COMMANDS[name]
    obj = getattr(importlib.import_module(f"fdo.cli.{module}"), attr)
    cmd: Any
    if isinstance(obj, typer.Typer):  # a group of its own (fdo swarm ...)
        cmd = typer.main.get_group(obj)
    else:
        one = typer.Typer()
        one.command(name)(obj)
        cmd = typer.main.get_command(one)
    cmd.name = name
    return cmd


class _Commands(TyperGroup):
    """The root group: the commands of :data:`COMMANDS`, each loaded when it is asked for."""

    def list_commands(self, ctx: Any) -> list[str]:
        return [*super().list_commands(ctx), *COMMANDS]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is None and cmd_name in COMMANDS:
            cmd = load_command(cmd_name)
        return cmd


app = typer.Typer(
    name="fdo",
    cls=_Commands,
    help=(
        "Fixed-time convergent distributed observers of linear systems, "
        "on a real network (Eclipse Zenoh).\n\n"
        "Start with: fdo plan examples/paper.toml, then fdo simulate or fdo swarm up."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
_state = {"debug": False}


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
) -> None:
    _state["debug"] = debug


def debug() -> bool:
    """Whether ``fdo --debug`` was given: commands then show what they would otherwise sum up."""
    return _state["debug"]


@functools.cache
def command() -> Any:
    """The click command of :data:`app`, built once: typer builds it anew on every call, about
    50 ms here, and a node forked from the zygote (net/zygote.py) reuses the zygote's."""
    from typer.main import get_command

    return get_command(app)


def main() -> None:
    """Console entry point: one clear line per error, exit 2 for bad input, 1 for failed runs."""
    try:
        command()()
    except InputError as e:
        if _state["debug"]:
            traceback.print_exc()
        print(f"fdo: error: {e}", file=sys.stderr)
        sys.exit(2)
    except Interrupted as e:
        print(f"fdo: interrupted: {e}", file=sys.stderr)
        sys.exit(130)
    except RunError as e:
        if _state["debug"]:
            traceback.print_exc()
        print(f"fdo: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("fdo: interrupted", file=sys.stderr)
        sys.exit(130)
