"""The notebook API: load a scenario, design its plan, simulate, look at the run.

>>> import fdo
>>> sc = fdo.load_scenario("examples/paper.toml")
>>> plan = fdo.design(sc)
>>> run = fdo.simulate(sc)                      # every agent in process, virtual time
>>> same = fdo.swarm(sc)                        # every agent its own process  # doctest: +SKIP
>>> run.metrics.agent(1).accuracy.max_error_after_fixed_time   # doctest: +SKIP
>>> run.plot_errors()                           # a matplotlib Figure

Everything here is a thin layer over :mod:`fdo.config`, :mod:`fdo.engine` and
:mod:`fdo.study`; both runs go through one engine interface (:mod:`fdo.study.engines`),
which the CLI uses too.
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
from fdo.config.tomlwrite import dumps
from fdo.engine.record import RunRecord
from fdo.study import figures
from fdo.study.engines import InProcess
from fdo.study.metrics import RunMetrics, error_norms, evaluate
from fdo.study.outputs import write_run
from fdo.topology import Plan
from fdo.topology.cnsets import Objective
from fdo.types import Array

__all__ = ["Run", "design", "load_scenario", "simulate", "swarm"]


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
    return Run(sc, InProcess(workers=workers).run(sc, method))


def swarm(
    scenario: Scenario | str | Path,
    method: str = "kernel",
    duration: float | None = None,
    clock: str = "virtual",
    out: str | Path | None = None,
    router: bool = False,
    figures: bool = False,
) -> Run:
    """Run ``method`` as a swarm: every agent, the plant and the recorder its own process
    over Zenoh on this host (``fdo swarm up``).

    Parameters
    ----------
    scenario
        A scenario, or the path of a scenario file.
    method
        The agents' estimator, as for :func:`simulate`.
    duration
        Plant time to run (s); default: the scenario's.
    clock
        ``"virtual"`` (as fast as the processes go; the estimates equal :func:`simulate`'s
        bit for bit) or ``"wall"`` (real time).
    out
        The run directory (trace.npz, metrics.json, plan.json, run.json, logs); default: a
        temporary one, removed once read.
    router
        Every process a client of one Zenoh router instead of peers.
    figures
        Also draw the PNG figures into ``out``.

    Returns
    -------
    Run
        The record of the run, read back from the run directory.
    """
    import tempfile

    from fdo.errors import InputError
    from fdo.net.engine import SwarmEngine
    from fdo.net.launcher import SwarmOptions
    from fdo.net.nodeargs import CLOCKS

    checked_method(method)
    if clock not in CLOCKS:
        raise InputError(f"expected one of {', '.join(CLOCKS)}, found {clock!r}", field="clock")
    sc = scenario if isinstance(scenario, Scenario) else _load(scenario)
    engine = SwarmEngine(SwarmOptions(clock=clock, router=router, figures=figures))
    with tempfile.TemporaryDirectory(prefix="fdo-swarm-") as tmp:
        run_dir = Path(out) if out is not None else Path(tmp)
        run_dir.mkdir(parents=True, exist_ok=True)
        if duration is not None or sc.duration != _load(sc.path).duration:
            # The processes read the scenario from a file: it must say this duration.
            path = run_dir / "scenario.toml"
            path.write_text(dumps(sc.doc if duration is None else sc.with_duration(duration).doc))
            sc = _load(path)
        return Run(sc, engine.run(sc, method, run_dir))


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

    def __repr__(self) -> str:
        # The scenario and the record hold arrays: a dataclass repr would print them all.
        return f"Run({self.metrics!r})"

    def _repr_html_(self) -> str:
        return self.metrics._repr_html_()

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
            sc.system.t_delta + sc.system.tau_bar,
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
            sc.system.t_delta + sc.system.tau_bar,
            f"{sc.name} ({self.record.method}): estimation error norms",
        )
