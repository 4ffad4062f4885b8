"""Reduced-rate and event-triggered sending of an agent's own rows (beyond the paper).

A receiver of member ``j``'s rows ``z*_j(s) = T*_j x(s)`` uses the newest ones it holds, at
their own time stamp ``s`` (the fresh reconstruction of :mod:`fdo.agent.fixed_time`):

.. math:: T^*_j e^{-A (t - s)} x(t) = z^*_j(s),

exact without noise for any age ``t - s``. So ``j`` need not send every sample:

- **periodic** (``send_every = m``): rows of the samples ``start, start + m, start + 2m, ...``
  only (``start`` = the flow's first sample, ``k_delta``). Every receiver knows in advance
  which samples exist; the newest is at most ``tau_bar + (m - 1) dt`` old, so the fixed time
  is at most ``t_delta + tau_bar + (m - 1) dt`` (with the grid anchored at ``t_delta`` the
  first rows are those of ``t_delta`` itself, and the fresh reconstruction is exact from
  ``t_delta`` plus the actual delay).
- **event-triggered** (``trigger = "event"``): the sender runs the receivers' prediction of
  its rows and sends when it drifts. Its canonical coordinates obey ``z_j' = A_j z_j`` without
  noise (``T_j_alpha A = A_j T_j_alpha``, ``A_j`` the block diagonal of the channels'
  companion matrices), so what a receiver's equation implies for the rows at ``t`` is
  ``S e^{A_j (t - s)} z_j(s)``, ``S`` selecting the rows sent. The sender sends sample ``t``
  when

  .. math:: \\| z^*_j(t) - S e^{A_j (t - s)} z_j(s) \\|_\\infty > \\theta
     \\quad (\\text{relative: } > \\theta \\, \\| z^*_j(t) \\|_\\infty),

  or when ``H`` samples have passed since the last send (the heartbeat), and always at its
  first sample. Without noise the drift is the kernel's rounding (below 1e-8 on the paper's
  example), so any threshold above it sends the heartbeats only: exact, at ``1/H`` the rate.

Which samples exist is the runtime's business (:mod:`fdo.engine.runtime`): periodic ones are
known to every receiver; event-triggered ones are not, so links carrying them carry per-link
watermarks (docs/network.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag, expm

from fdo.types import Array

__all__ = ["MAX_HEARTBEAT", "TRIGGERS", "RatePolicy", "Trigger"]

TRIGGERS = ("periodic", "event")
#: Largest heartbeat (samples). A receiver of event-triggered rows may wait for the sender's
#: next watermark, at most ``H`` samples ahead; the virtual-clock plant runs 200 samples
#: ahead of the slowest agent (``fdo.net.nodes.plant.WINDOW``), so ``H`` stays well below.
MAX_HEARTBEAT = 100


@dataclass(frozen=True)
class RatePolicy:
    """How often one agent sends its own rows.

    Attributes
    ----------
    send_every : periodic: the period ``m`` in samples (1: every sample, the paper).
    trigger : ``"periodic"`` or ``"event"``.
    threshold : event: the drift ``theta`` that triggers a send (absolute, or relative to
        ``|z*_j(t)|_inf`` when ``relative``).
    relative : event: ``threshold`` is relative.
    heartbeat : event: the longest gap ``H`` (samples) between two sends of the agent; also
        the period of the watermarks on every link that carries event-triggered rows.
    """

    send_every: int = 1
    trigger: str = "periodic"
    threshold: float = 0.0
    relative: bool = False
    heartbeat: int = 50

    @property
    def event(self) -> bool:
        """The event-triggered mode."""
        return self.trigger == "event"

    @property
    def period(self) -> int:
        """Samples between the sends known in advance: ``m`` (periodic) or 1 (event: any
        sample may carry rows)."""
        return 1 if self.event else self.send_every

    @property
    def max_gap(self) -> int:
        """The largest gap between two sends: ``m`` (periodic) or ``H`` (event); the fixed
        time grows by ``(max_gap - 1) dt``."""
        return self.heartbeat if self.event else self.send_every

    @property
    def every_sample(self) -> bool:
        """The paper's behaviour: every sample is sent."""
        return not self.event and self.send_every == 1


class Trigger:
    """The sending rule of one agent: is sample ``k``'s own rows due?

    Parameters
    ----------
    policy : the agent's :class:`RatePolicy`.
    start : the first sample with rows (``k_delta``); always sent.
    A_z : the companion matrices of the agent's channels, in stacking order (event only).
    sent : indices of the stacked ``z_j`` that any consumer receives (event only).
    dt : the sample period.
    """

    def __init__(
        self,
        policy: RatePolicy,
        start: int,
        A_z: list[Array] | None = None,
        sent: Array | None = None,
        dt: float = 1.0,
    ) -> None:
        self.policy = policy
        self.start = start
        self.dt = dt
        self.Az = block_diag(*A_z) if A_z else np.zeros((0, 0))
        self.sent = np.asarray(sent if sent is not None else [], dtype=np.intp)
        self.last: tuple[int, Array] | None = None  # (sample, z_j) of the last send
        self._phi: dict[int, Array] = {}
        self.sends = 0

    def _Phi(self, lag: int) -> Array:
        """``S e^{A_j lag dt}``, cached per lag (lags never exceed ``H``)."""
        P = self._phi.get(lag)
        if P is None:
            P = self._phi[lag] = expm(self.Az * (lag * self.dt))[self.sent]
        return P

    def due(self, k: int, z: Array) -> bool:
        """Whether sample ``k`` (with own canonical coordinates ``z = z_hat_j(t_k)``) is sent.

        Periodic: ``(k - start) % m == 0``. Event: first sample, heartbeat, or drift above
        the threshold (module docstring). Call once per sample, in order.
        """
        p = self.policy
        if not p.event:
            go = (k - self.start) % p.send_every == 0
        elif self.last is None or k - self.last[0] >= p.heartbeat:
            go = True
        elif not self.sent.size:  # nobody receives this agent's rows
            go = False
        else:
            s, zs = self.last
            zt = z[self.sent]
            drift = float(np.max(np.abs(zt - self._Phi(k - s) @ zs)))
            bound = p.threshold * float(np.max(np.abs(zt))) if p.relative else p.threshold
            go = drift > bound
        if go:
            self.sends += 1
            if p.event:
                self.last = (k, z.copy())
        return go
