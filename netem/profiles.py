"""Delay profiles: a per-hop delay as a function of the send time, each with a hard bound.

All profiles are pure: ``delay(t, key)`` depends only on the send time ``t`` (seconds of plant
time) and, for the random ones, on an integer ``key`` naming the edge and the message. Each
profile states the largest value it can ever return, ``bound``; routes are validated
against ``tau_bar`` with those bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from fdo.netem.rng import uniform01

__all__ = [
    "OPTIONAL_FIELDS",
    "PROFILE_FIELDS",
    "TEXT_FIELDS",
    "Constant",
    "DelayProfile",
    "RandomWalk",
    "Sine",
    "Trace",
    "Uniform",
    "make_profile",
]


class DelayProfile(Protocol):
    """A bounded per-hop delay: ``0 <= delay(t, key) <= bound`` for every ``t`` and ``key``."""

    @property
    def bound(self) -> float:
        """The largest delay the profile can ever return, in seconds."""
        ...

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """The delay of a hop sent at plant time ``t``.

        Parameters
        ----------
        t : send time in seconds of plant time.
        key : integers naming the edge and the message (``key[0:2]`` the edge for
            :class:`RandomWalk`); only the random profiles use it.

        Returns
        -------
        The delay in seconds, in ``[0, bound]``.
        """
        ...


def _nonneg(name: str, value: float) -> None:
    if not (value >= 0.0 and math.isfinite(value)):
        raise ValueError(f"{name}: expected a finite number >= 0, found {value!r}")


@dataclass(frozen=True)
class Constant:
    """``delay = value``.

    Parameters
    ----------
    value : the delay in seconds, finite and ``>= 0``; also the bound.
    """

    value: float

    def __post_init__(self) -> None:
        _nonneg("value", self.value)

    @property
    def bound(self) -> float:
        """``value``."""
        return self.value

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """``value`` for every ``t`` and ``key``."""
        return self.value


@dataclass(frozen=True)
class Uniform:
    """Independent draws, uniform in ``[low, high]``, one per message.

    ``delay = low + (high - low) u`` with ``u`` in ``[0, 1)`` hashed from ``key``.

    Parameters
    ----------
    low, high : the range in seconds, ``0 <= low <= high``; ``high`` is the bound.
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        _nonneg("low", self.low)
        _nonneg("high", self.high)
        if self.high < self.low:
            raise ValueError(f"high: expected >= low ({self.low}), found {self.high}")

    @property
    def bound(self) -> float:
        """``high``."""
        return self.high

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """``low + (high - low) u(key)``, independent of ``t``."""
        return self.low + (self.high - self.low) * uniform01(*key)


@dataclass(frozen=True)
class Sine:
    """``delay(t) = mean + amplitude sin(2 pi t / period)``.

    Parameters
    ----------
    mean : mean delay in seconds, ``>= amplitude`` so the delay stays ``>= 0``.
    amplitude : ``>= 0``; the bound is ``mean + amplitude``.
    period : in seconds, ``> 0``.
    """

    mean: float
    amplitude: float
    period: float

    def __post_init__(self) -> None:
        _nonneg("amplitude", self.amplitude)
        if not self.period > 0:
            raise ValueError(f"period: expected a number > 0, found {self.period!r}")
        if self.mean - self.amplitude < 0:
            raise ValueError(
                f"mean: expected mean >= amplitude ({self.amplitude}) so the delay stays >= 0, "
                f"found {self.mean}"
            )

    @property
    def bound(self) -> float:
        """``mean + amplitude``."""
        return self.mean + self.amplitude

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """``mean + amplitude sin(2 pi t / period)``, the same for every message."""
        return self.mean + self.amplitude * math.sin(2.0 * math.pi * t / self.period)


