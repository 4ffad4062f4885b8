"""The centralised Kalman filter: one time-varying recursion on all outputs, with no delay.

The filter's model is a sampled linear system

.. math::

    z_{k+1} = \\Phi z_k + w_k, \\quad y_k = H z_k + v_k, \\quad
    \\operatorname{Cov} w_k = Q, \\ \\operatorname{Cov} v_k = R, \\ z_0 \\sim (0, P_0),

whose first ``n`` states are the plant's (:class:`StateSpace`; the models themselves, from
the scenario's declared noise, are in :mod:`fdo.study.reference`). The recursion is

.. math::

    L_k = P_k H^T (H P_k H^T + R)^{-1}, \\quad \\hat z_k = z^-_k + L_k (y_k - H z^-_k),

    P^+_k = (I - L_k H) P_k (I - L_k H)^T + L_k R L_k^T, \\quad
    P_{k+1} = \\Phi P^+_k \\Phi^T + Q, \\quad z^-_{k+1} = \\Phi \\hat z_k,

from ``z^-_0 = 0``, ``P_0``. The gain is time-varying on purpose: a steady-state gain
started from zero spends seconds in its start-up transient when ``Q`` is small, and a model
with no process noise (a deterministic disturbance estimated as states) has no steady state
at all, its gain decaying like ``1 / k``. The Joseph form keeps ``P`` symmetric and positive
over tens of thousands of steps with ``Q = 0``. It sees every output at once, with no delay,
so it is the accuracy yardstick for the distributed methods, not a competitor under the same
constraints.

:func:`kalman_filter_batch` runs several models that share ``H`` and ``R`` in one pass (the
references of a run and a grid over ``q``): the per-sample cost is Python's, not the
matrices', so one pass of twenty models costs about what one model does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from fdo.types import Array

__all__ = [
    "FilterResult",
    "StateSpace",
    "kalman_filter",
    "kalman_filter_batch",
    "steady_state_gain",
    "white_noise_covariances",
    "white_noise_model",
]


@dataclass(frozen=True)
class StateSpace:
    """A Kalman filter's sampled model (the module docstring); ``z[:n]`` is the plant's ``x``.

    Parameters
    ----------
    Phi : transition, shape ``(nz, nz)``.
    H : all outputs stacked, shape ``(m, nz)``.
    Q : process noise covariance per sample, ``(nz, nz)``.
    R : output noise covariance, ``(m, m)``.
    P0 : prior covariance of ``z_0`` (its mean is 0: the filter is not given ``x(0)``).
    n : how many leading states are the plant's.
    """

    Phi: Array
    H: Array
    Q: Array
    R: Array
    P0: Array
    n: int


@dataclass(frozen=True)
class FilterResult:
    """What :func:`kalman_filter` returns.

    Attributes
    ----------
    xhat : filtered estimates of the plant's states, ``(K, n)``, row ``k`` = ``x_hat(t_k)``.
    ptrace : ``trace P^+_k[:n, :n]`` per sample, ``(K,)``: the filter's own prediction of
        ``E |x_hat_k - x_k|^2`` when its model is the truth.
    gain : the last gain ``L_{K-1}``, ``(nz, m)``.
    P : the last predicted covariance ``P_K``, ``(nz, nz)``.
    """

    xhat: Array
    ptrace: Array
    gain: Array
    P: Array


def kalman_filter_batch(
    Phi: Array, H: Array, Qs: Array, R: Array, P0: Array, Y: Array, n: int
) -> tuple[Array, Array, Array, Array]:
    """The recursion of the module docstring for ``G`` models sharing ``H`` and ``R``, each on
    ``S`` output records at once (the gains do not depend on the data).

    Parameters
    ----------
    Phi : the transitions, ``(nz, nz)`` shared or ``(G, nz, nz)``.
    H, R : as in :class:`StateSpace`, shared.
    Qs : the process noise covariances, ``(G, nz, nz)``.
    P0 : the priors, ``(nz, nz)`` shared or ``(G, nz, nz)``.
    Y : the stacked outputs by sample, ``(S, K, m)``.
    n : how many leading states to return.

    Returns
    -------
    ``(xhat (G, S, K, n), ptrace (G, K), L (G, nz, m), P (G, nz, nz))``: per model, as the
    fields of :class:`FilterResult`.
    """
    G, nz = Qs.shape[0], Phi.shape[-1]
    S_, K = Y.shape[0], Y.shape[1]
    Ht = H.T
    PhiT = np.swapaxes(Phi, -1, -2)
    eye = np.eye(nz)
    P = np.broadcast_to(P0, (G, nz, nz)).copy()
    z = np.zeros((G, S_, nz))
    xhat = np.empty((G, S_, K, n))
    ptrace = np.empty((G, K))
    L: Array = np.zeros((G, nz, H.shape[0]))
    for k in range(K):
        PHt = P @ Ht
        L = np.asarray(
            np.linalg.solve(H @ PHt + R, PHt.transpose(0, 2, 1)).transpose(0, 2, 1), np.float64
        )
        Lt = L.transpose(0, 2, 1)
        zf = z + (Y[:, k] - z @ Ht) @ Lt
        xhat[:, :, k] = zf[..., :n]
        IKH = eye - L @ H
        Pf = IKH @ P @ IKH.transpose(0, 2, 1) + L @ R @ Lt
        ptrace[:, k] = np.trace(Pf[:, :n, :n], axis1=1, axis2=2)
        P = Phi @ Pf @ PhiT + Qs
        P = 0.5 * (P + P.transpose(0, 2, 1))
        z = zf @ PhiT
    return xhat, ptrace, L, P


def kalman_filter(model: StateSpace, Y: Array) -> FilterResult:
    """Filtered estimates of the plant's states from the stacked outputs ``Y`` (K, m).

    Parameters
    ----------
    model : the filter's model (:mod:`fdo.study.reference` builds it from a scenario).
    Y : the outputs by sample, ``(K, m)``, every agent's rows side by side.

    Returns
    -------
    :class:`FilterResult`.
    """
    xhat, ptrace, L, P = kalman_filter_batch(
        model.Phi, model.H, model.Q[None], model.R, model.P0, Y[None], model.n
    )
    return FilterResult(xhat[0, 0], ptrace[0], L[0], P[0])


def steady_state_gain(model: StateSpace) -> tuple[Array, Array]:
    """The steady-state gain and predicted covariance from the discrete algebraic Riccati
    equation, solved in its dual (control) form by ``scipy.linalg.solve_discrete_are``.

    .. math::

        P = \\Phi P \\Phi^T - \\Phi P H^T (H P H^T + R)^{-1} H P \\Phi^T + Q,
        \\qquad L = P H^T (H P H^T + R)^{-1}.

    Defined when ``(Phi, H)`` is detectable and ``(Phi, Q^{1/2})`` has no uncontrollable
    mode on the unit circle; a model with a noise-free oscillator has none (the solver
    raises).

    Parameters
    ----------
    model : the filter's model.

    Returns
    -------
    ``(L (nz, m), P (nz, nz))``.
    """
    P = solve_discrete_are(model.Phi.T, model.H.T, model.Q, model.R)
    S = model.H @ P @ model.H.T + model.R
    L = np.linalg.solve(S, model.H @ P).T
    return np.asarray(L, dtype=np.float64), np.asarray(P, dtype=np.float64)


def white_noise_covariances(
    dt: float, output_bound: float, process_kind: str, amplitude: float, bound: float
) -> tuple[float, float]:
    """``(q, r)`` of the white-noise-model filter: every disturbance taken as white noise.

    ``r = b_y^2 / 3``; ``q = (a^2 / 2) dt^2`` (sine: the disturbance's mean power times
    ``dt^2``, as if it were white, which it is not), ``(b^2 / 3) dt^2`` (uniform) or 0.

    Parameters
    ----------
    dt : sampling period.
    output_bound : ``b_y`` of the uniform output noise.
    process_kind : ``"none"``, ``"sine"`` or ``"uniform"``.
    amplitude : ``a`` of the sine disturbance.
    bound : ``b`` of the uniform disturbance.

    Returns
    -------
    ``(q, r)``.
    """
    r = output_bound**2 / 3.0
    if process_kind == "sine":
        q = 0.5 * amplitude**2 * dt**2
    elif process_kind == "uniform":
        q = bound**2 / 3.0 * dt**2
    else:
        q = 0.0
    return q, r


def white_noise_model(
    A: Array, C: Array, dt: float, q: float, r: float, p0: float = 1.0
) -> StateSpace:
    """``Phi = e^{A dt}``, ``Q = q I``, ``R = r I``, ``P_0 = p0 I`` (``r`` floored at 1e-12
    so that ``H P H^T + R`` stays invertible on noise-free outputs).

    With ``q`` from :func:`white_noise_covariances` this is the white-noise-model filter; with
    ``q`` tuned on the data it is the random-walk filter (:mod:`fdo.study.reference`).

    Parameters
    ----------
    A : state matrix, ``(n, n)``.
    C : all outputs stacked, ``(m, n)``.
    dt : sampling period.
    q : process noise variance per state and sample.
    r : output noise variance per row.
    p0 : prior variance per state.

    Returns
    -------
    :class:`StateSpace`.
    """
    n, m = A.shape[0], C.shape[0]
    return StateSpace(
        Phi=np.asarray(expm(A * dt), dtype=np.float64),
        H=np.asarray(C, dtype=np.float64),
        Q=q * np.eye(n),
        R=max(r, 1e-12) * np.eye(m),
        P0=p0 * np.eye(n),
        n=n,
    )
