"""What the container services rely on: a plan designed by every node alike, and a recorder
that writes its run directory without matplotlib (the image leaves the extra out)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design, load_plan_for
from fdo.config.scenario import load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.study import figures
from fdo.study.outputs import write_run
from fdo.topology.plan import plan_to_dict
from tests.helpers import example, run_fdo, short_file


@pytest.mark.parametrize("name", ["paper", "ring-multihop"])
def test_no_plan_file_means_the_plan_fdo_plan_writes(tmp_path: Path, name: str) -> None:
    sc = load_scenario(example(name))
    f = tmp_path / "plan.json"
    r = run_fdo("plan", str(example(name)), "--out", str(f))
    assert r.returncode == 0, r.stderr
    from_file = plan_to_dict(load_plan_for(sc, f))
    assert plan_to_dict(load_plan_for(sc, None)) == from_file
    assert plan_to_dict(design(load_scenario(example(name)))) == from_file  # a fresh design


def test_run_directory_without_matplotlib(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sc = short_file(tmp_path, "paper", 1.5)
    run = run_scenario(sc, "kernel")
    monkeypatch.setattr(figures, "available", lambda: False)
    m = write_run(tmp_path / "out", sc, run, figures=True)
    assert m.extra["figures"] == figures.NO_MATPLOTLIB
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["metrics.json", "trace.npz"]
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["figures"].startswith(
        "skipped"
    )
    xhat = np.load(tmp_path / "out" / "trace.npz")["xhat"]
    assert np.array_equal(xhat, run.xhat, equal_nan=True)
    # With matplotlib (the dev install) the figures are drawn and no note is written.
    monkeypatch.undo()
    m = write_run(tmp_path / "out2", sc, run, figures=True)
    assert "figures" not in m.extra and (tmp_path / "out2" / "states.png").is_file()
