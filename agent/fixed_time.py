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
least squares with the plan's ``W`` when it is fused (``W(t)``, piecewise constant: the
plan's ``weight_schedule``, topology/fuse.py; the cached solves are rebuilt at each piece).
It is exact once the data of
``t_delta`` have arrived: from ``t_delta`` plus the actual delays, at most ``tau_bar``. The
solve matrix is cached per pattern of lags ``t - s_j`` (constant delays: one pattern). A member
whose newest rows are older than ``tau_bar`` counts as a stale estimate, and before every
member has sent anything the estimate is NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from scipy.linalg import expm
from scipy.linalg.lapack import dgesv, dgetrf, dgetri

from fdo.agent.core import (
    KIND_Z,
    TAG_TABLES,
    CoreStats,
    Message,
    MethodFlow,
    SystemSpec,
    nan_vector,
    phase_of,
)
from fdo.agent.inputs import HeldInput
from fdo.agent.kernel import CHUNK, KernelChannel
from fdo.agent.rate import Trigger
from fdo.topology import AgentPlan, Flow, Plan
from fdo.types import Array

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
#: A sample index no run reaches (no more scheduled weights).
_NEVER = 1 << 62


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
    if M.shape[0] == M.shape[1]:
        # LAPACK's LU inverse without numpy.linalg's wrapper, which costs twice the
        # arithmetic at n = 16 (a fresh reconstruction inverts once per pattern of lags).
        lu, piv, info = dgetrf(M)
        if info == 0:
            G, info = dgetri(lu, piv)
        if info != 0:
            raise np.linalg.LinAlgError(f"singular row matrix (LAPACK info {info})")
        return np.asarray(G, dtype=np.float64)
    U = np.eye(M.shape[0]) if W is None else np.linalg.cholesky(W).T
    G, *_ = np.linalg.lstsq(U @ M, U, rcond=None)
    return np.asarray(G, dtype=np.float64)


#: What an agent sends each sample: the index of each distinct row set, and per consumer
#: ``(dest, rows, which row set)``.
_Sends = tuple[list[np.ndarray], list[tuple[int, tuple[int, ...], int]]]


def _sends(out: list[tuple[int, tuple[int, ...]]]) -> _Sends:
    """Consumers that want the same rows share one array of values: down a relay tree an
    agent has many consumers and few row sets (21 and 2 for one agent of a generated N = 32)."""
    groups: dict[tuple[int, ...], int] = {}
    per_dest = [(dest, rows, groups.setdefault(rows, len(groups))) for dest, rows in out]
    return [np.asarray(rows, dtype=np.intp) for rows in groups], per_dest


