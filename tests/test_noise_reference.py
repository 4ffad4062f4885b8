"""The kernel observer under noise: each agent's RMS against its expectation, and the reference.

Run with ``-s`` to see the numbers (they are in the assertion messages too). The expected
mean square error of agent ``i`` over the metric's window (the last half of the run) is
derived without any seed: the exact noise map (config/noise.py, agent/noise_map.py) gives
the output-noise part, a run without output noise gives the disturbance part (the error is
linear in the noise, so the two add in expectation).

**Tolerance.** A run's mean square error over the window ``W`` rests on about
``nu = W / tau_c`` independent values, with ``tau_c = 1 / min_h omega_h`` the memory of the
slowest kernel (1 s here): the error is a sum of kernel integrals that forget as
``e^{-omega_h t}``. Pooled over ``S`` seeds, ``nu = S W / tau_c``. The measured RMS over the
expected one then lies, with probability ``1 - 2 P``, within
``sqrt(chi2_nu(P) / nu) .. sqrt(chi2_nu(1 - P) / nu)`` (:func:`_spread`, ``P = 1e-3``): for
one 2.5 s window 0.06 .. 2.46, for six 0.48 .. 1.59. The spread is that wide because the
window still holds the start-up (docs/accuracy.md, section D: one realisation scatters from
2x to 8x the white-noise-model filter's RMS). The model-matched Kalman reference (the
centralised filter on all outputs, no delay, with the sine disturbance as oscillator states:
fdo.study.reference) is printed as the yardstick; docs/accuracy.md reports the ratios.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.stats import chi2

from fdo.agent.kalman import kalman_filter_batch
from fdo.config.design import design
from fdo.config.noise import expected_noise_rms
from fdo.config.scenario import OutputNoise, ProcessNoise, Scenario, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.study import reference as refs
from tests.helpers import example

#: Probability of each tail of the spread (a correct estimator fails a seed that rarely).
P_TAIL = 1e-3
#: Seeds pooled (5 s runs each): nu = 6 x 2.5 = 15.
SEEDS = [1, 2, 3, 4, 5, 6]
#: The noise-free examples' kernels, which the shipped ones replaced (docs/accuracy.md).
OLD = ([1.0, 2.0, 3.0, 4.0, 5.0], 2.0)


def _window(sc: Scenario) -> tuple[float, float]:
    """The window of ``rms_steady``: samples ``K // 2 .. K - 1``, in seconds."""
    return (sc.K // 2 * sc.system.dt, (sc.K - 1) * sc.system.dt)


def _ms(xhat: np.ndarray, x: np.ndarray) -> float:
    h = x.shape[0] // 2
    return float(np.mean((xhat[h:] - x[h:]) ** 2))


def _expected_rms(sc: Scenario) -> np.ndarray:
    """Per agent, ``sqrt(E[mean square error])`` over the window, derived without a seed."""
    noise = expected_noise_rms(sc, design(sc), window=_window(sc))
    clean = run_scenario(dataclasses.replace(sc, output_noise=OutputNoise()), "kernel")
    dist = [_ms(clean.xhat[i], clean.x) for i in range(sc.system.N)]
    return np.sqrt(np.square(noise) + np.asarray(dist))


def _spread(sc: Scenario, seeds: int) -> tuple[float, float]:
    """The range of measured / expected RMS (module docstring): ``nu = seeds W / tau_c``."""
    w0, w1 = _window(sc)
    tau_c = 1.0 / min(min(om) for om in sc.system.omega)
    nu = seeds * (w1 - w0) / tau_c
    return (
        float(np.sqrt(chi2.ppf(P_TAIL, nu) / nu)),
        float(np.sqrt(chi2.ppf(1 - P_TAIL, nu) / nu)),
    )


def _measured_rms(sc: Scenario, seeds: list[int]) -> np.ndarray:
    """Per agent, the RMS over the window pooled over ``seeds`` (all their samples)."""
    ms = [
        [_ms(r.xhat[i], r.x) for i in range(sc.system.N)]
        for r in (
            run_scenario(
                dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s)), "kernel"
            )
            for s in seeds
        )
    ]
    return np.sqrt(np.mean(ms, axis=0))


