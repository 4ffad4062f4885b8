"""Counter-based randomness: a draw is a pure function of its key, not of a stream position.

Every process (the in-process simulation, each agent, each relay) can then compute the same
delay or loss for the same message, whatever order it meets the messages in; that is what
makes a virtual-time swarm bit-identical to ``fdo simulate``.
"""

from __future__ import annotations

__all__ = [
    "hash_key",
    "uniform01",
]

_MASK = (1 << 64) - 1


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
    h = 0x6A09E667F3BCC909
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
