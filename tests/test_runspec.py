"""The run's decisions derived once (engine/runspec.py): run.json, its hash, its refusals."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.engine import runspec
from fdo.engine.runspec import save_design
from fdo.errors import InputError
from tests.helpers import example, short_file


@pytest.fixture
def designed(tmp_path: Path) -> tuple[Path, Path, runspec.RunSpec]:
    sc = load_scenario(example("paper"))
    plan_file, spec_file, spec = save_design(sc, design(sc), tmp_path, "r1", "wall", "kernel")
    return plan_file, spec_file, spec


def test_run_json_holds_the_decisions_and_both_hashes(
    designed: tuple[Path, Path, runspec.RunSpec],
) -> None:
    plan_file, spec_file, spec = designed
    raw = json.loads(spec_file.read_text())
    sc = load_scenario(example("paper"))
    assert raw["plan_hash"] == hashlib.sha256(plan_file.read_bytes()).hexdigest()
    assert raw["scenario_hash"] == sc.hash
    # The paper example has no schedule; the kernel method re-plans in wall clock.
    assert (raw["clock"], raw["method"], raw["failover"], raw["scheduled"]) == (
        "wall",
        "kernel",
        True,
        False,
    )
    fields = {k: v for k, v in raw.items() if k not in ("hash", "format")}
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    assert raw["hash"] == hashlib.sha256(text.encode()).hexdigest()
    assert runspec.load(spec_file, sc, plan_file) == spec


def test_virtual_time_and_other_methods_do_not_fail_over(tmp_path: Path) -> None:
    sc = load_scenario(example("paper"))
    plan = design(sc)
    assert not runspec.derive(sc, plan, "r", "virtual", "kernel").failover
    assert not runspec.derive(sc, plan, "r", "wall", "luenberger").failover


def test_a_tampered_spec_is_refused(designed: tuple[Path, Path, runspec.RunSpec]) -> None:
    plan_file, spec_file, _ = designed
    raw = json.loads(spec_file.read_text())
    raw["failover"] = False  # the hash still says True
    spec_file.write_text(json.dumps(raw))
    with pytest.raises(InputError) as e:
        runspec.load(spec_file, load_scenario(example("paper")), plan_file)
    assert e.value.field == "hash"


def test_a_spec_of_another_scenario_or_plan_is_refused(
    designed: tuple[Path, Path, runspec.RunSpec], tmp_path: Path
) -> None:
    plan_file, spec_file, _ = designed
    other = short_file(tmp_path, "paper", 3.0)  # another duration: another hash
    with pytest.raises(InputError) as e:
        runspec.load(spec_file, other, plan_file)
    assert e.value.field == "scenario_hash"
    plan_file.write_text(plan_file.read_text() + "\n")
    with pytest.raises(InputError) as e:
        runspec.load(spec_file, load_scenario(example("paper")), plan_file)
    assert e.value.field == "plan_hash"


def test_a_spec_that_contradicts_the_command_line_is_refused(
    designed: tuple[Path, Path, runspec.RunSpec],
) -> None:
    plan_file, spec_file, _ = designed
    sc = load_scenario(example("paper"))
    plan = design(sc)
    with pytest.raises(InputError) as e:
        runspec.spec_for(sc, plan, spec_file, plan_file, "r1", "virtual", "kernel")
    assert e.value.field == "clock"


def test_a_node_refuses_a_tampered_spec_in_one_line(
    designed: tuple[Path, Path, runspec.RunSpec],
) -> None:
    """A real process: the plant exits 2 before it opens a session, naming the field."""
    plan_file, spec_file, _ = designed
    raw = json.loads(spec_file.read_text())
    raw["seed"] = 7
    spec_file.write_text(json.dumps(raw))
    argv = [sys.executable, "-m", "fdo", "plant", str(example("paper")), "--plan"]
    argv += [str(plan_file), "--spec", str(spec_file), "--run", "r1", "--clock", "wall"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fdo: error: ") and ": hash: " in lines[0]
