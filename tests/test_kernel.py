"""The kernel observer core against independent computations."""

from __future__ import annotations

import dataclasses

import mpmath
import numpy as np
import pytest
import sympy as sp
from scipy.linalg import expm

from fdo.agent.kernel import KernelChannel
from fdo.config.design import design
from fdo.config.scenario import load_scenario
from tests.helpers import example


def _sym_kernel_derivatives(r: int, w: float, wbar: float, module: str = "math"):
    """K^(p)(t, tau) for p = 0..r, differentiated symbolically (independent of the code)."""
    t, tau = sp.symbols("t tau")
    K = sp.exp(-w * (t - tau)) * (1 - sp.exp(-wbar * tau)) ** r
    return [sp.lambdify((t, tau), sp.diff(K, tau, p), module) for p in range(r + 1)]


def quad(f, a: float, b: float) -> float:
    """A 30-digit reference integral (mpmath), independent of the code under test."""
    with mpmath.workdps(30):
        return float(mpmath.quad(f, [a, b]))


@pytest.mark.parametrize(
    ("r", "interp", "tol"),
    [(1, "cubic", 1e-11), (3, "cubic", 1e-10), (5, "cubic", 1e-9), (3, "linear", 1e-6)],
)
def test_images_match_quadrature(r: int, interp: str, tol: float) -> None:
    def y(s: float) -> float:
        return float(np.sin(1.3 * s) + 0.5 * np.cos(3.0 * s) + 0.2)

    def y_mp(s):
        return mpmath.sin(1.3 * s) + 0.5 * mpmath.cos(3.0 * s) + 0.2

    omega = [1.0, 2.0, 3.0, 4.0, 5.0][:r]
    wbar, dt = 2.0, 1e-3
    ch = KernelChannel(np.zeros(r), omega, wbar, dt, interp)
    T = 1.5
    for k in range(round(T / dt) + 1):
        ch.update(y(k * dt))
    xi = ch.images()
    for h, w in enumerate(omega):
        for p, Kp in enumerate(_sym_kernel_derivatives(r, w, wbar, "mpmath")):
            ref = quad(lambda s, Kp=Kp: Kp(T, s) * y_mp(s), 0.0, T)
            assert abs(xi[h, p] - ref) <= tol * max(1.0, abs(ref)), (h, p, xi[h, p], ref)


def test_gamma_rows_are_the_kernel_derivatives_on_the_diagonal() -> None:
    r, omega, wbar = 4, [1.0, 2.0, 3.0, 4.0], 2.0
    ch = KernelChannel(np.zeros(r), omega, wbar, 1e-3)
    for _ in range(1201):
        ch.update(0.0)
    t = 1.2
    G = ch.gamma()
    for h, w in enumerate(omega):
        Kp = _sym_kernel_derivatives(r, w, wbar)
        expected = [(-1) ** (r - 1 - q) * Kp[r - 1 - q](t, t) for q in range(r)]
        np.testing.assert_allclose(G[h], expected, rtol=1e-12, atol=1e-14)


def test_fixed_time_exactness_on_the_paper_channels() -> None:
    # Exact trajectory; every channel's z_hat must equal T_alpha x from t_delta on.
    sc = load_scenario(example("paper"))
    plan = design(sc)
    dt = sc.system.dt
    Phi = expm(sc.system.A * dt)
    X = np.array([np.linalg.matrix_power(Phi, k) @ sc.x0 for k in range(round(2.0 / dt) + 1)])
    for ap in plan.agents:
        for chp in ap.channels:
            ch = KernelChannel(
                chp.a, list(sc.system.omega[ap.id - 1]), sc.system.omega_bar[ap.id - 1], dt
            )
            Z = X @ chp.T_alpha.T
            worst = 0.0
            for k, xk in enumerate(X):
                ch.update(float(chp.c @ xk))
                if k >= sc.system.k_delta:
                    # Gamma z = Lambda holds on the exact coordinates ...
                    res = ch.gamma() @ Z[k] - ch.lam()
                    assert np.max(np.abs(res)) <= 1e-9 * max(1.0, np.max(np.abs(ch.lam())))
                    # ... and the solve recovers them.
                    worst = max(worst, float(np.max(np.abs(ch.z_hat() - Z[k]))))
            assert worst < 1e-8 * max(1.0, float(np.max(np.abs(Z)))), (ap.id, chp.row, worst)


