"""One interface for both engines: a scenario and a method in, a :class:`RunRecord` out.

:class:`InProcess` runs every agent in this process (``fdo simulate``); the swarm engine
(:class:`fdo.net.engine.SwarmEngine`) runs every agent as its own process and builds the
record from the run directory its recorder wrote (:func:`read_run`). ``fdo compare``, the
CLI and the notebook API (``fdo.simulate``, ``fdo.swarm``) take either. Nothing here
imports the network shell.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from fdo.config.scenario import Scenario
from fdo.engine.fault_record import FaultEvent
from fdo.engine.inprocess import Progress, run_scenario
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.traffic import EdgeCount, NetemLog
from fdo.study.outputs import write_run
from fdo.types import Array

__all__ = ["Engine", "InProcess", "read_run"]


class Engine(Protocol):
    """Runs one method on one scenario; with ``out``, also writes the run directory there
    (trace.npz, metrics.json, figures as the engine is set up to)."""

    #: What metrics.json calls the engine (``"simulate"``, ``"swarm"``).
    name: ClassVar[str]

    def run(
        self,
        sc: Scenario,
        method: str = "kernel",
        out: Path | None = None,
        reference: tuple[Array, dict[str, float]] | None = None,
    ) -> RunRecord:
        """Run ``method`` on ``sc``.

        Parameters
        ----------
        sc : the scenario.
        method : the agents' estimator.
        out : the run directory to write, or ``None`` (an engine that needs one makes a
            temporary one).
        reference : the centralised Kalman reference of ``sc``'s trajectory, when the caller
            has it already (an engine may compute its own).

        Returns
        -------
        RunRecord
            The same record for the same run, whichever engine ran it.
        """
        ...


@dataclass
class InProcess:
    """Every agent in this process, virtual time (``fdo simulate``).

    Attributes
    ----------
    workers : processes to spread the agents over (:mod:`fdo.engine.parallel`).
    progress : called with each sample index as the run goes.
    figures : write the PNG figures into ``out``.
    """

    workers: int = 1
    progress: Progress | None = None
    figures: bool = False
    name: ClassVar[str] = "simulate"

    def run(
        self,
        sc: Scenario,
        method: str = "kernel",
        out: Path | None = None,
        reference: tuple[Array, dict[str, float]] | None = None,
    ) -> RunRecord:
        """See :meth:`Engine.run`."""
        rec = run_scenario(sc, method, self.progress, self.workers)
        if out is not None:
            write_run(out, sc, rec, self.name, figures=self.figures, reference=reference)
        return rec


def read_run(out: Path, sc: Scenario) -> RunRecord:
    """The :class:`RunRecord` a run directory holds (trace.npz and metrics.json).

    The estimates, states and netem log come from trace.npz bit for bit; the counters per
    agent and edge and the faults from metrics.json; the outputs are ``sc``'s sensors applied
    to the states (what both engines record). A fault event's ``k_view``, the engine's own
    sample index of the view change, is not in metrics.json and reads back as 0.
    """
    with np.load(out / "trace.npz") as npz:
        tr = {k: npz[k] for k in npz.files}
    m = json.loads((out / "metrics.json").read_text())
    x: Array = tr["x"]
    cols = ("netem_src", "netem_dst", "netem_sample", "netem_delay", "netem_lost")
    rows = list(zip(*(tr[c].tolist() for c in cols), strict=True))
    edges = {
        (int(e["src"]), int(e["dst"])): EdgeCount(
            messages=int(e["messages"]),
            floats=int(e["floats"]),
            payload_bytes=int(e["payload_bytes"]),
            lost=int(e["lost"]),
            wire_bytes=None if e.get("wire_bytes") is None else int(e["wire_bytes"]),
        )
        for e in m["edges"]
    }
    return RunRecord(
        method=str(m["method"]),
        t=tr["t"],
        x=x,
        xhat=tr["xhat"],
        agents=[AgentRecord.from_dict(a) for a in m["agents"]],
        edges=edges,
        netem=NetemLog(rows),
        wall_seconds=float(m["wall_seconds"]),
        y=sc.sensors().record(x),
        faults=[_fault(d) for d in m.get("faults") or []],
    )


def _fault(d: dict[str, Any]) -> FaultEvent:
    """A fault event from metrics.json (which adds what the metrics say of it)."""
    names = {f.name for f in dataclasses.fields(FaultEvent)}
    kw = {k: v for k, v in d.items() if k in names}
    kw["survivors"] = tuple(kw.get("survivors", ()))
    kw["partial"] = {int(i): u for i, u in (kw.get("partial") or {}).items()}
    return FaultEvent(**kw)
