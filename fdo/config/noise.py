"""A scenario's exact noise map: steady covariances, fused plans, expected noise RMS.

Everything here is computed from the scenario's kernel parameters and the plan, without a
noise seed (agent/noise_map.py). "Steady" is the window ``STEADY = [10, 20] s`` of a 20 s
run, whatever the scenario's own duration: the weights of a fused plan and the expected RMS
that ``fdo plan`` and ``fdo tune`` report refer to it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg import expm

from fdo.agent import noise_map as nm
from fdo.config.scenario import Scenario
from fdo.netem import check_routes
from fdo.topology import Plan
from fdo.topology.fuse import fuse_plan, weight_schedule
from fdo.topology.routes import hops_to
from fdo.topology.trees import out_tree
from fdo.types import Array


def output_var(sc: Scenario) -> float:
    """Variance of one output row's noise: ``b^2 / 3`` for uniform noise on ``[-b, b]``."""
    return sc.output_noise.bound**2 / 3.0


def _horizon(sc: Scenario) -> int:
    return round(nm.STEADY[1] / sc.system.dt) + 1


def z_cov(sc: Scenario, plan: Plan, var: float = 1.0) -> dict[int, Array]:
    """Per agent, the covariance series of its stacked ``z_hat`` up to the window's end."""
    return nm.z_cov(
        plan,
        sc.system.omega,
        sc.system.omega_bar,
        sc.system.dt,
        sc.system.interpolation,
        _horizon(sc),
        sc.system.k_delta,
        var,
    )


def steady_z_cov(sc: Scenario, plan: Plan) -> dict[int, Array]:
    """Per agent, the mean over the steady window of its stacked ``z_hat``'s covariance."""
    a, b = (round(t / sc.system.dt) for t in nm.STEADY)
    return {i: np.nanmean(c[a : b + 1], axis=0) for i, c in z_cov(sc, plan).items()}


def fuse_for(sc: Scenario, plan: Plan) -> Plan:
    """The fused plan of ``sc``: extra rows along routes within ``tau_bar``, WLS weights."""
    T = {ap.id: ap.T_alpha for ap in plan.agents}
    Sigma = steady_z_cov(sc, plan)
    routes: dict[int, dict[int, tuple[int, ...]]] = {}
    for ap in plan.agents:
        ok: dict[int, tuple[int, ...]] = {}
        for j in hops_to(sc.system.adjacency, ap.id):
            # The origin's delivery tree decides the route (every process derives the same).
            r = tuple(ap.routes.get(j) or out_tree(sc.system.adjacency, j, {ap.id: ()}).path(ap.id))
            if not check_routes(sc.netem, [r], sc.system.tau_bar, sc.system.dt):
                ok[j] = r
        routes[ap.id] = ok
    lag = expm(sc.system.A * sc.system.tau_bar)
    if sc.system.reconstruction == "fresh":
        B, E = np.linalg.inv(lag), np.eye(sc.system.n)
    else:
        B, E = np.eye(sc.system.n), lag
    fused = fuse_plan(plan, T, Sigma, routes, B, E)
    return scheduled(sc, fused, B, E)


def scheduled(sc: Scenario, plan: Plan, B: Array, E: Array) -> Plan:
    """``plan`` with every fused agent's time-varying weights ``W(t) = Sigma(t)^{-1}``.

    ``Sigma(t)`` is the covariance of the stacked vector the core solves at ``t``: its own
    rows of ``t`` and each member's of ``t - tau_bar`` (fresh), or all of ``t - tau_bar``
    (fixed-lag), on the noise map's grid from the first estimate ``t_delta + tau_bar`` to
    the end of the steady window (topology/fuse.py: :func:`weight_schedule`).
    """
    zc = z_cov(sc, plan)
    K = _horizon(sc)
    every = nm.EVERY
    d = every * round(sc.system.D / every)  # the lag on the covariances' grid
    k0 = every * -(-(sc.system.k_delta + d) // every)
    own_lag = 0 if sc.system.reconstruction == "fresh" else d
    agents = []
    for ap in plan.agents:
        if ap.weights is None:
            agents.append(ap)
            continue
        at: dict[int, int | slice] = {j: slice(k0 - d, K - d, every) for j in ap.cn}
        at[ap.id] = slice(k0 - own_lag, K - own_lag, every)
        S = nm.stacked_cov(ap, zc, at)
        o = len(ap.own_rows)
        Mk = np.vstack([ap.M[:o], ap.M[o:] @ B])
        times = np.arange(k0, K, every, dtype=np.float64) * sc.system.dt
        agents.append(dataclasses.replace(ap, weight_schedule=weight_schedule(Mk, S, times, E)))
    return dataclasses.replace(plan, agents=tuple(agents))


def expected_noise_rms(
    sc: Scenario,
    plan: Plan,
    var: float | None = None,
    window: tuple[float, float] = nm.STEADY,
) -> list[float]:
    """Per agent, the expected RMS of the output-noise part of the error over the window.

    Lags are taken as ``tau_bar`` on every route (the paper's constant-delay case; the bound
    otherwise). ``var`` defaults to the scenario's output noise (1.0 if it has none: the RMS
    per unit noise standard deviation). ``window`` (s) defaults to the steady window; it
    must end by ``STEADY[1]``.
    """
    v = output_var(sc) if var is None else var
    zc = z_cov(sc, plan, v if v > 0 else 1.0)
    lags = {ap.id: dict.fromkeys(ap.cn, sc.system.D) for ap in plan.agents}
    series = nm.agent_noise_var(sc.system.A, plan, zc, sc.system.dt, lags, sc.system.reconstruction)
    return [float(np.sqrt(nm.window_mean(s, sc.system.dt, window))) for s in series]
