"""The networked agent's logic, without the network: what to send, relay, wait for, and when.

An :class:`AgentRuntime` wraps one estimator core. The process around it (net/nodes/agent.py)
only moves bytes: it hands over every output sample (:meth:`on_y`) and every link message
(:meth:`on_link`), sends what they return, and steps the core when :meth:`ready` says so.

Netem is applied by the receiver of each hop: a message crossing ``src -> me`` that was sent at
plant time ``s dt + acc`` (``acc`` the delay of the earlier hops, carried in the message) gets
the edge's delay and may be lost, exactly as in :meth:`netem.Netem.transit`. A relay forwards at
once in virtual time, or at ``t0 + s dt + acc`` in wall time.

Because delay and loss are pure functions of the message, the receiver also knows, for every
inbound flow and every sample, whether and when (in sample time) the message is due. In
virtual time a step ``k`` waits for exactly the messages due by ``k``; they are handed to the
core in the same order as the in-process engine does, so the estimates are bit-identical.
In wall time a step waits at most a grace period; what comes later is counted as late and
handed over at the next step.

Nothing that arrives can crash the runtime or grow its memory without bound: a sample or
link message that is not exactly what the plan says is dropped and counted by kind
(:mod:`engine.badmsg`) before it touches netem or any state. Per flow the runtime keeps the
samples of a window of ``horizon`` samples either side of its own progress, so a far-future
sample is refused rather than stored, and a duplicate is recognised rather than counted twice.
"""

from __future__ import annotations

import heapq
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fdo.agent.core import KIND_Z, EstimatorCore, FlowSpec, Message
from fdo.engine.badmsg import BadMessages
from fdo.engine.wire import LinkMessage
from fdo.netem import Netem, due_sample
from fdo.netem.profiles import Constant
from fdo.topology.observability import Array

#: Samples either side of an agent's progress within which messages are taken (plus the
#: longest route's delay bound): well beyond the plant's virtual-clock window (200 samples)
#: and a wall-clock agent's lag, yet a bound on what a hostile sender can make it store.
HORIZON = 4096
#: Every so many steps the per-flow windows are pruned below ``k - horizon``.
PRUNE_EVERY = 256


@dataclass
class EdgeCount:
    """Traffic on one edge: what crossed the wire (lost ones included), as both engines count it."""

    messages: int = 0
    floats: int = 0
    payload_bytes: int = 0
    lost: int = 0
    wire_bytes: int | None = None

    def add(self, floats: int, nbytes: int, lost: bool) -> None:
        self.messages += 1
        self.floats += floats
        self.payload_bytes += nbytes
        self.lost += int(lost)


@dataclass
class _Inbound:
    """Expected messages of one flow into this agent."""

    flow: FlowSpec
    next_s: int = 0
    due: list[tuple[int, int]] = field(default_factory=list)  # heap of (due sample, sample)
    now: list[int] = field(default_factory=list)  # samples due by the current step
    arrived: dict[int, Message] = field(default_factory=dict)
    missed: set[int] = field(default_factory=set)  # needed but not there in time (wall clock)


@dataclass
class Forward:
    """A message to put on the link ``self -> dst``, not before plant time ``release`` (s).

    ``release = s dt + acc``: its sample's time plus the delay of the hops so far. A virtual
    clock sends at once; a wall clock holds the message until ``t0 + release``.
    """

    dst: int
    msg: LinkMessage
    release: float


