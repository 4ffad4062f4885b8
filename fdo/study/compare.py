"""Side-by-side runs of several methods on the same plant trajectory, noise, graph and delays.

The engine comes in as an :class:`~fdo.study.engines.Engine`: :data:`in_process` runs every
method in this process; the CLI passes the swarm engine for ``fdo compare --swarm`` (every
method as real processes, which regenerate the same trajectory and noise from the scenario's
seed, and also measure wire bytes). Either writes each method's run directory, whose
metrics.json :func:`measure` reads. Nothing here imports the network shell.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.engine.record import RunRecord
from fdo.study.engines import Engine, InProcess
from fdo.study.metrics import EdgeMetrics, KalmanMetrics, RunMetrics, reference_set
from fdo.types import Array

#: The noisy variant runs at least this long, so that every method has settled in the window
#: the steady-state RMS is taken over (the last half: 10-20 s).
NOISY_DURATION = 20.0
#: The paper's noise (Section V), used by the noisy variant when the scenario has none.
PAPER_NOISE = {
    "output": {"kind": "uniform", "bound": 0.2},
    "process": {"kind": "sine", "amplitude": 0.1, "omega": 50.0},
}


@dataclass
class MethodResult:
    method: str
    metrics: RunMetrics
    t: Array
    x: Array
    xhat: Array
    design: dict[str, Any] | None = None


#: The in-process engine, every method on the scenario's recorded trajectory.
in_process = InProcess()


def measure(
    engine: Engine,
    sc: Scenario,
    method: str,
    out: Path,
    reference: tuple[Array, dict[str, float]] | None = None,
) -> tuple[RunMetrics, RunRecord]:
    """Run ``method`` on ``sc`` with ``engine`` into ``out``; its metrics (metrics.json, as
    the engine wrote them) and its record."""
    rec = engine.run(sc, method, out, reference)
    return RunMetrics.from_dict(json.loads((out / "metrics.json").read_text())), rec


@dataclass
class Variant:
    """One scenario, every method run on it."""

    key: str
    title: str
    scenario: Scenario
    results: dict[str, MethodResult] = field(default_factory=dict)
    kalman: dict[str, Any] | None = None
    kalman_xhat: Array | None = None
    #: The other centralised references (random-walk, white-noise model), as metrics.json's.
    references: list[dict[str, Any]] = field(default_factory=list)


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
        "tau_bar": sc.system.tau_bar,
        "delay": {"profile": "uniform", "low": 0.0, "high": sc.system.tau_bar},
    }
    cases = [
        ("delay-free", "delay-free and noise-free", free),
        ("delayed", f"delayed (tau_bar = {sc.system.tau_bar:g} s), noise-free", base),
        ("noisy", f"delayed (tau_bar = {sc.system.tau_bar:g} s) and noisy", noisy),
    ]
    if sc.system.tau_bar > 0:
        cases.append(
            (
                "uniform-delay",
                f"random delay uniform in [0, {sc.system.tau_bar:g}] s, noise-free",
                uniform,
            )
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


def run_variant(
    key: str,
    title: str,
    sc: Scenario,
    methods: list[str],
    out: Path,
    engine: Engine = in_process,
    progress: Callable[[str], None] | None = None,
) -> Variant:
    """Every method on one scenario; each method's run directory is ``out/<key>/<method>``."""
    v = Variant(key, title, sc)
    plan = design(sc)
    X = sc.plant().trajectory(sc.K)
    every = reference_set(sc, X, sc.sensors().record(X), slice(sc.K // 2, sc.K))
    xk, cov = next(iter(every.values()))
    for name in methods:
        m = method_for(sc, plan, name)
        if progress is not None:
            progress(f"{key}: {name}")
        metrics, rec = measure(engine, sc, name, out / key / name, (xk, cov))
        design_report = getattr(m, "design_report", None)
        v.results[name] = MethodResult(
            name,
            metrics,
            rec.t,
            rec.x,
            rec.xhat,
            design_report() if callable(design_report) else None,
        )
    first = next(iter(v.results.values())).metrics.kalman
    v.kalman = {**cov, **(first.to_dict() if first is not None else {})}
    v.kalman_xhat = xk
    r0 = next(iter(v.results.values()))
    v.references = [
        KalmanMetrics.alongside(label, p, xh, X, r0.t, r0.metrics).to_dict()
        for label, (xh, p) in list(every.items())[1:]
    ]
    return v


def _bandwidth_edge(e: EdgeMetrics) -> dict[str, Any]:
    d = e.to_dict()
    keep = (
        "src",
        "dst",
        "first_sample",
        "floats_per_sending_sample",
        "messages",
        "payload_bytes",
        "messages_per_second",
        "payload_bytes_per_second",
    )
    row = {k: d[k] for k in keep}
    row["wire_bytes"] = d.get("wire_bytes")
    row["wire_bytes_per_second"] = d.get("wire_bytes_per_second")
    return row


def bandwidth(v: Variant) -> dict[str, Any]:
    """bandwidth.json's ``methods`` for one variant: per edge and totals, floats counted per
    sending sample (from each edge's first message on: the kernel method sends from t_delta)."""
    out: dict[str, Any] = {}
    for name, r in v.results.items():
        edges = r.metrics.edges
        tot = r.metrics.totals
        out[name] = {
            "edges": [_bandwidth_edge(e) for e in edges],
            "totals": {
                "floats_per_sending_sample": tot.floats_per_sending_sample,
                "messages": tot.messages,
                "payload_bytes": tot.payload_bytes,
                "wire_bytes": tot.wire_bytes,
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
            for k in ("floats_per_sending_sample", "messages", "payload_bytes", "wire_bytes")
        }
    return out
