"""Accuracy and traffic metrics of a run (pure functions of the recorded arrays).

Definitions (per agent, ``e_k = |x_hat_i(t_k) - x(t_k)|``, the Euclidean norm):

- ``max_error_after_fixed_time``: ``max e_k`` over ``t_k >= t_delta + tau_bar``;
- ``convergence_time``: the first ``t_c`` after which ``e_k < 1e-6 max_k |x(t_k)|`` holds
  for every remaining sample (``null`` if it never does);
- ``first_estimate_time``: the first ``t_k`` with an estimate (before it, NaN);
- ``rms_steady``: ``sqrt(mean_{k, j} (x_hat_ij - x_j)^2)`` over the last half of the run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fdo.agent.kalman import default_covariances, kalman_filter
from fdo.config.scenario import Scenario
from fdo.engine.inprocess import RunData
from fdo.engine.traffic import edge_table
from fdo.topology.observability import Array

#: Relative threshold of the convergence time.
CONVERGED = 1e-6


def error_norms(xhat: Array, x: Array) -> Array:
    """``|x_hat_i(t_k) - x(t_k)|`` for every agent and sample (N, K); NaN where no estimate."""
    with np.errstate(over="ignore"):  # a diverged estimate's error is inf, not a crash
        return np.asarray(np.linalg.norm(xhat - x[None], axis=-1), dtype=np.float64)


def _accuracy(
    e: Array, xhat_i: Array, x: Array, t: Array, k_fixed: int, thr: float
) -> dict[str, Any]:
    K = t.size
    has = ~np.isnan(e)
    first = int(np.argmax(has)) if has.any() else None
    after = e[k_fixed:]
    ok = np.where(np.isnan(e), False, e < thr)
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        conv: float | None = float(t[0])
    elif bad[-1] < K - 1:
        conv = float(t[bad[-1] + 1])
    else:
        conv = None
    half = xhat_i[K // 2 :] - x[K // 2 :]
    return {
        "max_error_after_fixed_time": float(np.nanmax(after)) if np.any(~np.isnan(after)) else None,
        "missing_after_fixed_time": int(np.isnan(after).sum()),
        "convergence_time": conv,
        "first_estimate_time": float(t[first]) if first is not None else None,
        "rms_steady": _rms(half) if not np.isnan(half).any() else None,
    }


def _rms(v: Array) -> float:
    with np.errstate(over="ignore"):  # a diverged estimate's rms is inf, not a crash
        return float(np.sqrt(np.mean(v**2)))


def kalman_reference(sc: Scenario, X: Array, Y: list[Array]) -> tuple[Array, dict[str, Any]]:
    """The centralised steady-state Kalman filter on all outputs, no delay."""
    kal = sc.baselines.get("kalman", {})
    pn = sc.process_noise
    q, r = default_covariances(sc.dt, sc.output_noise.bound, pn.kind, pn.amplitude, pn.bound)
    q = float(kal.get("q", q))
    r = float(kal.get("r", r))
    C = np.vstack(sc.C)
    xk = kalman_filter(sc.A, C, np.hstack(Y), sc.dt, q, r)
    return xk, {"q": q, "r": r}


def evaluate(
    sc: Scenario,
    run: RunData,
    kalman: bool = True,
    reference: tuple[Array, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """metrics.json for one run (``reference``: the Kalman reference, when already computed)."""
    t, x = run.t, run.x
    fixed = sc.t_delta + sc.tau_bar
    k_fixed = sc.k_delta + sc.D
    thr = CONVERGED * float(np.max(np.linalg.norm(x, axis=1)))
    E = error_norms(run.xhat, x)
    agents = []
    for i, st in enumerate(run.agent_stats):
        agents.append({**st, **_accuracy(E[i], run.xhat[i], x, t, k_fixed, thr)})
    K = t.size
    table = edge_table(run.edges, K, sc.duration, run.netem.first_samples())
    out: dict[str, Any] = {
        "scenario": {"name": sc.name, "hash": sc.hash, "path": str(sc.path)},
        "method": run.method,
        "fixed_time": fixed,
        "t_delta": sc.t_delta,
        "tau_bar": sc.tau_bar,
        "dt": sc.dt,
        "duration": sc.duration,
        "samples": K,
        "n": sc.n,
        "N": sc.N,
        "convergence_threshold": thr,
        "agents": agents,
        "edges": table,
        "totals": {
            "messages": sum(r["messages"] for r in table),
            "lost": sum(r["lost"] for r in table),
            "floats_per_sample": sum(r["floats_per_sample"] for r in table),
            "floats_per_active_sample": sum(r["floats_per_active_sample"] for r in table),
            "payload_bytes": sum(r["payload_bytes"] for r in table),
            "payload_bytes_per_second": sum(r["payload_bytes_per_second"] for r in table),
        },
        "wall_seconds": run.wall_seconds,
    }
    if all(r.get("wire_bytes") is not None for r in table) and table:
        out["totals"]["wire_bytes"] = sum(r["wire_bytes"] for r in table)
    if kalman and (run.y or reference is not None):
        try:
            xk, cov = reference if reference is not None else kalman_reference(sc, x, run.y)
        except (ValueError, np.linalg.LinAlgError) as e:  # the Riccati solver gave up
            out["kalman_unavailable"] = str(e).split(";")[0]
            out.update(run.extra.get("metrics", {}))
            return out
        ek = error_norms(xk[None], x)[0]
        acc = _accuracy(ek, xk, x, t, k_fixed, thr)
        out["kalman"] = {**cov, **acc}
        run.extra["kalman_xhat"] = xk
    out.update(run.extra.get("metrics", {}))
    return out
