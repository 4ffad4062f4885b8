"""Known inputs ``x' = A x + B u`` (zero-order hold) in the plant and the estimator core,
against independent computations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import quad, solve_ivp
from scipy.signal import cont2discrete

from fdo.agent.core import Message
from fdo.agent.fixed_time import KernelAgent, KernelMethod
from fdo.agent.inputs import HeldInput
from fdo.agent.kernel import KernelChannel
from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.plant import Disturbance, Plant, zoh
from tests.helpers import example


def _paper_system(q: int = 2, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """The paper example's ``A`` and a random ``B`` (n x q), seeded."""
    sc = load_scenario(example("paper"))
    B = np.random.default_rng(seed).standard_normal((sc.system.n, q))
    return sc.system.A, B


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


# --- the channel: the input's kernel images and the output's quadrature across kinks ---------


def _companion(a: np.ndarray) -> np.ndarray:
    """The observer companion matrix of ``y^(r) = sum_p a_p y^(p)`` (first column reversed
    ``a``, ones above the diagonal), written out here rather than taken from the code."""
    r = a.size
    Az = np.zeros((r, r))
    for i in range(r):
        Az[i, 0] = a[r - 1 - i]
        if i + 1 < r:
            Az[i, i + 1] = 1.0
    return Az


def _kernel_derivatives(r: int, w: float, wbar: float):
    """``K^(p)(t, tau)`` for ``p = 0 .. r``, differentiated symbolically (not by the code)."""
    t, tau = sp.symbols("t tau")
    K = sp.exp(-w * (t - tau)) * (1 - sp.exp(-wbar * tau)) ** r
    return [sp.lambdify((t, tau), sp.diff(K, tau, p), "math") for p in range(r + 1)]


def _multisine(tk: np.ndarray) -> np.ndarray:
    """A two-input multisine sampled at ``tk``: shape ``(len(tk), 2)``."""
    return np.stack(
        [np.sin(3.0 * tk) + 0.3 * np.cos(7.0 * tk + 0.4), 0.5 * np.cos(2.0 * tk + 0.3)], axis=1
    )


@pytest.mark.parametrize("r", [1, 3])
def test_input_images_match_quadrature_of_the_held_input(r: int) -> None:
    omega, wbar, dt, T = [1.0, 2.0, 3.0][:r], 2.0, 0.05, 1.5
    M = round(T / dt)
    tk = np.arange(M + 1) * dt
    U = _multisine(tk)
    rng = np.random.default_rng(r)
    ch = KernelChannel(-rng.random(r), omega, wbar, dt, b=rng.standard_normal((r, 2)))
    for k in range(M + 1):
        ch.update(0.0, U[k])
    xi = ch.input_images()
    assert xi.shape == (r, r + 1, 2)
    for h, w in enumerate(omega):
        for p, Kp in enumerate(_kernel_derivatives(r, w, wbar)):
            for ell in range(2):

                def f(s: float, Kp=Kp, ell=ell) -> float:
                    return float(Kp(T, s) * U[min(int(s / dt), M - 1), ell])

                ref, _ = quad(f, 0.0, T, points=tk[1:-1], limit=200, epsabs=1e-14, epsrel=1e-13)
                assert abs(xi[h, p, ell] - ref) <= 1e-12 * max(1.0, abs(ref)), (h, p, ell)


def test_output_images_are_exact_across_the_kinks_of_a_held_input() -> None:
    # y''' = (input terms): z' = A_z z + b u with A_z nilpotent, so y is a cubic on each hold
    # interval with kinks at the samples. The cubic through four samples is exact on the
    # pieces' common continuation; only the kinks can spoil the images.
    r, omega, wbar, dt, T = 3, [1.0, 2.0, 3.0], 2.0, 0.05, 1.5
    M = round(T / dt)
    tk = np.arange(M + 1) * dt
    U = _multisine(tk)
    rng = np.random.default_rng(7)
    b = rng.standard_normal((r, 2))
    Az = _companion(np.zeros(r))
    Z = np.zeros((M + 1, r))
    Z[0] = [0.4, -0.7, 0.9]

    def piece(j: int, s: float) -> np.ndarray:  # z(t_j + s): Taylor series, A_z^3 = 0
        z, Bu = Z[j], b @ U[j]
        return z + s * (Az @ z + Bu) + s**2 / 2 * Az @ (Az @ z + Bu) + s**3 / 6 * Az @ Az @ Bu

    for j in range(M):
        Z[j + 1] = piece(j, dt)
    with_input = KernelChannel(np.zeros(r), omega, wbar, dt, b=b)
    blind = KernelChannel(np.zeros(r), omega, wbar, dt)
    for k in range(M + 1):
        with_input.update(float(Z[k, 0]), U[k])
        blind.update(float(Z[k, 0]))
    worst_with, worst_blind, scale = 0.0, 0.0, 0.0
    for h, w in enumerate(omega):
        for p, Kp in enumerate(_kernel_derivatives(r, w, wbar)):

            def f(s: float, Kp=Kp) -> float:
                j = min(int(s / dt), M - 1)
                return float(Kp(T, s) * piece(j, s - j * dt)[0])

            ref, _ = quad(f, 0.0, T, points=tk[1:-1], limit=200, epsabs=1e-14, epsrel=1e-13)
            scale = max(scale, abs(ref))
            worst_with = max(worst_with, abs(with_input.images()[h, p] - ref))
            worst_blind = max(worst_blind, abs(blind.images()[h, p] - ref))
    assert worst_with <= 1e-12 * max(1.0, scale), worst_with
    assert worst_blind >= 1e-6 * scale, worst_blind  # the kinks matter without the correction


