"""What the full-state baselines share: messages, initial estimates, step timing, the cores'
plumbing, and the method's options and report; each law lives in its own module
(:mod:`.luenberger`, :mod:`.finite_time`) and supplies only its gains and its step.

Messages and discretisation (choices of this implementation, the same for both laws):

- every agent sends ``x_hat_i(t_k)`` (``n`` floats, kind ``x``) on each of its out-edges at
  every sample from ``k = 0``;
- ``x_hat_i(0) = 0``, or uniform in ``[-r, r]`` from ``default_rng([seed, 0x1A, i])`` when
  ``x0_range = r > 0``. A neighbour's initial estimate stands for its history before its first
  message arrives (every agent can compute every initial estimate from the seed);
- one classical RK4 step of ``dt`` per sample, taken when the next output sample arrives
  (``observe(k + 1)``), so the output between samples is interpolated rather than held:
  linearly, or by the cubic through ``y_{k-2} .. y_{k+1}`` when the scenario's
  ``observer.interpolation`` is ``cubic`` (the default; RK4 only needs its value at the
  midpoint). Each neighbour's newest received estimate is extended over the step along the
  slope of its two newest samples (``hold = "linear"``, the default) or held constant
  (``hold = "zero"``). A held value lags by up to one step, and that lag alone leaves an error
  of ``O(dt)`` that decays only as fast as the plant (2e-3 at t = 5 s on the paper example,
  10 % of the observer's own error); the linear extension makes it ``O(dt^2)`` (1e-6);
- the step matrices are precomputed: a linear law's RK4 step is a fixed linear map of
  ``x_hat_i(t_k)`` and the stage inputs (:func:`.luenberger.rk4_linear`); the finite-time
  law folds what it can into two products per stage (:class:`.finite_time.FiniteTimeAgent`);
- of several messages from one neighbour only the newest sample counts (a late, older one is
  ignored);
- the message of sample ``k`` depends on everything ``estimate(k - 1)`` received, so a core
  must be stepped in lock-step, ``observe(k)`` only after ``estimate(k - 1)``
  (:class:`StepOrder` raises otherwise; the cores say ``lockstep = True``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fdo.agent.baselines.options import hold_option, number_option, poles_option, x0_range_option
from fdo.agent.core import KIND_X, CoreStats, Message, MethodFlow, SystemSpec
from fdo.topology import Plan
from fdo.topology.routes import edges, in_neighbours, is_strongly_connected, out_neighbours
from fdo.types import Array

__all__ = [
    "STAGES_CUBIC",
    "STAGES_LINEAR",
    "X0_SALT",
    "FullStateAgent",
    "FullStateMethod",
    "NeighbourHold",
    "OutputTrack",
    "StepOrder",
    "frozen",
    "full_state_flows",
    "initial_estimate",
    "rk4_amplification",
    "spectrum_report",
]

#: Salt of the initial-estimate draws (shared by both baselines so they start alike).
X0_SALT = 0x1A


#: The output at the RK4 stage times ``t_k, t_k + dt/2, t_{k+1}`` from ``y_{k-2} .. y_{k+1}``:
#: the interpolating line through the last two, or the cubic through all four.
STAGES_LINEAR = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]])
STAGES_CUBIC = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1 / 16, -5 / 16, 15 / 16, 5 / 16], [0.0, 0.0, 0.0, 1.0]]
)


def initial_estimate(spec: SystemSpec, i: int, x0_range: float) -> Array:
    """``x_hat_i(0)``: zero, or uniform in ``[-r, r]`` keyed by the seed and the agent only."""
    if x0_range <= 0:
        return np.zeros(spec.n)
    rng = np.random.default_rng([spec.seed, X0_SALT, i])
    return np.asarray(rng.uniform(-x0_range, x0_range, spec.n), dtype=np.float64)


def full_state_flows(spec: SystemSpec) -> list[MethodFlow]:
    """``n`` floats on every graph edge at every sample from ``k = 0``."""
    return [MethodFlow(s, d, (s, d), spec.n, 0, KIND_X) for s, d in edges(spec.adjacency)]


def frozen(x: Array) -> Array:
    """``x`` made read-only: the same array is the estimate and every message's payload."""
    x.flags.writeable = False
    return x


