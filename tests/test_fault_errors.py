"""Faults that cannot run: one line naming the field, exit 2."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from fdo.engine.inprocess import run_scenario
from fdo.errors import InputError
from tests.helpers import (
    kill_at,
    run_fdo,
)


def test_faults_refuse_a_fused_plan_naming_the_field(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    with pytest.raises(InputError, match=r"plan\.fuse: expected no \[plan\] fuse"):
        run_scenario(dataclasses.replace(sc, fuse=True))


def test_faults_need_the_kernel_method(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.5, "kill", "agent 2"))
    r = run_fdo("simulate", str(sc.path), "-o", str(tmp_path / "r"), "--method", "luenberger")
    assert r.returncode == 2
    assert r.stderr.startswith("fdo: error: ") and r.stderr.count("\n") == 1
    assert "fault: expected --method kernel" in r.stderr


def test_a_router_fault_needs_a_router_and_the_wall_clock(tmp_path: Path) -> None:
    sc = kill_at(tmp_path, 2.0, (1.0, "kill", "router"))
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "fault[1].target: expected a router to fault: run with --router" in r.stderr
    r = run_fdo("swarm", "up", str(sc.path), "-o", str(tmp_path / "run"), "--router")
    assert r.returncode == 2 and "fault[1].target: expected --clock wall" in r.stderr
