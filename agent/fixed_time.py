"""The seed paper's distributed fixed-time observer (Theorem 2) for one agent.

Agent ``i`` runs a :class:`~fdo.agent.kernel.KernelChannel` per output channel, stacks their
``z_hat`` into its canonical coordinates ``z_hat_i = T_i_alpha x`` (exact for ``t >= t_delta``),
sends each consumer only the rows ``T*`` it needs, and rebuilds the full state from its own
rows and those received, all taken at the same delayed sample:

.. math::

    \\hat x_i(t) = e^{A \\bar\\tau} M_i^{-1}
        \\begin{bmatrix} \\hat z_i(t - \\bar\\tau) \\\\ \\hat z^*_j(t - \\bar\\tau) \\end{bmatrix},
    \\qquad M_i = \\begin{bmatrix} T_{i\\alpha} \\\\ T^* \\end{bmatrix},

exact for ``t >= t_delta + tau_bar`` when every delay stays within ``tau_bar``. If the set for
``t - tau_bar`` is incomplete (a message lost or late) the newest complete set ``s`` is used
and predicted forward with ``e^{A (t - s)}``; before any complete set exists the estimate is NaN.
That is ``reconstruction = "fixed-lag"``.

The default, ``reconstruction = "fresh"``, holds nothing back: the agent's own rows are used
at ``t`` and each member's newest rows at their own time stamp ``s_j``, mapped forward by
``z*_j(s_j) = T*_j x(s_j) = T*_j e^{-A (t - s_j)} x(t)``:

.. math::

    \\hat x_i(t) = \\arg\\min_x \\left\\| \\begin{bmatrix} T_{i\\alpha} \\\\
        T^*_j e^{-A (t - s_j)} \\end{bmatrix} x - \\begin{bmatrix} \\hat z_i(t) \\\\
        \\hat z^*_j(s_j) \\end{bmatrix} \\right\\|_W^2,

an exact solve when ``M_i`` is square (the minimal plan; ``W`` then plays no part), weighted
least squares with the plan's ``W`` when it is fused. It is exact once the data of
``t_delta`` have arrived: from ``t_delta`` plus the actual delays, at most ``tau_bar``. The
solve matrix is cached per pattern of lags ``t - s_j`` (constant delays: one pattern). A member
whose newest rows are older than ``tau_bar`` counts as a stale estimate, and before every
member has sent anything the estimate is NaN.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from fdo.agent.core import KIND_Z, CoreStats, Message, MethodFlow, SystemSpec, nan_vector
from fdo.agent.kernel import KernelChannel
from fdo.topology import Plan
from fdo.topology.observability import Array

__all__ = [
    "HISTORY",
    "PATTERNS",
    "KernelAgent",
    "KernelMethod",
    "wls_solver",
]

#: Samples of history kept for the fallback search (a bound on memory, not on results).
HISTORY = 2000
#: Lag patterns whose solve matrix is kept (random delays make many; constant ones, one).
PATTERNS = 4096


def wls_solver(M: Array, W: Array | None) -> Array:
    """``G`` with ``x = G z`` the (weighted) least-squares solution of ``M x = z``.

    ``G = M^{-1}`` when ``M`` is square (the weights play no part then), else
    ``G = (M^T W M)^{-1} M^T W``, exact whenever ``z = M x`` (any weights). It is computed
    without normal equations, by an SVD least-squares solve of the whitened system
    ``U M G = U`` with ``W = U^T U``: ``W`` of a fused plan has a condition number near 1e13
    (the high derivatives of an order-5 channel are that much noisier than its output).

    Parameters
    ----------
    M : the stacked row matrix, (m, n) with m >= n and rank n.
    W : symmetric positive definite weights (m, m), or None for unit weights.

    Returns
    -------
    G : (n, m).
    """
    if M.shape[0] == M.shape[1]:  # inv is LAPACK's gesv on the identity, as solve(M, I) is
        return np.asarray(np.linalg.inv(M), dtype=np.float64)
    U = np.eye(M.shape[0]) if W is None else np.linalg.cholesky(W).T
    G, *_ = np.linalg.lstsq(U @ M, U, rcond=None)
    return np.asarray(G, dtype=np.float64)


class KernelAgent:
    """One agent ``i`` of the fixed-time distributed observer (Theorem 2).

    A :class:`~fdo.agent.kernel.KernelChannel` per channel gives ``z_hat_i = T_i_alpha x``
    from ``t_delta`` on; the agent sends each consumer its rows ``T*`` and rebuilds

    .. math:: \\hat x_i(t) = e^{A \\bar\\tau} M_i^{-1} [\\hat z_i; \\hat z^*_j](t - \\bar\\tau)

    (``"fixed-lag"``) or solves the fresh least-squares problem of the module docstring
    (``"fresh"``, the default).

    Parameters
    ----------
    spec : the system, sampling and kernel parameters (``omega``, ``omega_bar``,
        ``k_delta``, ``D`` = ``tau_bar`` in samples, ``reconstruction``).
    plan : the offline design; the agent uses ``plan.agent(i)`` and the flows from ``i``.
    i : the agent's id (1-based).

    Attributes
    ----------
    stats : :class:`~fdo.agent.core.CoreStats`, messages and floats received, bad messages
        dropped, stale estimates.
    Minv : ``M_i^{-1}`` (or the WLS solve matrix of a fused plan), shape ``(n, n_rows)``.
    """

    def __init__(self, spec: SystemSpec, plan: Plan, i: int) -> None:
        self.id = i
        self.stats = CoreStats()
        ap = plan.agent(i)
        self.n = spec.n
        self.dt = spec.dt
        self.k_delta = spec.k_delta
        self.D = spec.D
        self.A = spec.A
        self.channels = [
            (
                ch.row if not ch.inputs else _Mix(ch.inputs),
                KernelChannel(
                    ch.a,
                    list(spec.omega[i - 1]),
                    spec.omega_bar[i - 1],
                    spec.dt,
                    spec.interpolation,
                ),
            )
            for ch in ap.channels
        ]
        self.own_rows = list(ap.own_rows)
        self.members = list(ap.cn)
        self.member_rows = {j: len(ap.rows[j]) for j in ap.cn}
        self.out = [(f.dest, f.rows) for f in plan.flows if f.origin == i]
        # Index arrays built once: a fancy index from a list costs more than the step itself.
        self._own_idx = np.asarray(self.own_rows, dtype=np.intp)
        self._out_idx = [(dest, rows, np.asarray(rows, dtype=np.intp)) for dest, rows in self.out]
        self._kernels = [ch for _, ch in self.channels]
        self._scalar = all(ch.r == 1 for ch in self._kernels)
        self.fresh = spec.reconstruction == "fresh"
        self.M, self.W = ap.M, ap.weights
        self.Minv = wls_solver(ap.M, ap.weights)
        # Row blocks of M: the own rows, then each member's (the order of the stacked vector).
        o = len(self.own_rows)
        self._blocks: list[tuple[int, int, int]] = []  # (member, first row, last row + 1)
        for j in self.members:
            self._blocks.append((j, o, o + self.member_rows[j]))
            o += self.member_rows[j]
        self.newest: dict[int, tuple[int, Array]] = {}  # member -> (sample, rows) (fresh)
        self._G: dict[tuple[int, ...], Array] = {}
        self._back: dict[int, Array] = {}
        self._R: dict[int, Array] = {}
        self._nan = nan_vector(self.n)
        self.own: dict[int, Array] = {}
        self.got: dict[tuple[int, int], Array] = {}
        self.last_good: tuple[int, Array] | None = None

    def _R_at(self, m: int) -> Array:
        """``e^{A m dt} M^{-1}``, computed once per lag ``m``."""
        R = self._R.get(m)
        if R is None:
            R = self._R[m] = expm(self.A * (m * self.dt)) @ self.Minv
        return R

    def _G_at(self, lags: tuple[int, ...]) -> Array:
        """The solve matrix of the fresh reconstruction for the members' lags (in samples)."""
        G = self._G.get(lags)
        if G is None:
            Mk = self.M.copy()
            for (_, a, b), lag in zip(self._blocks, lags, strict=True):
                back = self._back.get(lag)
                if back is None:
                    if len(self._back) >= PATTERNS:  # a link down for long: lags keep growing
                        self._back.clear()
                    back = self._back[lag] = expm(self.A * (-lag * self.dt))
                Mk[a:b] = self.M[a:b] @ back
            if len(self._G) >= PATTERNS:
                self._G.clear()
            G = self._G[lags] = wls_solver(Mk, self.W)
        return G

    def observe(self, k: int, y: Array) -> list[Message]:
        """Feed sample ``k`` of the agent's outputs; the messages it sends for that sample.

        Every channel consumes its input (``y[row]``, or the weighted mean of its redundant
        rows). From ``k_delta`` on the stacked ``z_hat_i(t_k)`` is kept (own rows) and each
        consumer ``dest`` gets the rows ``T*`` it needs.

        Parameters
        ----------
        k : the sample index (``t_k = k dt``), consecutive from 0.
        y : the agent's output vector ``y_i(t_k)``, shape ``(p_i,)``.

        Returns
        -------
        One :class:`~fdo.agent.core.Message` of kind ``"z"`` per consumer (none before
        ``k_delta``).
        """
        yl = y.tolist()  # Python floats: the channels' scalar arithmetic, without numpy scalars
        for row, ch in self.channels:
            ch.update(yl[row] if isinstance(row, int) else row(yl))
        if k < self.k_delta:
            return []
        z = self._z_hat()
        # By sample, also when fresh: a networked driver may observe ahead of estimate(k).
        self.own[k] = z[self._own_idx]
        i = self.id
        return [Message(KIND_Z, i, dest, k, rows, z[idx]) for dest, rows, idx in self._out_idx]

    def _z_hat(self) -> Array:
        """The stacked ``z_hat_i`` of all channels at the newest sample."""
        chans = self._kernels
        if len(chans) == 1:
            return chans[0].z_hat()
        if self._scalar:
            return np.array([ch.z_scalar() for ch in chans])
        return np.concatenate([ch.z_hat() for ch in chans])

    def _accept(self, m: Message) -> bool:
        size = self.member_rows.get(m.origin)
        ok = (
            m.kind == KIND_Z
            and m.dest == self.id
            and size is not None
            and m.values.shape == (size,)
            and len(m.rows) == size
        )
        if not ok:
            self.stats.bad_messages += 1
        return ok

    def _vector(self, s: int) -> Array | None:
        """The stacked vector ``[z_i; z*_j1; ...]`` of sample ``s`` if every part has arrived."""
        own = self.own.get(s)
        if own is None:
            return None
        if not self.members:
            return own
        parts = [own]
        got = self.got
        for j in self.members:
            p = got.get((j, s))
            if p is None:
                return None
            parts.append(p)
        return np.concatenate(parts)

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        """The state estimate ``x_hat_i(t_k)`` after taking in the messages due at ``k``.

        Messages not of kind ``"z"``, not for this agent, from a non-member or of the
        wrong size are counted in ``stats.bad_messages`` and dropped.

        ``"fixed-lag"``: ``x_hat_i = e^{A (t_k - t_s)} M_i^{-1} v(s)`` with ``v(s)`` the
        newest complete stacked vector at or before ``s = k - D`` (``s < k - D`` counts a
        stale estimate). ``"fresh"``: ``x_hat_i = G(lags) [z_hat_i(t_k); z*_j(s_j)]``
        with each member's newest rows (a lag above ``D`` counts a stale estimate).

        Parameters
        ----------
        k : the sample index; :meth:`observe` must have been called for ``k``.
        inbox : the messages delivered at ``k`` (any order).

        Returns
        -------
        ``x_hat_i(t_k)``, shape ``(n,)``; all NaN before ``k_delta`` or while a needed part
        has never arrived.
        """
        if self.fresh:
            return self._estimate_fresh(k, inbox)
        if inbox:
            got, stats = self.got, self.stats
            for m in inbox:
                if self._accept(m):
                    got[(m.origin, m.sample)] = m.values
                    stats.messages += 1
                    stats.floats += m.values.size
        target = k - self.D
        if target < self.k_delta:
            return self._nan.copy()
        last = self.last_good
        floor = max(self.k_delta, target - HISTORY, last[0] + 1 if last is not None else 0)
        for s in range(target, floor - 1, -1):
            v = self._vector(s)
            if v is not None:
                self.last_good = last = (s, v)
                break
        below = target - HISTORY
        if below > 0 and not below % 256:
            self._prune(below)
        if last is None:
            return self._nan.copy()
        s, v = last
        if s != target:
            self.stats.stale_estimates += 1
        R = self._R.get(k - s)
        if R is None:
            R = self._R_at(k - s)
        return R.dot(v)  # type: ignore[no-any-return]

    def _estimate_fresh(self, k: int, inbox: Sequence[Message]) -> Array:
        newest, stats = self.newest, self.stats
        for m in inbox:
            if self._accept(m):
                stats.messages += 1
                stats.floats += m.values.size
                old = newest.get(m.origin)
                if old is None or m.sample > old[0]:
                    newest[m.origin] = (m.sample, m.values)
        own = self.own.pop(k, None)
        if k < self.k_delta or own is None or len(newest) < len(self.members):
            return self._nan.copy()
        if not self.members:
            return self.Minv.dot(own)  # type: ignore[no-any-return]
        lags = tuple([k - newest[j][0] for j in self.members])
        if max(lags) > self.D:
            stats.stale_estimates += 1
        G = self._G.get(lags)
        if G is None:
            G = self._G_at(lags)
        v = np.concatenate([own] + [newest[j][1] for j in self.members])
        return G.dot(v)  # type: ignore[no-any-return]

    def _prune(self, below: int) -> None:
        # own is filled in sample order, so its old entries are at the front.
        old = []
        for s in self.own:
            if s >= below:
                break
            old.append(s)
        for s in old:
            del self.own[s]
        for key in [key for key in self.got if key[1] < below]:
            del self.got[key]