def test_cubic_beats_linear_and_converges() -> None:
    # The error of the images falls like dt^2 (linear) and faster (cubic).
    def run(dt: float, interp: str) -> float:
        ch = KernelChannel(np.zeros(2), [1.0, 2.0], 2.0, dt, interp)
        T = 1.0
        for k in range(round(T / dt) + 1):
            ch.update(np.sin(2.0 * k * dt))
        Kp = _sym_kernel_derivatives(2, 1.0, 2.0, "mpmath")[2]
        ref = quad(lambda s: Kp(T, s) * mpmath.sin(2.0 * s), 0, T)
        return abs(ch.images()[0, 2] - ref)

    lin = [run(dt, "linear") for dt in (1e-2, 1e-3)]
    cub = [run(dt, "cubic") for dt in (1e-2, 1e-3)]
    assert 50 < lin[0] / lin[1] < 200  # second order
    assert cub[0] < lin[0] / 100 and cub[1] < 1e-11


def test_z_hat_needs_the_start_up_samples() -> None:
    ch = KernelChannel(np.zeros(2), [1.0, 2.0], 2.0, 1e-3)
    ch.update(1.0)
    with pytest.raises(RuntimeError):
        ch.z_hat()


def test_agents_of_one_system_share_their_propagators_and_get_expm_exactly() -> None:
    """The fresh reconstruction's ``e^{-A lag dt}`` is computed once per system and lag in a
    process (engine speed): every agent must get what ``expm`` gives it, bit for
    bit, and nobody may write to the shared matrix."""
    from fdo.agent.fixed_time import KernelMethod

    sc = load_scenario(example("paper"))
    plan = design(sc)
    method = KernelMethod(sc.system, plan)
    a1, a3 = method.core(1), method.core(3)
    assert a1._back is a3._back  # one table for the system
    for lag in (0, 1, 270, 271):
        back = a3._back.at(lag)
        assert np.array_equal(back, expm(sc.system.A * (-lag * sc.system.dt)))
        assert a1._back.at(lag) is back and not back.flags.writeable
    # Another system (here the same grid and -A) has its own table.
    spec = dataclasses.replace(sc.system, A=-sc.system.A)
    other = KernelMethod(spec, plan).core(1)
    assert other._back is not a1._back
    assert np.array_equal(other._back.at(5), expm(sc.system.A * (5 * sc.system.dt)))


@pytest.mark.parametrize("r", [1, 2, 4])
def test_the_phase_of_a_channels_tables_changes_no_bit(r: int) -> None:
    """Tables made from other samples (the phases that spread the agents' work over time)
    give the very same integrals and estimates, across several table boundaries."""
    from fdo.agent.kernel import CHUNK

    rng = np.random.default_rng(r)
    a = -rng.random(r)
    y = rng.standard_normal(3 * CHUNK + 17)
    runs = []
    for phase in (0, 1, CHUNK // 3, CHUNK - 1):
        ch = KernelChannel(a, [1.0, 2.0, 3.0, 4.0, 5.0], 2.0, 1e-3, phase=phase)
        states, zs = [], []
        for v in y:
            ch.update(v)
            states.append(ch.state.copy())
            if ch.m >= 3:
                zs.append(ch.z_hat())
        runs.append((np.array(states), np.array(zs)))
    for s, z in runs[1:]:
        assert np.array_equal(s, runs[0][0])
        assert np.array_equal(z, runs[0][1])
    assert runs[0][1].shape[0] == y.size - 3 and np.isfinite(runs[0][1]).all()
