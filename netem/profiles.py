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
    """A bounded per-hop delay."""

    @property
    def bound(self) -> float: ...

    def delay(self, t: float, key: tuple[int, ...]) -> float: ...


def _nonneg(name: str, value: float) -> None:
    if not (value >= 0.0 and math.isfinite(value)):
        raise ValueError(f"{name}: expected a finite number >= 0, found {value!r}")


@dataclass(frozen=True)
class Constant:
    """``delay = value``."""

    value: float

    def __post_init__(self) -> None:
        _nonneg("value", self.value)

    @property
    def bound(self) -> float:
        return self.value

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        return self.value


@dataclass(frozen=True)
class Uniform:
    """Independent draws, uniform in ``[low, high]``, one per message."""

    low: float
    high: float

    def __post_init__(self) -> None:
        _nonneg("low", self.low)
        _nonneg("high", self.high)
        if self.high < self.low:
            raise ValueError(f"high: expected >= low ({self.low}), found {self.high}")

    @property
    def bound(self) -> float:
        return self.high

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        return self.low + (self.high - self.low) * uniform01(*key)


@dataclass(frozen=True)
class Sine:
    """``delay(t) = mean + amplitude sin(2 pi t / period)``."""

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
        return self.mean + self.amplitude

    def delay(self, t: float, key: tuple[int, ...]) -> float:
        return self.mean + self.amplitude * math.sin(2.0 * math.pi * t / self.period)


@dataclass
class RandomWalk:
    """A random walk on a grid of ``interval`` seconds, reflected into ``[low, high]``.

    Each increment is uniform in ``[-step, step]``; the walk of an edge depends only on the
    edge (``key[0:2]``) and is grown on demand, so any process reproduces it.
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
        return self.high

    def delay(self, t: float, key: tuple[int, ...]) -> float:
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
        return max(self.delays)

    def delay(self, t: float, key: tuple[int, ...]) -> float:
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
    """Build a profile from validated scenario fields (``base`` resolves trace files)."""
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
