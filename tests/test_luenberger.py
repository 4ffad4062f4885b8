"""The Luenberger-type baseline (Han et al. 2019, reconstructed): design, stepping, traffic."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import block_diag, expm

from fdo.agent.baselines.fullstate import NeighbourHold
from fdo.agent.baselines.luenberger import LuenbergerMethod, rk4_linear
from fdo.agent.core import KIND_X, CoreStats, Message
from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.engine.record import RunRecord
from fdo.topology.observability import agent_observability
from fdo.topology.routes import edges, in_neighbours
from tests.helpers import example, max_error, sample, with_baselines


@pytest.fixture(scope="module")
def free_run() -> RunRecord:
    return run_scenario(load_scenario(example("paper-delay-free")), "luenberger")


@pytest.fixture(scope="module")
def delayed_run() -> RunRecord:
    return run_scenario(load_scenario(example("paper")), "luenberger")


def test_gains_place_the_poles_and_weight_by_the_lyapunov_matrix() -> None:
    sc = load_scenario(example("paper"))
    m = LuenbergerMethod(sc.system)
    for i, (g, Ci) in enumerate(zip(m.gains, sc.system.C, strict=True), 1):
        n_i = agent_observability(sc.system.A, Ci, i).n_i  # Krylov, not the SVD used by the design
        assert g.decomposition.n_i == n_i
        np.testing.assert_allclose(g.poles, np.linspace(-2.0, -6.0, n_i))
        # Output injection moves the observable modes to the poles, the rest stay A's.
        eig = np.linalg.eigvals(sc.system.A - g.L @ Ci)
        for p in g.poles:
            assert np.min(np.abs(eig - p)) < 1e-6, (i, p, eig)
        assert np.all(np.linalg.eigvalsh(g.M) > 0) and np.allclose(g.M, g.M.T)
    # Agent 4's second row is twice its first: it is not used.
    assert m.gains[3].decomposition.rows == (0,)
    assert np.all(m.gains[3].L[:, 1] == 0.0) and np.any(m.gains[3].L[:, 0] != 0.0)


def test_error_matrix_is_hurwitz_on_the_paper_example() -> None:
    rep = LuenbergerMethod(load_scenario(example("paper")).system).design_report()
    assert rep["stable"] and rep["strongly_connected"]
    # baselines.md found -1.34 for poles -2..-6, k = 10, gamma = 5 with its own script.
    assert rep["max_real_part"] == pytest.approx(-1.34, abs=0.01)
    assert rep["decay_rate"] == pytest.approx(-rep["max_real_part"])
    assert rep["rk4_amplification"] < 1.0  # dt = 1e-3 is inside RK4's stability region
    assert (rep["gamma"], rep["k"], rep["n_i"]) == (5.0, 10.0, [2, 5, 1, 5])


def _held_deviation(sc: Scenario, m: LuenbergerMethod, e0: np.ndarray, t: float) -> np.ndarray:
    """The first-order effect of holding the neighbours' estimates over each step.

    Held from ``t_k``, ``x_hat_j`` lags the truth of the step by ``t - t_k``; RK4 samples it
    at lags ``0, dt/2, dt/2, dt`` with weights ``1, 2, 2, 1 (/6)``, on average ``dt/2``. So
    agent ``i``'s error gets the input ``-(dt/2) gamma M_i sum_j W_ij x_hat_j'`` with
    ``x_hat_j' = A x + e_j'`` and ``e' = F e``: the deviation ``d`` from ``expm(F t) e0``
    solves ``d' = F d + B_x x + B_e e``, one matrix exponential of ``(x, e, d)``.
    """
    n, N = sc.system.n, sc.system.N
    Nn = N * n
    W = np.asarray(sc.system.adjacency.T, dtype=np.float64)  # W[i, j] = 1 iff j sends to i
    F = m.error_matrix()
    gain = (
        -(sc.system.dt / 2) * m.gamma * block_diag(*[g.M for g in m.gains]) @ np.kron(W, np.eye(n))
    )
    aug = np.zeros((n + 2 * Nn, n + 2 * Nn))
    aug[:n, :n] = sc.system.A
    aug[n : n + Nn, n : n + Nn] = F
    aug[n + Nn :, n + Nn :] = F
    aug[n + Nn :, :n] = gain @ np.kron(np.ones((N, 1)), sc.system.A)
    aug[n + Nn :, n : n + Nn] = gain @ F
    z = expm(aug * t) @ np.concatenate([sc.x0, e0, np.zeros(Nn)])
    return np.asarray(z[n + Nn :])


def test_delay_free_error_follows_the_error_matrix(tmp_path: Path, free_run: RunRecord) -> None:
    """Against ``expm(F t) e(0)`` of the continuous-time design: the discretisation is O(dt^2)
    with the neighbours extended along their slope; held, they add the O(dt) deviation that
    :func:`_held_deviation` predicts from the design alone."""
    sc = load_scenario(example("paper-delay-free"))
    m = LuenbergerMethod(sc.system)
    F = m.error_matrix()
    held = run_scenario(
        with_baselines(tmp_path, "paper-delay-free", {"luenberger": {"hold": "zero"}}),
        "luenberger",
    )
    e0 = (free_run.xhat[:, 0] - free_run.x[0]).reshape(-1)
    for t in (1.0, 2.0, 3.0, 5.0):
        ref = expm(F * t) @ e0
        k = sample(free_run, t)
        dev = np.abs((free_run.xhat[:, k] - free_run.x[k]).reshape(-1) - ref).max()
        d_held = (held.xhat[:, k] - held.x[k]).reshape(-1) - ref
        predicted = _held_deviation(sc, m, e0, t)
        assert dev < 1e-4, (t, dev)
        # Measured: the prediction is within 1 % (t = 1 s) to 0.3 % (t = 5 s) of the deviation.
        miss = np.abs(d_held - predicted).max() / np.abs(predicted).max()
        assert miss < 0.03, (t, miss)
        assert np.abs(predicted).max() > 10 * dev  # the hold's effect, well above the rest
    # The error really decays at the designed rate: from t = 1 to 5 it shrinks like F's modes
    # (the design's prediction, not a number read off a run), by more than 30x here.
    shrink = np.abs(expm(F * 5.0) @ e0).max() / np.abs(expm(F * 1.0) @ e0).max()
    assert shrink < 1 / 30
    assert max_error(free_run, 5.0) / max_error(free_run, 1.0) == pytest.approx(shrink, rel=0.01)


def test_rk4_linear_is_the_four_stage_rk4() -> None:
    rng = np.random.default_rng(7)
    n, h = 5, 0.01
    F = rng.normal(size=(n, n))
    a, b, c = rng.normal(size=(3, n))

    def u(t: float) -> np.ndarray:  # any input: RK4 samples it at t, t + h/2, t + h
        return np.asarray(a * np.sin(3 * t) + b * t**2 + c)

    x = rng.normal(size=n)
    t0 = 0.3
    k1 = F @ x + u(t0)
    k2 = F @ (x + h / 2 * k1) + u(t0 + h / 2)
    k3 = F @ (x + h / 2 * k2) + u(t0 + h / 2)
    k4 = F @ (x + h * k3) + u(t0 + h)
    stagewise = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    Phi, W_a, W_b, W_c = rk4_linear(F, h)
    matrix = Phi @ x + W_a @ u(t0) + W_b @ u(t0 + h / 2) + W_c @ u(t0 + h)
    np.testing.assert_allclose(matrix, stagewise, rtol=0, atol=1e-13)


def test_every_edge_carries_the_full_state_every_sample(delayed_run: RunRecord) -> None:
    sc = load_scenario(example("paper"))
    K, n = sc.K, sc.system.n
    assert set(delayed_run.edges) == set(edges(sc.system.adjacency))
    for e in edges(sc.system.adjacency):
        assert delayed_run.edges[e].messages == K and delayed_run.edges[e].floats == n * K
    assert (
        sum(c.floats for c in delayed_run.edges.values()) == n * len(edges(sc.system.adjacency)) * K
    )
    # The last D samples' messages are still in flight when the run ends.
    got = [a.floats_received for a in delayed_run.agents]
    assert got == [
        n * len(in_neighbours(sc.system.adjacency, i)) * (K - sc.system.D) for i in (1, 2, 3, 4)
    ]
    assert all(a.bad_messages == 0 for a in delayed_run.agents)
    m = make_method("luenberger", sc.system, design(sc))
    assert all(f.floats == n and f.start == 0 and f.kind == KIND_X for f in m.flows())


def test_delay_biases_the_estimate(free_run: RunRecord, delayed_run: RunRecord) -> None:
    """Han et al.'s design ignores delays: 0.27 s on every edge leaves a large error."""
    for t in (3.0, 4.0, 5.0):
        assert max_error(delayed_run, t) > 10 * max_error(free_run, t), t
    late = delayed_run.t >= 3.0
    err = np.abs(delayed_run.xhat[:, late] - delayed_run.x[None, late]).max(axis=(0, 2))
    assert err.min() > 0.1


