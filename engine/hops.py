"""What the netem model does to each bundle hop, computed once per hop.

A hop's delay and loss are a pure function of ``(u, v, t)``: the edge and the sample its
bundle leaves at (:meth:`fdo.netem.Netem.hop`, a hash of the scenario seed and those
numbers). A runtime asks for the same hop many times: when the bundle arrives, and when it
works out which blocks of every path through that edge are due when. With random delays
each question costs a few hashes in pure Python, so :class:`HopTable` remembers the answers.

Sharing one table between the runtimes of one process (the in-process engine) changes no
number: every runtime would compute the very same values on its own, as an agent process
does with a table of its own.
"""

from __future__ import annotations

from fdo.netem import Constant, Netem, due_sample

__all__ = ["PATH_WINDOW", "WINDOW", "HopTable"]

#: Samples of hops remembered behind the newest one asked for (older ones are recomputed
#: if ever asked for again: the table bounds memory, never results). The table holds
#: between WINDOW and 2 WINDOW samples, a few hundred bytes each per process (N = 8 at
#: 100 Hz: 8192 filled for 164 s, +10 MB, the soak's whole RSS growth): 2048 is still
#: well beyond any bundle's delay plus the virtual plant's lead (1000 samples).
WINDOW = 2048
#: Samples of path timings remembered: every runtime asks for a sample's paths within a few
#: samples of each other (one per origin and tree node, so a short window bounds memory).
PATH_WINDOW = 64


class HopTable:
    """Delay (s) and loss of every hop ``u -> v`` of a bundle sent at sample ``t``.

    Parameters
    ----------
    netem
        The network model.
    dt
        The sample period (s); a hop of sample ``t`` leaves at plant time ``t dt``.
    """

    def __init__(self, netem: Netem, dt: float) -> None:
        self.netem = netem
        self.dt = dt
        self._fixed: dict[tuple[int, int], float | None] = {}
        self._fixed_lag: dict[tuple[int, int], int] = {}
        self._const: dict[tuple[int, int], tuple[float, bool, int | None]] = {}
        self._by_tick: dict[int, dict[tuple[int, int], tuple[float, bool, int | None]]] = {}
        self._low = 0  # no tick below this is kept
        self._paths: dict[int, dict[tuple[int, ...], tuple[int, int] | None]] = {}

    def fixed(self, u: int, v: int) -> float | None:
        """The edge's delay if it is constant and lossless (the same for every bundle)."""
        e = (u, v)
        if e not in self._fixed:
            em = self.netem.model(u, v)
            p = em.profile
            self._fixed[e] = p.value if isinstance(p, Constant) and em.loss == 0.0 else None
        return self._fixed[e]

    def hop(self, u: int, v: int, t: int) -> tuple[float, bool]:
        """``(delay, lost)`` of the bundle sent on ``u -> v`` at sample ``t``."""
        d = self.fixed(u, v)
        if d is not None:
            return d, False
        delay, lost, _ = self._random(u, v, t)
        return delay, lost

    def transit(self, u: int, v: int, t: int) -> tuple[float, bool, int | None]:
        """``(delay, lost, lag)`` of the bundle sent on ``u -> v`` at sample ``t``: what a
        receiver needs of every bundle, in one look-up (:meth:`hop` and :meth:`lag`)."""
        got = self._const.get((u, v))
        if got is not None:
            return got
        d = self.fixed(u, v)
        if d is not None:
            got = self._const[(u, v)] = (d, False, self.lag(u, v, t))
            return got
        return self._random(u, v, t)

    def lag(self, u: int, v: int, t: int) -> int | None:
        """Samples from ``t`` to the arrival of that bundle (:func:`~fdo.netem.due_sample`),
        ``None`` if it is lost."""
        lag = self._fixed_lag.get((u, v))
        if lag is not None:
            return lag
        d = self.fixed(u, v)
        if d is not None:  # the same for every sample: due_sample(t, d) - t
            lag = self._fixed_lag[(u, v)] = due_sample(0, d, self.dt)
            return lag
        return self._random(u, v, t)[2]

    def timing(self, path: tuple[int, ...], s: int) -> tuple[int, int] | None:
        """``(arrival, forward)`` samples of the block of sample ``s`` along ``path``
        (:meth:`fdo.engine.runtime.AgentRuntime.timing`), ``None`` if a hop loses it.

        Each hop is the bundle its sender sends at the block's forward tick (``s`` at the
        origin): ``A = t + lag(u, v, t)``, forwarded at ``A``, or ``A + 1`` after a zero-delay
        hop into a lower id. A path's timing extends its parent path's, so every prefix is
        remembered: the runtimes of one process share the paths of one tree.
        """
        tick = self._paths.get(s)
        if tick is None:
            if len(self._paths) >= 2 * PATH_WINDOW:  # keep the samples near this one
                self._paths = {t: p for t, p in self._paths.items() if abs(t - s) < PATH_WINDOW}
            tick = self._paths[s] = {}
        elif path in tick:
            return tick[path]
        if len(path) == 2:
            t: int | None = s
        else:
            head = self.timing(path[:-1], s)
            t = None if head is None else head[1]
        got: tuple[int, int] | None = None
        if t is not None:
            u, v = path[-2], path[-1]
            n = self.lag(u, v, t)
            if n is not None:
                A = t + n
                got = (A, A + 1 if (n == 0 and u > v) else A)
        tick[path] = got
        return got

    def _random(self, u: int, v: int, t: int) -> tuple[float, bool, int | None]:
        tick = self._by_tick.get(t)
        if tick is None:
            if t - self._low > 2 * WINDOW:
                self._prune(t - WINDOW)
            tick = self._by_tick[t] = {}
        got = tick.get((u, v))
        if got is None:
            h = self.netem.hop(u, v, t * self.dt, (u, v, t))
            lag = None if h.lost else due_sample(t, h.delay, self.dt) - t
            got = tick[(u, v)] = (h.delay, h.lost, lag)
        return got

    def _prune(self, low: int) -> None:
        for t in [t for t in self._by_tick if t < low]:
            del self._by_tick[t]
        self._low = low
