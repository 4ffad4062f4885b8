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
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np

from fdo.agent.rate import RatePolicy
from fdo.types import Array

__all__ = [
    "KIND_X",
    "KIND_Z",
    "TAG_BATCHES",
    "TAG_HOPS",
    "TAG_SCHEDULE",
    "TAG_TABLES",
    "CoreStats",
    "EstimatorCore",
    "Message",
    "Method",
    "MethodFlow",
    "SystemSpec",
    "nan_vector",
    "phase_of",
    "samples",
]

#: Message kinds: reduced-dimension canonical rows (kernel), or a full estimate (baselines).
KIND_Z = "z"
KIND_X = "x"


@dataclass(slots=True)  # not frozen: a frozen __init__ costs 4x, and engines make millions
class Message:
    """One message on the wire: who sent which rows of what, for which sample.

    Nothing changes a message once made (treat it as immutable).

    Attributes
    ----------
    kind : :data:`KIND_Z` (canonical rows ``z*_j``) or :data:`KIND_X` (a full estimate).
    origin : the sending agent ``j``.
    dest : the consumer ``i``.
    sample : the sample ``k`` the values belong to.
    rows : which rows of ``T_j_alpha`` (kernel) or of the state (baselines) ``values`` holds.
    values : the numbers, shape ``(len(rows),)`` (``(n,)`` for a full estimate).
    """

    kind: str
    origin: int
    dest: int
    sample: int
    rows: tuple[int, ...]
    values: Array

    def sort_key(self) -> tuple[int, int]:
        """``(origin, sample)``: the order an inbox is handed to ``estimate``."""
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
    #: Samples between the origin's sends known in advance (``send_every``; 1 for the paper).
    period: int = 1
    #: Event-triggered origin: its heartbeat ``H`` (any sample may carry rows); 0: not.
    heartbeat: int = 0

    def links(self) -> list[tuple[int, int]]:
        """The route's directed edges ``(src, dst)``, from ``origin`` to ``dest``."""
        return list(zip(self.route[:-1], self.route[1:], strict=True))


@dataclass(frozen=True)
class SystemSpec:
    """Everything the cores need of a scenario: its ``system`` (the loader builds it; the cores
    never read files).

    Attributes
    ----------
    A : state matrix, shape ``(n, n)``.
    C : the agents' output matrices ``C_1 .. C_N``.
    adjacency : ``adj[i-1][j-1] = 1`` iff agent ``i`` sends to ``j``.
    dt : sampling period.
    t_delta : the kernels' fixed time ``t_delta`` (a multiple of ``dt``).
    tau_bar : the delay bound ``tau_bar`` (a multiple of ``dt``).
    omega : per agent, the kernels' ``omega_h``.
    omega_bar : per agent, ``omega_bar``.
    interpolation : ``"cubic"`` or ``"linear"`` between samples
        (:class:`~fdo.agent.kernel.KernelChannel`).
    reconstruction : ``"fresh"`` or ``"fixed-lag"`` (:mod:`fdo.agent.fixed_time`).
    baselines : the baselines' option sections.
    seed : the scenario seed.
    rate : per agent, how often it sends its own rows (:mod:`fdo.agent.rate`); empty:
        every sample.
    B : the known input's matrix in ``x' = A x + B u``, shape ``(n, q)``, the input held over
        each sample (:mod:`fdo.agent.inputs`); ``None``: an autonomous plant.
    """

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
    rate: tuple[RatePolicy, ...] = ()
    B: Array | None = None

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Through __init__: pickle would set the fields one by one, which a frozen class
        # refuses once compiled (fdo.compiled; a method sent to an engine worker is pickled).
        return SystemSpec, tuple(getattr(self, f.name) for f in fields(self) if f.init)

    def rate_of(self, i: int) -> RatePolicy:
        """Agent ``i``'s sending policy (every sample unless the scenario says otherwise)."""
        return self.rate[i - 1] if self.rate else RatePolicy()

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.A.shape[0])

    @property
    def N(self) -> int:
        """Number of agents."""
        return len(self.C)

    @property
    def k_delta(self) -> int:
        """``t_delta`` in samples."""
        return samples(self.t_delta, self.dt)

    @property
    def D(self) -> int:
        """``tau_bar`` in samples."""
        return samples(self.tau_bar, self.dt)


def samples(seconds: float, dt: float) -> int:
    """A duration in whole samples (scenarios make every duration a multiple of dt).

    Parameters
    ----------
    seconds : the duration.
    dt : sampling period.

    Returns
    -------
    ``round(seconds / dt)``.
    """
    return round(seconds / dt)


@dataclass
class CoreStats:
    """What a core counted: messages and floats accepted, bad messages dropped, stale estimates."""

    messages: int = 0
    floats: int = 0
    bad_messages: int = 0
    stale_estimates: int = 0  # estimates that predicted forward from an older complete set

    def as_dict(self) -> dict[str, int]:
        """The counts under their run-directory names (``messages_received``, ...)."""
        return {
            "messages_received": self.messages,
            "floats_received": self.floats,
            "bad_messages": self.bad_messages,
            "stale_estimates": self.stale_estimates,
        }


class EstimatorCore(Protocol):
    """One agent's estimator as the engines drive it (module docstring for the call order)."""

    id: int
    stats: CoreStats

    def observe(self, k: int, y: Array) -> list[Message]:
        """Consume ``y_i(t_k)``; the messages to send for it."""
        ...

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        """``x_hat_i(t_k)`` from the messages due at ``k`` (NaN where not yet possible)."""
        ...


class Method(Protocol):
    """A distributed estimation method: its traffic and one core per agent."""

    name: str

    def flows(self) -> list[MethodFlow]:
        """Every stream the method sends at run time."""
        ...

    def core(self, i: int) -> EstimatorCore:
        """A fresh core for agent ``i`` (1-based)."""
        ...


#: Tags of the periodic work :func:`phase_of` spreads: the kernel's tables, the runtime's
#: schedule of an origin's blocks, a hop table's draws of an edge, the estimate batches.
TAG_TABLES, TAG_SCHEDULE, TAG_HOPS, TAG_BATCHES = 1, 2, 3, 4


def phase_of(*key: int, period: int) -> int:
    """Where in a cycle of ``period`` samples the periodic work named ``key`` falls.

    .. math:: \\lfloor \\operatorname{frac}(h(key) \\cdot \\varphi^{-1}) \\, period \\rfloor

    with ``h`` a polynomial hash of the key's integers (Fibonacci hashing, in 32 bits).
    An agent's periodic work (the kernel's tables, the hop table's blocks and schedule, the
    estimate batches) runs at such a phase of its own: at one phase for all, every agent of
    a wall-clock swarm did it in the same millisecond, and on two cores the last of them
    missed its deadline. Keys begin with a tag of what the work is, so that two kinds of
    work of one agent do not fall together.

    Parameters
    ----------
    key : integers naming the work (a tag, an agent id, a channel, an origin, an edge).
    period : the cycle's length in samples.

    Returns
    -------
    An integer in ``[0, period)``.
    """
    h = 0
    for x in key:
        h = (h * 1_000_003 + x) & 0xFFFFFFFF
    return (h * 2_654_435_769 & 0xFFFFFFFF) * period >> 32


def nan_vector(n: int) -> Array:
    """``n`` NaNs, the estimate where the data do not allow one yet."""

    return np.full(n, np.nan)
