"""The centralised references against independent computations.

- The time-varying gain settles on the steady-state gain that ``scipy.linalg
  .solve_discrete_are`` gives for the dual (control) Riccati equation, computed here.
- The uniform disturbance's ``Q_d`` equals ``Gamma Sigma Gamma^T`` with ``Gamma`` integrated
  by quadrature, not by the augmented exponential the code uses.
- On a small system whose model the filter has exactly (uniform process and output noise,
  ``x(0)`` drawn from the filter's prior) the mean square error over seeds matches the
  filter's own ``trace P``. Tolerance: the per-seed window means ``m_s`` are independent, so
  their mean lies within ``Z sd(m_s) / sqrt(S)`` of the expectation with probability
  ``1 - 2 Phi(-Z)`` (``Z = 4``: 6e-5) by the central limit theorem over ``S = 256`` seeds.
- The oscillator model reproduces the plant's sine exactly, and the model-matched filter on
  noise-free outputs is exact after the paper's fixed time where the white-noise-model
  filter is not.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.integrate import quad_vec
from scipy.linalg import expm, solve_discrete_are

from fdo.agent.kalman import StateSpace, kalman_filter, kalman_filter_batch
from fdo.config.scenario import OutputNoise, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.plant import Disturbance, Plant, Sensors
from fdo.study import reference as refs
from fdo.study.metrics import RunMetrics, evaluate
from tests.helpers import example

#: A damped oscillator seen through its position: small enough for many seeds.
A2 = np.array([[0.0, 1.0], [-2.0, -0.5]])
C2 = np.array([[1.0, 0.0]])
DT2 = 0.01
B_PROC = 1.0
B_OUT = 0.1
Z = 4.0
SEEDS = 256


def _small_model() -> StateSpace:
    return refs.model_matched(A2, C2, DT2, Disturbance("uniform", bound=B_PROC), B_OUT)


def test_uniform_disturbance_maps_to_gamma_sigma_gamma_by_quadrature() -> None:
    m = _small_model()
    gamma, _ = quad_vec(lambda s: expm(A2 * s), 0.0, DT2, epsabs=1e-15, epsrel=1e-13)
    want = gamma @ gamma.T * B_PROC**2 / 3.0
    assert np.allclose(m.Q, want, rtol=1e-10, atol=0.0)
    assert np.allclose(m.Phi, expm(A2 * DT2), rtol=1e-13)
    assert np.allclose(m.R, B_OUT**2 / 3.0)


def test_gain_converges_to_the_dual_riccati_solution() -> None:
    m = _small_model()
    P = solve_discrete_are(m.Phi.T, m.H.T, m.Q, m.R)
    L_ss = P @ m.H.T @ np.linalg.inv(m.H @ P @ m.H.T + m.R)
    Y = np.zeros((3000, 1))
    got = kalman_filter(m, Y)
    err = np.max(np.abs(got.gain - L_ss)) / np.max(np.abs(L_ss))
    print(f"\n|L_K - L_dare| / |L_dare| after 3000 steps: {err:.1e}")
    assert err < 1e-9
    assert np.allclose(got.P, P, rtol=1e-8)
    # The start is genuinely time-varying: the first gain is far from the steady one.
    first = kalman_filter(m, Y[:1]).gain
    assert np.max(np.abs(first - L_ss)) > 0.1 * np.max(np.abs(L_ss))


def test_mean_square_error_matches_the_filters_own_covariance() -> None:
    m = _small_model()
    K = 1500
    rng = np.random.default_rng(7)
    half = np.sqrt(3.0 * refs.P0)  # uniform on [-h, h] has variance h^2 / 3 = p0
    X, Y = [], []
    for s in range(SEEDS):
        x0 = rng.uniform(-half, half, 2)
        plant = Plant(A2, DT2, x0, Disturbance("uniform", bound=B_PROC), seed=s)
        x = plant.trajectory(K)
        X.append(x)
        Y.append(Sensors([C2], B_OUT, s).record(x)[0])
    Xs, Ys = np.array(X), np.array(Y)
    xhat, ptrace, *_ = kalman_filter_batch(m.Phi, m.H, m.Q[None], m.R, m.P0, Ys, 2)
    for win in (slice(0, 100), slice(400, K)):
        per_seed = np.mean(np.sum((xhat[0, :, win] - Xs[:, win]) ** 2, axis=2), axis=1)
        want = float(np.mean(ptrace[0, win]))
        got = float(np.mean(per_seed))
        tol = Z * float(np.std(per_seed, ddof=1)) / np.sqrt(SEEDS)
        print(f"\nwindow {win}: measured {got:.4e}, trace P {want:.4e}, tolerance {tol:.1e}")
        assert abs(got - want) <= tol
        assert tol < 0.25 * want  # informative: a filter 25 % off would be caught


def test_oscillator_reproduces_the_sine_exactly() -> None:
    sc = load_scenario(example("paper-noisy"))
    C = np.vstack(sc.system.C)
    m = refs.model_matched(sc.system.A, C, sc.system.dt, sc.process_noise, sc.output_noise.bound)
    X = sc.plant().trajectory(sc.K)
    z = np.r_[sc.x0, 0.0, sc.process_noise.amplitude]  # w(0) = a [sin 0, cos 0]
    worst = 0.0
    for k in range(sc.K):
        worst = max(worst, float(np.max(np.abs(z[: sc.system.n] - X[k]))))
        z = m.Phi @ z
    scale = float(np.max(np.abs(X)))
    print(f"\noscillator model against the plant, {sc.K} samples: {worst:.1e} (|x| {scale:.2f})")
    assert worst <= 1e-12 * scale * sc.K**0.5


def test_model_matched_filter_is_exact_without_output_noise() -> None:
    sc = load_scenario(example("paper-noisy"))
    sc = dataclasses.replace(sc, output_noise=OutputNoise()).with_duration(3.0)
    C = np.vstack(sc.system.C)
    X = sc.plant().trajectory(sc.K)
    Y = np.hstack(sc.sensors().record(X))
    k = round((sc.system.t_delta + sc.system.tau_bar) / sc.system.dt)
    scale = float(np.max(np.linalg.norm(X, axis=1)))
    mm = refs.model_matched(sc.system.A, C, sc.system.dt, sc.process_noise, 0.0)
    e_mm = float(np.max(np.linalg.norm(kalman_filter(mm, Y).xhat[k:] - X[k:], axis=1)))
    wn, _ = refs.white_noise(sc.system.A, C, sc.system.dt, sc.process_noise, 0.0)
    e_wn = float(np.max(np.linalg.norm(kalman_filter(wn, Y).xhat[k:] - X[k:], axis=1)))
    print(
        f"\nnoise-free outputs, after {k * sc.system.dt:g} s: model-matched {e_mm:.1e}, "
        f"white-noise model {e_wn:.1e} (|x| up to {scale:.2f})"
    )
    assert e_mm <= 1e-8 * scale
    assert e_wn > 1e-6 * scale


def test_metrics_list_every_reference_labelled() -> None:
    sc = load_scenario(example("paper-noisy"))
    m = evaluate(sc, run_scenario(sc, "kernel"))
    d = m.to_dict()
    assert d["kalman"]["model"] == refs.MODEL_MATCHED
    others = {r["model"]: r for r in d["references"]}
    assert set(others) == {refs.RANDOM_WALK, refs.WHITE_NOISE}
    rw = others[refs.RANDOM_WALK]
    assert rw["q"] in refs.Q_GRID
    assert others[refs.WHITE_NOISE]["q"] == 0.5 * 0.1**2 * sc.system.dt**2
    # The model-matched filter is the optimal one: below both the tuned and the white model.
    assert d["kalman"]["rms_steady"] < rw["rms_steady"]
    assert d["kalman"]["rms_steady"] < others[refs.WHITE_NOISE]["rms_steady"]
    back = RunMetrics.from_dict(d).to_dict()
    assert back["kalman"] == d["kalman"] and back["references"] == d["references"]