@pytest.mark.parametrize("r", [1, 3, 5])
def test_channel_with_input_recovers_the_canonical_state_from_t_delta(r: int) -> None:
    rng = np.random.default_rng(20 + r)
    a = -rng.uniform(0.2, 2.0, r)
    b = rng.standard_normal((r, 2))
    dt, T, k_delta = 1e-3, 1.6, 1000
    tk = np.arange(round(T / dt) + 1) * dt
    U = _multisine(tk)
    Z = Plant(_companion(a), dt, rng.uniform(-1.0, 1.0, r), B=b).trajectory(tk.size, U)
    ch = KernelChannel(a, [1.0, 2.0, 3.0, 4.0, 5.0], 2.0, dt, b=b)
    worst = 0.0
    for k in range(tk.size):
        ch.update(float(Z[k, 0]), U[k])
        if k >= k_delta:
            # Gamma z = Lambda + mu on the exact coordinates, and the solve recovers them.
            res = ch.gamma() @ Z[k] - ch.lam() - ch.mu()
            assert np.max(np.abs(res)) <= 1e-9 * max(1.0, float(np.max(np.abs(ch.lam()))))
            worst = max(worst, float(np.max(np.abs(ch.z_hat() - Z[k]))))
    assert worst <= 1e-8 * float(np.max(np.abs(Z))), worst


def test_a_zero_input_gain_gives_the_autonomous_channel() -> None:
    rng = np.random.default_rng(3)
    a, y = -rng.random(3), rng.standard_normal(1300)
    free = KernelChannel(a, [1.0, 2.0, 3.0], 2.0, 1e-3)
    held = KernelChannel(a, [1.0, 2.0, 3.0], 2.0, 1e-3, b=np.zeros((3, 2)))
    for k, v in enumerate(y):
        free.update(float(v))
        held.update(float(v), rng.standard_normal(2))
        if k >= 1000:
            np.testing.assert_allclose(held.z_hat(), free.z_hat(), rtol=1e-13, atol=1e-13)


def test_a_channel_with_input_refuses_a_sample_without_it() -> None:
    ch = KernelChannel(np.array([-1.0]), [1.0], 2.0, 1e-3, b=np.ones((1, 1)))
    with pytest.raises(ValueError, match=r"^u: "):
        ch.update(0.0)


# --- the agent core: local estimates and the prediction over each block's delay ---------------


def test_forced_sum_is_the_plant_from_rest() -> None:
    A, B = _paper_system()
    dt = 1e-3
    U = _multisine(np.arange(700) * dt)
    held = HeldInput(A, B, dt)
    for k, u in enumerate(U):
        held.push(k, u)
    for s, k in ((0, 700), (100, 370), (650, 651), (5, 5)):
        rest = Plant(A, dt, np.zeros(A.shape[0]), B=B).trajectory(
            k - s + 1, np.vstack([U[s:k], U[:1]])
        )
        np.testing.assert_allclose(held.forced(s, k), rest[-1], rtol=1e-12, atol=1e-14)
    held.drop_before(300)
    with pytest.raises(ValueError, match=r"^u: "):
        held.forced(299, 400)
    with pytest.raises(ValueError, match=r"^u: "):
        held.push(5, U[0])