class _Mix:
    """A channel input that is a weighted sum of output rows (redundant rows averaged in)."""

    def __init__(self, inputs: tuple[tuple[int, float], ...]) -> None:
        self.rows = [r for r, _ in inputs]
        self.w = [w for _, w in inputs]

    def __call__(self, y: list[float]) -> float:
        return float(sum(w * float(y[r]) for r, w in zip(self.rows, self.w, strict=True)))


class KernelMethod:
    """The fixed-time kernel method: rows along CN routes from ``t_delta`` on.

    Parameters
    ----------
    spec : the system and kernel parameters.
    plan : the offline design.
    """

    name = "kernel"

    def __init__(self, spec: SystemSpec, plan: Plan) -> None:
        self.spec = spec
        self.plan = plan

    def flows(self) -> list[MethodFlow]:
        """One ``"z"`` stream per plan flow: ``|rows|`` floats per sample from ``k_delta`` on.

        Returns
        -------
        The :class:`~fdo.agent.core.MethodFlow` list, in the plan's flow order.
        """
        return [
            MethodFlow(f.origin, f.dest, f.route, len(f.rows), self.spec.k_delta, KIND_Z, f.rows)
            for f in self.plan.flows
        ]

    def core(self, i: int) -> KernelAgent:
        """A fresh :class:`KernelAgent` for agent ``i`` (1-based)."""
        return KernelAgent(self.spec, self.plan, i)
