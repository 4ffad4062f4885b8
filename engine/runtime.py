"""One agent's delivery logic, without the network: what to send, relay, wait for, and count.

An :class:`AgentRuntime` wraps one estimator core. Whatever moves the bytes (the in-memory
bus of the in-process engine, or Zenoh in an agent process) hands over every output sample
(:meth:`AgentRuntime.on_y`) and every link message (:meth:`AgentRuntime.on_link`), sends
what they return, and steps the core when :meth:`AgentRuntime.ready` says so. When to step
and when to release a relayed message is the clock's business (:mod:`fdo.engine.driver`).

Netem is applied by the receiver of each hop: a message crossing ``src -> me`` that was sent
at plant time ``s dt + acc`` (``acc`` the delay of the earlier hops, carried in the message)
gets the edge's delay and may be lost, exactly as :meth:`fdo.netem.Netem.transit` computes it.
Because delay and loss are pure functions of the message, the receiver also knows, for every
inbound flow and every sample, whether and when (in sample time) the message is due. A step
``k`` uses exactly the messages due by ``k``, sorted by (origin, sample): the estimates do
not depend on the order in which messages arrive, which is what makes every engine agree to
the last bit.
"""

from __future__ import annotations

import heapq
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise

from fdo.agent.core import EstimatorCore, FlowSpec, Message
from fdo.engine.traffic import EdgeCount, NetemRow
from fdo.engine.wire import LinkMessage
from fdo.netem import Constant, Netem, due_sample
from fdo.topology.observability import Array

__all__ = ["AgentRuntime", "Forward"]


@dataclass
class _Inbound:
    """Expected messages of one flow into this agent.

    ``offset`` is the flow's constant due lag in samples when every hop of its route has a
    constant delay and no loss (then no transit needs computing per sample), else ``None``.
    """

    flow: FlowSpec
    offset: int | None
    next_s: int = 0
    due: list[tuple[int, int]] = field(default_factory=list)  # heap of (due sample, sample)
    now: list[int] = field(default_factory=list)  # samples due by the current step
    arrived: dict[int, Message] = field(default_factory=dict)
    missed: set[int] = field(default_factory=set)  # needed but not there in time (wall clock)


@dataclass(frozen=True, slots=True)
class Forward:
    """A message to put on the link ``self -> dst``, not before plant time ``release`` (s).

    ``release = s dt + acc``: its sample's time plus the delay of the hops so far. A virtual
    clock sends at once; a wall clock holds the message until ``t0 + release``.
    """

    dst: int
    msg: LinkMessage
    release: float


def _fixed_edge(netem: Netem, src: int, dst: int) -> float | None:
    """The edge's delay if it is constant and lossless (the same hop for every message)."""
    em = netem.model(src, dst)
    if isinstance(em.profile, Constant) and em.loss == 0.0:
        return em.profile.value
    return None


