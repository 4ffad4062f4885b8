"""The notebook API: load a scenario, design its plan, simulate, look at the run.

>>> import fdo
>>> sc = fdo.load_scenario("examples/paper.toml")
>>> plan = fdo.design(sc)
>>> run = fdo.simulate(sc)                      # every agent in process, virtual time
>>> run.metrics.agent(1).accuracy.max_error_after_fixed_time   # doctest: +SKIP
>>> run.plot_errors()                           # a matplotlib Figure

Everything here is a thin layer over :mod:`fdo.config`, :mod:`fdo.engine` and
:mod:`fdo.study`; the CLI uses the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import checked_method
from fdo.config.design import design as _design
from fdo.config.scenario import Scenario
from fdo.config.scenario import load_scenario as _load
from fdo.engine.inprocess import run_scenario
from fdo.engine.record import RunRecord
from fdo.study import figures
from fdo.study.metrics import RunMetrics, error_norms, evaluate
from fdo.study.outputs import write_run
from fdo.topology import Plan
from fdo.topology.cnsets import Objective
from fdo.types import Array

__all__ = ["Run", "design", "load_scenario", "simulate"]


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (TOML); raises :class:`fdo.errors.InputError`."""
    return _load(path)


def design(sc: Scenario, objective: Objective = "paper") -> Plan:
    """The offline design: CN sets (Algorithm 1), rows ``T*``, delivery trees, ``M_i``."""
    return _design(sc, objective)


def simulate(
    scenario: Scenario | str | Path,
    method: str = "kernel",
    duration: float | None = None,
    workers: int = 1,
) -> Run:
    """Run ``method`` with every agent in this process (virtual time).

    Parameters
    ----------
    scenario
        A scenario, or the path of a scenario file.
    method
        ``"kernel"`` (the paper's observer), ``"luenberger"`` or ``"finite-time"``.
    duration
        Plant time to run (s); default: the scenario's.
    workers
        Processes to spread the agents over (``fdo simulate --workers``): the same estimates
        and counts for any number. On two cores it pays from about 16 agents (generate 16:
        0.90x the time, generate 32: 0.85-0.89x); below that a worker's start-up costs more
        than it saves (the paper example: 1.25x).

    Returns
    -------
    Run
        The record of the run, its metrics and its figures.
    """
    checked_method(method)
    sc = scenario if isinstance(scenario, Scenario) else _load(scenario)
    if duration is not None:
        sc = sc.with_duration(duration)
    if workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, found {workers!r}")
    return Run(sc, run_scenario(sc, method, workers=workers))


@dataclass
class Run:
    """One run: the scenario, what the engine recorded, and what it means."""

    scenario: Scenario
    record: RunRecord

    @property
    def t(self) -> Array:
        """Sample times ``t_k`` (s)."""
        return self.record.t

    @property
    def x(self) -> Array:
        """True states ``x(t_k)``, shape ``(K, n)``."""
        return self.record.x

    @property
    def xhat(self) -> Array:
        """Every agent's estimates ``x_hat_i(t_k)``, shape ``(N, K, n)``; NaN where none yet."""
        return self.record.xhat

    @property
    def errors(self) -> Array:
        """``|x_hat_i(t_k) - x(t_k)|`` for every agent and sample, shape ``(N, K)``."""
        return error_norms(self.xhat, self.x)

    @cached_property
    def metrics(self) -> RunMetrics:
        """Accuracy and traffic (the content of metrics.json), with the Kalman reference."""
        return evaluate(self.scenario, self.record)

    def steady(self, t_from: float, t_to: float | None = None) -> RunMetrics:
        """The metrics with the steady-state RMS over ``[t_from, t_to)`` seconds."""
        end = self.scenario.duration if t_to is None else t_to
        return evaluate(self.scenario, self.record, steady=(t_from, end))

    def write(self, out: str | Path, figures: bool = True) -> RunMetrics:
        """Write the run directory (trace.npz, metrics.json, PNG figures) like ``fdo simulate``."""
        return write_run(Path(out), self.scenario, self.record, "simulate", figures=figures)

    def plot_states(self, agents: list[int] | None = None) -> Any:
        """True states and the agents' estimates, one panel per state (a matplotlib Figure)."""
        sc = self.scenario
        return figures.plot_states(
            None,
            self.t,
            self.x,
            self.xhat,
            sc.t_delta + sc.tau_bar,
            f"{sc.name} ({self.record.method}): true states and estimates",
            agents,
        )

    def plot_errors(self, kalman: bool = True) -> Any:
        """Every agent's error norm on a log axis (and the Kalman reference's): a Figure."""
        sc = self.scenario
        curves = {f"agent {i + 1}": e for i, e in enumerate(self.errors)}
        if kalman and self.metrics.kalman is not None:
            k = self.metrics.kalman.xhat
            curves["centralised Kalman"] = np.linalg.norm(k - self.x, axis=1)
        return figures.plot_errors(
            None,
            self.t,
            curves,
            sc.t_delta + sc.tau_bar,
            f"{sc.name} ({self.record.method}): estimation error norms",
        )