class AgentRuntime:
    """Scheduling, relaying and accounting for agent ``i`` around its estimator ``core``."""

    def __init__(
        self,
        core: EstimatorCore,
        flows: Sequence[FlowSpec],
        netem: Netem,
        dt: float,
        outputs: int | None = None,
        horizon: int | None = None,
    ) -> None:
        """``outputs``: the length of ``y_i`` (checked when given); ``horizon``: the window of
        samples taken either side of the agent's progress (default :data:`HORIZON` plus the
        longest route's delay bound)."""
        self.core = core
        self.id = i = core.id
        self.lockstep = bool(getattr(core, "lockstep", False))
        self.netem = netem
        self.dt = dt
        self.flows = list(flows)
        self.inbound = {f.origin: _Inbound(f, next_s=f.start) for f in flows if f.dest == i}
        self.first_hop = {f.dest: f.route[1] for f in flows if f.origin == i}
        self.next_hop: dict[tuple[int, int], int] = {}
        self.prev_hop: dict[tuple[int, int], int] = {}  # who may hand us a flow's messages
        for f in flows:
            for a, b, c in zip(f.route[:-1], f.route[1:], (*f.route[2:], 0), strict=True):
                if b == i:
                    self.prev_hop[(f.origin, f.dest)] = a
                    if c:
                        self.next_hop[(f.origin, f.dest)] = c
        self.ys: dict[int, Array] = {}
        self.k = 0  # next sample to step
        self.observed = -1  # newest sample whose messages were produced
        self.seq: dict[int, int] = defaultdict(int)
        self.edges: dict[int, EdgeCount] = defaultdict(EdgeCount)
        self.netem_rows: list[tuple[int, int, int, int, int, float, bool]] = []
        self.late = 0
        self._late: list[Message] = []  # arrived after the step that needed them
        self.relayed = 0
        self.outputs = outputs
        self.bad_messages = BadMessages()
        bound = max((netem.route_bound(f.route) for f in flows), default=0.0)
        self.horizon = HORIZON + math.ceil(bound / dt) if horizon is None else horizon
        self._flow = {(f.origin, f.dest): f for f in flows if (f.origin, f.dest) in self.prev_hop}
        self._in_edges = set(self.prev_hop.values())
        self._seen: dict[tuple[int, int], set[int]] = {key: set() for key in self._flow}
        # Routes whose hops before this agent are constant and lossless carry one known delay.
        self._fixed_up = {
            key: self._upstream_delay(f, 0) for key, f in self._flow.items() if self._fixed(f)
        }

    @property
    def bad(self) -> int:
        """Messages dropped by the runtime (all kinds)."""
        return self.bad_messages.total

    # --- inputs -----------------------------------------------------------------------------

    def on_y(self, k: int, y: Array) -> list[Forward]:
        """An output sample arrived; produce this agent's own messages for what it can.

        A sample that is not one ``y_i(t_k)`` the agent still needs (a repeat, one beyond the
        window, the wrong length, non-finite) is counted by kind and dropped.
        """
        fault = self._check_y(k, y)
        if fault is not None:
            self.bad_messages.add("y", fault)
            return []
        self.ys[k] = y
        return self.observe_ready()

    def _check_y(self, k: int, y: Array) -> str | None:
        if type(k) is not int or k < 0 or not isinstance(y, np.ndarray):
            return "schema"
        if y.shape != (self.outputs,) if self.outputs is not None else y.ndim != 1:
            return "shape"
        if not np.isfinite(y).all():
            return "non_finite"
        if k <= self.observed or k in self.ys:
            return "duplicate"
        if k > max(self.k, self.observed) + self.horizon:
            return "future"
        return None

    def observe_ready(self) -> list[Forward]:
        """Observe every sample whose output is in; messages to send.

        A kernel core's messages depend on its own outputs only, so it observes as soon as a
        sample arrives. A ``lockstep`` core (the baselines: they send the estimate that the
        previous step's messages produced) observes sample ``k`` only after step ``k - 1``; the
        caller must call this again after every :meth:`step`.
        """
        out: list[Forward] = []
        while self.observed + 1 in self.ys and (not self.lockstep or self.observed < self.k):
            s = self.observed + 1
            for m in self.core.observe(s, self.ys[s]):
                out.append(self._forward(self.first_hop[m.dest], LinkMessage(m, 0.0), s, 0.0))
            self.observed = s
        return out

    def on_link(self, src: int, lm: LinkMessage, nbytes: int) -> list[Forward]:
        """A link message arrived on ``src -> self``: netem, then deliver or relay.

        Checked first, against the plan and the netem model, and dropped with its kind counted
        if it is not a message this edge can carry now (:meth:`_check_link`).
        """
        m = lm.msg
        fault = self._check_link(src, lm)
        if fault is not None:
            self.bad_messages.add("link", fault)
            return []
        sent = m.sample * self.dt + lm.delay
        h = self.netem.hop(src, self.id, sent, (m.origin, m.dest, m.sample))
        self.edges[src].add(m.values.size, nbytes, h.lost)
        self.netem_rows.append((src, self.id, m.origin, m.dest, m.sample, h.delay, h.lost))
        if h.lost:
            return []
        acc = lm.delay + h.delay
        if m.dest != self.id:
            self.relayed += 1
            nxt = self.next_hop[(m.origin, m.dest)]
            return [self._forward(nxt, LinkMessage(m, acc), m.sample, acc)]
        inb = self.inbound[m.origin]
        if m.sample in inb.missed:  # it was needed at a step that has already run
            inb.missed.discard(m.sample)
            self.late += 1
            self._late.append(m)
        else:
            inb.arrived[m.sample] = m
        return []

    def _check_link(self, src: int, lm: LinkMessage) -> str | None:
        """The kind of fault of a link message, or None if it is one this edge carries now."""
        m = lm.msg
        if src not in self._in_edges:
            return "unknown_edge"
        key = (m.origin, m.dest)
        if self.prev_hop.get(key) != src:  # not a flow routed through this edge
            return "unknown_flow"
        f = self._flow[key]
        if (
            m.kind != f.kind
            or m.values.shape != (f.floats,)
            or (f.kind == KIND_Z and m.rows != f.rows)
        ):
            return "shape"
        s = m.sample
        if s < f.start or s < self.k - self.horizon:
            return "stale"
        if s > max(self.k, self.observed) + self.horizon:
            return "future"  # refused before netem: a profile may grow state up to its time
        up = self._fixed_up.get(key)
        if lm.delay != (self._upstream_delay(f, s) if up is None else up):
            return "delay"
        seen = self._seen[key]
        if s in seen:
            return "duplicate"
        seen.add(s)
        return None

    def _fixed(self, f: FlowSpec) -> bool:
        """Every hop of ``f`` before this agent has a constant delay and no loss."""
        for a, b in zip(f.route, f.route[1:], strict=False):
            if b == self.id:
                return True
            em = self.netem.model(a, b)
            if not (isinstance(em.profile, Constant) and em.loss == 0.0):
                return False
        return True

    def _upstream_delay(self, f: FlowSpec, s: int) -> float:
        """The delay accumulated before the hop into this agent, as the relays computed it.

        NaN if netem lost the message on an earlier hop (no real message then reaches us).
        """
        acc = 0.0
        for a, b in zip(f.route, f.route[1:], strict=False):
            if b == self.id:
                break
            h = self.netem.hop(a, b, s * self.dt + acc, (f.origin, f.dest, s))
            if h.lost:
                return math.nan
            acc = acc + h.delay
        return acc

    def _prune(self) -> None:
        """Forget every sample below the window: the bound on the runtime's memory."""
        floor = self.k - self.horizon
        for key, seen in self._seen.items():
            self._seen[key] = {s for s in seen if s >= floor}
        for inb in self.inbound.values():
            for s in [s for s in inb.arrived if s < floor]:
                del inb.arrived[s]
            inb.missed = {s for s in inb.missed if s >= floor}

    def _forward(self, dst: int, lm: LinkMessage, sample: int, acc: float) -> Forward:
        seq = self.seq[dst]
        self.seq[dst] = seq + 1
        return Forward(dst, LinkMessage(lm.msg, lm.delay, seq), sample * self.dt + acc)

    def expected_in(self, K: int) -> dict[int, int]:
        """Messages that will cross each in-edge for samples ``< K``, as the engine counts them.

        A hop is crossed unless the message was lost on an earlier hop; lost on this very hop
        still counts (it was on the wire). Waiting for these before reporting makes the
        per-edge counts of a virtual-time swarm equal the in-process engine's.
        """
        out: dict[int, int] = defaultdict(int)
        for f in self.flows:
            for src, dst in zip(f.route[:-1], f.route[1:], strict=True):
                if dst != self.id:
                    continue
                for s in range(f.start, K):
                    tr = self.netem.transit(f.route, s, self.dt, f.dest)
                    if any(h.src == src for h in tr.hops):
                        out[src] += 1
        return dict(out)

    # --- stepping ---------------------------------------------------------------------------

    def _advance(self, k: int) -> None:
        """For every inbound flow: which samples up to ``k`` arrive (when) or are lost."""
        for inb in self.inbound.values():
            f = inb.flow
            while inb.next_s <= k:  # a message is never due before it is sent
                s = inb.next_s
                tr = self.netem.transit(f.route, s, self.dt, f.dest)
                if not tr.lost:
                    heapq.heappush(inb.due, (due_sample(s, tr.delay, self.dt), s))
                inb.next_s = s + 1
            while inb.due and inb.due[0][0] <= k:
                inb.now.append(heapq.heappop(inb.due)[1])

    def missing(self, k: int) -> int:
        """Messages due by sample ``k`` that have not arrived (0 means step ``k`` may run)."""
        self._advance(k)
        return sum(s not in inb.arrived for inb in self.inbound.values() for s in inb.now)

    @property
    def out_links(self) -> list[int]:
        """Neighbours this agent ever sends to: first hops of its flows and its relays."""
        return sorted(set(self.first_hop.values()) | set(self.next_hop.values()))

    def ready(self) -> bool:
        """The next sample's output and every message due by then are here."""
        k = self.k
        return self.observed >= k and self.missing(k) == 0

    def step(self) -> tuple[int, Array]:
        """Run the core's estimate for the next sample with the messages due by then."""
        k = self.k
        self._advance(k)
        inbox: list[Message] = list(self._late)
        self._late = []
        for inb in self.inbound.values():
            for s in inb.now:
                m = inb.arrived.pop(s, None)
                if m is None:
                    inb.missed.add(s)
                else:
                    inbox.append(m)
            inb.now = []
        inbox.sort(key=Message.sort_key)
        xhat = self.core.estimate(k, inbox)
        self.ys.pop(k, None)
        self.k = k + 1
        if not self.k % PRUNE_EVERY:
            self._prune()
        return k, xhat
