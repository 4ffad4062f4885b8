"""``fdo plan``: the offline design (Algorithm 1) as a table, JSON, or the plan file."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from fdo.config.design import design, plan_extra, save_plan
from fdo.config.scenario import Scenario, load_scenario, warn
from fdo.topology import Plan, plan_to_dict
from fdo.topology.cnsets import OBJECTIVES, Objective


def plan(
    scenario: Annotated[Path, typer.Argument(help="Scenario file (TOML).")],
    json_out: Annotated[bool, typer.Option("--json", help="Print only the plan as JSON.")] = False,
    objective: Annotated[
        str,
        typer.Option(
            help=(
                "paper: minimal CN sets (Algorithm 1); bandwidth: fewest floats on the edges "
                "as the swarm sends them (shared relays, rows chosen jointly); float-hops: "
                "per agent, fewest rows x hops."
            )
        ),
    ] = "paper",
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write the plan file every process loads.")
    ] = None,
    fuse: Annotated[
        bool,
        typer.Option(
            "--fuse", help="More rows than the minimum, weighted least squares ([plan] fuse)."
        ),
    ] = False,
) -> None:
    """Design the data-exchange scheme: CN sets, rows T*, routes and per-edge load."""
    from fdo.errors import InputError

    obj = next((o for o in OBJECTIVES if o == objective), None)
    if obj is None:
        raise InputError(
            f"expected one of {', '.join(OBJECTIVES)}, found {objective!r}", field="--objective"
        )
    sc = load_scenario(scenario)
    warn(sc.warnings)
    if fuse:
        sc = dataclasses.replace(sc, fuse=True)
    p = design(sc, obj)
    # One comparison line: the paper rule against the bandwidth objective, and back.
    other_obj: Objective = "paper" if obj == "bandwidth" else "bandwidth"
    other = design(dataclasses.replace(sc, fuse=False), other_obj)
    extra: dict[str, Any] = plan_extra(sc, p)
    extra["comparison"] = {other.objective: _totals(other)}
    acc = accuracy(sc, obj) if sc.output_noise.bound > 0 or sc.fuse else None
    if acc is not None:
        extra["accuracy"] = acc
    if out is not None:
        save_plan(sc, p, out)
    if json_out:
        typer.echo(json.dumps(plan_to_dict(p, extra), separators=(",", ":")))
        return
    _print_tables(sc.name, p, other)
    if "rate" in extra:  # [rate]: rows go out less often (docs/scenario.md)
        r = extra["rate"]
        how = "at least (heartbeats; the trigger adds)" if r["event_floor"] else "on average"
        Console().print(
            f"\\[rate]: {r['floats_per_sample']:.4g} floats per sample {how} over the edges "
            f"(this plan sends {p.proposed_floats_per_sample} every sample); fixed time "
            f"t_delta + tau_bar + (m - 1) dt = {extra['fixed_time']:g} s"
        )
    if acc is not None:
        _print_accuracy(acc)
    if out is not None:
        Console(stderr=True).print(f"plan written to [bold]{out}[/bold]")


def accuracy(sc: Scenario, obj: Objective) -> dict[str, Any]:
    """Expected noise RMS (exact noise map, steady window) and inflow, minimal and fused."""
    from fdo.agent.noise_map import STEADY
    from fdo.config.noise import expected_noise_rms, output_var

    out: dict[str, Any] = {
        "window": list(STEADY),
        "reconstruction": sc.system.reconstruction,
        "noise_std": float(np.sqrt(output_var(sc))) if sc.output_noise.bound > 0 else 1.0,
    }
    for name, f in (("minimal", False), ("fused", True)):
        p = design(dataclasses.replace(sc, fuse=f), obj)
        rms = expected_noise_rms(sc, p)
        out[name] = {
            "agents": [
                {"id": a.id, "inflow_floats": a.inflow_floats, "noise_rms": v}
                for a, v in zip(p.agents, rms, strict=True)
            ],
            "proposed_floats_per_sample": p.proposed_floats_per_sample,
        }
    return out


def _print_accuracy(acc: dict[str, Any]) -> None:
    w = acc["window"]
    t = Table(
        title=(
            f"Expected noise RMS over {w[0]:g}-{w[1]:g} s (exact noise map, {acc['reconstruction']}"
            f" reconstruction, output noise std {acc['noise_std']:.3g})"
        )
    )
    for col in ("agent", "minimal: inflow", "noise RMS", "fused: inflow", "noise RMS "):
        t.add_column(col, justify="right")
    for a, b in zip(acc["minimal"]["agents"], acc["fused"]["agents"], strict=True):
        t.add_row(
            str(a["id"]),
            str(a["inflow_floats"]),
            f"{a['noise_rms']:.3g}",
            str(b["inflow_floats"]),
            f"{b['noise_rms']:.3g}",
        )
    m, f = acc["minimal"]["proposed_floats_per_sample"], acc["fused"]["proposed_floats_per_sample"]
    t.add_row("[bold]edges[/bold]", f"[bold]{m}[/bold]", "", f"[bold]{f}[/bold]", "")
    Console().print(t)


def _totals(p: Plan) -> dict[str, int]:
    return {
        "proposed_floats_per_sample": p.proposed_floats_per_sample,
        "inflow_bound_floats_per_sample": p.inflow_bound,
        "unicast_floats_per_sample": p.unicast_floats_per_sample,
        "float_hops_per_sample": p.float_hops,
        "edges_used": p.edges_used,
    }


def _print_tables(name: str, p: Plan, other: Plan) -> None:
    con = Console()
    t = Table(title=f"{name}: CN sets ({p.objective} objective), n = {p.n}")
    for col in (
        "agent",
        "n_i",
        "P",
        "CN set",
        "exact",
        "rows from each member",
        "routes",
        "inflow floats/sample",
        "cond(M_i)",
    ):
        t.add_column(
            col, justify="right" if col in ("n_i", "P", "inflow floats/sample") else "left"
        )
    for a in p.agents:
        if a.full_state:
            t.add_row(
                str(a.id),
                str(a.n_i),
                "0",
                "-",
                "yes",
                "observes the full state: no CN set needed",
                "-",
                "0",
                f"{a.cond_M:.3g}",
            )
            continue
        rows = "; ".join(f"{j}: {list(r)}" for j, r in a.rows.items())
        routes = "; ".join("->".join(map(str, r)) for r in a.routes.values())
        t.add_row(
            str(a.id),
            str(a.n_i),
            str(a.P),
            "{" + ", ".join(map(str, a.cn)) + "}",
            "yes" if a.exact else ("local optimum" if p.objective == "bandwidth" else "greedy"),
            rows,
            routes,
            str(a.inflow_floats),
            f"{a.cond_M:.3g}",
        )
    con.print(t)
    e = Table(title="Per-edge load (floats per sample, as the swarm sends them)")
    e.add_column("edge")
    e.add_column("proposed (shared)", justify="right")
    e.add_column("unicast", justify="right")
    e.add_column("Luenberger-type", justify="right")
    uni = p.unicast_edge_loads()
    for (s, d), f in p.edge_loads().items():
        e.add_row(f"{s} -> {d}", str(f), str(uni[(s, d)]), str(p.n))
    tot, lu, lb = p.proposed_floats_per_sample, p.luenberger_floats_per_sample, p.inflow_bound
    e.add_row(
        "[bold]total[/bold]",
        f"[bold]{tot}[/bold]",
        f"[bold]{p.unicast_floats_per_sample}[/bold]",
        f"[bold]{lu}[/bold]",
    )
    e.add_row("inflow bound sum_i (n - n_i)", str(lb), "", "")
    con.print(e)
    con.print(
        f"proposed / Luenberger-type = {tot}/{lu} = {tot / max(1, lu):.3f}; total {tot} beside "
        f"the inflow bound {lb} ({tot / max(1, lb):.3f}x of it); each origin's rows cross an "
        f"edge once (shared relays), one bundle per used edge per sample: {p.edges_used} "
        f"messages per sample; unicast relaying would send {p.unicast_floats_per_sample}"
    )
    if p.objective == "bandwidth":
        proof = (
            "proven optimal"
            if all(a.exact for a in p.agents)
            else "a local optimum (no agent alone can do better; not proven optimal)"
        )
        con.print(f"bandwidth objective, rows chosen jointly: {proof}")
    con.print(
        f"{other.objective} objective: {other.proposed_floats_per_sample} floats per sample on "
        f"the edges (this plan: {tot})"
    )