class AgentRuntime:
    """Scheduling, relaying and accounting for agent ``i`` around its estimator ``core``.

    Parameters
    ----------
    core
        The agent's estimator (kernel observer or a baseline).
    flows
        Every flow of the method (the runtime keeps those that start, cross or end here).
    netem
        The network model; applied by the receiver of every hop.
    dt
        The sample period (s).
    """

    def __init__(
        self,
        core: EstimatorCore,
        flows: Sequence[FlowSpec],
        netem: Netem,
        dt: float,
    ) -> None:
        self.core = core
        self.id = i = core.id
        self.lockstep = bool(getattr(core, "lockstep", False))
        self.netem = netem
        self.dt = dt
        self.flows = list(flows)
        self.first_hop = {f.dest: f.route[1] for f in flows if f.origin == i}
        self.next_hop: dict[tuple[int, int], int] = {}
        self.prev_hop: dict[tuple[int, int], int] = {}  # who may hand us a flow's messages
        for f in flows:
            for a, b, c in zip(f.route[:-1], f.route[1:], (*f.route[2:], 0), strict=True):
                if b == i:
                    self.prev_hop[(f.origin, f.dest)] = a
                    if c:
                        self.next_hop[(f.origin, f.dest)] = c
        self.inbound = {
            f.origin: _Inbound(f, self._fixed_offset(f.route), next_s=f.start)
            for f in flows
            if f.dest == i
        }
        self._fixed_in = {
            s: d
            for s in {a for (a, b) in self._in_edges()}
            if (d := _fixed_edge(netem, s, i)) is not None
        }
        self.ys: dict[int, Array] = {}
        self.k = 0  # next sample to step
        self.observed = -1  # newest sample whose messages were produced
        self.seq: dict[int, int] = defaultdict(int)
        self.edges: dict[int, EdgeCount] = defaultdict(EdgeCount)
        self.netem_rows: list[NetemRow] = []
        self.late = 0
        self._late: list[Message] = []  # arrived after the step that needed them
        self.relayed = 0
        self.bad = 0

    def _in_edges(self) -> set[tuple[int, int]]:
        return {(a, b) for f in self.flows for a, b in pairwise(f.route) if b == self.id}

    def _fixed_offset(self, route: Sequence[int]) -> int | None:
        delays = [_fixed_edge(self.netem, a, b) for a, b in pairwise(route)]
        if any(d is None for d in delays):
            return None
        return due_sample(0, self.netem.transit(route, 0, self.dt).delay, self.dt)

    # --- inputs -----------------------------------------------------------------------------

    def on_y(self, k: int, y: Array) -> list[Forward]:
        """An output sample arrived; produce this agent's own messages for what it can."""
        self.ys[k] = y
        return self.observe_ready()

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
            release = s * self.dt
            for m in self.core.observe(s, self.ys[s]):
                out.append(self._forward(self.first_hop[m.dest], m, 0.0, release))
            self.observed = s
        return out

    def on_link(self, src: int, lm: LinkMessage, nbytes: int) -> list[Forward]:
        """A link message arrived on ``src -> self``: netem, then deliver or relay."""
        m = lm.msg
        if self.prev_hop.get((m.origin, m.dest)) != src:  # not a flow routed through this edge
            self.bad += 1
            return []
        fixed = self._fixed_in.get(src)
        if fixed is not None:
            delay, lost = fixed, False
        else:
            h = self.netem.hop(src, self.id, m.sample * self.dt + lm.delay, m.key)
            delay, lost = h.delay, h.lost
        self.edges[src].add(m.values.size, nbytes, lost)
        self.netem_rows.append((src, self.id, m.origin, m.dest, m.sample, delay, lost))
        if lost:
            return []
        acc = lm.delay + delay
        if m.dest != self.id:
            self.relayed += 1
            nxt = self.next_hop[(m.origin, m.dest)]
            return [self._forward(nxt, m, acc, m.sample * self.dt + acc)]
        inb = self.inbound[m.origin]
        if m.sample in inb.missed:  # it was needed at a step that has already run
            inb.missed.discard(m.sample)
            self.late += 1
            self._late.append(m)
        else:
            inb.arrived[m.sample] = m
        return []

    def _forward(self, dst: int, m: Message, acc: float, release: float) -> Forward:
        seq = self.seq[dst]
        self.seq[dst] = seq + 1
        return Forward(dst, LinkMessage(m, acc, seq), release)

    def expected_in(self, K: int) -> dict[int, int]:
        """Messages that will cross each in-edge for samples ``< K``, as the receiver counts them.

        A hop is crossed unless the message was lost on an earlier hop; lost on this very hop
        still counts (it was on the wire). A process waits for these before reporting, so that
        nothing still in flight is missing from its counts.
        """
        out: dict[int, int] = defaultdict(int)
        for f in self.flows:
            for src, dst in pairwise(f.route):
                if dst != self.id:
                    continue
                if self._fixed_offset(f.route) is not None:
                    out[src] += max(0, K - f.start)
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
            if inb.offset is not None:  # due lag constant: sample k - offset is due at k
                while inb.next_s <= k - inb.offset:
                    inb.now.append(inb.next_s)
                    inb.next_s += 1
                continue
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
        n = 0
        for inb in self.inbound.values():
            arrived = inb.arrived
            for s in inb.now:
                if s not in arrived:
                    n += 1
        return n

    @property
    def out_links(self) -> list[int]:
        """Neighbours this agent ever sends to: first hops of its flows and its relays."""
        return sorted(set(self.first_hop.values()) | set(self.next_hop.values()))

    def ready(self) -> bool:
        """The next sample's output and every message due by then are here."""
        return self.observed >= self.k and self.missing(self.k) == 0

    def step(self) -> tuple[int, Array]:
        """Run the core's estimate for the next sample with the messages due by then.

        Messages still missing (only a wall clock steps without them) are remembered: if one
        comes later it is counted as late and handed to the core at the next step.
        """
        k = self.k
        self._advance(k)
        inbox: list[Message] = self._late
        self._late = []
        for inb in self.inbound.values():
            if not inb.now:
                continue
            arrived = inb.arrived
            for s in inb.now:
                m = arrived.pop(s, None)
                if m is None:
                    inb.missed.add(s)
                else:
                    inbox.append(m)
            inb.now = []
        if len(inbox) > 1:
            inbox.sort(key=Message.sort_key)
        xhat = self.core.estimate(k, inbox)
        self.ys.pop(k, None)
        self.k = k + 1
        return k, xhat
