"""``fdo swarm up``: the whole swarm as separate OS processes over Zenoh."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from fdo.agent.methods import METHODS
from fdo.config.design import checked_method
from fdo.config.scenario import load_scenario, warn
from fdo.errors import InputError
from fdo.net.launcher import Swarm, SwarmOptions, swarm_up
from fdo.net.netns import check_available as check_netns
from fdo.net.nodeargs import CLOCKS
from fdo.net.nodes.common import RT_MAX
from fdo.study import figures as figs
from fdo.study.outputs import print_summary

app = typer.Typer(help="Run the observer as a swarm of processes.", no_args_is_help=True)


class _View:
    """The live view: sample time, each agent's error, each edge's message rate."""

    def __init__(self) -> None:
        self.last: tuple[float, dict[str, int]] | None = None
        self.rates: dict[str, float] = {}

    def render(self, sw: Swarm) -> Any:
        st = sw.status
        now = time.time()
        edges = st.get("edges", {})
        if self.last is not None and now - self.last[0] > 0.4:
            dt = now - self.last[0]
            self.rates = {e: (m - self.last[1].get(e, 0)) / dt for e, m in edges.items()}
            self.last = (now, dict(edges))
        elif self.last is None:
            self.last = (now, dict(edges))
        head = (
            f"[bold]{sw.sc.name}[/bold]  run {sw.run}  {sw.opts.clock} clock  "
            f"t = {st.get('t', 0.0):.2f} / {sw.sc.duration:g} s  "
            f"up {len(sw.up)}/{sum(p.role != 'router' for p in sw.procs)}  "
            f"({len(sw.procs)} processes)"
        )
        ta = Table(box=None)
        for c in ("agent", "sample", "error |x_hat - x|"):
            ta.add_column(c, justify="right")
        for i, a in sorted(st.get("agents", {}).items(), key=lambda kv: int(kv[0])):
            err = a.get("err")
            ta.add_row(i, str(a.get("k")), "-" if err is None else f"{err:.2e}")
        te = Table(box=None)
        te.add_column("edge")
        te.add_column("messages", justify="right")
        te.add_column("msg/s", justify="right")
        for e, m in edges.items():
            te.add_row(e, str(m), f"{self.rates.get(e, 0.0):.0f}")
        return Group(head, ta, te)


@app.command("up")
def up(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run directory for the outputs.")],
    clock: Annotated[
        str,
        typer.Option(
            help="virtual: deterministic, as fast as possible; wall: real time at the plant's rate."
        ),
    ] = "virtual",
    router: Annotated[
        bool, typer.Option("--router", help="Route everything through one fdo router process.")
    ] = False,
    netns: Annotated[
        bool,
        typer.Option(
            "--netns",
            help="Linux, root: each process (router included) in its own network namespace, "
            "joined by veth pairs to a bridge, all through the router over TCP.",
        ),
    ] = False,
    secure: Annotated[
        bool,
        typer.Option(
            "--secure",
            help="Mutual TLS on every link (a CA and a certificate per process, made for this "
            "run) and access control per process (docs/security.md).",
        ),
    ] = False,
    method: Annotated[str, typer.Option(help=f"Estimator: {', '.join(METHODS)}.")] = "kernel",
    run: Annotated[str | None, typer.Option(help="Run id (default: random).")] = None,
    live: Annotated[bool, typer.Option(help="Show the live view.")] = True,
    figures: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    rt_priority: Annotated[
        int,
        typer.Option(
            "--rt-priority",
            help="Wall clock: run every node at SCHED_FIFO priority N (the plant at N + 1), so "
            "that other load on the host cannot delay a sample; needs root or CAP_SYS_NICE "
            "(refused, a node runs as usual and the summary says so). 0: ordinary scheduling.",
        ),
    ] = 0,
) -> None:
    """Plan, start the plant, every agent and the recorder as processes, and collect the run."""
    if clock not in CLOCKS:
        raise InputError(f"expected one of {', '.join(CLOCKS)}, found {clock!r}", field="--clock")
    if not 0 <= rt_priority <= RT_MAX:
        raise InputError(
            f"expected a SCHED_FIFO priority 0-{RT_MAX} (the plant asks one above), "
            f"found {rt_priority}",
            field="--rt-priority",
        )
    if rt_priority and clock != "wall":
        raise InputError(
            "real-time scheduling is for --clock wall (virtual time waits for every message)",
            field="--rt-priority",
        )
    checked_method(method)
    sc = load_scenario(scenario)
    warn(sc.warnings)
    if netns:
        check_netns()  # before planning: say at once what is missing
    opts = SwarmOptions(
        clock=clock,
        method=method,
        router=router,
        run=run,
        figures=figures,
        netns=netns,
        secure=secure,
        rt_priority=rt_priority,
    )
    con = Console(stderr=True)
    if live and con.is_terminal:
        view = _View()
        with Live(console=con, refresh_per_second=4, transient=True) as lv:
            metrics = swarm_up(sc, out, opts, on_status=lambda sw: lv.update(view.render(sw)))
    else:
        metrics = swarm_up(sc, out, opts)
    print_summary(metrics, out)
    if figures and not figs.available():  # the recorder skipped them (metrics.json says so)
        print(f"fdo: figures {figs.NO_MATPLOTLIB}", file=sys.stderr)
    procs = metrics.extra.get("processes", [])
    names = [
        p["role"] if p["role"] in ("plant", "recorder", "router") else f"agent {p['id']}"
        for p in procs
    ]
    Console().print(
        f"{len(procs)} processes: "
        + ", ".join(f"{n} (pid {p['pid']})" for n, p in zip(names, procs, strict=True))
    )