@dataclass
class RandomWalk:
    """A random walk on a grid of ``interval`` seconds, reflected into ``[low, high]``.

    Each increment is uniform in ``[-step, step]``; the walk of an edge depends only on the
    edge (``key[0:2]``) and is grown on demand, so any process reproduces it. It starts at
    ``(low + high) / 2`` and the delay at ``t`` is the walk's value at grid point
    ``floor(t / interval)``.

    Parameters
    ----------
    low, high : the walls in seconds, ``0 <= low <= high``; ``high`` is the bound.
    step : largest increment per grid point, ``>= 0``.
    interval : grid spacing in seconds, ``> 0``.
    """

    low: float
    high: float
    step: float
    interval: float = 0.01
    _walks: dict[tuple[int, ...], list[float]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        _nonneg("low", self.low)
        _nonneg("step", self.step)
        if self.high < self.low:
            raise ValueError(f"high: expected >= low ({self.low}), found {self.high}")
        if not self.interval > 0:
            raise ValueError(f"interval: expected a number > 0, found {self.interval!r}")

    @property
    def bound(self) -> float:
        """``high``."""
        return self.high

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """The walk of edge ``key[0:2]`` at grid point ``floor(t / interval)``."""
        edge = key[:2]
        walk = self._walks.setdefault(edge, [0.5 * (self.low + self.high)])
        m = max(0, int(t / self.interval))
        span = self.high - self.low
        while len(walk) <= m:
            u = uniform01(*edge, len(walk), 0x5741)
            v = walk[-1] + self.step * (2.0 * u - 1.0)
            if span == 0:
                v = self.low
            else:  # reflect at both walls (a step is far smaller than the span in practice)
                while v < self.low or v > self.high:
                    v = 2 * self.low - v if v < self.low else 2 * self.high - v
            walk.append(v)
        return walk[m]


@dataclass(frozen=True)
class Trace:
    """A recorded delay trace: ``(time, delay)`` rows, held constant between rows.

    Before the first row the first delay holds, after the last row the last one.

    Parameters
    ----------
    times : strictly increasing row times in seconds (at least one).
    delays : the delay from each row's time on, each ``>= 0``; the bound is their maximum.
    """

    times: tuple[float, ...]
    delays: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.times:
            raise ValueError("file: expected at least one (time, delay) row, found none")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("file: expected strictly increasing times")
        for d in self.delays:
            _nonneg("delay", d)

    @classmethod
    def from_file(cls, path: Path) -> Trace:
        """Read a trace file: one ``time, delay`` row a line (comma or blanks).

        ``#`` starts a comment; blank lines and a header line starting with ``time`` are
        skipped.

        Parameters
        ----------
        path : the trace file.

        Returns
        -------
        The :class:`Trace`.

        Raises
        ------
        ValueError
            ``"file: expected 'time, delay' on line ..."`` for a malformed line, or the
            checks of the constructor.
        """
        rows = []
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line or line.lower().startswith("time"):
                continue
            parts = line.replace(",", " ").split()
            try:
                t, d = float(parts[0]), float(parts[1])
            except (ValueError, IndexError):
                raise ValueError(
                    f"file: expected 'time, delay' on line {lineno} of {path}, found {line!r}"
                ) from None
            rows.append((t, d))
        return cls(tuple(r[0] for r in rows), tuple(r[1] for r in rows))

    @property
    def bound(self) -> float:
        """``max(delays)``."""
        return max(self.delays)

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        """The delay of the last row with ``time <= t`` (the first row's before it)."""
        idx = int(np.searchsorted(self.times, t, side="right")) - 1
        return self.delays[max(0, idx)]


#: Each profile's fields (after ``profile = "<kind>"``): the scenario schema is built from these.
PROFILE_FIELDS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "uniform": ("low", "high"),
    "sine": ("mean", "amplitude", "period"),
    "random_walk": ("low", "high", "step", "interval"),
    "trace": ("file",),
}
#: Fields a profile may leave out (``make_profile`` supplies the default).
OPTIONAL_FIELDS = {"interval"}
#: Fields holding text (a path); every other field is a number.
TEXT_FIELDS = {"file"}


def make_profile(kind: str, params: dict[str, object], base: Path) -> DelayProfile:
    """Build a profile from validated scenario fields (``base`` resolves trace files).

    Parameters
    ----------
    kind : one of :data:`PROFILE_FIELDS` (``"constant"``, ``"uniform"``, ``"sine"``,
        ``"random_walk"``, ``"trace"``).
    params : the profile's fields (a ``"profile"`` key is ignored); ``interval`` of a
        random walk defaults to 0.01 s.
    base : directory a relative trace ``file`` is resolved against (the scenario's).

    Returns
    -------
    The :class:`DelayProfile`.

    Raises
    ------
    ValueError
        For an unknown ``kind`` or a field out of range (the message names the field).
    """

    p = {k: v for k, v in params.items() if k != "profile"}
    if kind == "constant":
        return Constant(float(p["value"]))  # type: ignore[arg-type]
    if kind == "uniform":
        return Uniform(float(p["low"]), float(p["high"]))  # type: ignore[arg-type]
    if kind == "sine":
        return Sine(float(p["mean"]), float(p["amplitude"]), float(p["period"]))  # type: ignore[arg-type]
    if kind == "random_walk":
        return RandomWalk(
            float(p["low"]),  # type: ignore[arg-type]
            float(p["high"]),  # type: ignore[arg-type]
            float(p["step"]),  # type: ignore[arg-type]
            float(p.get("interval", 0.01)),  # type: ignore[arg-type]
        )
    if kind == "trace":
        path = Path(str(p["file"]))
        return Trace.from_file(path if path.is_absolute() else base / path)
    raise ValueError(f"profile: expected one of {sorted(PROFILE_FIELDS)}, found {kind!r}")