class _Propagators:
    """``e^{-A m dt}`` by lag ``m``, computed once per system and shared by every agent of
    one process: the fresh reconstruction of each agent takes its members' rows back by
    their lags, and under random delays 32 agents met the same few dozen lags (an ``expm``
    of a 16 x 16 matrix costs about a millisecond here). Every agent gets the same matrix
    it would have computed, so sharing changes no estimate."""

    _by_system: ClassVar[dict[tuple[bytes, tuple[int, ...], float], _Propagators]] = {}

    def __init__(self, A: Array, dt: float) -> None:
        self.A, self.dt = A, dt
        self._lag: dict[int, Array] = {}

    @classmethod
    def of(cls, A: Array, dt: float) -> _Propagators:
        key = (np.ascontiguousarray(A).tobytes(), A.shape, dt)
        p = cls._by_system.get(key)
        if p is None:
            if len(cls._by_system) >= 64:  # a process that builds many systems (tests)
                cls._by_system.clear()
            p = cls._by_system[key] = cls(A.copy(), dt)
        return p

    def at(self, lag: int) -> Array:
        """``e^{-A lag dt}`` (read-only: every agent of the system shares it)."""
        back = self._lag.get(lag)
        if back is None:
            if len(self._lag) >= PATTERNS:  # a link down for long: lags keep growing
                self._lag.clear()
            back = self._lag[lag] = expm(self.A * (-lag * self.dt))
            back.flags.writeable = False
        return back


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
        self.spec, self.plan = spec, plan  # a restarted process starts from them again
        self.stats = CoreStats()
        ap = plan.agent(i)
        self.n = spec.n
        self.dt = spec.dt
        self.k_delta = spec.k_delta
        self.D = spec.D
        self.A = spec.A
        B = spec.B
        self.held = None if B is None else HeldInput(spec.A, B, spec.dt)
        self.channels = [
            (
                ch.row if not ch.inputs else _Mix(ch.inputs),
                KernelChannel(
                    ch.a,
                    list(spec.omega[i - 1]),
                    spec.omega_bar[i - 1],
                    spec.dt,
                    spec.interpolation,
                    phase_of(TAG_TABLES, i, c, period=CHUNK),  # its tables at a sample of its own
                    None if B is None else ch.T_alpha @ B,
                ),
            )
            for c, ch in enumerate(ap.channels)
        ]
        self.own_rows = list(ap.own_rows)
        self.members = list(ap.cn)
        self.member_rows = {j: len(ap.rows[j]) for j in ap.cn}
        self.out = [(f.dest, f.rows) for f in plan.flows if f.origin == i]
        # Reduced-rate / event-triggered sending (agent/rate.py): which samples go out.
        policy = spec.rate_of(i)
        sent = sorted({r for _, rows in self.out for r in rows})
        self.trigger = Trigger(
            policy, self.k_delta, [ch.A_z for ch in ap.channels], np.asarray(sent), spec.dt
        )
        self._every = policy.every_sample
        # A member's newest rows may be up to tau_bar + (gap - 1) dt old before it is stale.
        self.stale_lag = self.D + max((spec.rate_of(j).max_gap for j in ap.cn), default=1) - 1
        # Index arrays built once: a fancy index from a list costs more than the step itself.
        self._own_idx = np.asarray(self.own_rows, dtype=np.intp)
        self._sends = _sends(self.out)
        self._kernels = [ch for _, ch in self.channels]
        self._scalar = B is None and all(ch.r == 1 for ch in self._kernels)
        self.fresh = spec.reconstruction == "fresh"
        self.M, self.W = ap.M, ap.weights
        self.Minv = wls_solver(ap.M, ap.weights)
        # A fused plan's time-varying weights (topology/fuse.py): (first sample, W), in order.
        self._wsched = [(round(t / spec.dt), W) for t, W in ap.weight_schedule]
        self._w_next = self._wsched[0][0] if self._wsched else _NEVER
        # Row blocks of M: the own rows, then each member's (the order of the stacked vector).
        self._blocks = _row_blocks(len(self.own_rows), self.members, self.member_rows)
        self.newest: dict[int, tuple[int, Array]] = {}  # member -> (sample, rows) (fresh)
        self._G: dict[tuple[int, ...], Array] = {}
        self._once: set[tuple[int, ...]] = set()  # patterns of lags solved once, not inverted
        self._back = _Propagators.of(self.A, self.dt)
        self._rows: dict[tuple[int, int], Array] = {}  # (first row, lag) -> M[a:b] e^{-A lag dt}
        #: Re-planning (engine/membership.py): the next CN set and its first sample, the lag bound
        #: per member (routes longer than tau_bar), the directions this agent cannot see.
        #: Both in order of first sample: an engine may announce the next re-plan before this
        #: core has stepped into the one before it (outputs run ahead of steps).
        self._pending: list[_Next] = []
        self._send_next: list[tuple[int, _Sends]] = []
        self._bound: tuple[int, ...] | None = None
        self.unseen: Array | None = None
        #: ``(first sample of a re-plan, the step that first rebuilt with it)``, in order.
        self.switched: list[tuple[int, int]] = []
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
            Mk = self._M_at(lags)
            if len(self._G) >= PATTERNS:
                self._G.clear()
            G = wls_solver(Mk, self.W)
            if self.unseen is not None:
                G = _blind(G, Mk)
            self._G[lags] = G
        return G

    def _M_at(self, lags: tuple[int, ...]) -> Array:
        """The stacked row matrix for the members' lags: each member's rows taken back."""
        Mk = self.M.copy()
        for (_, a, b), lag in zip(self._blocks, lags, strict=True):
            Mk[a:b] = self._rows_back(a, b, lag)
        return Mk

    def _rows_back(self, a: int, b: int, lag: int) -> Array:
        """``M[a:b] e^{-A lag dt}``: a member's rows taken back ``lag`` samples, computed once
        per member and lag (random delays make a new pattern of lags nearly every step, out
        of a few lags per member)."""
        rows = self._rows.get((a, lag))
        if rows is None:
            if len(self._rows) >= PATTERNS:  # a link down for long: lags keep growing
                self._rows.clear()
            rows = self._rows[(a, lag)] = self.M[a:b] @ self._back.at(lag)
        return rows

    def observe(self, k: int, y: Array, u: Array | None = None) -> list[Message]:
        """Feed sample ``k`` of the agent's outputs; the messages it sends for that sample.

        Every channel consumes its input (``y[row]``, or the weighted mean of its redundant
        rows). From ``k_delta`` on the stacked ``z_hat_i(t_k)`` is kept (own rows) and each
        consumer ``dest`` gets the rows ``T*`` it needs.

        Parameters
        ----------
        k : the sample index (``t_k = k dt``), consecutive from 0.
        y : the agent's output vector ``y_i(t_k)``, shape ``(p_i,)``.
        u : the known input ``u_k`` held on ``[t_k, t_{k+1})``, shape ``(q,)``: required when
            the system has ``B``, ignored when it has not. ``z_hat_i(t_k)`` depends on
            ``u_0 .. u_{k-1}`` only.

        Returns
        -------
        One :class:`~fdo.agent.core.Message` of kind ``"z"`` per consumer (none before
        ``k_delta``).

        Raises
        ------
        ValueError
            If the system has an input and ``u`` is missing, misshapen or out of order.
        """
        yl = y.tolist()  # Python floats: the channels' scalar arithmetic, without numpy scalars
        held = self.held
        if held is None:
            for row, ch in self.channels:
                ch.update(yl[row] if isinstance(row, int) else row(yl))
        else:
            if u is None:
                raise ValueError(f"u: the system has an input of size {held.q}, none given")
            held.push(k, u)
            uk = np.asarray(u, dtype=np.float64)
            for row, ch in self.channels:
                ch.update(yl[row] if isinstance(row, int) else row(yl), uk)
        while self._send_next and k >= self._send_next[0][0]:
            self._sends = self._send_next.pop(0)[1]
            self.out = [(dest, rows) for dest, rows, _ in self._sends[1]]
        if k < self.k_delta:
            return []
        z = self._z_hat()
        # By sample, also when fresh: a networked driver may observe ahead of estimate(k).
        self.own[k] = z[self._own_idx]
        if not self._every and not self.trigger.due(k, z):
            return []
        i = self.id
        index, per_dest = self._sends
        vals = [z[ix] for ix in index]
        return [Message(KIND_Z, i, dest, k, rows, vals[g]) for dest, rows, g in per_dest]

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
        if k >= self._w_next:
            self._reweight(k)
        if self.held is not None and not k % 256:
            self._prune_held(self.held)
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
        held = self.held
        if held is None:
            return R.dot(v)  # type: ignore[no-any-return]
        return R.dot(v) + held.forced(s, k)  # type: ignore[no-any-return]

    def _reweight(self, k: int) -> None:
        """Take the scheduled weights in force at sample ``k``; the solves follow them."""
        while self._wsched and self._wsched[0][0] <= k:
            self.W = self._wsched.pop(0)[1]
        self._w_next = self._wsched[0][0] if self._wsched else _NEVER
        self.Minv = wls_solver(self.M, self.W)
        self._G.clear()
        self._R.clear()

    def _estimate_fresh(self, k: int, inbox: Sequence[Message]) -> Array:
        if self._pending:
            return self._estimate_switching(k, inbox)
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
        if self._bound is None:
            if max(lags) > self.stale_lag:
                stats.stale_estimates += 1
        elif any(
            lag > b + self.stale_lag - self.D for lag, b in zip(lags, self._bound, strict=True)
        ):
            stats.stale_estimates += 1
        v = np.concatenate([own] + [newest[j][1] for j in self.members])
        if self.held is not None:
            self._add_forced(k, lags, v)
        G = self._G.get(lags)
        if G is None:
            M = self.M
            if M.shape[0] == M.shape[1] and self.unseen is None and lags not in self._once:
                # A pattern's first time, one LU solve: under random delays with several
                # members a pattern of lags rarely comes back, and an inverse costs more.
                if len(self._once) >= PATTERNS:
                    self._once.clear()
                self._once.add(lags)
                _, _, x, info = dgesv(self._M_at(lags), v)
                if info != 0:
                    raise np.linalg.LinAlgError(f"singular row matrix (LAPACK info {info})")
                return x  # type: ignore[no-any-return]
            G = self._G_at(lags)
        return G.dot(v)  # type: ignore[no-any-return]

    def _add_forced(self, k: int, lags: tuple[int, ...], v: Array) -> None:
        """Move each member's rows by the input over its lag, in place:
        ``v_j += T*_j e^{-A lag dt} F(k - lag, k)`` (module docstring)."""
        held = self.held
        assert held is not None
        for (_, a, b), lag in zip(self._blocks, lags, strict=True):
            if lag:
                v[a:b] += self._rows_back(a, b, lag).dot(held.forced(k - lag, k))

    def _prune_held(self, held: HeldInput) -> None:
        """Forget the input samples before the oldest one a prediction may still start from:
        the newest complete set (fixed-lag: later sets are newer), or the members' newest
        rows and each pending re-plan's first sample (fresh: rows only get newer; nothing
        is forgotten while a member has not sent yet)."""
        if self.fresh:
            if len(self.newest) < len(self.members):
                return
            floor = min([s for s, _ in self.newest.values()], default=held.count)
            for p in self._pending:
                floor = min(floor, p.start)
        elif self.last_good is None:
            return
        else:
            floor = self.last_good[0]
        held.drop_before(floor)

    # --- re-planning (engine/membership.py) -----------------------------------------------

    @property
    def replanning(self) -> int | None:
        """The first sample of a re-plan not in use yet (``None``: none pending)."""
        return self._pending[0].start if self._pending else None

    def retarget(
        self,
        ap: AgentPlan,
        flows: Sequence[Flow],
        start: int,
        unseen: Array | None = None,
        bound: dict[int, int] | None = None,
    ) -> None:
        """Re-plan from sample ``start`` on: send by ``flows``, rebuild with ``ap``'s CN set.

        The kernel channels do not depend on the plan and keep running. Sending switches at
        sample ``start`` (:meth:`observe`); the reconstruction switches at the first step
        ``k >= start`` at which every new member's rows (of a sample ``>= start``) are in.
        Until then the old members' newest rows keep being used, mapped forward by
        ``e^{-A (t - s_j)}``: exact without noise, however old they grow. Re-plans queue up
        in order of ``start``, so when this is called (before or after the previous re-plan
        took over) does not change any estimate.

        Parameters
        ----------
        ap : this agent's part of the new plan (a partial agent's ``M`` has fewer rows than
            ``n``).
        flows : the new plan's flows (those from this agent are sent from ``start`` on).
        start : the first sample of the new plan.
        unseen : orthonormal rows spanning the directions this agent cannot see, or ``None``.
        bound : lag bound in samples per member (its route's delay; default ``D``).
        """
        if (self._pending and start <= self._pending[-1].start) or (
            self._send_next and start <= self._send_next[-1][0]
        ):
            raise ValueError(f"re-plans come in order of first sample: {start} after a later one")
        out = [(f.dest, f.rows) for f in flows if f.origin == self.id]
        self._send_next.append((start, _sends(out)))
        members = list(ap.cn)
        member_rows = {j: len(ap.rows[j]) for j in ap.cn}
        b = tuple((bound or {}).get(j, self.D) for j in members)
        self._pending.append(_Next(start, ap, members, member_rows, unseen, b))

    def _estimate_switching(self, k: int, inbox: Sequence[Message]) -> Array:
        """A fresh step while re-plans are pending: rows of samples ``>= start`` belong to
        the newest re-plan begun by then, older ones to the plan in use; switch to the newest
        re-plan whose members have all sent (the ones before it are skipped)."""
        plans = self._pending
        old: list[Message] = []
        for m in inbox:
            nx = next((p for p in reversed(plans) if m.sample >= p.start), None)
            if nx is None:
                old.append(m)
                continue
            size = nx.member_rows.get(m.origin)
            if m.kind == KIND_Z and m.dest == self.id and m.values.shape == (size,):
                self.stats.messages += 1
                self.stats.floats += m.values.size
                prev = nx.newest.get(m.origin)
                if prev is None or m.sample > prev[0]:
                    nx.newest[m.origin] = (m.sample, m.values)
            else:
                self.stats.bad_messages += 1
        ready = [n for n, p in enumerate(plans) if k >= p.start and len(p.newest) == len(p.members)]
        if ready:
            nx = plans[ready[-1]]
            del plans[: ready[-1] + 1]
            self._switch(nx)
            self.switched.append((nx.start, k))
            return self._estimate_fresh(k, old)
        self._pending = []  # the reconstruction in use, for this step
        try:
            return self._estimate_fresh(k, old)
        finally:
            self._pending = plans

    def _switch(self, nx: _Next) -> None:
        ap = nx.ap
        self.members, self.member_rows = nx.members, nx.member_rows
        self.M, self.W = ap.M, ap.weights
        self._wsched, self._w_next = [], _NEVER  # re-plans are minimal (engine/membership.py)
        self.unseen = nx.unseen if nx.unseen is not None and nx.unseen.shape[0] else None
        Minv = wls_solver(ap.M, ap.weights)
        self.Minv = _blind(Minv, ap.M) if self.unseen is not None else Minv
        self._blocks = _row_blocks(len(self.own_rows), self.members, self.member_rows)
        self.newest = nx.newest
        self._G = {}
        self._rows = {}
        self._bound = nx.bound if any(b != self.D for b in nx.bound) else None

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