class OutputTrack:
    """The four newest output samples, oldest first (zeros before the first ones)."""

    def __init__(self, m: int, interpolation: str) -> None:
        self.cubic = interpolation == "cubic"
        self.H = np.zeros((4, m))
        self.count = 0

    def push(self, y: Array) -> None:
        self.H[:-1] = self.H[1:]
        self.H[-1] = y
        self.count += 1

    def weights(self) -> Array:
        """Rows give ``y(t_k)``, ``y(t_k + dt/2)``, ``y(t_{k+1})`` from the four newest samples
        once ``y_{k+1}`` has been pushed (linear until four samples exist)."""
        return STAGES_CUBIC if self.cubic and self.count >= 4 else STAGES_LINEAR


class NeighbourHold:
    """Each in-neighbour's newest received estimate and the slope of its two newest samples.

    Before the first message a neighbour's initial estimate stands in, as its sample 0 (the
    message of sample 0 carries exactly that value).
    """

    def __init__(
        self, i: int, n: int, dt: float, initial: dict[int, Array], linear: bool, stats: CoreStats
    ) -> None:
        self.id = i
        self.n = n
        self.dt = dt
        self.linear = linear
        self.stats = stats
        self.ids = sorted(initial)
        self.value = {j: initial[j] for j in self.ids}
        self.sample = dict.fromkeys(self.ids, 0)
        self.slope = {j: np.zeros(n) for j in self.ids}
        self.sum_value = self._sum(self.value)
        self.sum_slope = np.zeros(n)

    def _sum(self, d: dict[int, Array]) -> Array:
        if not self.ids:
            return np.zeros(self.n)
        out = d[self.ids[0]]
        for j in self.ids[1:]:  # fixed order: the same rounding in every engine
            out = out + d[j]
        return out

    def take(self, inbox: Sequence[Message]) -> None:
        changed = False
        for m in inbox:
            ok = (
                m.kind == KIND_X
                and m.dest == self.id
                and m.origin in self.sample
                and m.values.shape == (self.n,)
            )
            if not ok:
                self.stats.bad_messages += 1
                continue
            self.stats.messages += 1
            self.stats.floats += m.values.size
            j, s = m.origin, m.sample
            if s <= self.sample[j]:
                continue
            v = np.asarray(m.values, dtype=np.float64)
            if self.linear:
                self.slope[j] = (v - self.value[j]) / ((s - self.sample[j]) * self.dt)
            self.value[j], self.sample[j] = v, s
            changed = True
        if changed:
            self.sum_value = self._sum(self.value)
            if self.linear:
                self.sum_slope = self._sum(self.slope)


class StepOrder:
    """``observe(0), estimate(0), observe(1), estimate(1), ...``: the only order accepted.

    The message of sample ``k`` is ``x_hat_i(t_k)``, which depends on every message handed to
    ``estimate(k - 1)``: unlike the kernel's, it cannot be produced ahead of the estimates. A
    driver that runs ``observe`` ahead would silently change the results, so it is an error.
    """

    def __init__(self, i: int) -> None:
        self.id = i
        self.next = ("observe", 0)

    def _fail(self, call: str, k: int) -> ValueError:
        want, kk = self.next
        return ValueError(
            f"agent {self.id}: {call}({k}) called where {want}({kk}) was due; a full-state "
            "core runs in lock-step (observe(k) only after estimate(k - 1))"
        )

    def observe(self, k: int) -> None:
        if self.next != ("observe", k):
            raise self._fail("observe", k)
        self.next = ("estimate", k)

    def estimate(self, k: int) -> None:
        if self.next != ("estimate", k):
            raise self._fail("estimate", k)
        self.next = ("observe", k + 1)


def rk4_amplification(eigs: np.ndarray[Any, Any], dt: float) -> float:
    """``max |R(dt lambda)|`` of the RK4 stability polynomial over the eigenvalues (< 1: stable)."""
    z = dt * eigs
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    return float(np.max(np.abs(R)))


def spectrum_report(F: Array, dt: float) -> dict[str, Any]:
    """Decay rate, stiffness and RK4 stability of the linear error dynamics ``e' = F e``."""
    eigs = np.linalg.eigvals(F)
    max_re = float(np.max(eigs.real))
    return {
        "max_real_part": max_re,
        "decay_rate": -max_re,
        "max_abs_eig": float(np.max(np.abs(eigs))),
        "stable": max_re < 0,
        "rk4_amplification": rk4_amplification(eigs, dt),
    }


