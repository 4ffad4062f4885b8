"""Counter-based randomness: a draw is a pure function of its key, not of a stream position.

Every process (the in-process simulation, each agent, each relay) can then compute the same
delay or loss for the same message, whatever order it meets the messages in; that is what
makes a virtual-time swarm bit-identical to ``fdo simulate``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "hash_key",
    "uniform01",
    "uniform01_many",
]

_MASK = (1 << 64) - 1
_START = 0x6A09E667F3BCC909


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def hash_key(*key: int) -> int:
    """Mix non-negative integers into one 64-bit value.

    ``h <- splitmix64(h xor k)`` for each ``k`` in turn (each taken mod ``2^64``), from a
    fixed start value.

    Parameters
    ----------
    *key : the integers, in order (order matters).

    Returns
    -------
    An integer in ``[0, 2^64)``.
    """
    h = _START
    for k in key:
        h = _splitmix64(h ^ (k & _MASK))
    return h


def uniform01(*key: int) -> float:
    """A uniform draw in ``[0, 1)`` determined by ``key`` (53 random bits).

    .. math:: u = \\lfloor h / 2^{11} \\rfloor \\, 2^{-53}, \\qquad h = \\mathrm{hash\\_key}(key)

    Parameters
    ----------
    *key : the integers naming the draw.

    Returns
    -------
    ``u`` in ``[0, 1)``.
    """

    return (hash_key(*key) >> 11) * (1.0 / (1 << 53))


def _splitmix64_many(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    # uint64 arrays wrap mod 2^64 on + and *, which is what the masks do in _splitmix64.
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def uniform01_many(
    prefix: tuple[int, ...], varying: NDArray[np.int64], suffix: tuple[int, ...] = ()
) -> NDArray[np.float64]:
    """:func:`uniform01` of the keys ``(*prefix, v, *suffix)``, one per ``v`` in ``varying``.

    Bit for bit ``[uniform01(*prefix, v, *suffix) for v in varying]``, at a small fraction of
    the cost: a relay works out the delays of every sample of an edge, and a draw hashed in
    Python integers costs about 10 us here.

    Parameters
    ----------
    prefix : the key's integers before the varying one.
    varying : the varying integers, non-negative (a 1-d integer array).
    suffix : the key's integers after it.

    Returns
    -------
    ``u``, shaped like ``varying``, in ``[0, 1)``.
    """
    h = hash_key(*prefix)
    x = _splitmix64_many(np.uint64(h) ^ np.asarray(varying).astype(np.uint64))
    for k in suffix:
        x = _splitmix64_many(x ^ np.uint64(k & _MASK))
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
