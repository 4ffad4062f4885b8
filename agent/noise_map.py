"""The exact linear noise map of the kernel observer: covariances without any noise seed.

Every channel's ``z_hat`` is linear in its samples, so white output noise of variance
``sigma^2`` on each output row gives a covariance that can be propagated exactly. The basis
integrals follow ``I_m = decay o I_{m-1} + (W o e(t_{m-1})) [n_{m-3} .. n_m]``
(:meth:`~fdo.agent.kernel.KernelChannel.update`), so the covariance of
``[I; n_{m-2}; n_{m-1}; n_m]`` is advanced step by step and mapped through
``Gamma(t_m)^{-1} L`` to ``z_hat(t_m)``. Agents' sensor noises are independent, so the stacked
vector an agent reconstructs from has a block-diagonal covariance, and ``x_hat_i = G [..]``
(agent/fixed_time.py) maps it to ``Cov(x_hat_i) = G Sigma G^T``.

A redundant row averaged into a channel (``Channel.inputs``) scales that channel's input
variance by ``Channel.noise_gain``.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from fdo.agent.fixed_time import wls_solver
from fdo.agent.kernel import KernelChannel
from fdo.topology.plan import AgentPlan, Plan
from fdo.types import Array

__all__ = [
    "EVERY",
    "STEADY",
    "agent_noise_var",
    "block_diag_series",
    "channel_cov",
    "solver",
    "stacked_cov",
    "window_mean",
    "z_cov",
]

#: The steady-state window (s) the weights and the expected RMS refer to ([10, 20] s).
STEADY = (10.0, 20.0)
#: Covariances are mapped to ``z_hat`` on every 10th sample: they vary slowly, and the
#: mapping is most of the cost.
EVERY = 10


def channel_cov(ch: KernelChannel, K: int, first: int, var: float = 1.0, every: int = 1) -> Array:
    """Covariance of ``z_hat(t_m)`` for white noise of variance ``var`` on the channel's input.

    .. math::

        P_m = F_m P_{m-1} F_m^T + \\mathrm{var}\\, g_m g_m^T, \\qquad
        \\mathrm{Cov}\\,\\hat z(t_m) = \\Gamma(t_m)^{-1} L P^{II}_m L^T \\Gamma(t_m)^{-T},

    with ``F_m``, ``g_m`` the recursion of the basis integrals and the sample window.

    Parameters
    ----------
    ch : a fresh channel (only its constants are read).
    K : number of samples ``t_0 .. t_{K-1}``.
    first : first sample for which the covariance is returned.
    var : variance of the input noise per sample.
    every : return the covariance only at samples that are multiples of ``every`` (the
        propagation runs every step; the mapping to ``z_hat`` is most of the cost).

    Returns
    -------
    (K, r, r), NaN before ``first`` and between the returned samples.
    """
    r, d, dt = ch.r, ch.deg, ch.dt
    R = r * (r + 1)
    S = np.zeros((R, d + 1))  # I_d as a linear map of n_0 .. n_d (the start-up)
    for j in range(d):
        S = ch.decay[:, None] * S + ch.W[j] * np.tile(np.exp(-ch.kwbar * (j * dt)), r)[:, None]
    T = np.vstack([S, np.eye(d + 1)[1:]])  # [I_d; n_1 .. n_d]
    P = var * T @ T.T
    nx = R + d
    F = np.zeros((nx, nx))
    F[:R, :R] = np.diag(ch.decay)
    F[R : nx - 1, R + 1 :] = np.eye(d - 1)
    g = np.zeros(nx)
    g[-1] = 1.0
    out = np.full((K, r, r), np.nan)
    Wd = ch.W[d - 1]
    E = np.exp(-np.outer(np.arange(K) * dt, ch.kwbar))  # e_k(t_m)
    Et = np.tile(E, (1, r))  # the same, h-major like I
    Gam = np.einsum("hqk,mk->mhq", ch.G, E[::every])  # Gamma(t_m) on the output grid
    for m in range(d + 1, K):
        We = Wd * Et[m - 1][:, None]
        F[:R, R:] = We[:, :d]
        g[:R] = We[:, d]
        P = F @ P @ F.T
        P += var * np.outer(g, g)
        if m >= first and not m % every:
            G = Gam[m // every]
            X = np.linalg.solve(G, ch.L @ P[:R, :R])  # Gamma^{-1} L P
            out[m] = np.linalg.solve(G, (X @ ch.L.T).T).T  # ... L^T Gamma^{-T}
    return out


@lru_cache(maxsize=256)
def _unit_cov(
    a: tuple[float, ...],
    omega: tuple[float, ...],
    omega_bar: float,
    dt: float,
    interpolation: str,
    K: int,
    first: int,
    every: int,
) -> Array:
    ch = KernelChannel(np.asarray(a), list(omega), omega_bar, dt, interpolation)
    out = channel_cov(ch, K, first, every=every)
    out.setflags(write=False)
    return out


def z_cov(
    plan: Plan,
    omega: list[list[float]] | tuple[tuple[float, ...], ...],
    omega_bar: list[float] | tuple[float, ...],
    dt: float,
    interpolation: str,
    K: int,
    first: int,
    var: float = 1.0,
    every: int = EVERY,
) -> dict[int, Array]:
    """Per agent, the covariance of its stacked ``z_hat_i`` (all channels): (K, m_i, m_i).

    Block diagonal over the agent's channels (each one has its own sensor rows), each block
    :func:`channel_cov` for input variance ``var * noise_gain`` (on every ``every``-th sample).
    Cached per channel.

    Parameters
    ----------
    plan : the plan (its agents' channels).
    omega : per agent, the kernels' ``omega_h``.
    omega_bar : per agent, ``omega_bar``.
    dt : sampling period.
    interpolation : ``"cubic"`` or ``"linear"``.
    K : number of samples ``t_0 .. t_{K-1}``.
    first : first sample for which covariances are returned.
    var : output noise variance ``sigma^2`` of one row.
    every : covariances only on multiples of ``every``.

    Returns
    -------
    ``{i: Cov(z_hat_i)}``, each ``(K, m_i, m_i)`` with ``m_i = sum r`` over agent ``i``'s
    channels, NaN where not computed.
    """
    out: dict[int, Array] = {}
    for ap in plan.agents:
        blocks = [
            var
            * ch.noise_gain
            * _unit_cov(
                tuple(float(x) for x in ch.a),
                tuple(omega[ap.id - 1]),
                float(omega_bar[ap.id - 1]),
                dt,
                interpolation,
                K,
                first,
                every,
            )
            for ch in ap.channels
        ]
        out[ap.id] = block_diag_series(blocks)
    return out


def block_diag_series(blocks: list[Array]) -> Array:
    """``blockdiag`` of (K, m_b, m_b) series: (K, sum m_b, sum m_b).

    Parameters
    ----------
    blocks : the series, all with the same ``K``.

    Returns
    -------
    ``out[k] = blockdiag(blocks[0][k], blocks[1][k], ...)``.
    """
    w = sum(b.shape[1] for b in blocks)
    out = np.zeros((blocks[0].shape[0], w, w))
    o = 0
    for b in blocks:
        out[:, o : o + b.shape[1], o : o + b.shape[1]] = b
        o += b.shape[1]
    return out


def stacked_cov(ap: AgentPlan, zc: dict[int, Array], at: dict[int, int | slice]) -> Array:
    """Covariance of agent ``ap``'s stacked vector ``[z_i(own); z*_j(rows_j) ...]``.

    ``at[j]`` picks the sample (or samples) of agent ``j``'s series (``j = ap.id``: its own).
    Agents' noises are independent, so it is block diagonal:
    ``blockdiag(Sigma_i[own, own], Sigma_j[rows_j, rows_j], ...)``.

    Parameters
    ----------
    ap : the agent's plan.
    zc : :func:`z_cov` of the plan.
    at : per agent (``ap.id`` and its members), a sample index or a slice of samples.

    Returns
    -------
    ``(m, m)`` for indices, ``(len, m, m)`` for slices (all slices of one length), with
    ``m`` the rows of ``M_i``.
    """
    own = list(ap.own_rows)
    parts = [zc[ap.id][at[ap.id]][..., own, :][..., :, own]]
    for j in ap.cn:
        rows = list(ap.rows[j])
        parts.append(zc[j][at[j]][..., rows, :][..., :, rows])
    if parts[0].ndim == 2:
        return np.asarray(block_diag_series([p[None] for p in parts])[0], dtype=np.float64)
    return block_diag_series(parts)


def solver(A: Array, ap: AgentPlan, dt: float, lags: dict[int, int], reconstruction: str) -> Array:
    """The map ``x_hat_i = G v`` of the core (agent/fixed_time.py) for constant lags (samples).

    Fresh: members' rows mapped back by ``e^{-A lag_j dt}``; fixed-lag: ``e^{A D dt} M^{-1}``
    with ``D = lags`` (all equal to ``tau_bar`` there).

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    ap : the agent's plan (``M``, ``weights``, the member row blocks).
    dt : sampling period.
    lags : ``{j: lag in samples}`` per member (fixed-lag uses the largest).
    reconstruction : ``"fresh"`` or ``"fixed-lag"``.

    Returns
    -------
    ``G``, shape ``(n, m)``, the map from the stacked vector to ``x_hat_i``.
    """
    if reconstruction == "fixed-lag":
        D = max(lags.values(), default=0)
        return np.asarray(expm(A * (D * dt)) @ wls_solver(ap.M, ap.weights), dtype=np.float64)
    Mk = ap.M.copy()
    o = len(ap.own_rows)
    for j in ap.cn:
        m = len(ap.rows[j])
        Mk[o : o + m] = ap.M[o : o + m] @ expm(A * (-lags[j] * dt))
        o += m
    return wls_solver(Mk, ap.weights)


def agent_noise_var(
    A: Array,
    plan: Plan,
    zc: dict[int, Array],
    dt: float,
    lags: dict[int, dict[int, int]],
    reconstruction: str,
    every: int = EVERY,
) -> list[Array]:
    """Per agent, ``tr Cov(x_hat_i(t_k)) / n`` at every sample (NaN where undefined).

    With ``zc`` computed on every ``every``-th sample, the fresh form takes a member's
    covariance at its lag rounded to that grid (the covariance changes slowly; the solve
    uses the exact lag).

    Parameters
    ----------
    A : the system matrix.
    plan : the plan the cores run (minimal or fused).
    zc : :func:`z_cov` of the same plan.
    dt : sampling period.
    lags : ``lags[i][j]``, the (constant) lag in samples of member ``j``'s rows at agent ``i``.
    reconstruction : "fresh" or "fixed-lag".
    """
    out = []
    for ap in plan.agents:
        lg = lags.get(ap.id, {})
        K = zc[ap.id].shape[0]
        n = A.shape[0]
        v = np.full(K, np.nan)
        if reconstruction == "fixed-lag":
            L = max(lg.values(), default=0)
            at: dict[int, int | slice] = {j: slice(0, K - L) for j in (ap.id, *ap.cn)}
        else:
            sh = {j: every * round(lg[j] / every) for j in ap.cn}
            L = max(sh.values(), default=0)
            at = {ap.id: slice(L, K)}
            at.update({j: slice(L - sh[j], K - sh[j]) for j in ap.cn})
        B = stacked_cov(ap, zc, at)  # B[k - L]: the stacked covariance at sample k
        # A fused plan's weights change with time (topology/fuse.py): one solve per segment.
        segs: list[tuple[int, Array | None]] = [(0, ap.weights)]
        if ap.weight_schedule:
            segs = [(round(t / dt), W) for t, W in ap.weight_schedule]
        for s, (k_b, W) in enumerate(segs):
            a = max(k_b, L)
            b = segs[s + 1][0] if s + 1 < len(segs) else K
            if a >= b:
                continue
            G = solver(A, dataclasses.replace(ap, weights=W), dt, lg, reconstruction)
            v[a:b] = np.einsum("ij,kjl,il->k", G, B[a - L : b - L], G) / n
        out.append(v)
    return out


def window_mean(v: Array, dt: float, window: tuple[float, float] = STEADY) -> float:
    """Mean of a per-sample series over ``[t0, t1]`` (samples ``round(t / dt)``, both ends).

    Parameters
    ----------
    v : the series, one value per sample.
    dt : sampling period.
    window : ``(t0, t1)`` in seconds (:data:`STEADY`).

    Returns
    -------
    The mean, NaN entries ignored.
    """

    a, b = round(window[0] / dt), round(window[1] / dt)
    return float(np.nanmean(v[a : b + 1]))