class FullStateAgent:
    """One agent of a full-state baseline: the plumbing both laws share.

    ``observe(k, y)`` files ``y_k``, then (for ``k > 0``) takes the law's step over
    ``[t_{k-1}, t_k]`` (:meth:`_step`, which sets :attr:`x`) and returns the messages carrying
    ``x_hat_i(t_k)``; ``estimate(k, inbox)`` files the neighbours' estimates for the next step
    and returns ``x_hat_i(t_k)``. The calls must alternate (:class:`StepOrder`); ``lockstep``
    tells a driver so.

    Parameters
    ----------
    spec
        The system.
    i
        The agent's id.
    initial
        Every agent's initial estimate ``x_hat_j(0)`` (the neighbours' stand for their history
        before their first message).
    hold
        ``"linear"`` or ``"zero"``: how a neighbour's newest estimate is carried over a step.
    """

    lockstep = True

    def __init__(self, spec: SystemSpec, i: int, initial: dict[int, Array], hold: str) -> None:
        self.id = i
        self.stats = CoreStats()
        self.out = out_neighbours(spec.adjacency, i)
        #: The in-neighbours ``j`` with ``W_ij = 1``.
        self.nbrs = in_neighbours(spec.adjacency, i)
        self.x = frozen(initial[i].copy())
        self.order = StepOrder(i)
        self.track = OutputTrack(spec.C[i - 1].shape[0], spec.interpolation)
        self.hold = NeighbourHold(
            i, spec.n, spec.dt, {j: initial[j] for j in self.nbrs}, hold == "linear", self.stats
        )

    def _step(self) -> None:
        """The law's step over ``[t_{k-1}, t_k]``: sets :attr:`x` to ``x_hat_i(t_k)``."""
        raise NotImplementedError

    def observe(self, k: int, y: Array) -> list[Message]:
        self.order.observe(k)
        self.track.push(y)
        if k > 0:
            self._step()
        return [Message(KIND_X, self.id, d, k, (), self.x) for d in self.out]

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        self.order.estimate(k)
        self.hold.take(inbox)
        return self.x


class FullStateMethod:
    """A full-state baseline: ``n`` floats on every edge at every sample.

    Reads ``[baselines.<section>]`` in one order for both laws: the law's own numbers
    (:meth:`_numbers`), ``gamma``, ``x0_range``, ``hold``, then ``poles`` for the law's design
    (:meth:`_design`). Subclasses set ``name``, ``section`` and ``options`` and give the core
    (:meth:`core`) and their part of the report (:meth:`_law_options`, :meth:`_law_report`).
    """

    name: str
    section: str

    def __init__(self, spec: SystemSpec, plan: Plan | None = None) -> None:
        self.spec = spec
        sec = self.section
        opts = dict(spec.baselines.get(sec, {}))
        self._numbers(opts)
        self.gamma = number_option(opts, sec, "gamma", 0.0, np.inf)
        self.x0_range = x0_range_option(opts, sec)
        self.hold = hold_option(opts, sec)
        self._design(poles_option(opts, sec))
        self.initial = {i: initial_estimate(spec, i, self.x0_range) for i in range(1, spec.N + 1)}

    def _numbers(self, opts: dict[str, Any]) -> None:
        """Read the law's own numeric options (before ``gamma``)."""

    def _design(self, poles: Sequence[float]) -> None:
        """Design every agent's gains from the poles option."""
        raise NotImplementedError

    def flows(self) -> list[MethodFlow]:
        return full_state_flows(self.spec)

    def _law_options(self) -> dict[str, Any]:
        """The law's options as the report shows them (``gamma`` among them, in its place)."""
        return {"gamma": self.gamma}

    def _law_report(self) -> dict[str, Any]:
        """The law's design and its check."""
        return {}

    def design_report(self) -> dict[str, Any]:
        """The design and its check, for ``metrics.json``."""
        return {
            "method": self.name,
            **self._law_options(),
            "x0_range": self.x0_range,
            "hold": self.hold,
            "interpolation": self.spec.interpolation,
            **self._law_report(),
            "strongly_connected": is_strongly_connected(self.spec.adjacency),
        }
