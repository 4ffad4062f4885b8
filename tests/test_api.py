"""The notebook API of README: fdo.load_scenario, fdo.design, fdo.simulate and the Run object."""

from __future__ import annotations

import hashlib
import importlib
import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import fdo
from tests.helpers import ROOT, example


def test_readme_example_runs() -> None:
    # The README's Python block, executed as it is written there (from the repository root).
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S)
    assert block is not None, "README has no python example"
    env: dict[str, object] = {}
    import os

    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        exec(compile(block.group(1), "README.md", "exec"), env)
    finally:
        os.chdir(cwd)
    run = env["run"]
    assert isinstance(run, fdo.Run)


def test_simulate_is_exact_after_the_fixed_time_and_plots() -> None:
    sc = fdo.load_scenario(example("paper"))
    plan = fdo.design(sc)
    assert plan.proposed_floats_per_sample == 11
    run = fdo.simulate(sc, duration=2.0)
    k = sc.system.k_delta + sc.system.D
    assert run.xhat.shape == (sc.system.N, run.t.size, sc.system.n) and run.t[-1] == pytest.approx(
        2.0
    )
    assert np.isnan(run.xhat[:, :k]).all() and run.errors[:, k:].max() < 1e-6
    m = run.metrics
    assert m.agent(2).accuracy.first_estimate_time == pytest.approx(
        sc.system.t_delta + sc.system.tau_bar
    )
    assert m.totals.floats_per_sending_sample == pytest.approx(11)
    fig = run.plot_errors()
    assert len(fig.axes[0].get_lines()) == sc.system.N + 2  # agents, Kalman, the fixed time
    assert len(run.plot_states().axes) >= sc.system.n
    w = run.steady(1.5)
    assert w.steady_window == (1.5, 2.0)


def test_bad_method_is_an_input_error() -> None:
    with pytest.raises(fdo.InputError, match="--method"):
        fdo.simulate(example("paper"), method="nope", duration=0.5)


def test_the_wheel_holds_one_top_level_name(tmp_path: Path) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    (whl,) = tmp_path.glob("fdo-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"fdo"}
    # Every subpackage of the source tree is in it, under fdo/.
    for pkg in ("agent", "agent/baselines", "topology", "engine", "net/nodes", "cli", "study"):
        assert f"fdo/{pkg}/__init__.py" in names, pkg
    assert "fdo/engine/runtime.py" in names and "fdo/__main__.py" in names


def test_simulate_over_workers_is_the_same_run() -> None:
    one = fdo.simulate(example("ring-multihop"), duration=1.5)
    two = fdo.simulate(example("ring-multihop"), duration=1.5, workers=2)
    assert np.array_equal(one.xhat, two.xhat, equal_nan=True)
    assert _wall_only(one, two)
    with pytest.raises(ValueError, match="workers"):
        fdo.simulate(example("paper"), duration=1.5, workers=0)


def _wall_only(a: fdo.Run, b: fdo.Run) -> bool:
    """Whether two runs' metrics differ in the engine's wall seconds only."""
    da, db = a.metrics.to_dict(), b.metrics.to_dict()
    da.pop("wall_seconds", None)
    db.pop("wall_seconds", None)
    return da == db


def test_the_checkout_has_one_path_per_module() -> None:
    """No symbolic links in the tree, and the design's top-level folders import only as
    fdo.*: from the checkout's root, a bare ``import topology`` is refused by name."""
    files = subprocess.run(
        ["git", "ls-files", "-s"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert files and not [f for f in files if f.startswith("120000")]
    for pkg in ("agent", "plant", "netem", "topology"):
        r = subprocess.run(
            [sys.executable, "-c", f"import {pkg}"], cwd=ROOT, capture_output=True, text=True
        )
        assert r.returncode == 1 and f"import fdo.{pkg}, not {pkg}" in r.stderr, r.stderr
        mod = importlib.import_module(f"fdo.{pkg}")
        assert Path(mod.__file__ or "").parent == ROOT / pkg


def test_swarm_equals_simulate_bit_for_bit(tmp_path: Path) -> None:
    """``fdo.swarm`` (every agent its own process over Zenoh, virtual clock) and
    ``fdo.simulate`` return the same kind of Run with the same estimates, bit for bit; the
    run directory holds the run's decisions (run.json) beside the plan, and the processes
    ran by them."""
    sc = fdo.load_scenario(example("paper"))
    out = tmp_path / "swarm"
    swarm = fdo.swarm(sc, duration=2.0, out=out)
    sim = fdo.simulate(sc, duration=2.0)
    assert isinstance(swarm, fdo.Run) and isinstance(sim, fdo.Run)
    assert swarm.xhat.shape == sim.xhat.shape == (sc.system.N, 2001, sc.system.n)
    assert np.array_equal(swarm.xhat.view(np.uint64), sim.xhat.view(np.uint64))
    assert np.array_equal(swarm.x.view(np.uint64), sim.x.view(np.uint64))
    assert np.array_equal(swarm.t, sim.t)
    # The counters the agents reported are the in-process engine's too.
    pairs = zip(swarm.record.agents, sim.record.agents, strict=True)
    assert all(a.messages_received == b.messages_received for a, b in pairs)
    assert {e: c.floats for e, c in swarm.record.edges.items()} == {
        e: c.floats for e, c in sim.record.edges.items()
    }
    spec = json.loads((out / "run.json").read_text())
    assert (spec["clock"], spec["method"], spec["failover"]) == ("virtual", "kernel", False)
    plan = (out / "plan.json").read_bytes()
    assert spec["plan_hash"] == hashlib.sha256(plan).hexdigest()
    worst = swarm.metrics.agent(1).accuracy.max_error_after_fixed_time
    assert worst is not None and worst < 1e-6


def test_swarm_refuses_an_unknown_clock() -> None:
    with pytest.raises(fdo.InputError, match="clock"):
        fdo.swarm(example("paper"), clock="cpu", duration=1.5)
