"""The plant model against independent computations, and its reproducibility contract."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fdo.config.scenario import load_scenario
from fdo.plant import Disturbance, OutputNoiseStream, Plant, Sensors
from tests.helpers import example


def test_linear_part_is_the_matrix_exponential() -> None:
    sc = load_scenario(example("paper"))
    X = sc.plant().trajectory(2001)
    for k in (0, 1, 500, 2000):
        np.testing.assert_allclose(
            X[k], expm(sc.system.A * (k * sc.system.dt)) @ sc.x0, rtol=1e-11, atol=1e-13
        )


def test_sine_disturbance_matches_an_ode_solver() -> None:
    sc = load_scenario(example("paper"))
    a, w = 0.1, 50.0
    p = Plant(sc.system.A, sc.system.dt, sc.x0, Disturbance("sine", amplitude=a, frequency=w))
    X = p.trajectory(1001)
    sol = solve_ivp(
        lambda t, x: sc.system.A @ x + a * np.sin(w * t),
        (0, 1.0),
        sc.x0,
        t_eval=[0.25, 0.5, 1.0],
        rtol=1e-12,
        atol=1e-14,
        method="DOP853",
    )
    for j, t in enumerate(sol.t):
        np.testing.assert_allclose(X[round(t / sc.system.dt)], sol.y[:, j], rtol=1e-9, atol=1e-11)


def test_uniform_disturbance_is_bounded_and_seeded() -> None:
    sc = load_scenario(example("paper"))
    d = Disturbance("uniform", bound=0.1)
    X1 = Plant(sc.system.A, sc.system.dt, sc.x0, d, seed=3).trajectory(500)
    X2 = Plant(sc.system.A, sc.system.dt, sc.x0, d, seed=3).trajectory(500)
    X3 = Plant(sc.system.A, sc.system.dt, sc.x0, d, seed=4).trajectory(500)
    assert np.array_equal(X1, X2) and not np.array_equal(X1, X3)
    free = Plant(sc.system.A, sc.system.dt, sc.x0).trajectory(500)
    # |x - x_free| <= b * int_0^t |e^{As}| ds, crudely bounded by b t max|e^{As}|.
    bound = (
        0.1 * 0.5 * max(np.linalg.norm(expm(sc.system.A * s), 2) for s in np.linspace(0, 0.5, 50))
    )
    assert np.max(np.linalg.norm(X1 - free, axis=1)) <= bound * np.sqrt(6)


def test_output_noise_is_bounded_and_independent_of_the_number_of_agents() -> None:
    C = [np.eye(3)[:1], np.eye(3)[1:], np.eye(3)[2:]]
    X = np.random.default_rng(0).normal(size=(9000, 3))
    few = Sensors(C[:2], 0.2, seed=7).record(X)
    many = Sensors(C, 0.2, seed=7).record(X)
    assert np.array_equal(few[0], many[0]) and np.array_equal(few[1], many[1])
    noise = many[2] - X[:, 2:]
    assert np.max(np.abs(noise)) <= 0.2 and np.std(noise) > 0.1  # uniform: std = 0.2/sqrt 3
    # Streaming one sample at a time gives the same draws as recording a trajectory.
    nz = OutputNoiseStream(0.2, 1, 3, seed=7)
    streamed = np.array([X[k, 2:] + nz.at(k) for k in range(len(X))])
    assert np.array_equal(streamed, many[2])
