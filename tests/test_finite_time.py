"""The finite-time baseline (after Silm et al. 2019, reconstructed): what it measurably does."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from fdo.agent.baselines.finite_time import FiniteTimeMethod
from fdo.config.scenario import load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.engine.record import RunRecord
from fdo.topology.routes import edges
from tests.helpers import example, max_error, sample, short, with_baselines


@pytest.fixture(scope="module")
def free_run() -> RunRecord:
    return run_scenario(short("paper-delay-free", 8.0), "finite-time")


@pytest.fixture(scope="module")
def linear_run(tmp_path_factory: pytest.TempPathFactory) -> RunRecord:
    """The same observer with ``alpha = beta = 1``: its linear limit."""
    sc = with_baselines(
        tmp_path_factory.mktemp("lin"), "paper-delay-free", {"finite_time": {"alpha": 1.0}}
    )
    return run_scenario(sc, "finite-time")


def test_chain_gains_place_the_poles() -> None:
    m = FiniteTimeMethod(load_scenario(example("paper")).system)
    rep = m.design_report()
    for d, chans in zip(m.designs, rep["channels"], strict=True):
        off = 0
        for ch in chans:
            r = ch["order"]
            # Linear error dynamics of one chain: e' = (shift - l e_0^T) e.
            J = np.diag(np.ones(r - 1), 1)
            J[:, 0] -= d.l[off : off + r]
            eig = np.sort_complex(np.linalg.eigvals(J))
            np.testing.assert_allclose(eig.real, np.sort(ch["poles"]), atol=1e-6)
            ex = ch["exponents"]
            assert ex[0] == rep["alpha"] < 1 and ex[-1] > 0 and np.all(np.diff(ex) < 0)
            off += r
    lin = rep["linear_limit"]
    assert lin["stable"] and lin["rk4_amplification"] < 1.0
    # A cascade: the chains' poles are modes of the whole error dynamics.
    eig = np.linalg.eigvals(m.linear_error_matrix())
    for p in (-2.0, -3.0, -4.0, -5.0, -6.0):
        assert np.min(np.abs(eig - p)) < 1e-6


def test_linear_limit_follows_its_error_matrix(linear_run: RunRecord) -> None:
    """With alpha = beta = 1 the core integrates exactly the design report's linear system."""
    sc = load_scenario(example("paper-delay-free"))
    m = FiniteTimeMethod(sc.system)
    F = m.linear_error_matrix()
    x0 = sc.x0
    eps0 = np.concatenate(
        [
            np.concatenate([d.T_z @ (x0 - m.initial[i]), d.U @ (x0 - m.initial[i])])
            for i, d in enumerate(m.designs, 1)
        ]
    )
    Xb = np.zeros((sc.system.N * sc.system.n, eps0.size))
    off = 0
    for i, d in enumerate(m.designs):
        Xb[i * sc.system.n : (i + 1) * sc.system.n, off : off + d.nz + d.nw] = d.X
        off += d.nz + d.nw
    for t in (1.0, 2.0, 3.0, 5.0):
        ref = Xb @ expm(F * t) @ eps0  # x - x_hat of every agent
        k = sample(linear_run, t)
        got = (linear_run.x[k][None] - linear_run.xhat[:, k]).reshape(-1)
        assert np.abs(got - ref).max() < 1e-4, t
    assert max_error(linear_run, 5.0) > 1e-3  # rate 2: far from zero at t = 5


def test_local_order_one_chains_vanish_in_finite_time() -> None:
    """``e' = -l ⌈e⌋^alpha`` has the closed form ``(|e0|^{1-a} - (1-a) l t)^{1/(1-a)}``, zero
    from ``T = |e0|^{1-a} / ((1-a) l)`` on; the chains of agents 1 and 3 are of that kind."""
    sc = load_scenario(example("paper-delay-free"))
    m = FiniteTimeMethod(sc.system)
    a = m.alpha
    K = round(11.5 / sc.system.dt) + 1
    X = sc.plant().trajectory(K)
    Y = sc.sensors().record(X)
    t = np.arange(K) * sc.system.dt
    for i in (1, 3):
        core, d = m.core(i), m.designs[i - 1]
        assert all(ch.order == 1 for ch in d.channels)
        err = np.empty((K, d.nz))
        for k in range(K):
            core.observe(k, Y[i - 1][k])
            core.estimate(k, [])
            err[k] = d.T_z @ X[k] - core.s[: d.nz]
        for q in range(d.nz):
            e0, l = err[0, q], d.l[q]
            ref = np.sign(e0) * np.maximum(0.0, abs(e0) ** (1 - a) - (1 - a) * l * t) ** (
                1 / (1 - a)
            )
            T = abs(e0) ** (1 - a) / ((1 - a) * l)
            assert T < 11.0
            assert np.abs(err[:, q] - ref).max() < 1e-8
            assert np.abs(err[t >= T, q]).max() < 1e-13  # rounding level of O(1) values
            assert abs(err[sample_at(t, 0.5 * T), q]) > 1e-6  # not before


