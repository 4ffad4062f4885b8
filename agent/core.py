"""What every estimator core looks like to the engines that drive it.

A core is pure: no clock, no network, no files. Both engines (``fdo simulate`` in one process
and ``fdo swarm up`` with one process per agent) make the same calls in the same order, so
the estimates agree to the last bit:

- ``observe(k, y)`` consumes agent ``i``'s sample ``y_i(t_k)`` and returns the messages to send.
  For the kernel method they depend on the agent's own outputs only, so they are produced
  the moment the sample arrives and never wait on the network. A core that sends what its
  previous step computed (the baselines send ``x_hat_i(t_k)``) sets ``lockstep = True``: its
  ``observe(k)`` must follow ``estimate(k - 1)``, and the drivers do so;
- ``estimate(k, inbox)`` takes the messages that are due at sample ``k`` (sorted by origin,
  then sample) and returns ``x_hat_i(t_k)``, NaN where the data do not allow an estimate yet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fdo.topology.observability import Array

__all__ = [
    "KIND_X",
    "KIND_Z",
    "CoreStats",
    "EstimatorCore",
    "Message",
    "Method",
    "MethodFlow",
    "SystemSpec",
    "nan_vector",
    "samples",
]

#: Message kinds: reduced-dimension canonical rows (kernel), or a full estimate (baselines).
KIND_Z = "z"
KIND_X = "x"


@dataclass(frozen=True, slots=True)
class Message:
    """One message on the wire: who sent which rows of what, for which sample."""

    kind: str
    origin: int
    dest: int
    sample: int
    rows: tuple[int, ...]
    values: Array

    def sort_key(self) -> tuple[int, int]:
        return (self.origin, self.sample)

    @property
    def key(self) -> tuple[int, int, int]:
        """``(origin, dest, sample)``: what names the message to the netem model."""
        return (self.origin, self.dest, self.sample)


@dataclass(frozen=True)
class MethodFlow:
    """A stream of messages a method sends at run time: ``floats`` per sample from ``start`` on.

    What the engines relay and count, for any method. The kernel method derives its flows from
    the plan's :class:`fdo.topology.plan.Flow` (the offline design: which canonical rows travel
    from which complementary-set member along which route) and adds what only the method
    knows: the message kind, the floats per sample and the first sample sent. The baselines
    have no plan flows; they send ``n`` floats on every graph edge.
    """

    origin: int
    dest: int
    route: tuple[int, ...]
    floats: int
    start: int
    kind: str
    rows: tuple[int, ...] = ()

    def links(self) -> list[tuple[int, int]]:
        return list(zip(self.route[:-1], self.route[1:], strict=True))


@dataclass(frozen=True)
class SystemSpec:
    """Everything the cores need of a scenario (the shell builds it; the cores never read files)."""

    A: Array
    C: tuple[Array, ...]
    adjacency: np.ndarray[Any, np.dtype[np.int64]]
    dt: float
    t_delta: float
    tau_bar: float
    omega: tuple[tuple[float, ...], ...]
    omega_bar: tuple[float, ...]
    interpolation: str = "cubic"
    #: "fresh" (own rows at t, received rows at their time stamps) or "fixed-lag" (the paper).
    reconstruction: str = "fresh"
    baselines: dict[str, dict[str, Any]] = field(default_factory=dict)
    seed: int = 0

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def N(self) -> int:
        return len(self.C)

    @property
    def k_delta(self) -> int:
        return samples(self.t_delta, self.dt)

    @property
    def D(self) -> int:
        """``tau_bar`` in samples."""
        return samples(self.tau_bar, self.dt)


def samples(seconds: float, dt: float) -> int:
    """A duration in whole samples (scenarios make every duration a multiple of dt)."""
    return round(seconds / dt)


@dataclass
class CoreStats:
    messages: int = 0
    floats: int = 0
    bad_messages: int = 0
    stale_estimates: int = 0  # estimates that predicted forward from an older complete set

    def as_dict(self) -> dict[str, int]:
        return {
            "messages_received": self.messages,
            "floats_received": self.floats,
            "bad_messages": self.bad_messages,
            "stale_estimates": self.stale_estimates,
        }


class EstimatorCore(Protocol):
    id: int
    stats: CoreStats

    def observe(self, k: int, y: Array) -> list[Message]: ...

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array: ...


class Method(Protocol):
    """A distributed estimation method: its traffic and one core per agent."""

    name: str

    def flows(self) -> list[MethodFlow]: ...

    def core(self, i: int) -> EstimatorCore: ...


def nan_vector(n: int) -> Array:
    return np.full(n, np.nan)