def _kalman_rms(sc: Scenario, seeds: list[int]) -> float:
    """The model-matched reference's RMS over the window, pooled over ``seeds`` (one pass)."""
    Xs, Ys = [], []
    for s in seeds:
        sc_s = dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s))
        X = sc_s.plant().trajectory(sc.K)
        Xs.append(X)
        Ys.append(np.hstack(sc_s.sensors().record(X)))
    m = refs.model_matched(
        sc.system.A, np.vstack(sc.system.C), sc.system.dt, sc.process_noise, sc.output_noise.bound
    )
    xk, *_ = kalman_filter_batch(m.Phi, m.H, m.Q[None], m.R, m.P0, np.array(Ys), sc.system.n)
    return float(np.sqrt(np.mean([_ms(x, X) for x, X in zip(xk[0], Xs, strict=True)])))


def _table(label: str, got: np.ndarray, exp: np.ndarray, ref: float) -> str:
    lines = [f"{label}: model-matched Kalman RMS {ref:.3e}"]
    lines += [
        f"  agent {i}: RMS {g:.3e}, expected {e:.3e} (ratio {g / e:.2f}), "
        f"{g / ref:.2f} x model-matched"
        for i, (g, e) in enumerate(zip(got, exp, strict=True), 1)
    ]
    return "\n".join(lines)


def test_every_agent_within_the_spread_of_its_expected_rms() -> None:
    """The scenario's own noise (seed 0), one 2.5 s window: nu = 2.5."""
    sc = load_scenario(example("paper-noisy"))
    exp, got = _expected_rms(sc), _measured_rms(sc, [sc.system.seed])
    lo, hi = _spread(sc, 1)
    report = _table(
        f"seed {sc.system.seed}, spread {lo:.2f} .. {hi:.2f}", got, exp, _kalman_rms(sc, [0])
    )
    print("\n" + report)
    assert np.all((got >= lo * exp) & (got <= hi * exp)), report


def test_the_same_parameters_are_exact_without_noise() -> None:
    sc = load_scenario(example("paper-noisy"))
    clean = dataclasses.replace(sc, output_noise=OutputNoise(), process_noise=ProcessNoise())
    run = run_scenario(clean, "kernel")
    k = round((sc.system.t_delta + sc.system.tau_bar) / sc.system.dt)
    worst = float(np.linalg.norm(run.xhat[:, k:] - run.x[None, k:], axis=2).max())
    print(
        f"\nnoise-free, omega = {sc.system.omega[0]}, omega_bar = {sc.system.omega_bar[0]}: "
        f"{worst:.2e}"
    )
    assert worst <= 1e-6


def test_pooled_over_noise_seeds() -> None:
    """Six seeds (nu = 15): the shipped and the old kernels each within their spread, and
    the shipped ones better, as their expectations say (7.2e-3 against 1.6e-2, agent 1)."""
    sc = load_scenario(example("paper-noisy"))
    old_sc = dataclasses.replace(
        sc,
        system=dataclasses.replace(
            sc.system, omega=(tuple(OLD[0]),) * sc.system.N, omega_bar=(OLD[1],) * sc.system.N
        ),
    )
    lo, hi = _spread(sc, len(SEEDS))
    assert _spread(old_sc, len(SEEDS)) == (lo, hi)  # the same slowest kernel, omega = 1
    ref = _kalman_rms(sc, SEEDS)
    reports, exps, gots = [], [], []
    for label, s in (("shipped", sc), ("omega 1..5, omega_bar 2", old_sc)):
        exp, got = _expected_rms(s), _measured_rms(s, SEEDS)
        reports.append(
            _table(f"{label}, seeds {SEEDS}, spread {lo:.2f} .. {hi:.2f}", got, exp, ref)
        )
        exps.append(exp)
        gots.append(got)
    report = "\n".join(reports)
    print("\n" + report)
    for exp, got in zip(exps, gots, strict=True):
        assert np.all((got >= lo * exp) & (got <= hi * exp)), report
    assert np.all(exps[0] < exps[1]) and np.all(gots[0] < gots[1]), report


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