def sample_at(t: np.ndarray, value: float) -> int:
    return int(np.argmin(np.abs(t - value)))


def _late_error(run: RunRecord, t0: float = 6.0) -> np.ndarray:
    late = run.t >= t0
    return np.asarray(np.abs(run.xhat[:, late] - run.x[None, late]).max(axis=(0, 2)))


#: The floor's order in ``dt``: each step extends the neighbours' estimates along the slope of
#: their two newest samples (``hold = "linear"``, agent/baselines/fullstate.py), a second-order
#: extrapolation; the output's cubic interpolation and RK4 are fourth order, so the
#: extrapolation error is what the homogeneous error dynamics settle on.
FLOOR_ORDER = 2
#: Relative tolerance on ``floor(2 dt) / floor(dt) = 2^FLOOR_ORDER``: the neighbouring
#: orders 1 and 3 give 2 and 8, so 25 % separates them.
ORDER_TOL = 0.25


def test_delay_free_error_reaches_the_floor(free_run: RunRecord, linear_run: RunRecord) -> None:
    """Faster than the linear limit, down to a floor that the fixed step sets, by t = 6 s.

    Derived, not set above today's output: the error is flat after 6 s (max / min below 2,
    where the 3.6/s at which it falls before would give e^7 over those 2 s) and the floor
    scales as ``dt^FLOOR_ORDER``, checked against the same run at ``2 dt`` (measured
    3.85e-7 at 1 ms, 1.51e-6 at 2 ms, 6.0e-6 at 4 ms: 3.9x and 4.0x per doubling).
    """
    assert max_error(free_run, 5.0) < 1e-4
    assert max_error(free_run, 5.0) < 1e-2 * max_error(linear_run, 5.0)
    sc = short("paper-delay-free", 8.0)
    coarse = run_scenario(
        dataclasses.replace(sc, system=dataclasses.replace(sc.system, dt=2 * sc.system.dt)),
        "finite-time",
    )
    fine, wide = _late_error(free_run), _late_error(coarse)
    ratio = float(np.median(wide) / np.median(fine))
    print(f"\nfloor after 6 s (median): {np.median(fine):.2e}, at 2 dt {np.median(wide):.2e}")
    assert fine.max() / fine.min() < 2.0
    assert abs(ratio / 2**FLOOR_ORDER - 1) < ORDER_TOL, ratio


def test_delay_keeps_the_error_bounded_away_from_zero(free_run: RunRecord) -> None:
    run = run_scenario(load_scenario(example("paper")), "finite-time")
    err = np.abs(run.xhat - run.x[None]).max(axis=(0, 2))
    assert np.isfinite(err).all() and err.max() < 5.0
    assert err[run.t >= 3.0].min() > 0.05
    assert max_error(run, 3.0) > 30 * max_error(free_run, 3.0)
    assert max_error(run, 5.0) > 1e3 * max_error(free_run, 5.0)


def test_traffic_and_determinism(tmp_path: Path) -> None:
    sc = with_baselines(tmp_path, "paper", {"finite_time": {"x0_range": 2.0}})
    sc = dataclasses.replace(sc, duration=0.3)  # below t_delta: see the Luenberger twin
    a = run_scenario(sc, "finite-time")
    b = run_scenario(sc, "finite-time")
    assert np.array_equal(a.xhat, b.xhat)
    for e in edges(sc.system.adjacency):
        assert a.edges[e].messages == sc.K and a.edges[e].floats == sc.system.n * sc.K
    assert (
        sum(c.floats for c in a.edges.values())
        == sc.system.n * len(edges(sc.system.adjacency)) * sc.K
    )


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"alpha": 0.75}, "alpha"),  # the order-5 chains need alpha > 0.8
        ({"alpha": 1.5}, "alpha"),
        ({"beta": 0.0}, "beta"),
        ({"gamma": -1.0}, "gamma"),
        ({"poles": [-1.0, -1.0]}, "poles"),
        ({"hold": "none"}, "hold"),
    ],
)
def test_bad_options_name_the_key(tmp_path: Path, table: dict[str, object], key: str) -> None:
    sc = with_baselines(tmp_path, "paper", {"finite_time": table})
    with pytest.raises(ValueError, match=f"baselines.finite_time.{key}"):
        FiniteTimeMethod(sc.system)