class _Next:
    """A pending re-plan of one agent (:meth:`KernelAgent.retarget`)."""

    def __init__(
        self,
        start: int,
        ap: AgentPlan,
        members: list[int],
        member_rows: dict[int, int],
        unseen: Array | None,
        bound: tuple[int, ...],
    ) -> None:
        self.start = start
        self.ap = ap
        self.members = members
        self.member_rows = member_rows
        self.unseen = unseen
        self.bound = bound
        self.newest: dict[int, tuple[int, Array]] = {}


def _row_blocks(
    o: int, members: list[int], member_rows: dict[int, int]
) -> list[tuple[int, int, int]]:
    """``(member, first row, last row + 1)`` of each member's block in ``M`` (own rows first)."""
    blocks = []
    for j in members:
        blocks.append((j, o, o + member_rows[j]))
        o += member_rows[j]
    return blocks


def _blind(G: Array, M: Array) -> Array:
    """``G`` with NaN in the rows of the state coordinates that ``M x = z`` leaves open.

    Coordinate ``x_c`` is determined iff ``e_c`` lies in the row space of ``M``, i.e. iff
    every null-space direction ``v`` of ``M`` has ``v_c = 0``; the others are published as
    NaN (a partial agent: the survivors cannot complete its state).
    """
    _, s, Vt = np.linalg.svd(M, full_matrices=True)
    rank = int(np.count_nonzero(s > 1e-10 * max(1.0, float(s[0]) if s.size else 1.0)))
    null = Vt[rank:]
    open_ = np.any(np.abs(null) > 1e-9, axis=0) if null.size else np.zeros(M.shape[1], bool)
    out = np.array(G, dtype=np.float64, copy=True)
    out[open_] = np.nan
    return out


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

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Rebuilt from what it is made of: compiled (fdo.compiled), the class cannot be made
        # without its __init__ arguments, as pickle would by default.
        return KernelMethod, (self.spec, self.plan)

    def flows(self) -> list[MethodFlow]:
        """One ``"z"`` stream per plan flow: ``|rows|`` floats per sample from ``k_delta`` on.

        At a reduced rate (:mod:`fdo.agent.rate`) the flow's ``period`` is the origin's
        ``send_every``; an event-triggered origin's flows carry its ``heartbeat`` instead.

        Returns
        -------
        The :class:`~fdo.agent.core.MethodFlow` list, in the plan's flow order.
        """
        rate = self.spec.rate_of
        return [
            MethodFlow(
                f.origin,
                f.dest,
                f.route,
                len(f.rows),
                self.spec.k_delta,
                KIND_Z,
                f.rows,
                rate(f.origin).period,
                rate(f.origin).heartbeat if rate(f.origin).event else 0,
            )
            for f in self.plan.flows
        ]

    def core(self, i: int) -> KernelAgent:
        """A fresh :class:`KernelAgent` for agent ``i`` (1-based)."""
        return KernelAgent(self.spec, self.plan, i)