def _run_core(
    reconstruction: str, delay: int, B: np.ndarray | None, duration: float = 1.8
) -> tuple[np.ndarray, dict[int, np.ndarray], int, dict[int, KernelAgent]]:
    """Drive every agent's core on the paper example (no scenario run, no engine): exact
    samples of ``y`` and ``u``, each message delivered ``delay`` samples after its sample.

    Returns the true states, each agent's estimates (by row of sample), the first sample
    the estimates must be exact from (``k_delta + D``) and the cores.
    """
    sc = load_scenario(example("paper"))
    plan = design(sc)
    spec = dataclasses.replace(sc.system, reconstruction=reconstruction, B=B)
    method = KernelMethod(spec, plan)
    cores = {i: method.core(i) for i in range(1, spec.N + 1)}
    K = round(duration / spec.dt)
    U = _multisine(np.arange(K) * spec.dt)
    X = Plant(sc.system.A, sc.system.dt, sc.x0, B=B).trajectory(K, None if B is None else U)
    due: dict[int, list[Message]] = {}
    est = {i: np.full((K, spec.n), np.nan) for i in cores}
    for k in range(K):
        for i, core in cores.items():
            y = spec.C[i - 1] @ X[k]
            msgs = core.observe(k, y) if B is None else core.observe(k, y, U[k])
            for m in msgs:
                due.setdefault(k + delay, []).append(m)
        inbox = sorted(due.pop(k, []), key=Message.sort_key)
        for i, core in cores.items():
            est[i][k] = core.estimate(k, [m for m in inbox if m.dest == i])
    return X, est, spec.k_delta + spec.D, cores


@pytest.mark.parametrize("reconstruction", ["fresh", "fixed-lag"])
@pytest.mark.parametrize("delay", [0, 270])
def test_every_agent_is_exact_from_t_delta_plus_tau_bar_with_a_known_input(
    reconstruction: str, delay: int
) -> None:
    A, B = _paper_system()
    X, est, k0, cores = _run_core(reconstruction, delay, B)
    # The input moves the state: without its terms the estimates would be far off.
    free = Plant(A, 1e-3, X[0]).trajectory(X.shape[0])
    assert np.max(np.abs(X[k0:] - free[k0:])) > 0.1
    scale = float(np.max(np.abs(X)))
    for i, xh in est.items():
        err = float(np.max(np.abs(xh[k0:] - X[k0:])))
        assert err <= 1e-8 * scale, (i, reconstruction, delay, err)
    # The input samples no prediction can start from any more were forgotten.
    for core in cores.values():
        assert core.held is not None and core.held.first >= X.shape[0] - 256 - 2 * 270


def test_an_input_system_driven_by_zero_input_is_the_autonomous_observer() -> None:
    _, B = _paper_system()
    X0, est0, k0, _ = _run_core("fresh", 270, None, duration=1.4)
    zero = np.zeros_like(B)
    X1, est1, _, _ = _run_core("fresh", 270, zero, duration=1.4)
    np.testing.assert_array_equal(X0, X1)
    for i in est0:
        np.testing.assert_allclose(est1[i][k0:], est0[i][k0:], rtol=1e-9, atol=1e-10)


def test_an_input_system_refuses_a_sample_without_the_input() -> None:
    sc = load_scenario(example("paper"))
    spec = dataclasses.replace(sc.system, B=_paper_system()[1])
    core = KernelMethod(spec, design(sc)).core(1)
    with pytest.raises(ValueError, match=r"^u: "):
        core.observe(0, spec.C[0] @ sc.x0)


def test_linear_interpolation_with_input_is_exact_on_a_piecewise_linear_output() -> None:
    # y' = b u with u held: y is linear on each interval, which linear interpolation integrates
    # exactly (its window never crosses a kink), so z_hat = y from t_delta on.
    dt, b = 1e-3, np.array([[0.8, -1.3]])
    U = _multisine(np.arange(1300) * dt)
    y = np.concatenate([[0.3], 0.3 + np.cumsum(U[:-1] @ b[0]) * dt])
    ch = KernelChannel(np.zeros(1), [1.0], 2.0, dt, "linear", b=b)
    for k in range(U.shape[0]):
        ch.update(float(y[k]), U[k])
        if k >= 1000:
            assert abs(float(ch.z_hat()[0]) - y[k]) <= 1e-12, k


@pytest.mark.parametrize("r", [1, 3])
def test_the_phase_of_a_channels_tables_changes_no_bit_with_input(r: int) -> None:
    from fdo.agent.kernel import CHUNK

    rng = np.random.default_rng(40 + r)
    a, b = -rng.random(r), rng.standard_normal((r, 2))
    y, U = rng.standard_normal(2 * CHUNK + 9), rng.standard_normal((2 * CHUNK + 9, 2))
    runs = []
    for phase in (0, 1, CHUNK // 3, CHUNK - 1):
        ch = KernelChannel(a, [1.0, 2.0, 3.0], 2.0, 1e-3, phase=phase, b=b)
        zs = []
        for k in range(y.size):
            ch.update(float(y[k]), U[k])
            if ch.m >= 3:
                zs.append(ch.z_hat())
        runs.append(np.array(zs))
    for z in runs[1:]:
        assert np.array_equal(z, runs[0])
