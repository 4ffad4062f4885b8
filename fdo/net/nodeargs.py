"""The command line of a node process: what the launcher writes and the node commands read."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fdo.net.transport import ZenohOptions


@dataclass(frozen=True)
class NodeArgs:
    """What every node's command line shares."""

    python: str
    scenario: Path
    plan: Path | None  # None: each node designs the plan from the scenario itself
    run: str
    clock: str
    method: str
    figures: bool = True
    launcher: bool = False  # started by swarm_up (not by compose): plant and recorder wait for it

    def argv(
        self, role: str, zopts: ZenohOptions, ident: int | None = None, out: Path | None = None
    ) -> list[str]:
        """``python -m fdo <role> SCENARIO --plan ... <zenoh flags>`` (``fdo <role> ...``)."""
        argv = [self.python, "-m", "fdo", role]
        if role != "router":
            argv += [str(self.scenario)]
            if self.plan is not None:
                argv += ["--plan", str(self.plan)]
            argv += [
                "--run",
                self.run,
                "--clock",
                self.clock,
                "--method",
                self.method,
            ]
        if ident is not None:
            argv += ["--id", str(ident)]
        if out is not None:
            argv += ["--out", str(out)]
        if role == "recorder" and not self.figures:
            argv += ["--no-figures"]
        if role in ("plant", "recorder") and self.launcher:
            argv += ["--expect-launcher"]
        return argv + zopts.to_args()
