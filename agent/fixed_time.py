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

from agent.core import KIND_Z, CoreStats, FlowSpec, Message, SystemSpec, nan_vector
from agent.kernel import KernelChannel
from topology import Plan
from topology.observability import Array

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
        self.Minv = np.linalg.solve(ap.M, np.eye(self.n))
        self._R: dict[int, Array] = {}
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
        z = np.concatenate([ch.z_hat() for _, ch in self.channels])
        self.own[k] = z[self.own_rows]
        return [Message(KIND_Z, self.id, dest, k, rows, z[list(rows)]) for dest, rows in self.out]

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
        own = self.own.get(s)
        if own is None:
            return None
        parts = [own]
        for j in self.members:
            v = self.got.get((j, s))
            if v is None:
                return None
            parts.append(v)
        return np.concatenate(parts) if len(parts) > 1 else own

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        for m in inbox:
            if self._accept(m):
                self.got[(m.origin, m.sample)] = m.values
                self.stats.messages += 1
                self.stats.floats += m.values.size
        target = k - self.D
        if target < self.k_delta:
            return nan_vector(self.n)
        floor = max(self.k_delta, target - HISTORY, self.last_good[0] + 1 if self.last_good else 0)
        for s in range(target, floor - 1, -1):
            v = self._vector(s)
            if v is not None:
                self.last_good = (s, v)
                break
        self._prune(target - HISTORY)
        if self.last_good is None:
            return nan_vector(self.n)
        s, v = self.last_good
        if s != target:
            self.stats.stale_estimates += 1
        return np.asarray(self._R_at(k - s) @ v, dtype=np.float64)

    def _prune(self, below: int) -> None:
        if below <= 0 or (below % 256):
            return
        for s in [s for s in self.own if s < below]:
            del self.own[s]
        for key in [key for key in self.got if key[1] < below]:
            del self.got[key]


class KernelMethod:
    """The fixed-time kernel method: rows along CN routes from ``t_delta`` on."""

    name = "kernel"

    def __init__(self, spec: SystemSpec, plan: Plan) -> None:
        self.spec = spec
        self.plan = plan

    def flows(self) -> list[FlowSpec]:
        return [
            FlowSpec(f.origin, f.dest, f.route, len(f.rows), self.spec.k_delta, KIND_Z, f.rows)
            for f in self.plan.flows
        ]

    def core(self, i: int) -> KernelAgent:
        return KernelAgent(self.spec, self.plan, i)
