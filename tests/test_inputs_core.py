"""Known inputs ``x' = A x + B u`` (zero-order hold) in the plant and the estimator core,
against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from fdo.config.scenario import load_scenario
from fdo.plant import Disturbance, Plant, zoh
from tests.helpers import example


def _paper_system(q: int = 2, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """The paper example's ``A`` and a random ``B`` (n x q), seeded."""
    sc = load_scenario(example("paper"))
    B = np.random.default_rng(seed).standard_normal((sc.n, q))
    return sc.A, B


def _held(U: np.ndarray, dt: float):
    """``u(t) = U[floor(t / dt)]``: the continuous input a zero-order hold makes of ``U``."""

    def u(t: float) -> np.ndarray:
        return U[min(int(np.floor(t / dt + 1e-12)), len(U) - 1)]

    return u


def test_zoh_matches_scipy_cont2discrete() -> None:
    A, B = _paper_system()
    for dt in (1e-3, 0.05, 0.7):
        Phi, G = zoh(A, B, dt)
        Ad, Bd, *_ = cont2discrete((A, B, np.eye(A.shape[0]), 0.0), dt, method="zoh")
        np.testing.assert_allclose(Phi, Ad, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(G, Bd, rtol=1e-13, atol=1e-15)


def test_zoh_of_a_singular_state_matrix_is_the_integral() -> None:
    # A = 0: Phi = I and G = dt B exactly; the A^{-1} (Phi - I) B formula would divide by 0.
    B = np.array([[1.0], [2.0]])
    Phi, G = zoh(np.zeros((2, 2)), B, 0.25)
    np.testing.assert_array_equal(Phi, np.eye(2))
    np.testing.assert_allclose(G, 0.25 * B, rtol=1e-15)


@pytest.mark.parametrize("kind", ["none", "sine"])
def test_plant_with_held_input_matches_an_ode_solver(kind: str) -> None:
    A, B = _paper_system()
    n, dt, K = A.shape[0], 0.05, 40
    x0 = np.linspace(-1.0, 1.0, n)
    U = np.random.default_rng(5).uniform(-1.0, 1.0, (K, 2))
    a, nu = (0.1, 7.0) if kind == "sine" else (0.0, 0.0)
    dist = Disturbance(kind, amplitude=a, frequency=nu)
    X = Plant(A, dt, x0, dist, B=B).trajectory(K, U)
    # The continuous system, integrated interval by interval (the held input jumps at t_k).
    x = x0.copy()
    for k in range(K):
        np.testing.assert_allclose(X[k], x, rtol=1e-10, atol=1e-11)
        sol = solve_ivp(
            lambda t, s, k=k: A @ s + B @ U[k] + a * np.sin(nu * t),
            (k * dt, (k + 1) * dt),
            x,
            rtol=1e-13,
            atol=1e-15,
            method="DOP853",
        )
        x = sol.y[:, -1]


def test_plant_refuses_a_missing_or_misshapen_input() -> None:
    A, B = _paper_system()
    p = Plant(A, 1e-3, np.ones(A.shape[0]), B=B)
    with pytest.raises(ValueError, match=r"^u: "):
        p.step()
    with pytest.raises(ValueError, match=r"^u: "):
        p.step(np.ones(3))
    with pytest.raises(ValueError, match=r"^u: "):
        Plant(A, 1e-3, np.ones(A.shape[0])).step(np.ones(2))


def test_an_autonomous_plant_is_unchanged_by_a_zero_input() -> None:
    A, B = _paper_system()
    x0 = np.linspace(-1.0, 1.0, A.shape[0])
    free = Plant(A, 1e-3, x0).trajectory(300)
    held = Plant(A, 1e-3, x0, B=B).trajectory(300, np.zeros((300, 2)))
    np.testing.assert_allclose(held, free, rtol=1e-12, atol=1e-14)
