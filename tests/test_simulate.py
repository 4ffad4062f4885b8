"""Acceptance of ``fdo simulate``: exact after t_delta + tau_bar, and nothing before."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.study.metrics import evaluate
from fdo.topology.observability import agent_observability
from fdo.topology.routes import edges
from tests.helpers import cycle_loads, example, run_fdo

EXACT = ["paper", "paper-delay-free", "ring-multihop", "leader-not-strongly-connected"]


@pytest.mark.parametrize("name", EXACT)
def test_exact_after_the_fixed_time(name: str) -> None:
    """The paper's fixed-lag form: nothing before t_delta + tau_bar, exact from then on."""
    sc = dataclasses.replace(
        (sc_ := load_scenario(example(name))),
        system=dataclasses.replace(sc_.system, reconstruction="fixed-lag"),
    )
    run = run_scenario(sc, "kernel")
    k_fixed = round((sc.system.t_delta + sc.system.tau_bar) / sc.system.dt)
    err = np.linalg.norm(run.xhat - run.x[None], axis=2)
    for i in range(sc.system.N):
        assert np.all(np.isnan(run.xhat[i, :k_fixed])), "an estimate before the data allow it"
        assert not np.isnan(run.xhat[i, k_fixed:]).any()
        assert err[i, k_fixed:].max() <= 1e-6, (i + 1, err[i, k_fixed:].max())
    m = evaluate(sc, run, kalman=False)
    for a in m.agents:
        assert a.accuracy.first_estimate_time == pytest.approx(
            sc.system.t_delta + sc.system.tau_bar
        )
        assert a.accuracy.convergence_time == pytest.approx(sc.system.t_delta + sc.system.tau_bar)


@pytest.mark.parametrize("name", EXACT)
def test_fresh_is_exact_as_soon_as_the_data_are_in(name: str) -> None:
    """The default: own rows at t, received rows at their time stamps (exact, no hold-back).

    The first estimate comes once every member's first rows have arrived: at t_delta plus
    the actual delay, never later than t_delta + tau_bar. From then on the estimate is exact.
    """
    sc = load_scenario(example(name))
    assert sc.system.reconstruction == "fresh"
    run = run_scenario(sc, "kernel")
    err = np.linalg.norm(run.xhat - run.x[None], axis=2)
    k_fixed = sc.system.k_delta + sc.system.D
    for i in range(sc.system.N):
        has = ~np.isnan(run.xhat[i]).any(axis=1)
        k0 = int(np.argmax(has))
        assert sc.system.k_delta <= k0 <= k_fixed, (i + 1, k0)
        assert has[k0:].all() and not has[:k0].any()
        assert err[i, k0:].max() <= 1e-6, (i + 1, err[i, k0:].max())
    firsts = [int(np.argmax(~np.isnan(run.xhat[i, :, 0]))) for i in range(sc.system.N)]
    if name == "paper":  # constant 0.27 s = tau_bar: the data are in exactly at the bound
        assert firsts == [k_fixed, k_fixed, k_fixed, k_fixed]
    if name == "ring-multihop":  # 10-50 ms per hop, tau_bar = 0.15 s: earlier than the bound
        assert max(firsts) < k_fixed, firsts


def test_delay_free_is_exact_from_t_delta() -> None:
    sc = load_scenario(example("paper-delay-free"))
    assert sc.system.tau_bar == 0.0
    run = run_scenario(sc, "kernel")
    k = sc.system.k_delta
    assert not np.isnan(run.xhat[:, k]).any() and np.isnan(run.xhat[:, k - 1]).all()
    assert np.linalg.norm(run.xhat[:, k:] - run.x[None, k:], axis=2).max() <= 1e-6


def test_messages_carry_only_the_planned_rows() -> None:
    sc = load_scenario(example("paper"))
    run = run_scenario(sc, "kernel")
    plan = design(sc)
    sent = sc.K - sc.system.k_delta  # one message per flow and sample from t_delta on
    # The paper's plan routes every member to its agent directly (no relays), so each edge
    # carries the rows of the one member-to-agent flow along it, if any.
    assert all(len(a.routes[j]) == 2 for a in plan.agents for j in a.cn)
    for src, dst in edges(sc.system.adjacency):
        rows = plan.agent(dst).rows.get(src, ())
        assert run.edges[(src, dst)].messages == (sent if rows else 0), (src, dst)
        assert run.edges[(src, dst)].floats == len(rows) * sent, (src, dst)
    # Each agent receives exactly the n - n_i rows it cannot observe (n_i by Krylov rank),
    # minus the last D = tau_bar / dt samples' messages, still in flight when the run ends.
    got = sent - sc.system.D
    n_i = [agent_observability(sc.system.A, Ci, i).n_i for i, Ci in enumerate(sc.system.C, 1)]
    assert n_i == [2, 5, 1, 5]  # the paper's Table: observable subspaces of C_1 .. C_4
    assert [a.floats_received for a in run.agents] == [(sc.system.n - m) * got for m in n_i]


def test_simulate_cli_writes_the_run_directory(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = run_fdo("simulate", str(example("ring-multihop")), "--out", str(out))
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["fixed_time"] == pytest.approx(1.15)
    assert {a["id"] for a in m["agents"]} == {1, 2, 3, 4}
    assert all(a["max_error_after_fixed_time"] <= 1e-6 for a in m["agents"])
    assert {(e["src"], e["dst"]) for e in m["edges"]} == {(1, 2), (2, 3), (3, 4), (4, 1)}
    # Once sending, each edge carries the plan's shared load (each origin's rows once, relays
    # included), less the blocks still in flight at the end: a block of sample s leaves an
    # edge by s + tau_bar / dt, so all but the last 150 of the 4000 sending samples cross.
    plan = design(load_scenario(example("ring-multihop")))
    floor = (5000 - 150 - 1000) / (5000 - 1000)
    for e in m["edges"]:
        load = plan.edge_loads()[(e["src"], e["dst"])]
        assert floor * load <= e["floats_per_sending_sample"] <= load, e
    # Unicast relaying would carry every flow on its own: on the ring the routes are forced,
    # so that load follows from the rows each agent is owed.
    unicast = sum(cycle_loads({a.id: a.rows for a in plan.agents}, 4).values())
    assert sum(plan.edge_loads().values()) == 16 < unicast == plan.unicast_floats_per_sample == 24
    assert "rms_steady" in m["kalman"]
    tr = np.load(out / "trace.npz")
    assert tr["xhat"].shape == (4, tr["t"].size, 6) and tr["x"].shape == (tr["t"].size, 6)
    # Relays: each bundle's hop is logged with its own delay.
    assert (tr["netem_delay"] >= 0.01).all() and (tr["netem_delay"] <= 0.05).all()
    for png in ("states.png", "errors.png"):
        assert (out / png).stat().st_size > 10_000
    assert "outputs in" in r.stdout
