"""Every command that draws also works where matplotlib is not installed (the container
image, a plain ``pip install fdo``): it writes everything but the PNGs and says so in one line.

The commands run as real processes in an interpreter that cannot find matplotlib: a
``sitecustomize`` on ``PYTHONPATH`` hides it from the import system, so
``importlib.util.find_spec`` answers ``None`` as in an environment without it, in every process
a command starts (the painter, the swarm's nodes) as well.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fdo.study.figures import NO_FIGURE, NO_MATPLOTLIB
from tests.helpers import variant_file

HIDE = '''\
import importlib.machinery
import sys


class _Hidden(importlib.machinery.PathFinder):
    """The path finder, blind to matplotlib: as if it were not installed."""

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name == "matplotlib" or name.startswith("matplotlib."):
            return None
        return super().find_spec(name, path, target)


sys.meta_path[:] = [
    _Hidden if f is importlib.machinery.PathFinder else f for f in sys.meta_path
]
'''

NOTE = f"fdo: figures {NO_MATPLOTLIB}"


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(HIDE)
    old = os.environ.get("PYTHONPATH")
    e = dict(os.environ, PYTHONPATH=str(shim) + (os.pathsep + old if old else ""), COLUMNS="200")
    # The shim must work, or every test below would pass for the wrong reason.
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import importlib.util as u; print(u.find_spec('matplotlib')); import matplotlib",
        ],
        env=e,
        capture_output=True,
        text=True,
    )
    assert probe.stdout.strip() == "None"
    assert probe.returncode == 1 and "No module named 'matplotlib'" in probe.stderr
    return e


def _fdo(env: dict[str, str], *args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).parent / "fdo"
    return subprocess.run(
        [str(exe), *args], env=env, capture_output=True, text=True, timeout=timeout
    )


def _pngs(d: Path) -> list[str]:
    return sorted(p.name for p in d.rglob("*.png"))


def test_simulate(tmp_path: Path, env: dict[str, str]) -> None:
    sc = variant_file(tmp_path, "paper", 1.5)
    out = tmp_path / "sim"
    r = _fdo(env, "simulate", str(sc), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert NOTE in r.stderr and "Traceback" not in r.stderr
    assert _pngs(out) == []
    m = json.loads((out / "metrics.json").read_text())
    assert m["figures"] == NO_MATPLOTLIB
    assert f"fdo: figures {NO_MATPLOTLIB}" in r.stderr
    assert m["agents"][0]["max_error_after_fixed_time"] < 1e-6  # the run itself is whole


def test_compare_with_rates(tmp_path: Path, env: dict[str, str]) -> None:
    sc = variant_file(tmp_path, "paper", 1.5)
    out = tmp_path / "cmp"
    r = _fdo(env, "compare", str(sc), "--out", str(out), "--rates", "--noisy-duration", "1.5")
    assert r.returncode == 0, r.stderr
    assert NOTE in r.stderr and "Traceback" not in r.stderr
    assert _pngs(out) == []
    report = (out / "report.md").read_text()
    assert f"Figures {NO_MATPLOTLIB}." in report
    assert f"Figure {NO_MATPLOTLIB}." in report  # the rate study's
    assert ".png" not in report  # no link to a figure that is not there
    assert "## Accuracy" in report and "## Bandwidth" in report
    assert json.loads((out / "bandwidth.json").read_text())["methods"]


@pytest.mark.slow
def test_swarm_up_virtual_clock(tmp_path: Path, env: dict[str, str]) -> None:
    sc = variant_file(tmp_path, "paper", 1.5)
    out = tmp_path / "swarm"
    r = _fdo(env, "swarm", "up", str(sc), "--out", str(out), "--clock", "virtual")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert _pngs(out) == []
    m = json.loads((out / "metrics.json").read_text())
    assert m["figures"] == NO_MATPLOTLIB


def test_a_figure_asked_for_says_what_to_install(tmp_path: Path, env: dict[str, str]) -> None:
    # In a notebook nothing can be skipped: the call fails, in one line that names the extra.
    code = (
        "import fdo\n"
        f"run = fdo.simulate({str(variant_file(tmp_path, 'paper', 1.5))!r})\n"
        "for plot in (run.plot_errors, run.plot_states):\n"
        "    try:\n"
        "        plot()\n"
        "    except ModuleNotFoundError as e:\n"
        "        print(e.name, e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [f"matplotlib {NO_FIGURE}"] * 2
