"""Fused rows: more rows than the minimum, combined by weighted least squares.

The minimal plan gives agent ``i`` exactly ``n`` rows, ``M_i`` square. Any further row of a
member's ``T_j_alpha`` is also an exact linear measurement of the state, so the weighted
least-squares reconstruction

.. math::

    \\hat x_i = (M_i^T W_i M_i)^{-1} M_i^T W_i v_i, \\qquad W_i = \\Sigma_i^{-1},

stays exact without noise for any weights, and with ``Sigma_i`` the covariance of the stacked
``v_i = [z_i; z*_j ...]`` (block diagonal: every agent's sensor noise is its own) it is the
minimum-variance one. The rows are chosen greedily: all of the agent's own rows, the minimal
plan's rows, and then, one float at a time, the row that lowers

.. math::

    f(M_i) = \\mathrm{tr}\\left(E (M_i^T W_i M_i)^{-1} E^T\\right)

the most, while it lowers ``sqrt f`` (the agent's noise RMS) by at least ``min_gain``. Member
rows are mapped by ``B`` before they enter ``M_i`` (the fresh reconstruction's
``e^{-A tau_bar}``) and ``E`` is what follows the solve (the fixed-lag form's
``e^{A tau_bar}``). The covariances come from the exact noise map (agent/noise_map.py): this
module only does the linear algebra.

**Time-varying weights.** The covariance of the stacked vector changes by orders of magnitude
after ``t_delta`` (the early noise fades through ``Gamma(t)^{-1}``), and its shape changes with
it: weights that are minimum-variance for the steady window amplify, right after the fixed
time, both the noise and the kernels' discretisation error (which follows the same map
``Gamma(t)^{-1} L``, so it is proportional to the noise standard deviation of each row:
docs/accuracy.md). The core therefore weighs by the covariance of the time, piecewise
constant (:func:`weight_schedule`). A piece starts at ``t_b`` and ends at the first grid time
``t`` at which the best linear unbiased solve of ``t_b``, ``G_b`` (weights
``Sigma(t_b)^{-1}``), gives a noise RMS more than ``1 + min_gain`` times that of ``G_t``,

.. math::

    \\mathrm{tr}(E G_b \\Sigma(t) G_b^T E^T) >
        (1 + \\mathrm{min\\_gain})^2\\, \\mathrm{tr}(E G_t \\Sigma(t) G_t^T E^T);

over a piece the core weighs by ``W_b = (mean of Sigma over the piece)^{-1}``, the fixed
weights of least mean variance there (the trace is linear in ``Sigma``). The threshold is
the same 5 % that a fused row must earn. Any weights keep the estimate exact without noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdo.topology.observability import cond2
from fdo.topology.plan import Flow, Plan
from fdo.types import Array

__all__ = [
    "MIN_GAIN",
    "blue",
    "fuse_plan",
    "noise_trace",
    "weight_schedule",
]

#: An extra float must cut the agent's expected noise RMS by at least this fraction.
MIN_GAIN = 0.05


def noise_trace(
    own: Array, members: list[tuple[Array, Array]], Sigma_own: Array, B: Array, E: Array
) -> float:
    """``tr(E (M^T W M)^{-1} E^T)`` for ``M = [own; T_j B ...]``, ``W = blockdiag(Sigma)^{-1}``.

    Parameters
    ----------
    own : the agent's own rows (m_0, n), with covariance ``Sigma_own``.
    members : ``(T_j rows, their covariance)`` per member.
    B : the map applied to member rows (n, n).
    E : the map applied after the solve (n, n).

    Returns
    -------
    The trace, ``inf`` if ``M`` is rank deficient.
    """
    info = own.T @ np.linalg.solve(Sigma_own, own)
    for T, S in members:
        TB = T @ B
        info = info + TB.T @ np.linalg.solve(S, TB)
    try:
        P = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return float("inf")
    if not np.all(np.isfinite(P)) or np.linalg.cond(info) > 1e14:
        return float("inf")
    return float(np.trace(E @ P @ E.T))


def fuse_plan(
    plan: Plan,
    T: dict[int, Array],
    Sigma: dict[int, Array],
    routes: dict[int, dict[int, tuple[int, ...]]],
    B: Array,
    E: Array,
    min_gain: float = MIN_GAIN,
) -> Plan:
    """The fused plan: extra rows per agent and the weights ``W_i = Sigma_i^{-1}``.

    Parameters
    ----------
    plan : the minimal plan (its rows are kept).
    T : per agent id, its stacked ``T_alpha`` (all rows).
    Sigma : per agent id, the steady covariance of its stacked ``z_hat`` (all rows).
    routes : ``routes[i][j]``, the route ``j -> i`` for every member ``j`` agent ``i`` may use.
    B, E : see the module docstring.
    min_gain : the least relative cut in noise RMS one more float must bring.
    """
    agents = []
    for ap in plan.agents:
        i = ap.id
        own = tuple(range(T[i].shape[0]))
        rows = {j: list(r) for j, r in ap.rows.items()}
        So = Sigma[i][np.ix_(own, own)]

        def f(rs: dict[int, list[int]], To: Array = T[i][list(own)], So: Array = So) -> float:
            mem = [(T[j][r], Sigma[j][np.ix_(r, r)]) for j, r in sorted(rs.items()) if r]
            return noise_trace(To, mem, So, B, E)

        cur = f(rows)
        while True:
            best: tuple[float, int, int] | None = None
            for j in sorted(routes.get(i, {})):
                for r in range(T[j].shape[0]):
                    if r in rows.get(j, []):
                        continue
                    trial = {**rows, j: [*rows.get(j, []), r]}
                    v = f(trial)
                    if best is None or v < best[0]:
                        best = (v, j, r)
            if best is None or not np.sqrt(best[0]) <= (1 - min_gain) * np.sqrt(cur):
                break
            cur, j, r = best
            rows = {**rows, j: [*rows.get(j, []), r]}
        cn = tuple(sorted(j for j, r in rows.items() if r))
        M = np.vstack([T[i][list(own)]] + [T[j][rows[j]] for j in cn])
        S = [So] + [Sigma[j][np.ix_(rows[j], rows[j])] for j in cn]
        W = np.linalg.inv(_block_diag(S))
        agents.append(
            dataclasses.replace(
                ap,
                own_rows=own,
                cn=cn,
                rows={j: tuple(rows[j]) for j in cn},
                routes={j: ap.routes.get(j, routes[i].get(j, ())) for j in cn},
                sources={j: T[j] for j in (i, *cn)},
                cond_M=cond2(M),
                weights=0.5 * (W + W.T) if M.shape[0] > M.shape[1] else None,
            )
        )
    flows = sorted(
        (Flow(j, a.id, a.rows[j], tuple(a.routes[j])) for a in agents for j in a.cn),
        key=lambda fl: (fl.origin, fl.dest),
    )
    return dataclasses.replace(plan, agents=tuple(agents), flows=tuple(flows), fuse=True)


def blue(M: Array, Sigma: Array) -> Array:
    """The best linear unbiased solve ``G = (M^T Sigma^{-1} M)^{-1} M^T Sigma^{-1}``.

    Computed as the least-squares solve of the system whitened by the Cholesky factor
    ``Sigma = C C^T``, ``C^{-1} M G = C^{-1}`` (``Sigma`` spans ten and more decades).

    Parameters
    ----------
    M : (m, n), rank n.
    Sigma : (..., m, m), symmetric positive definite (a stack: one solve each).

    Returns
    -------
    ``G``, (..., n, m); ``G M = I``.
    """
    C = np.linalg.cholesky(Sigma)
    Cinv = np.linalg.solve(C, np.broadcast_to(np.eye(C.shape[-1]), C.shape))
    return np.asarray(np.linalg.pinv(Cinv @ M) @ Cinv, dtype=np.float64)


def weight_schedule(
    M: Array, Sigma: Array, times: Array, E: Array, min_gain: float = MIN_GAIN
) -> tuple[tuple[float, Array], ...]:
    """Piecewise-constant weights: pieces by the ``min_gain`` rule, each weighed by the
    inverse of its mean covariance (see the module docstring).

    Parameters
    ----------
    M : the solve's matrix (m, n) (member rows already mapped by ``B``).
    Sigma : the stacked vector's covariance at ``times``, (L, m, m).
    times : the grid (s), increasing; the first entry applies from ``t = 0``.
    E : the map applied after the solve (n, n).
    min_gain : the weights in use may cost at most this fraction of noise RMS against the
        optimum ``Sigma(t)^{-1}`` at any grid time.

    Returns
    -------
    ``((t_b, W_b), ...)`` with ``t_0 = 0``.
    """
    L = Sigma.shape[0]
    G = E @ blue(M, Sigma)
    opt = np.einsum("kij,kjl,kil->k", G, Sigma, G)
    starts = [0]
    while True:
        b = starts[-1]
        cost = np.einsum("ij,kjl,il->k", G[b], Sigma[b + 1 :], G[b]) / opt[b + 1 :]
        over = np.nonzero(cost > (1 + min_gain) ** 2)[0]
        if not over.size:
            break
        starts.append(b + 1 + int(over[0]))
    out: list[tuple[float, Array]] = []
    for b, e in zip(starts, [*starts[1:], L], strict=True):
        # The piece's mean covariance: the fixed weights of least mean variance over it.
        W = np.linalg.inv(Sigma[b:e].mean(axis=0))
        out.append((float(times[b]) if b else 0.0, 0.5 * (W + W.T)))
    return tuple(out)


def _block_diag(blocks: list[Array]) -> Array:
    m = sum(b.shape[0] for b in blocks)
    out = np.zeros((m, m))
    o = 0
    for b in blocks:
        out[o : o + b.shape[0], o : o + b.shape[0]] = b
        o += b.shape[0]
    return out
