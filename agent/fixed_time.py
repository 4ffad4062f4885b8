"""The seed paper's distributed fixed-time observer (Theorem 2) for one agent.

Agent ``i`` runs a :class:`~agent.kernel.KernelChannel` per output channel, stacks their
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
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from fdo.agent.core import KIND_Z, CoreStats, Message, MethodFlow, SystemSpec, nan_vector
from fdo.agent.kernel import KernelChannel
from fdo.topology import Plan
from fdo.topology.observability import Array

#: Samples of history kept for the fallback search (a bound on memory, not on results).
HISTORY = 2000


class KernelAgent:
    """One agent of the fixed-time distributed observer."""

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
                ch.row,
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
        self.Minv = np.linalg.solve(ap.M, np.eye(self.n))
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

    def observe(self, k: int, y: Array) -> list[Message]:
        for row, ch in self.channels:
            ch.update(y[row])
        if k < self.k_delta:
            return []
        z = self._z_hat()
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


class KernelMethod:
    """The fixed-time kernel method: rows along CN routes from ``t_delta`` on."""

    name = "kernel"

    def __init__(self, spec: SystemSpec, plan: Plan) -> None:
        self.spec = spec
        self.plan = plan

    def flows(self) -> list[MethodFlow]:
        return [
            MethodFlow(f.origin, f.dest, f.route, len(f.rows), self.spec.k_delta, KIND_Z, f.rows)
            for f in self.plan.flows
        ]

    def core(self, i: int) -> KernelAgent:
        return KernelAgent(self.spec, self.plan, i)
