"""The swarm as an :class:`~fdo.study.engines.Engine`: every agent its own process.

``SwarmEngine().run(sc, method)`` is ``fdo swarm up`` (net/launcher.py), and its record is
read back from the run directory the recorder wrote (:func:`fdo.study.engines.read_run`):
the same :class:`~fdo.engine.record.RunRecord` the in-process engine returns, and in
virtual time the same estimates bit for bit.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from fdo.config.scenario import Scenario
from fdo.engine.record import RunRecord
from fdo.net.launcher import Swarm, SwarmOptions, swarm_up
from fdo.study.engines import read_run
from fdo.types import Array

__all__ = ["SwarmEngine"]


def _quiet() -> SwarmOptions:
    return SwarmOptions(figures=False)


@dataclass
class SwarmEngine:
    """Runs a method as a real swarm over Zenoh.

    Attributes
    ----------
    options : the launcher's options (clock, router, netns, ...); ``method`` is each run's.
    on_status : called with the swarm at every poll of the run (a live view).
    """

    options: SwarmOptions = field(default_factory=_quiet)
    on_status: Callable[[Swarm], None] | None = None
    name: ClassVar[str] = "swarm"

    def run(
        self,
        sc: Scenario,
        method: str = "kernel",
        out: Path | None = None,
        reference: tuple[Array, dict[str, float]] | None = None,
    ) -> RunRecord:
        """See :meth:`fdo.study.engines.Engine.run`; the recorder computes its own Kalman
        reference (``reference`` is not used). Without ``out`` the run directory is a
        temporary one, removed once read."""
        opts = dataclasses.replace(self.options, method=method)
        if out is not None:
            swarm_up(sc, out, opts, on_status=self.on_status)
            return read_run(out, sc)
        with tempfile.TemporaryDirectory(prefix="fdo-swarm-") as tmp:
            swarm_up(sc, Path(tmp), opts, on_status=self.on_status)
            return read_run(Path(tmp), sc)
