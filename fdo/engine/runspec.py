"""The run's decisions, derived once: run.json beside plan.json.

Every process of a swarm needs the same answers to the same questions: which estimator,
which clock, whether the agents re-plan around a peer lost outside the schedule
(:func:`fdo.engine.membership.failover`), whether a fault schedule is carried out, which seed
draws the plant and the noise. The design step derives them once (:func:`derive`) and
writes them with their hash and the plan's (:func:`save_design`: plan.json and run.json);
each process loads them (:func:`load`) and refuses a file whose hash does not match, or
that was made for another scenario or plan. A node started by hand (no run.json) derives
the same spec itself (:func:`derive`): it is a function of the scenario, the plan and the
command line.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from fdo.config.design import method_for, save_plan
from fdo.config.scenario import Scenario
from fdo.engine.clock import Clock
from fdo.engine.membership import failover
from fdo.errors import InputError
from fdo.topology import Plan

__all__ = ["FORMAT", "RunSpec", "derive", "file_hash", "load", "save", "save_design", "spec_for"]

#: The ``format`` field of a run.json this module writes and reads.
FORMAT = "fdo-run/1"


@dataclass(frozen=True)
class RunSpec:
    """What every process of one run decides alike.

    Attributes
    ----------
    run : the run id (the key-expression namespace).
    clock : ``"virtual"`` or ``"wall"``.
    method : the agents' estimator.
    failover : wall clock, and the method can re-plan: an agent lost outside the schedule
        is survived (docs/network.md, "Unscheduled deaths").
    scheduled : the scenario has a ``[[fault]]`` schedule to carry out.
    seed : the scenario's seed (plant, sensors, delays).
    scenario_hash : the hash of the scenario the run was designed from.
    plan_hash : the SHA-256 of the plan file's bytes (``""``: no plan file, designed by
        each process).
    """

    run: str
    clock: str
    method: str
    failover: bool
    scheduled: bool
    seed: int
    scenario_hash: str
    plan_hash: str

    @property
    def wall(self) -> bool:
        """The run keeps wall-clock time."""
        return self.clock == "wall"

    @property
    def hash(self) -> str:
        """SHA-256 of the spec's canonical JSON (sorted keys, no spaces)."""
        return _hash(asdict(self))

    def to_dict(self) -> dict[str, Any]:
        """As run.json holds it: the fields, the format and the hash."""
        return {"format": FORMAT, **asdict(self), "hash": self.hash}


def _hash(fields: dict[str, Any]) -> str:
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def file_hash(path: Path) -> str:
    """SHA-256 of a file's bytes (what a run.json records of its plan file)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def derive(
    sc: Scenario, plan: Plan, run: str, clock: str, method: str, plan_file: Path | None = None
) -> RunSpec:
    """The run's decisions from the scenario, its plan and the run's options.

    Raises
    ------
    InputError
        An unknown or unusable method (the field it came from).
    """
    m = method_for(sc, plan, method)
    return RunSpec(
        run=run,
        clock=clock,
        method=method,
        failover=failover(sc, m, Clock.parse(clock)),
        scheduled=bool(sc.faults),
        seed=sc.system.seed,
        scenario_hash=sc.hash,
        plan_hash=file_hash(plan_file) if plan_file is not None else "",
    )


def save(spec: RunSpec, path: Path) -> None:
    """Write ``spec`` as run.json (its hash included)."""
    path.write_text(json.dumps(spec.to_dict(), indent=1, sort_keys=True) + "\n")


def load(path: Path, sc: Scenario, plan_file: Path | None = None) -> RunSpec:
    """Read run.json and check it: its own hash, the scenario's, the plan file's.

    Raises
    ------
    InputError
        Not a readable run.json, a hash that does not match (the field named), or a spec
        made for another scenario or plan.
    """
    src = str(path)
    try:
        raw = json.loads(path.read_text())
        if raw.get("format") != FORMAT:
            raise InputError(
                f"expected {FORMAT!r}, found {raw.get('format')!r}", source=src, field="format"
            )
        said = raw.pop("hash", None)
        raw.pop("format")
        spec = RunSpec(**raw)
    except (OSError, ValueError, TypeError, AttributeError) as e:
        raise InputError(f"not a readable fdo run spec ({e})", source=src) from None
    if said != spec.hash:
        raise InputError(f"expected hash {spec.hash}, found {said}", source=src, field="hash")
    if spec.scenario_hash != sc.hash:
        raise InputError(
            f"expected a spec made from {sc.path} (hash {sc.hash}), found one for hash "
            f"{spec.scenario_hash}",
            source=src,
            field="scenario_hash",
        )
    if plan_file is not None and spec.plan_hash != (got := file_hash(plan_file)):
        raise InputError(
            f"expected the plan {plan_file} (hash {got}), found one for hash {spec.plan_hash}",
            source=src,
            field="plan_hash",
        )
    return spec


def spec_for(
    sc: Scenario,
    plan: Plan,
    spec_file: Path | None,
    plan_file: Path | None,
    run: str,
    clock: str,
    method: str,
) -> RunSpec:
    """A process's spec: run.json when it was given one (checked), else derived here.

    A given run.json must also agree with the command line's run, clock and method: a
    process told two different things refuses to start.
    """
    if spec_file is None:
        return derive(sc, plan, run, clock, method, plan_file)
    spec = load(spec_file, sc, plan_file)
    for name, given in (("run", run), ("clock", clock), ("method", method)):
        if getattr(spec, name) != given:
            raise InputError(
                f"expected --{name} {getattr(spec, name)} as the spec says, found {given}",
                source=str(spec_file),
                field=name,
            )
    return spec


def save_design(
    sc: Scenario, plan: Plan, out: Path, run: str, clock: str, method: str
) -> tuple[Path, Path, RunSpec]:
    """Write the plan (``out/plan.json``) and the run's decisions (``out/run.json``, with
    its hash and the plan file's).

    Returns
    -------
    The plan file, the run spec file and the spec.
    """
    plan_file, spec_file = out / "plan.json", out / "run.json"
    save_plan(sc, plan, plan_file)
    spec = derive(sc, plan, run, clock, method, plan_file)
    save(spec, spec_file)
    return plan_file, spec_file, spec