def test_initial_estimates_are_seeded_per_agent(tmp_path: Path) -> None:
    sc = with_baselines(tmp_path, "paper", {"luenberger": {"x0_range": 5.0}})
    # 50 samples: shorter than t_delta, which with_duration refuses (the kernel's fixed time
    # must fall inside the run); the baseline has no t_delta, so replace the value directly.
    sc = dataclasses.replace(sc, duration=0.05)
    a, b = LuenbergerMethod(sc.system), LuenbergerMethod(sc.system)
    x0 = np.array([a.initial[i] for i in (1, 2, 3, 4)])
    assert np.array_equal(x0, np.array([b.initial[i] for i in (1, 2, 3, 4)]))
    assert np.abs(x0).max() <= 5.0 and np.abs(x0).max() > 1.0
    assert len({tuple(v) for v in x0}) == 4
    run = run_scenario(sc, "luenberger")
    assert np.array_equal(run.xhat[:, 0], x0)
    again = run_scenario(sc, "luenberger")
    assert np.array_equal(run.xhat, again.xhat)  # deterministic to the last bit


def test_neighbour_hold_keeps_the_newest_sample() -> None:
    stats = CoreStats()
    x0 = {2: np.zeros(3), 4: np.ones(3)}
    h = NeighbourHold(1, 3, 0.1, x0, linear=True, stats=stats)
    v = np.array([1.0, 2.0, 3.0])
    h.take([Message(KIND_X, 2, 1, 2, (), v)])
    np.testing.assert_allclose(h.sum_value, v + 1.0)
    np.testing.assert_allclose(h.sum_slope, v / 0.2)  # two samples after the initial one
    h.take([Message(KIND_X, 2, 1, 1, (), 9 * v)])  # late and older: ignored
    np.testing.assert_allclose(h.sum_value, v + 1.0)
    h.take(
        [
            Message(KIND_X, 3, 1, 5, (), v),  # not an in-neighbour
            Message(KIND_X, 4, 1, 5, (), v[:2]),  # wrong size
            Message("z", 4, 1, 5, (), v),  # wrong kind
        ]
    )
    assert (stats.messages, stats.bad_messages) == (2, 3)


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"k": -1.0}, "k"),
        ({"gamma": 0.0}, "gamma"),
        ({"poles": [-1.0, 2.0]}, "poles"),
        ({"poles": [-1.0, -2.0, -3.0]}, "poles"),  # three values for n_i = 5
        ({"hold": "cubic"}, "hold"),
        ({"x0_range": -1.0}, "x0_range"),
    ],
)
def test_bad_options_name_the_key(tmp_path: Path, table: dict[str, object], key: str) -> None:
    sc = with_baselines(tmp_path, "paper", {"luenberger": table})
    with pytest.raises(ValueError, match=f"baselines.luenberger.{key}"):
        LuenbergerMethod(sc.system)


def test_poles_override(tmp_path: Path) -> None:
    sc = with_baselines(tmp_path, "paper", {"luenberger": {"poles": [-1.0, -3.0]}})
    rep = LuenbergerMethod(sc.system).design_report()
    assert rep["poles"][1] == [-1.0, -1.5, -2.0, -2.5, -3.0] and rep["poles"][2] == [-1.0]


@pytest.mark.parametrize("method", ["luenberger", "finite-time"])
def test_cores_refuse_to_run_ahead(method: str) -> None:
    """x_hat_i(t_k) depends on what estimate(k - 1) received: observe(k) may not come first."""
    sc = load_scenario(example("paper"))
    core = make_method(method, sc.system, design(sc)).core(1)
    y = sc.system.C[0] @ sc.x0
    assert getattr(core, "lockstep", False)
    core.observe(0, y)
    with pytest.raises(ValueError, match="lock-step"):
        core.observe(1, y)
    core.estimate(0, [])
    with pytest.raises(ValueError, match="lock-step"):
        core.estimate(1, [])
    core.observe(1, y)
    core.estimate(1, [])
