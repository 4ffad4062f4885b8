"""The centralised references' models, built from a scenario's declared noise.

Three filters share the recursion of :mod:`fdo.agent.kalman` (all outputs, no delay, not
given ``x(0)``: ``x_hat`` starts at 0 with prior ``p0 I``):

- **model-matched** (:func:`model_matched`): the declared process disturbance in the model.
  For ``a sin(nu t)`` on every state the plant is ``x' = A x + 1 w_1`` with the oscillator
  ``w' = [[0, nu], [-nu, 0]] w`` (``w = a [sin nu t, cos nu t]``; plant/dynamics.py), so
  the filter runs on ``z = [x; w]`` with

  .. math::

      \\Phi = \\exp\\left(\\begin{bmatrix} A & \\mathbf 1 e_1^T \\\\ 0 & \\Omega
      \\end{bmatrix} dt\\right), \\quad Q_d = 0, \\quad
      P_0 = \\operatorname{diag}(p_0 I, \\tfrac{a^2}{2} I),

  amplitude and phase unknown (``E[w w^T] = a^2 / 2 I`` for the declared amplitude and a
  phase uniform on ``[0, 2 pi)``). ``Q_d = 0`` because the disturbance is deterministic:
  once ``w`` is a state nothing random drives the plant. For ``uniform`` the plant holds
  ``d_x`` constant over each sample, each component uniform in ``[-b, b]``, so
  ``x_{k+1} = Phi x_k + Gamma d_k`` with ``Gamma = int_0^dt e^{A s} ds`` read off
  ``exp([[A, I], [0, 0]] dt)`` and ``Q_d = Gamma (b^2 / 3) Gamma^T`` exactly (Van Loan's
  integral ``int_0^dt e^{A s} Q_c e^{A^T s} ds`` would be the mapping of continuous white
  noise, which the plant does not make). Output noise uniform in ``[-b_y, b_y]``:
  ``R = b_y^2 / 3 I``. Its error is what an optimal centralised estimator achieves.
- **random-walk, q tuned** (:func:`random_walk_tuned`): ``Q = q I`` on ``x`` with ``q``
  picked on :data:`Q_GRID` for the smallest RMS on the evaluation window itself (an oracle
  tuning: the best a filter that does not know the disturbance's spectrum can do).
- **white-noise model** (:func:`white_noise`): ``Q = q I`` with ``q`` the disturbance's
  power as if it were white (``fdo.agent.kalman.white_noise_covariances``).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fdo.agent.kalman import (
    StateSpace,
    kalman_filter,
    kalman_filter_batch,
    white_noise_covariances,
    white_noise_model,
)
from fdo.plant.dynamics import Disturbance
from fdo.types import Array

__all__ = [
    "MODEL_MATCHED",
    "P0",
    "Q_GRID",
    "RANDOM_WALK",
    "R_FLOOR",
    "WHITE_NOISE",
    "best_on",
    "model_matched",
    "model_matched_estimates",
    "random_walk_grid",
    "random_walk_tuned",
    "reference_estimates",
    "references",
    "white_noise",
]

#: The references' labels (metrics.json's ``model``, the reports' rows).
MODEL_MATCHED = "model-matched"
RANDOM_WALK = "random-walk, q tuned"
WHITE_NOISE = "white-noise model"
#: Prior variance per plant state: the filters are not given ``x(0)``.
P0 = 1.0
#: The random-walk filter's ``q`` (variance per state and sample): 0 (the plant's model
#: without its disturbance) and whole decades 1e-14 .. 1e-4.
Q_GRID: Array = np.r_[0.0, 10.0 ** np.arange(-14.0, -3.5, 1.0)]
#: Floor of ``R`` for noise-free outputs (the recursion needs ``H P H^T + R`` invertible).
R_FLOOR = 1e-12


def model_matched(
    A: Array, C: Array, dt: float, dist: Disturbance, output_bound: float, p0: float = P0
) -> StateSpace:
    """The model-matched filter's model (the module docstring).

    Parameters
    ----------
    A : state matrix, ``(n, n)``.
    C : all outputs stacked, ``(m, n)``.
    dt : sampling period.
    dist : the declared process disturbance.
    output_bound : ``b_y`` of the uniform output noise (0: none).
    p0 : prior variance per plant state.

    Returns
    -------
    :class:`fdo.agent.kalman.StateSpace`; ``z = [x; w]`` for a sine, ``x`` otherwise.
    """
    n, m = A.shape[0], C.shape[0]
    R = max(output_bound**2 / 3.0, R_FLOOR) * np.eye(m)
    if dist.kind == "sine":
        nu = dist.frequency
        Aug = np.zeros((n + 2, n + 2))
        Aug[:n, :n] = A
        Aug[:n, n] = 1.0  # d_x = 1 w_1, w_1 = a sin(nu t)
        Aug[n, n + 1] = nu
        Aug[n + 1, n] = -nu
        P0m = np.diag(np.r_[np.full(n, p0), np.full(2, 0.5 * dist.amplitude**2)])
        return StateSpace(
            Phi=np.asarray(expm(Aug * dt), dtype=np.float64),
            H=np.hstack([C, np.zeros((m, 2))]),
            Q=np.zeros((n + 2, n + 2)),
            R=R,
            P0=P0m,
            n=n,
        )
    if dist.kind == "uniform":
        Aug = np.zeros((2 * n, 2 * n))
        Aug[:n, :n] = A
        Aug[:n, n:] = np.eye(n)
        E = expm(Aug * dt)
        Gam = E[:n, n:]
        Q = Gam @ Gam.T * (dist.bound**2 / 3.0)
        return StateSpace(E[:n, :n].copy(), np.asarray(C, float), Q, R, p0 * np.eye(n), n)
    if dist.kind == "none":
        Phi = np.asarray(expm(A * dt), dtype=np.float64)
        return StateSpace(Phi, np.asarray(C, float), np.zeros((n, n)), R, p0 * np.eye(n), n)
    raise ValueError(f"process disturbance kind {dist.kind!r} has no model-matched filter")


def white_noise(
    A: Array, C: Array, dt: float, dist: Disturbance, output_bound: float, p0: float = P0
) -> tuple[StateSpace, float]:
    """The white-noise-model filter's model and its ``q``.

    Parameters
    ----------
    A, C, dt, dist, output_bound, p0 : as :func:`model_matched`.

    Returns
    -------
    ``(model, q)``.
    """
    q, r = white_noise_covariances(dt, output_bound, dist.kind, dist.amplitude, dist.bound)
    return white_noise_model(A, C, dt, q, max(r, R_FLOOR), p0), q


def random_walk_grid(
    A: Array, C: Array, dt: float, output_bound: float, Y: Array, grid: Array = Q_GRID
) -> Array:
    """The random-walk filter's estimates for every ``q`` of the grid.

    Parameters
    ----------
    A, C, dt, output_bound : as :func:`model_matched`.
    Y : the stacked outputs of ``S`` records, ``(S, K, m)``.
    grid : the candidate ``q``.

    Returns
    -------
    ``xhat``, ``(G, S, K, n)``.
    """
    base = white_noise_model(A, C, dt, 0.0, max(output_bound**2 / 3.0, R_FLOOR), P0)
    n = A.shape[0]
    Qs = np.asarray(grid, dtype=np.float64)[:, None, None] * np.eye(n)[None]
    xhat, *_ = kalman_filter_batch(base.Phi, base.H, Qs, base.R, base.P0, Y, n)
    return xhat


def best_on(xhat: Array, X: Array, window: slice) -> int:
    """Index of the grid's ``q`` with the smallest mean square error on ``window``.

    Parameters
    ----------
    xhat : :func:`random_walk_grid`'s estimates, ``(G, S, K, n)``.
    X : the true states, ``(S, K, n)`` (the tuning is an oracle's), pooled over records.
    window : the samples to tune on.

    Returns
    -------
    The index into the grid.
    """
    ms = np.mean((xhat[:, :, window] - X[None, :, window]) ** 2, axis=(1, 2, 3))
    return int(np.argmin(ms))


def random_walk_tuned(
    A: Array,
    C: Array,
    dt: float,
    output_bound: float,
    Y: Array,
    X: Array,
    window: slice,
    grid: Array = Q_GRID,
) -> tuple[Array, float, bool]:
    """The random-walk filter with ``q`` tuned on ``window`` of one record.

    Parameters
    ----------
    A, C, dt, output_bound : as :func:`model_matched`.
    Y : the stacked outputs, ``(K, m)``.
    X : the true states, ``(K, n)``.
    window : the samples to tune on.
    grid : the candidate ``q``.

    Returns
    -------
    ``(xhat (K, n), q, at_edge)``: the estimates of the best ``q``, that ``q``, and whether
    it is the grid's largest (then the optimum may lie above it; 0 is the natural floor).
    """
    xhat = random_walk_grid(A, C, dt, output_bound, Y[None], grid)
    best = best_on(xhat, X[None], window)
    return xhat[best, 0], float(grid[best]), best == len(grid) - 1


def model_matched_estimates(
    A: Array, C: Array, dt: float, dist: Disturbance, output_bound: float, Y: Array
) -> Array:
    """``x_hat`` (K, n) of the model-matched filter on the stacked outputs ``Y`` (K, m).

    Parameters
    ----------
    A, C, dt, dist, output_bound : as :func:`model_matched`.
    Y : the stacked outputs, ``(K, m)``.

    Returns
    -------
    The filtered estimates of the plant's states.
    """
    return kalman_filter(model_matched(A, C, dt, dist, output_bound), Y).xhat


def _padded(model: StateSpace, nz: int) -> tuple[Array, Array, Array]:
    """``(Phi, Q, P0)`` of ``model`` with constant, unobserved states appended up to ``nz``:
    ``P`` stays block-diagonal and their gain 0, so the plant's estimates are unchanged."""
    k = model.Phi.shape[0]
    Phi, Q, P0 = np.eye(nz), np.zeros((nz, nz)), np.eye(nz)
    Phi[:k, :k], Q[:k, :k], P0[:k, :k] = model.Phi, model.Q, model.P0
    return Phi, Q, P0


def reference_estimates(
    A: Array,
    C: Array,
    dt: float,
    dist: Disturbance,
    output_bound: float,
    Y: Array,
    q_white: float | None = None,
    r: float | None = None,
    grid: Array = Q_GRID,
) -> tuple[Array, dict[str, float], Array, dict[str, float], Array]:
    """The model-matched, white-noise-model and every random-walk filter in one pass.

    Parameters
    ----------
    A, C, dt, dist, output_bound : as :func:`model_matched`.
    Y : the stacked outputs, ``(S, K, m)``.
    q_white : the white-noise-model filter's ``q`` (default: the disturbance's power).
    r : output noise variance of every filter (default ``b_y^2 / 3``).
    grid : the random-walk filter's candidate ``q``.

    Returns
    -------
    ``(xhat_mm (S, K, n), params_mm, xhat_white (S, K, n), params_white, xhat_grid (G, S,
    K, n))``; ``params`` hold ``r``, ``p0`` and the white model's ``q``.
    """
    n = A.shape[0]
    q0, r0 = white_noise_covariances(dt, output_bound, dist.kind, dist.amplitude, dist.bound)
    rr = max(r0 if r is None else r, R_FLOOR)
    qw = q0 if q_white is None else q_white
    mm = model_matched(A, C, dt, dist, output_bound)
    mm = StateSpace(mm.Phi, mm.H, mm.Q, rr * np.eye(C.shape[0]), mm.P0, n)
    nz = mm.Phi.shape[0]
    base = white_noise_model(A, C, dt, 0.0, rr, P0)
    rows = [_padded(mm, nz)]
    rows += [
        _padded(StateSpace(base.Phi, base.H, q * np.eye(n), base.R, base.P0, n), nz)
        for q in [qw, *grid]
    ]
    Phi, Qs, P0s = (np.stack(a) for a in zip(*rows, strict=True))
    H = np.hstack([C, np.zeros((C.shape[0], nz - n))])
    xhat, *_ = kalman_filter_batch(Phi, H, Qs, mm.R, P0s, Y, n)
    return (
        xhat[0],
        {"r": rr, "p0": P0},
        xhat[1],
        {"q": qw, "r": rr, "p0": P0},
        xhat[2:],
    )


def references(
    A: Array,
    C: Array,
    dt: float,
    dist: Disturbance,
    output_bound: float,
    Y: Array,
    X: Array,
    windows: list[slice],
    q_white: float | None = None,
    r: float | None = None,
    grid: Array = Q_GRID,
) -> dict[str, list[tuple[Array, dict[str, float]]]]:
    """Every reference on ``S`` records in one pass (the module docstring).

    Parameters
    ----------
    A, C, dt, dist, output_bound, Y, q_white, r, grid : as :func:`reference_estimates`.
    X : the true states, ``(S, K, n)`` (the random-walk filter's tuning needs them).
    windows : the sample ranges the random-walk filter is tuned on, each separately (one
        ``q`` for all records).

    Returns
    -------
    ``{label: [(xhat (S, K, n), params), ...]}``: one entry for the model-matched and the
    white-noise-model filters, one per window for the random-walk filter (whose params hold
    its ``q`` and ``q_at_grid_top``, 1.0 when the best ``q`` is the grid's largest).
    """
    x_mm, p_mm, x_wn, p_wn, g = reference_estimates(
        A, C, dt, dist, output_bound, Y, q_white, r, grid
    )
    rw = []
    for w in windows:
        b = best_on(g, X, w)
        top = float(b == len(grid) - 1)
        rw.append((g[b], {"q": float(grid[b]), "r": p_mm["r"], "p0": P0, "q_at_grid_top": top}))
    return {MODEL_MATCHED: [(x_mm, p_mm)], RANDOM_WALK: rw, WHITE_NOISE: [(x_wn, p_wn)]}
