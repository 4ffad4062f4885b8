"""Acceptance of ``fdo simulate``: exact after t_delta + tau_bar, and nothing before."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from fdo.cli.simulate import run_in_process
from fdo.config.scenario import load_scenario
from fdo.study.metrics import evaluate
from tests.conftest import example, run_fdo

EXACT = ["paper", "paper-delay-free", "ring-multihop", "leader-not-strongly-connected"]


@pytest.mark.parametrize("name", EXACT)
def test_exact_after_the_fixed_time(name: str) -> None:
    """The paper's fixed-lag form: nothing before t_delta + tau_bar, exact from then on."""
    sc = dataclasses.replace(load_scenario(example(name)), reconstruction="fixed-lag")
    run = run_in_process(sc, "kernel", show_progress=False)
    k_fixed = round((sc.t_delta + sc.tau_bar) / sc.dt)
    err = np.linalg.norm(run.xhat - run.x[None], axis=2)
    for i in range(sc.N):
        assert np.all(np.isnan(run.xhat[i, :k_fixed])), "an estimate before the data allow it"
        assert not np.isnan(run.xhat[i, k_fixed:]).any()
        assert err[i, k_fixed:].max() <= 1e-6, (i + 1, err[i, k_fixed:].max())
    m = evaluate(sc, run, kalman=False)
    for a in m["agents"]:
        assert a["first_estimate_time"] == pytest.approx(sc.t_delta + sc.tau_bar)
        assert a["convergence_time"] == pytest.approx(sc.t_delta + sc.tau_bar)


@pytest.mark.parametrize("name", EXACT)
def test_fresh_is_exact_as_soon_as_the_data_are_in(name: str) -> None:
    """The default: own rows at t, received rows at their time stamps (exact, no hold-back).

    The first estimate comes once every member's first rows have arrived: at t_delta plus
    the actual delay, never later than t_delta + tau_bar. From then on the estimate is exact.
    """
    sc = load_scenario(example(name))
    assert sc.reconstruction == "fresh"
    run = run_in_process(sc, "kernel", show_progress=False)
    err = np.linalg.norm(run.xhat - run.x[None], axis=2)
    k_fixed = sc.k_delta + sc.D
    for i in range(sc.N):
        has = ~np.isnan(run.xhat[i]).any(axis=1)
        k0 = int(np.argmax(has))
        assert sc.k_delta <= k0 <= k_fixed, (i + 1, k0)
        assert has[k0:].all() and not has[:k0].any()
        assert err[i, k0:].max() <= 1e-6, (i + 1, err[i, k0:].max())
    firsts = [int(np.argmax(~np.isnan(run.xhat[i, :, 0]))) for i in range(sc.N)]
    if name == "paper":  # constant 0.27 s = tau_bar: the data are in exactly at the bound
        assert firsts == [k_fixed, k_fixed, k_fixed, k_fixed]
    if name == "ring-multihop":  # 10-50 ms per hop, tau_bar = 0.15 s: earlier than the bound
        assert max(firsts) < k_fixed, firsts


def test_delay_free_is_exact_from_t_delta() -> None:
    sc = load_scenario(example("paper-delay-free"))
    assert sc.tau_bar == 0.0
    run = run_in_process(sc, "kernel", show_progress=False)
    k = sc.k_delta
    assert not np.isnan(run.xhat[:, k]).any() and np.isnan(run.xhat[:, k - 1]).all()
    assert np.linalg.norm(run.xhat[:, k:] - run.x[None, k:], axis=2).max() <= 1e-6


def test_messages_carry_only_the_planned_rows() -> None:
    sc = load_scenario(example("paper"))
    run = run_in_process(sc, "kernel", show_progress=False)
    sent = sc.K - sc.k_delta  # one message per sample from t_delta on
    assert run.edges[(2, 1)].messages == sent and run.edges[(2, 1)].floats == 4 * sent
    assert run.edges[(2, 3)].floats == 5 * sent
    assert run.edges[(1, 3)].messages == 0 and run.edges[(4, 1)].messages == 0
    # The last D = tau_bar / dt samples' messages are still in flight when the run ends.
    got = sent - sc.D
    assert [a["floats_received"] for a in run.agent_stats] == [4 * got, got, 5 * got, got]


def test_simulate_cli_writes_the_run_directory(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = run_fdo("simulate", str(example("ring-multihop")), "--out", str(out))
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["fixed_time"] == pytest.approx(1.15)
    assert {a["id"] for a in m["agents"]} == {1, 2, 3, 4}
    assert all(a["max_error_after_fixed_time"] <= 1e-6 for a in m["agents"])
    assert {(e["src"], e["dst"]) for e in m["edges"]} == {(1, 2), (2, 3), (3, 4), (4, 1)}
    # Once sending (from t_delta), the edges carry exactly the plan's load, relays included.
    assert m["totals"]["floats_per_active_sample"] == pytest.approx(24)
    assert "rms_steady" in m["kalman"]
    tr = np.load(out / "trace.npz")
    assert tr["xhat"].shape == (4, tr["t"].size, 6) and tr["x"].shape == (tr["t"].size, 6)
    # Relays: each hop of a 3-hop route is logged with its own delay.
    assert (tr["netem_delay"] >= 0.01).all() and (tr["netem_delay"] <= 0.05).all()
    for png in ("states.png", "errors.png"):
        assert (out / png).stat().st_size > 10_000
    assert "outputs in" in r.stdout
