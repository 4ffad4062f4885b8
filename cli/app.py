"""The ``fdo`` command line: one typer app, one module per command."""

from __future__ import annotations

import functools
import os
import sys
import traceback
from typing import Any

# One BLAS thread: fdo's matrices are tiny (threads only contend on 2 cores), and every
# process, in process or in a swarm, then runs the same single-threaded kernels.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import typer

from fdo.errors import InputError, Interrupted, RunError

app = typer.Typer(
    name="fdo",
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


def _register() -> None:
    from fdo.cli import compare, compose, generate, nodes, plan, simulate, swarm, tune

    app.command("plan")(plan.plan)
    app.command("simulate")(simulate.simulate_cmd)
    app.add_typer(swarm.app, name="swarm")
    app.command("compare")(compare.compare_cmd)
    app.command("generate")(generate.generate_cmd)
    app.command("plant")(nodes.plant_cmd)
    app.command("agent")(nodes.agent_cmd)
    app.command("recorder")(nodes.recorder_cmd)
    app.command("router")(nodes.router_cmd)
    app.command("compose")(compose.compose_cmd)
    app.command("tune")(tune.tune_cmd)


_register()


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
