"""Side-by-side runs of several methods on the same plant trajectory, noise, graph and delays.

In process (default) the trajectory and outputs are recorded once and every method runs on
them through the same netem model; with ``swarm=True`` every method runs as a real swarm
(each regenerates the same trajectory and noise from the scenario's seed), which also measures
wire bytes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.engine.inprocess import simulate
from fdo.net.launcher import SwarmOptions, swarm_up
from fdo.study.metrics import kalman_reference
from fdo.study.outputs import write_run
from fdo.topology.observability import Array

#: The noisy variant runs at least this long, so that every method has settled in the window
#: the steady-state RMS is taken over (the last half: 10-20 s; issue 14).
NOISY_DURATION = 20.0
#: The paper's noise (Section V), used by the noisy variant when the scenario has none.
PAPER_NOISE = {
    "output": {"kind": "uniform", "bound": 0.2},
    "process": {"kind": "sine", "amplitude": 0.1, "omega": 50.0},
}


@dataclass
class MethodResult:
    method: str
    metrics: dict[str, Any]
    t: Array
    x: Array
    xhat: Array
    starts: dict[tuple[int, int], int]  # first sample each edge carries traffic
    design: dict[str, Any] | None = None


@dataclass
class Variant:
    """One scenario, every method run on it."""

    key: str
    title: str
    scenario: Scenario
    results: dict[str, MethodResult] = field(default_factory=dict)
    kalman: dict[str, Any] | None = None
    kalman_xhat: Array | None = None


def variants_of(
    sc: Scenario, out: Path, noisy_duration: float = NOISY_DURATION
) -> list[tuple[str, str, Scenario]]:
    """The paper's cases built from one scenario: delay-free, delayed, delayed and noisy, and
    the other reading of "uniform delay with upper bound tau_bar": a random delay uniform in
    ``[0, tau_bar]`` (noise-free).

    Each is written as ``out/<key>/scenario.toml`` (the processes of a swarm load it from there).
    The noisy case keeps the scenario's noise, or adds the paper's (outputs uniform in
    [-0.2, 0.2], 0.1 sin(50 t) on every state) when it has none, and runs for at least
    ``noisy_duration``.
    """
    base = copy.deepcopy(sc.doc)
    base.pop("noise", None)
    free = copy.deepcopy(base)
    free["network"] = {"tau_bar": 0.0, "delay": {"profile": "constant", "value": 0.0}}
    noisy = copy.deepcopy(base)
    noisy["noise"] = copy.deepcopy(sc.doc["noise"]) if sc.noisy else copy.deepcopy(PAPER_NOISE)
    noisy["plant"]["duration"] = max(sc.duration, noisy_duration)
    uniform = copy.deepcopy(base)
    uniform["network"] = {
        "tau_bar": sc.tau_bar,
        "delay": {"profile": "uniform", "low": 0.0, "high": sc.tau_bar},
    }
    cases = [
        ("delay-free", "delay-free and noise-free", free),
        ("delayed", f"delayed (tau_bar = {sc.tau_bar:g} s), noise-free", base),
        ("noisy", f"delayed (tau_bar = {sc.tau_bar:g} s) and noisy", noisy),
    ]
    if sc.tau_bar > 0:
        cases.append(
            ("uniform-delay", f"random delay uniform in [0, {sc.tau_bar:g}] s, noise-free", uniform)
        )
    res = []
    for key, title, doc in cases:
        doc["name"] = f"{sc.name}-{key}"
        d = out / key
        d.mkdir(parents=True, exist_ok=True)
        path = d / "scenario.toml"
        path.write_text(dumps(doc))
        res.append((key, title, load_scenario(path)))
    return res


def _starts(method: Any) -> dict[tuple[int, int], int]:
    out: dict[tuple[int, int], int] = {}
    for f in method.flows():
        for e in f.links():
            out[e] = min(out.get(e, f.start), f.start)
    return out


def run_variant(
    key: str,
    title: str,
    sc: Scenario,
    methods: list[str],
    out: Path,
    swarm: bool = False,
    progress: Any = None,
) -> Variant:
    """Every method on one scenario; each method's run directory is ``out/<key>/<method>``."""
    v = Variant(key, title, sc)
    plan = design(sc)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    xk, cov = kalman_reference(sc, X, Y)
    for name in methods:
        m = method_for(sc, plan, name)
        d = out / key / name
        if progress is not None:
            progress(f"{key}: {name}" + (" (swarm)" if swarm else ""))
        if swarm:
            metrics = swarm_up(sc, d, SwarmOptions(method=name, figures=False))
            tr = np.load(d / "trace.npz")
            t, xs, xhat = tr["t"], tr["x"], tr["xhat"]
        else:
            run = simulate(m, X, Y, sc.netem, sc.dt, sc.adjacency)
            metrics = write_run(
                d, sc, run, {"engine": "simulate"}, figures=False, reference=(xk, cov)
            )
            t, xs, xhat = run.t, run.x, run.xhat
        design_report = getattr(m, "design_report", None)
        v.results[name] = MethodResult(
            name,
            metrics,
            t,
            xs,
            xhat,
            _starts(m),
            design_report() if callable(design_report) else None,
        )
    first = next(iter(v.results.values()))
    v.kalman = {**cov, **first.metrics.get("kalman", {})}
    v.kalman_xhat = xk
    return v


def bandwidth(v: Variant) -> dict[str, Any]:
    """bandwidth.json's ``methods`` for one variant (per edge and totals)."""
    out: dict[str, Any] = {}
    for name, r in v.results.items():
        K = r.metrics["samples"]
        edges = []
        for e in r.metrics["edges"]:
            start = r.starts.get((e["src"], e["dst"]), K)
            active = max(1, K - start)
            edges.append(
                {
                    "src": e["src"],
                    "dst": e["dst"],
                    "floats_per_sample": e["floats"] / active if e["floats"] else 0.0,
                    "messages": e["messages"],
                    "payload_bytes": e["payload_bytes"],
                    "wire_bytes": e.get("wire_bytes"),
                    "messages_per_second": e["messages_per_second"],
                    "payload_bytes_per_second": e["payload_bytes_per_second"],
                    "wire_bytes_per_second": e.get("wire_bytes_per_second"),
                }
            )
        wires = [e["wire_bytes"] for e in edges]
        out[name] = {
            "edges": edges,
            "totals": {
                "floats_per_sample": sum(e["floats_per_sample"] for e in edges),
                "messages": sum(e["messages"] for e in edges),
                "payload_bytes": sum(e["payload_bytes"] for e in edges),
                "wire_bytes": sum(wires) if all(w is not None for w in wires) else None,
            },
        }
    return out


def ratios(bw: dict[str, Any], base: str = "luenberger") -> dict[str, dict[str, float | None]]:
    """Each method's totals over the Luenberger-type baseline's."""
    if base not in bw:
        return {}
    ref = bw[base]["totals"]
    out: dict[str, dict[str, float | None]] = {}
    for name, b in bw.items():
        t = b["totals"]
        out[name] = {
            k: (t[k] / ref[k] if t[k] is not None and ref[k] else None)
            for k in ("floats_per_sample", "messages", "payload_bytes", "wire_bytes")
        }
    return out
