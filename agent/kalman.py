"""The centralised reference: a steady-state Kalman filter on all outputs, with no delay.

The sampled model is ``x_{k+1} = Phi x_k + w_k``, ``y_k = C x_k + v_k`` with
``Q = q I`` and ``R = r I``; the gain comes from the discrete algebraic Riccati equation

.. math::

    P = \\Phi P \\Phi^T - \\Phi P C^T (C P C^T + R)^{-1} C P \\Phi^T + Q,
    \\qquad L = P C^T (C P C^T + R)^{-1},

and the filter runs ``x_hat_k = x_pred_k + L_k (y_k - C x_pred_k)``, ``x_pred_{k+1} = Phi x_hat_k``
from ``x_pred_0 = 0`` with a wide prior ``P_0 = p0 I``. The gain ``L_k`` follows the Riccati
recursion and settles on the steady-state ``L`` above (the filter switches to it once they
agree to 1e-12): a steady-state gain alone, started from zero, would spend seconds in its
start-up transient when ``Q`` is honest and small, and the reference would then measure that
transient rather than the filter's accuracy. It sees every output at once, with no delay, so
it is the accuracy yardstick for the distributed methods, not a competitor under the same
constraints.

Default covariances follow the scenario's noise: ``r = b^2 / 3`` for output noise uniform in
``[-b, b]``; ``q`` is the per-sample variance of the disturbance's effect,
``(a^2 / 2) dt^2`` for ``a sin(omega t)`` and ``(b^2 / 3) dt^2`` for uniform ``[-b, b]``; both
floored at 1e-12 so a noise-free run still has a well-posed filter.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from fdo.types import Array

__all__ = [
    "default_covariances",
    "kalman_filter",
    "kalman_gain",
]


def kalman_gain(A: Array, C: Array, dt: float, q: float, r: float) -> tuple[Array, Array]:
    """Discrete transition ``Phi = e^{A dt}`` and the steady-state gain ``L``.

    ``P`` solves the discrete algebraic Riccati equation of the module docstring with
    ``Q = q I``, ``R = r I`` (each floored at 1e-12), and ``L = P C^T (C P C^T + R)^{-1}``.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : all agents' outputs stacked, shape ``(m, n)``.
    dt : sampling period.
    q : process noise variance per state and sample.
    r : output noise variance per row.

    Returns
    -------
    Phi : shape ``(n, n)``.
    L : shape ``(n, m)``.
    """
    Phi = expm(A * dt)
    n, m = A.shape[0], C.shape[0]
    Q = max(q, 1e-12) * np.eye(n)
    R = max(r, 1e-12) * np.eye(m)
    P = solve_discrete_are(Phi.T, C.T, Q, R)
    L = np.linalg.solve((C @ P @ C.T + R).T, (P @ C.T).T).T
    return Phi, L


def kalman_filter(
    A: Array, C: Array, Y: Array, dt: float, q: float, r: float, p0: float = 10.0
) -> Array:
    """Filtered estimates ``x_hat_k`` (K, n) of the stacked outputs ``Y`` (K, m).

    .. math:: \\hat x_k = x^-_k + L_k (y_k - C x^-_k), \\qquad x^-_{k+1} = \\Phi \\hat x_k,

    from ``x^-_0 = 0``, ``P_0 = p0 I``; ``L_k`` follows the Riccati recursion until it agrees
    with the steady-state gain to 1e-12, then stays there.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    C : all outputs stacked, shape ``(m, n)``.
    Y : the outputs by sample, shape ``(K, m)``.
    dt : sampling period.
    q, r : process and output noise variances (:func:`default_covariances`).
    p0 : prior variance per state.

    Returns
    -------
    ``X_hat``, shape ``(K, n)``, row ``k`` = ``x_hat(t_k)``.
    """
    Phi, L_ss = kalman_gain(A, C, dt, q, r)
    n, m = A.shape[0], C.shape[0]
    Q = max(q, 1e-12) * np.eye(n)
    R = max(r, 1e-12) * np.eye(m)
    P = p0 * np.eye(n)
    steady = False
    x = np.zeros(n)
    out = np.empty((Y.shape[0], n))
    for k, y in enumerate(Y):
        if steady:
            L = L_ss
        else:
            S = C @ P @ C.T + R
            L = np.asarray(np.linalg.solve(S.T, (P @ C.T).T).T, dtype=np.float64)
            P = (np.eye(n) - L @ C) @ P
            P = Phi @ P @ Phi.T + Q
            steady = bool(np.max(np.abs(L - L_ss)) < 1e-12 * max(1.0, np.max(np.abs(L_ss))))
        xf = x + L @ (y - C @ x)
        out[k] = xf
        x = Phi @ xf
    return out


def default_covariances(
    dt: float, output_bound: float, process_kind: str, amplitude: float, bound: float
) -> tuple[float, float]:
    """``(q, r)`` matched to the scenario's disturbance and noise (see the module docstring).

    ``r = b_y^2 / 3``; ``q = (a^2 / 2) dt^2`` (sine), ``(b^2 / 3) dt^2`` (uniform) or 0.

    Parameters
    ----------
    dt : sampling period.
    output_bound : ``b_y`` of the uniform output noise.
    process_kind : ``"none"``, ``"sine"`` or ``"uniform"``.
    amplitude : ``a`` of the sine disturbance.
    bound : ``b`` of the uniform disturbance.

    Returns
    -------
    ``(q, r)`` (:func:`kalman_gain` floors both at 1e-12).
    """

    r = output_bound**2 / 3.0
    if process_kind == "sine":
        q = 0.5 * amplitude**2 * dt**2
    elif process_kind == "uniform":
        q = bound**2 / 3.0 * dt**2
    else:
        q = 0.0
    return q, r
