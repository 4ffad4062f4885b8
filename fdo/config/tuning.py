"""Kernel parameters that minimise the steady-state noise, from the exact noise map.

Per agent the kernel frequencies are an arithmetic sequence ``omega_h = omega_0 + h d`` with
a common ``omega_bar``. The search is coordinate descent over the agents (in id order), each
over the grid :data:`GRID`, minimising the worst agent's expected noise RMS over the steady
window (config/noise.py: the exact linear noise map, no trial runs), plus a tenth of the
mean as a tie-break. An agent's parameters change its own estimate and every estimate built
from its rows, hence the worst agent.

Exactness without noise is kept by a bound on the conditioning of ``Gamma(t_delta)`` of the
agent's highest-order channel: rounding and the interpolation error are amplified by it, and
on the paper example the noise-free floor stays below 1e-7 for ``cond <= COND_MAX``
(docs/accuracy.md). The weights of a fused plan follow from the parameters (``W = Sigma^-1``).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from fdo.agent.kernel import KernelChannel
from fdo.config.design import design
from fdo.config.noise import expected_noise_rms
from fdo.config.scenario import Scenario

#: Candidates per agent: omega_0, spacing d, omega_bar.
GRID = ((0.25, 0.5, 1.0), (0.25, 0.5), (0.25, 0.5, 1.0))
#: Largest ``cond Gamma(t_delta)`` accepted (paper example: floor 9e-8 at 1.7e7).
COND_MAX = 3e7


@dataclass(frozen=True)
class Tuned:
    """The result: parameters per agent and the expected noise RMS before and after."""

    omega: list[list[float]]
    omega_bar: list[float]
    before: list[float]
    after: list[float]
    evaluations: int


def cond_gamma(a: np.ndarray, omega: list[float], omega_bar: float, t: float, dt: float) -> float:
    """``cond Gamma(t)`` of a channel with coefficients ``a`` (it depends on ``r`` only)."""
    ch = KernelChannel(np.zeros(len(a)), omega, omega_bar, dt)
    for _ in range(round(t / dt) + 1):
        ch.update(0.0)
    return float(np.linalg.cond(ch.gamma()))


def _with(sc: Scenario, i: int, omega: list[float], omega_bar: float) -> Scenario:
    om = list(sc.system.omega)
    wb = list(sc.system.omega_bar)
    om[i - 1], wb[i - 1] = tuple(omega), omega_bar
    return dataclasses.replace(
        sc, system=dataclasses.replace(sc.system, omega=tuple(om), omega_bar=tuple(wb))
    )


def worst(sc: Scenario) -> tuple[float, list[float]]:
    """The score ``max_i rms_i + 0.1 mean_i rms_i`` and every agent's expected noise RMS.

    The worst agent decides; the mean breaks ties, so an agent that is not the worst still
    gets its own best parameters.
    """
    r = expected_noise_rms(sc, design(sc))
    return max(r) + 0.1 * float(np.mean(r)), r


def tune(sc: Scenario, grid: tuple[tuple[float, ...], ...] = GRID, sweeps: int = 1) -> Tuned:
    """Coordinate descent over the agents on ``grid`` (see the module docstring).

    Parameters
    ----------
    sc : the scenario (its plan options and reconstruction are kept).
    grid : ``(omega_0 values, spacings d, omega_bar values)``.
    sweeps : passes over all agents.

    Returns
    -------
    The tuned parameters with the expected noise RMS per agent before and after.
    """
    best, before = worst(sc)
    evals = 1
    cur = sc
    plan = design(sc)
    for _ in range(sweeps):
        for ap in plan.agents:
            r = max(ch.order for ch in ap.channels)
            if r == 1:  # an order-1 channel's noise hardly depends on them (docs/accuracy.md)
                continue
            a = ap.channels[0].a
            for w0, d, wb in itertools.product(*grid):
                om = [w0 + h * d for h in range(len(cur.system.omega[ap.id - 1]))]
                if cond_gamma(a, om[:r], wb, sc.system.t_delta, sc.system.dt) > COND_MAX:
                    continue
                trial = _with(cur, ap.id, om, wb)
                v, _ = worst(trial)
                evals += 1
                if v < best:
                    best, cur = v, trial
    _, after = worst(cur)
    return Tuned(
        omega=[list(w) for w in cur.system.omega],
        omega_bar=list(cur.system.omega_bar),
        before=before,
        after=after,
        evaluations=evals,
    )


def tuned_doc(sc: Scenario, t: Tuned) -> dict[str, object]:
    """The scenario document with the tuned per-agent ``omega`` and ``omega_bar``."""
    doc = dict(sc.doc)
    doc["name"] = f"{sc.name}-tuned"
    agents = [dict(a) for a in sc.doc["agent"]]
    for a, om, wb in zip(agents, t.omega, t.omega_bar, strict=True):
        a["omega"] = [float(w) for w in om]
        a["omega_bar"] = float(wb)
    doc["agent"] = agents
    return doc
