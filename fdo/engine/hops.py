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

from itertools import pairwise
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from fdo.agent.core import TAG_HOPS, phase_of
from fdo.netem import Constant, Netem, due_sample
from fdo.netem.model import TICK_TOL

__all__ = ["BLOCK", "WINDOW", "HopTable"]

V = TypeVar("V")

#: Samples of hops remembered behind the newest one asked for (older ones are recomputed
#: if ever asked for again: the table bounds memory, never results). The table holds
#: between WINDOW and 2 WINDOW samples, a few hundred bytes each per process (N = 8 at
#: 100 Hz: 8192 filled for 164 s, +10 MB, the soak's whole RSS growth): 2048 is still
#: well beyond any bundle's delay plus the virtual plant's lead (1000 samples).
WINDOW = 2048
#: Hops of one edge drawn at once (a vectorised draw costs about 0.4 us a hop at this size,
#: one in Python integers about 10 us).
BLOCK = 256
_WINDOW_BLOCKS = WINDOW // BLOCK


class HopTable:
    """Delay (s) and loss of every hop ``u -> v`` of a bundle sent at sample ``t``.

    Parameters
    ----------
    netem
        The network model.
    dt
        The sample period (s); a hop of sample ``t`` leaves at plant time ``t dt``.
    owner
        The agent whose table this is (0: shared by a process's agents); it only moves the
        samples at which blocks are drawn, never a value.
    """

    def __init__(self, netem: Netem, dt: float, owner: int = 0) -> None:
        self.netem = netem
        self.dt = dt
        self.owner = owner
        self._fixed: dict[tuple[int, int], float | None] = {}
        self._fixed_lag: dict[tuple[int, int], int] = {}
        self._constant: dict[tuple[int, int], tuple[float, bool, int | None]] = {}
        self._by_block: _Blocks[list[tuple[float, bool, int | None]]] = _Blocks()
        self._lag_by_block: _Blocks[NDArray[np.int64]] = _Blocks()
        # Block b of edge (u, v) holds the samples from b BLOCK - shift on: every edge of every
        # agent draws at a sample of its own (at one for all, each agent of a swarm drew its
        # edges' next blocks in the same millisecond).
        self._shift: dict[tuple[int, int], int] = {}

    def shift(self, u: int, v: int) -> int:
        """Where edge ``u -> v``'s blocks start (a sample ``b BLOCK - shift``)."""
        got = self._shift.get((u, v))
        if got is None:
            got = self._shift[(u, v)] = phase_of(TAG_HOPS, self.owner, u, v, period=BLOCK)
        return got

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
        got = self._constant.get((u, v))
        if got is not None:
            return got
        d = self.fixed(u, v)
        if d is not None:
            got = self._constant[(u, v)] = (d, False, self.lag(u, v, t))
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
        hop into a lower id (:meth:`timings`, for one sample).
        """
        A, F = self.timings(path, np.array([s]))
        return None if A[0] < 0 else (int(A[0]), int(F[0]))

    def timings(
        self, path: tuple[int, ...], samples: NDArray[np.int64], keep: bool = True
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """:meth:`timing` of the blocks of ``samples`` along ``path``, as two arrays
        ``(arrival, forward)``, both -1 where a hop loses the block. ``keep=False``: remember
        no new hop block (a look back over a whole run keeps it from filling the table)."""
        t = samples
        ok = np.ones(t.shape, dtype=bool)
        A = F = t
        for u, v in pairwise(path):
            # A lost block's hops are not looked up (its own sample stands in: in range).
            n = self._lags(u, v, np.where(ok, t, samples), keep)
            ok &= n >= 0
            A = t + n
            F = A + (n == 0) if u > v else A
            t = F
        return np.where(ok, A, -1), np.where(ok, F, -1)

    def _lags(self, u: int, v: int, t: NDArray[np.int64], keep: bool) -> NDArray[np.int64]:
        """:meth:`lag` at each of ``t`` (-1 where lost)."""
        if self.fixed(u, v) is not None:
            return np.full(t.shape, self.lag(u, v, 0), dtype=np.int64)
        if t.size == 0:
            return t
        sh = self.shift(u, v)
        lo, hi = (int(t.min()) + sh) // BLOCK, (int(t.max()) + sh) // BLOCK
        parts = [self._lag_block(u, v, c, keep) for c in range(lo, hi + 1)]
        lags = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return lags[t + (sh - lo * BLOCK)]

    def _lag_block(self, u: int, v: int, b: int, keep: bool) -> NDArray[np.int64]:
        by_edge = self._lag_by_block.get(b)
        lags = None if by_edge is None else by_edge.get((u, v))
        if lags is None:
            lags = self._draw(u, v, b)[2]
            if keep:
                self._lag_by_block.at(b)[(u, v)] = lags
        return lags

    def _random(self, u: int, v: int, t: int) -> tuple[float, bool, int | None]:
        i = t + self.shift(u, v)
        b = i // BLOCK
        tick = self._by_block.at(b)
        got = tick.get((u, v))
        if got is None:
            got = tick[(u, v)] = self._block(u, v, b)
        return got[i - b * BLOCK]

    def _block(self, u: int, v: int, b: int) -> list[tuple[float, bool, int | None]]:
        """Every hop of edge ``u -> v`` in block ``b``, as :meth:`transit` gives it."""
        delay, lost, lag = self._draw(u, v, b)
        return [
            (d, gone, None if gone else n)
            for d, gone, n in zip(delay.tolist(), lost.tolist(), lag.tolist(), strict=True)
        ]

    def _draw(
        self, u: int, v: int, b: int
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.int64]]:
        """``(delay, lost, lag)`` of the BLOCK hops of block ``b`` in one vectorised draw
        (lag -1 where lost; before sample 0, the first block holds sample 0's)."""
        first = b * BLOCK - self.shift(u, v)
        ts = np.arange(first, first + BLOCK).clip(0)
        delay, lost = self.netem.edge_hops(u, v, ts, self.dt)
        # due_sample(t, d, dt) - t, elementwise: the same double operations.
        lag = np.maximum(0, np.ceil(delay / self.dt - TICK_TOL)).astype(np.int64)
        return delay, lost, np.where(lost, -1, lag)


class _Blocks(Generic[V]):
    """Per-block tables of one kind, keeping the blocks near the newest one opened: between
    WINDOW and 2 WINDOW samples of them (older ones are recomputed if ever asked for again:
    memory is bounded, results are not changed)."""

    def __init__(self) -> None:
        self._by: dict[int, dict[tuple[int, int], V]] = {}
        self._low = 0  # no block at or below this is kept

    def __len__(self) -> int:
        return len(self._by)

    def get(self, b: int) -> dict[tuple[int, int], V] | None:
        """Block ``b``'s table if it is kept, without opening it."""
        return self._by.get(b)

    def at(self, b: int) -> dict[tuple[int, int], V]:
        """Block ``b``'s table, opened if need be (dropping the blocks far behind it)."""
        got = self._by.get(b)
        if got is None:
            if b - self._low > 2 * _WINDOW_BLOCKS:
                self._by = {c: e for c, e in self._by.items() if c > b - _WINDOW_BLOCKS}
                self._low = b - _WINDOW_BLOCKS
            got = self._by[b] = {}
        return got
