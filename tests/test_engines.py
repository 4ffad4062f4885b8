"""One engine interface (study/engines.py): a run directory reads back as the run it holds."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fdo.config.scenario import load_scenario
from fdo.engine.record import RunRecord
from fdo.study.engines import Engine, InProcess, read_run
from tests.helpers import example


def _same(a: RunRecord, b: RunRecord) -> None:
    assert a.method == b.method
    for f in ("t", "x", "xhat"):
        assert np.array_equal(getattr(a, f).view(np.uint64), getattr(b, f).view(np.uint64)), f
    assert a.agents == b.agents
    assert a.edges == b.edges
    assert a.netem.rows == b.netem.rows
    assert len(a.y) == len(b.y)
    assert all(np.array_equal(u, v) for u, v in zip(a.y, b.y, strict=True))
    # metrics.json keeps every field of a fault event but the engine's own k_view.
    assert [replace(f, k_view=0) for f in a.faults] == [replace(f, k_view=0) for f in b.faults]
    assert a.wall_seconds == pytest.approx(b.wall_seconds)


@pytest.mark.parametrize(("name", "duration"), [("paper", 2.0), ("paper-kill", 6.0)])
def test_a_written_run_reads_back_as_the_record(tmp_path: Path, name: str, duration: float) -> None:
    """trace.npz and metrics.json hold the whole record: read back, it is the one written
    (the kill example: its fault events too)."""
    sc = load_scenario(example(name)).with_duration(duration)
    engine: Engine = InProcess()
    rec = engine.run(sc, "kernel", tmp_path)
    assert (tmp_path / "metrics.json").exists() and not (tmp_path / "errors.png").exists()
    if name == "paper-kill":
        assert rec.faults, "the kill example records its fault"
    _same(read_run(tmp_path, sc), rec)


def test_in_process_without_a_directory_writes_nothing(tmp_path: Path) -> None:
    sc = load_scenario(example("paper")).with_duration(1.5)
    rec = InProcess().run(sc)
    assert rec.xhat.shape == (sc.system.N, sc.K, sc.system.n)
