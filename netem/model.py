"""The netem model: what every edge does to a message (delay, loss), clock-agnostic.

A message is named by ``(origin, dest, sample)``. Crossing the edge ``(src, dst)`` at plant
time ``t`` it gets the edge's delay ``profile.delay(t, key)`` and is lost with the edge's
probability; both are pure functions of the edge, the message and ``t``. Along a route the
hops are applied in turn, each hop sent at the origin's sample time plus the delay
accumulated so far, so the accumulated delay of a route is a pure function too: the
in-process simulation, each relay in a virtual-time swarm and each receiver compute the same
numbers, and a receiver knows which messages will never arrive.

In virtual time a message that left at sample ``s`` with accumulated delay ``d`` is due at
sample ``s + ceil(d / dt)`` (a delay of exactly ``k dt`` is due at ``s + k``, not later).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from fdo.netem.profiles import Constant, DelayProfile, Uniform
from fdo.netem.rng import uniform01, uniform01_many

__all__ = [
    "EdgeModel",
    "Hop",
    "Netem",
    "Transit",
    "check_routes",
    "due_sample",
    "route_ticks",
]

_LOSS_SALT = 0x1055
_DELAY_SALT = 0xDE1A
#: Tolerance on delay / dt so that float noise (0.27 / 0.001 = 270.00000000000006) is not a sample.
TICK_TOL = 1e-9


@dataclass(frozen=True)
class EdgeModel:
    """What one edge does: a delay profile and a loss probability, independent or in bursts.

    Parameters
    ----------
    profile : the edge's delay ``tau(t, key)``, bounded by ``profile.bound``.
    loss : probability that a message is lost on this edge, in ``[0, 1)``.
    burst : losses come in runs of this many consecutive samples: the samples
        ``b * burst, ..., (b + 1) * burst - 1`` of a flow are lost together, window ``b`` with
        probability ``loss`` (so the long-run rate is still ``loss``). 1: independent losses.

    Raises
    ------
    ValueError
        ``"loss: expected a probability in [0, 1), ..."``, ``"burst: expected ..."``.
    """

    profile: DelayProfile
    loss: float = 0.0
    burst: int = 1

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss: expected a probability in [0, 1), found {self.loss!r}")
        if self.burst < 1:
            raise ValueError(f"burst: expected a whole number >= 1, found {self.burst!r}")


@dataclass(frozen=True)
class Hop:
    """One message crossing one edge ``src -> dst``.

    Attributes
    ----------
    src, dst : the edge.
    sent : plant time the hop starts (the origin's sample time plus the delay so far).
    delay : the edge's delay for this message at ``sent``.
    lost : the message is lost on this edge.
    """

    src: int
    dst: int
    sent: float  # plant time the hop starts
    delay: float
    lost: bool


@dataclass(frozen=True)
class Transit:
    """What happens to one message along its route.

    Attributes
    ----------
    hops : the hops taken, up to and including the one that lost it.
    delay : accumulated delay ``sum_h delay_h`` of the hops crossed (a lost hop adds nothing).
    """

    hops: tuple[Hop, ...]
    delay: float

    @property
    def lost(self) -> bool:
        """The message never arrives (some hop lost it)."""
        return any(h.lost for h in self.hops)

    @property
    def lost_on(self) -> tuple[int, int] | None:
        """The edge ``(src, dst)`` that lost the message, ``None`` if it arrives."""
        for h in self.hops:
            if h.lost:
                return (h.src, h.dst)
        return None


@dataclass
class Netem:
    """Per-edge delay and loss; ``default`` applies to edges without an override.

    Every draw is a hash of ``(seed, src, dst, origin, dest, sample)``, so any process
    computes the same delay and loss for the same message.

    Parameters
    ----------
    default : the model of every edge not in ``edges`` (no delay, no loss).
    edges : per-edge overrides ``{(src, dst): EdgeModel}``.
    seed : the scenario seed.
    """

    default: EdgeModel = field(default_factory=lambda: EdgeModel(Constant(0.0)))
    edges: dict[tuple[int, int], EdgeModel] = field(default_factory=dict)
    seed: int = 0

    def model(self, src: int, dst: int) -> EdgeModel:
        """The :class:`EdgeModel` of edge ``src -> dst`` (its override, else ``default``)."""
        return self.edges.get((src, dst), self.default)

    def hop(self, src: int, dst: int, sent: float, msg: tuple[int, int, int]) -> Hop:
        """Delay and loss of message ``msg = (origin, dest, sample)`` on edge ``src -> dst``.

        Lost iff ``u < loss`` with ``u`` uniform in ``[0, 1)`` hashed from the edge and the
        message, its sample index taken in windows of ``burst`` (a burst shares one draw); the
        delay is ``profile.delay(sent, key)``.

        Parameters
        ----------
        src, dst : the edge.
        sent : plant time the hop starts.
        msg : ``(origin, dest, sample)``, the message's name.

        Returns
        -------
        The :class:`Hop`.
        """
        m = self.model(src, dst)
        key = (self.seed, src, dst, *msg)
        lossy = key if m.burst == 1 else (*key[:-1], key[-1] // m.burst)
        lost = m.loss > 0.0 and uniform01(*lossy, _LOSS_SALT) < m.loss
        return Hop(src, dst, sent, m.profile.delay(sent, (src, dst, *key, _DELAY_SALT)), lost)

    def edge_hops(
        self, src: int, dst: int, samples: NDArray[np.int64], dt: float
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """:meth:`hop` of the bundles a node sends on ``src -> dst`` at ``samples``, at once.

        Bit for bit ``hop(src, dst, t dt, (src, dst, t))`` for each ``t`` (a bundle is named
        by its edge and sample): vectorised for constant and uniform delays, one call per
        sample for the other profiles.

        Parameters
        ----------
        src, dst : the edge.
        samples : the send samples, non-negative.
        dt : sampling period (a hop of sample ``t`` leaves at ``t dt``).

        Returns
        -------
        ``(delay, lost)``, each shaped like ``samples``.
        """
        m = self.model(src, dst)
        p = m.profile
        if isinstance(p, Constant):
            delay = np.full(samples.shape, p.value)
        elif isinstance(p, Uniform):
            key = (src, dst, self.seed, src, dst, src, dst)
            delay = p.low + (p.high - p.low) * uniform01_many(key, samples, (_DELAY_SALT,))
        else:
            hops = [self.hop(src, dst, t * dt, (src, dst, t)) for t in samples.tolist()]
            return np.array([h.delay for h in hops]), np.array([h.lost for h in hops])
        if m.loss == 0.0:
            return delay, np.zeros(samples.shape, dtype=bool)
        win = samples if m.burst == 1 else samples // m.burst
        u = uniform01_many((self.seed, src, dst, src, dst), win, (_LOSS_SALT,))
        return delay, u < m.loss

    def transit(
        self, route: Sequence[int], sample: int, dt: float, dest: int | None = None
    ) -> Transit:
        """Apply every hop of ``route`` to the message sent by ``route[0]`` at ``sample``.

        Hop ``h`` leaves at ``sample * dt + acc`` with ``acc`` the delay of the hops before it:
        exactly what a relay computes from the accumulated delay a message carries. Hops stop
        at the first loss.

        Parameters
        ----------
        route : the agents from origin to last receiver (ids, inclusive).
        sample : the origin's sample index.
        dt : sampling period.
        dest : the message's destination if not ``route[-1]`` (a relay's partial route).

        Returns
        -------
        The :class:`Transit`.
        """
        msg = (route[0], route[-1] if dest is None else dest, sample)
        acc = 0.0
        hops = []
        for src, dst in pairwise(route):
            h = self.hop(src, dst, sample * dt + acc, msg)
            hops.append(h)
            if h.lost:
                break
            acc = acc + h.delay
        return Transit(tuple(hops), acc)

    def route_bound(self, route: Sequence[int]) -> float:
        """Worst accumulated delay of a route: the sum of its hops' bounds.

        .. math:: \\bar d(\\mathrm{route}) = \\sum_{(s, d) \\in \\mathrm{route}} \\bar\\tau_{sd}

        Parameters
        ----------
        route : ids, inclusive.

        Returns
        -------
        The bound in seconds (0 for a one-agent route).
        """
        return sum(self.model(s, d).profile.bound for s, d in pairwise(route))


def due_sample(sample: int, delay: float, dt: float) -> int:
    """First sample index at which a message sent at ``sample`` with ``delay`` has arrived.

    .. math:: k_{due} = s + \\max(0, \\lceil d / \\Delta t \\rceil)

    with ``d / dt`` within ``1e-9`` of an integer counted as that integer.

    Parameters
    ----------
    sample : the send sample ``s``.
    delay : the accumulated delay ``d`` in seconds.
    dt : sampling period.

    Returns
    -------
    ``k_due``.
    """
    return sample + max(0, math.ceil(delay / dt - TICK_TOL))


def route_ticks(netem: Netem, route: Sequence[int], dt: float) -> int:
    """Worst samples from a block's sample to its arrival at ``route[-1]``, relayed per sample.

    Each hop takes its delay bound rounded up to whole samples (a relay forwards with its
    bundle of the sample a block arrives at); a relay that got the block over a zero-delay hop
    from a higher id forwards it one sample later (engine/runtime.py), so such a hop costs at
    least one sample.
    """
    hops = list(pairwise(route))
    ticks = 0
    for m, (u, v) in enumerate(hops):
        b = netem.model(u, v).profile.bound
        t = max(0, math.ceil(b / dt - TICK_TOL))
        if m < len(hops) - 1 and u > v:
            t = max(t, 1)
        ticks += t
    return ticks


def check_routes(
    netem: Netem, routes: Iterable[Sequence[int]], tau_bar: float, dt: float | None = None
) -> list[str]:
    """One line per route whose worst accumulated delay exceeds ``tau_bar``.

    With ``dt``, the delay is counted as the swarm relays: per hop in whole samples
    (:func:`route_ticks`).
    """
    bad = []
    for r in routes:
        b = netem.route_bound(r) if dt is None else route_ticks(netem, r, dt) * dt
        if b > tau_bar * (1 + 1e-12) + 1e-15:
            path = " -> ".join(str(v) for v in r)
            how = "" if dt is None else " (hops counted in whole samples)"
            bad.append(
                f"route {path}: worst accumulated delay {b:.6g} s > tau_bar = {tau_bar:.6g} s{how}"
            )
    return bad
