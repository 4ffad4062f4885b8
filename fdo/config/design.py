"""From a validated scenario to the plan every process loads (with the delay-route check)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from fdo.agent.core import Method
from fdo.agent.methods import check_method, make_method
from fdo.config.scenario import Scenario
from fdo.errors import InputError
from fdo.netem import check_routes
from fdo.topology import NoComplementarySet, Plan, build_plan, read_plan, write_plan
from fdo.topology.cnsets import DEFAULT_BUDGET, Objective
from fdo.topology.observability import cond2, unit_rows

#: Largest condition number of an agent's M_i (1 / float64's epsilon is 4.5e15).
MAX_COND_M = 1e14


def design(sc: Scenario, objective: Objective = "paper", budget: int = DEFAULT_BUDGET) -> Plan:
    """Algorithm 1 on the scenario; every CN route must stay within ``tau_bar``."""
    try:
        plan = build_plan(sc.system.A, sc.system.C, sc.system.adjacency, objective, budget)
    except NoComplementarySet as e:
        raise InputError(str(e), source=str(sc.path), field="graph.adjacency") from None
    for a in plan.agents:  # the cores invert M_i: it must be invertible in float64
        # Row by row: a row's scale (a sensor's units) costs the solve no accuracy.
        cond = cond2(unit_rows(a.M))
        if not cond <= MAX_COND_M:
            raise InputError(
                f"expected M_{a.id} = [T_{a.id}; T*] invertible in float64 (cond of its unit "
                f"rows <= {MAX_COND_M:.0e}), found cond = {cond:.3g} (rescale the states)",
                source=str(sc.path),
                field="system.A",
            )
    bad = check_routes(sc.netem, [f.route for f in plan.flows], sc.system.tau_bar, sc.system.dt)
    if bad:
        raise InputError("; ".join(bad), source=str(sc.path), field="network.tau_bar")
    if sc.fuse:  # [plan] fuse: extra rows by the exact noise map (config/noise.py)
        from fdo.config.noise import fuse_for

        plan = fuse_for(sc, plan)
    return plan


def rate_edge_loads(sc: Scenario, plan: Plan) -> dict[tuple[int, int], float]:
    r"""Average floats per sample on every used edge at the scenario's sending rates.

    .. math:: \mathrm{load}(u, v) = \sum_j |U_j(u, v)| / g_j

    with ``g_j`` origin ``j``'s period ``send_every`` (periodic), or its heartbeat ``H``
    (event-triggered: the floor, what it sends when nothing drifts; the run counts the rest).

    Parameters
    ----------
    sc : the scenario (its ``[rate]`` policies).
    plan : the plan designed from it.

    Returns
    -------
    ``{(u, v): floats per sample}``; ``plan.edge_loads()`` when every agent sends every sample.
    """
    spec = sc.system
    load: dict[tuple[int, int], float] = {}
    for j, tree in plan.trees.items():
        g = spec.rate_of(j).max_gap
        for e, r in tree.rows.items():
            load[e] = load.get(e, 0.0) + len(r) / g
    return load


def plan_extra(sc: Scenario, plan: Plan | None = None) -> dict[str, Any]:
    """What the plan file records besides the plan: the scenario, the times, the rates.

    ``fixed_time`` is :attr:`Scenario.fixed_time` (``t_delta + tau_bar``, plus ``(m - 1) dt``
    at a reduced rate). With a ``[rate]`` section and ``plan``, ``rate`` gives each agent's
    policy and the average floats per sample (:func:`rate_edge_loads`).
    """
    out: dict[str, Any] = {
        "scenario": {"name": sc.name, "hash": sc.hash, "path": str(sc.path)},
        "tau_bar": sc.system.tau_bar,
        "t_delta": sc.system.t_delta,
        "fixed_time": sc.fixed_time,
    }
    if sc.system.rate and plan is not None:
        loads = rate_edge_loads(sc, plan)
        out["rate"] = {
            "agents": [{"id": i, **dataclasses.asdict(p)} for i, p in enumerate(sc.system.rate, 1)],
            "edge_floats_per_sample": [
                {"src": u, "dst": v, "floats": f} for (u, v), f in sorted(loads.items())
            ],
            "floats_per_sample": sum(loads.values()),
            "event_floor": any(p.event for p in sc.system.rate),
        }
    return out


def save_plan(sc: Scenario, plan: Plan, path: Path) -> None:
    write_plan(plan, path, plan_extra(sc, plan))


def load_plan_for(sc: Scenario, path: Path | None) -> Plan:
    """Read a plan file and check that it was made from this very scenario.

    With no file (``path`` None) the plan is designed here: :func:`design` is deterministic,
    so every process that designs it from the same scenario gets the same plan (containers
    then need no one-shot plan job before they start).
    """
    if path is None:
        return design(sc)
    try:
        plan, raw = read_plan(path)
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"not a readable fdo plan ({e})", source=str(path)) from None
    h = raw.get("scenario", {}).get("hash")
    if h != sc.hash:
        raise InputError(
            f"expected a plan made from {sc.path} (hash {sc.hash}), found one for hash {h}",
            source=str(path),
            field="scenario.hash",
        )
    return plan


def checked_method(name: str, field: str = "--method") -> str:
    """``name`` if :func:`~fdo.agent.methods.check_method` accepts it, else an :class:`InputError`.

    Parameters
    ----------
    name : the method name as given.
    field : the option it came from (``--method``, ``--methods``), named in the error line.

    Returns
    -------
    The name, unchanged.
    """
    try:
        return check_method(name, field)
    except ValueError as e:
        fld, _, rest = str(e).partition(": ")
        raise InputError(rest, field=fld) from None


def method_for(sc: Scenario, plan: Plan, name: str) -> Method:
    """The estimation method ``name`` designed for this scenario; bad options are input errors.

    The baselines design their gains here (pole placement, Lyapunov equations) and reject
    unusable ``[baselines.*]`` values with the field's name.
    """
    checked_method(name)
    try:
        return make_method(name, sc.system, plan)
    except ValueError as e:
        msg = str(e)
        fld, _, rest = msg.partition(": ")
        if rest and fld.startswith("baselines."):
            raise InputError(rest, source=str(sc.path), field=fld) from None
        raise InputError(msg, source=str(sc.path)) from None
