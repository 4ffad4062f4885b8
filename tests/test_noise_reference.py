"""The kernel observer under noise, against the centralised Kalman reference.

Run with ``-s`` to see the numbers (they are in the assertion messages too). Why the limits
are what they are is in docs/accuracy.md: each agent estimates its own canonical coordinates
without bias from its own output alone, and no choice of kernel parameters brings the
expected steady-state RMS of agent 1 below about 3.3x the Kalman filter's (which sees every
output at once, without delay). The shipped parameters reach about 3.5x in expectation; one
noise realisation scatters widely around that (2x to 8x over 16 seeds), and the scenario's
own (seed 0) gives 5.8x.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdo.config.scenario import OutputNoise, ProcessNoise, Scenario, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.study.metrics import evaluate, kalman_reference
from tests.helpers import example

#: Worst agent RMS / Kalman RMS allowed on the scenario's own noise (measured: 5.79).
SEED0_LIMIT = 6.0
#: Over seeds 1-4 (RMS pooled over the seeds): the shipped parameters against Kalman
#: (measured 4.88x for agent 1, the expectation being 3.5x) and against the noise-free
#: examples' omega = 1..5, omega_bar = 2 (measured 0.66 for agents 1-3, 0.34 for agent 4).
POOLED_LIMIT = 5.5
BETTER_THAN_OLD = 0.75
OLD = ([1.0, 2.0, 3.0, 4.0, 5.0], 2.0)


def _table(rows: list[tuple[str, float]], ref: float) -> str:
    lines = [f"Kalman reference RMS {ref:.3e}"]
    lines += [f"  {name}: RMS {v:.3e} = {v / ref:.2f} x Kalman" for name, v in rows]
    return "\n".join(lines)


def _kernel_rms(sc: Scenario) -> list[float]:
    m = evaluate(sc, run_scenario(sc, "kernel"), kalman=False)
    return [float(a.accuracy.rms_steady or np.nan) for a in m.agents]


def _kalman_rms(sc: Scenario) -> float:
    X = sc.plant().trajectory(sc.K)
    xk, _ = kalman_reference(sc, X, sc.sensors().record(X))
    h = sc.K // 2
    return float(np.sqrt(np.mean((xk[h:] - X[h:]) ** 2)))


def test_every_agent_against_the_kalman_reference() -> None:
    sc = load_scenario(example("paper-noisy"))
    m = evaluate(sc, run_scenario(sc, "kernel"))
    assert m.kalman is not None
    ref = float(m.kalman.accuracy.rms_steady or np.nan)
    rows = [(f"agent {a.id}", float(a.accuracy.rms_steady or np.nan)) for a in m.agents]
    report = _table(rows, ref)
    print("\n" + report)
    assert all(v / ref <= SEED0_LIMIT for _, v in rows), report


def test_the_same_parameters_are_exact_without_noise() -> None:
    sc = load_scenario(example("paper-noisy"))
    clean = dataclasses.replace(sc, output_noise=OutputNoise(), process_noise=ProcessNoise())
    run = run_scenario(clean, "kernel")
    k = round((sc.t_delta + sc.tau_bar) / sc.dt)
    worst = float(np.linalg.norm(run.xhat[:, k:] - run.x[None, k:], axis=2).max())
    print(f"\nnoise-free, omega = {sc.omega[0]}, omega_bar = {sc.omega_bar[0]}: {worst:.2e}")
    assert worst <= 1e-6


def _pooled(values: list[list[float]]) -> np.ndarray:
    """RMS over noise seeds of per-seed RMS values (the RMS of all their samples together)."""
    return np.asarray(np.sqrt(np.mean(np.square(values), axis=0)))


def test_pooled_over_noise_seeds() -> None:
    sc = load_scenario(example("paper-noisy"))
    seeds = [1, 2, 3, 4]
    old_sc = dataclasses.replace(sc, omega=[OLD[0]] * sc.N, omega_bar=[OLD[1]] * sc.N)
    ref = float(_pooled([[_kalman_rms(dataclasses.replace(sc, seed=s))] for s in seeds])[0])
    shipped = _pooled([_kernel_rms(dataclasses.replace(sc, seed=s)) for s in seeds])
    old = _pooled([_kernel_rms(dataclasses.replace(old_sc, seed=s)) for s in seeds])
    rows = [(f"agent {i} shipped", float(v)) for i, v in enumerate(shipped, 1)]
    rows += [(f"agent {i} omega 1..5, omega_bar 2", float(v)) for i, v in enumerate(old, 1)]
    report = f"pooled over seeds {seeds}\n" + _table(rows, ref)
    print("\n" + report)
    assert np.all(shipped / ref <= POOLED_LIMIT), report
    assert np.all(shipped <= BETTER_THAN_OLD * old), report


def test_expected_noise_part_sits_just_above_the_gauss_markov_bound() -> None:
    """Without drawing noise: the exact covariance of the code's recursion against the bound.

    Each channel's ``z_hat`` is linear in its samples and exact on noise-free trajectories, so
    by Gauss-Markov its covariance is at least the least-squares one from the same samples
    (``unbiased_bound_cov``: a Kalman filter without process noise from a diffuse prior, which
    never touches the kernel code). Mapped through the same ``e^{A tau_bar} M_i^{-1}``, every
    agent's expected noise part is bounded below; a biased estimate or a wrong recursion would
    cross the bound. The shipped parameters were tuned to within 5 % of it (docs/accuracy.md,
    section D: 3.5-3.8 % above).
    """
    from benchmarks.bench_accuracy import noise_var_x

    sc = load_scenario(example("paper-noisy"))
    h = sc.K // 2  # the steady window of rms_steady
    bound = [float(np.mean(v[h:])) for v in noise_var_x(sc, bound=True)]
    exact = [float(np.mean(v[h:])) for v in noise_var_x(sc)]
    ratio = np.sqrt(np.asarray(exact) / np.asarray(bound))
    print(f"\nexpected noise RMS / Gauss-Markov bound: {np.round(ratio, 4)}")
    assert np.all(ratio >= 1.0), ratio
    assert np.all(ratio <= 1.05), ratio
