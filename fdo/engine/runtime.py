"""One agent's delivery logic, without the network: what to send, relay, wait for, and count.

An :class:`AgentRuntime` wraps one estimator core. Whatever moves the bytes (the in-memory
bus of the in-process engine, or Zenoh in an agent process) hands over every output sample
(:meth:`AgentRuntime.on_y`) and every bundle that arrives (:meth:`AgentRuntime.on_link`),
sends the bundles that :meth:`AgentRuntime.flush` returns, and steps the core when
:meth:`AgentRuntime.ready` says so. When to flush and step is the clock's business
(:mod:`fdo.engine.driver`).

**Shared delivery.** Each origin's rows travel down one tree (:mod:`fdo.topology.trees`);
a tree edge carries, once, the union of the rows the destinations behind it need.
**Bundles.** At sample ``a`` an agent sends at most one bundle per out-edge, holding its own
rows of sample ``a`` and every relayed block due to leave at ``a``.

**Time, in samples.** A bundle sent at ``a`` on ``u -> v`` gets the edge's netem delay ``d``
(a pure function of ``(u, v, a)``: the receiver computes it) and arrives at
``A = a + ceil(d / dt)``. A block that arrives at ``A`` is used by a destination from step
``A`` on and relayed in ``v``'s bundle of sample ``A`` -- or of ``A + 1`` when it crossed a
zero-delay hop into a lower id (so that zero-delay relays never wait on each other in a
cycle). Every agent can therefore compute, for every block it should receive, whether and
when it comes: a step ``k`` uses exactly the blocks due by ``k``, sorted by (origin, sample),
whatever order they arrived in. That is what makes every engine agree to the last bit.

**Reduced rate** (``send_every = m``, :mod:`fdo.agent.rate`). An origin's rows exist for the
samples ``start + q m`` only (the flow's ``period``); expectations, relaying and
:meth:`AgentRuntime.expected_in` step through those, so nothing else changes.

**Event-triggered rows and watermarks.** When an origin sends only when its rows drift, no
receiver can know in advance which samples exist. Links are FIFO (Zenoh per publisher, the
bus as one queue) and a link carries at most one bundle per sample, in rising order, so a
bundle of sample ``a`` on ``u -> v`` is a *watermark*: nothing ``u`` sends at ``a`` or before
is still coming. A step ``k`` waits for a watermark ``>= k`` on every in-link that carries
event-triggered rows it uses (a block sent at ``a`` is due at ``A >= a``); a relay's bundle of
``a`` waits for ``>= a`` on such an in-link from a lower id and ``>= a - 1`` from a higher one
(a block across a zero-delay hop into a lower id leaves one sample later), so waits run from
lower to higher ids within a sample, never in a cycle. Every such link carries a bundle at
every sample ``a = 0 mod H`` from its first possible block on (``H`` its origins' smallest
heartbeat) and at the run's last sample -- an empty *marker* bundle when nothing else is due --
so a wait is at most ``H`` samples of the sender's clock, silence lasts at most ``H`` and a
link that stays silent longer is down, not idle. Which blocks a step uses is still a pure
function of the senders' data and netem (the due sample of what has come), so the engines
stay bit-identical; the wall clock waits for watermarks only until its grace period ends.
"""

from __future__ import annotations

import heapq
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np

from fdo.agent.core import TAG_SCHEDULE, EstimatorCore, Message, MethodFlow, phase_of
from fdo.engine.badmsg import HORIZON
from fdo.engine.hops import BLOCK, HopTable
from fdo.engine.traffic import EdgeCount, NetemRow
from fdo.engine.wire import Block, Bundle
from fdo.netem import Netem
from fdo.types import Array

__all__ = ["AgentRuntime", "Forward"]

Index = np.ndarray  # integer positions into a block's values


@dataclass(slots=True)  # not frozen: one per bundle, and a frozen __init__ costs 4x
class Forward:
    """A bundle to put on the link ``self -> dst`` (sent at plant time ``release``, s)."""

    dst: int
    msg: Bundle
    release: float


@dataclass
class _Origin:
    """What this agent does with one other origin's rows: receive, relay, or both."""

    origin: int
    kind: str
    start: int
    path: tuple[int, ...]  # the tree path origin -> ... -> this agent
    in_rows: tuple[int, ...]  # the rows its parent sends it
    #: As a destination: the rows it needs and where they sit in the arriving block.
    my_rows: tuple[int, ...] | None = None
    my_pos: Index | None = None
    #: As a relay: each tree child, the rows it gets and where they sit in the arriving block.
    children: list[tuple[int, tuple[int, ...], Index]] = field(default_factory=list)
    period: int = 1  # samples between the origin's sends (send_every)
    event: bool = False  # event-triggered: which samples come is not known in advance
    #: ``my_pos``, or ``None`` where the arriving block's values are used as they are.
    my_take: Index | None = None
    #: Per child: ``None`` where it gets the arriving block as it is (the same rows).
    child_take: list[Index | None] = field(default_factory=list)
    #: What a bundle's block of this origin must look like (:meth:`AgentRuntime._valid`):
    #: the in-link it comes on, its number of values, and its arrival lag in samples as a
    #: destination when every hop is constant (``None``: not a destination, or not constant).
    src: int = -1
    size: int = 0
    arrival: int | None = None


@dataclass
class _Expect:
    """Blocks of one origin this agent waits for (to use or to relay), sample by sample.

    ``offset`` is the constant lag in samples when every hop of the path is constant and
    lossless (no netem call per sample), else ``None``.
    """

    path: tuple[int, ...]
    offset: tuple[int, int] | None  # (arrival, forward) lags
    next_s: int
    due: list[tuple[int, int]] = field(default_factory=list)  # heap of (tick, sample)
    #: Random paths: the samples due at each tick not reached yet (worked out a hop table
    #: block at a time), and the newest tick whose samples are in ``now``.
    ticks: dict[int, list[int]] = field(default_factory=dict)
    upto: int = -1
    now: list[int] = field(default_factory=list)  # samples whose tick has come
    arrived: dict[int, Message] = field(default_factory=dict)  # destination side
    got: set[int] = field(default_factory=set)  # relay side: samples whose block is in
    missed: set[int] = field(default_factory=set)  # needed but not there in time (wall clock)
    period: int = 1  # the origin sends the samples next_s, next_s + period, ...
    #: Event-triggered origin: ``due`` holds what has arrived (by due tick), and the in-link's
    #: watermark says whether more may come (module docstring).
    event: bool = False
    #: Random paths: where in a hop-table block this path's samples are filed (``_schedule``).
    phase: int = 0


def _take(pos: Index, have: tuple[int, ...]) -> Index | None:
    """``pos``, or ``None`` when it takes every value in order (no copy needed)."""
    if pos.size == 0 or np.array_equal(pos, np.arange(len(have))):
        return None
    return pos


class AgentRuntime:
    """Scheduling, shared relaying, bundling and accounting for agent ``i`` around ``core``.

    Parameters
    ----------
    core
        The agent's estimator (kernel observer or a baseline).
    flows
        Every flow of the method; their routes are the origins' tree paths.
    netem
        The network model; applied by the receiver of every hop.
    dt
        The sample period (s).
    hops
        The table of hop delays and losses; runtimes of one process may share one (the
        values are the netem model's, whoever asks). Default: a table of its own.
    """

    def __init__(
        self,
        core: EstimatorCore,
        flows: Sequence[MethodFlow],
        netem: Netem,
        dt: float,
        hops: HopTable | None = None,
    ) -> None:
        self.core = core
        self.id = me = core.id
        self.lockstep = bool(getattr(core, "lockstep", False))
        self.netem = netem
        self.dt = dt
        self.flows = list(flows)
        self.hops = hops if hops is not None else HopTable(netem, dt, core.id)
        # Every origin's tree, as the union of its flows' routes (tree paths).
        self.tree_rows: dict[int, dict[tuple[int, int], set[int]]] = defaultdict(dict)
        self.parent: dict[int, dict[int, int]] = defaultdict(dict)
        kinds: dict[int, tuple[str, int]] = {}
        rate: dict[int, tuple[int, int]] = {}  # origin -> (period, heartbeat or 0)
        for f in flows:
            kinds[f.origin] = (f.kind, f.start)
            rate[f.origin] = (f.period, f.heartbeat)
            for u, v in pairwise(f.route):
                self.tree_rows[f.origin].setdefault((u, v), set()).update(f.rows)
                self.parent[f.origin][v] = u
        rows = {j: {e: tuple(sorted(r)) for e, r in t.items()} for j, t in self.tree_rows.items()}
        self.rows = rows
        # Own rows: the tree edges out of this agent in its own tree.
        self.own_children = sorted(v for (u, v) in rows.get(me, {}) if u == me)
        self.own_start = kinds[me][1] if me in kinds else 0
        # Other origins this agent receives or relays.
        self.origins: dict[int, _Origin] = {}
        for j, t in rows.items():
            if j == me or me not in self.parent[j]:
                continue
            p = self.parent[j][me]
            in_rows = t[(p, me)]
            pos = {r: n for n, r in enumerate(in_rows)}
            kind, start = kinds[j]
            o = _Origin(j, kind, start, self._path(j, me), in_rows)
            o.period, o.event = rate[j][0], rate[j][1] > 0
            for f in flows:
                if f.origin == j and f.dest == me:
                    o.my_rows = f.rows
                    o.my_pos = self._index(kind, f.rows, pos, in_rows)
                    o.my_take = _take(o.my_pos, in_rows)
            for (u, v), r in sorted(t.items()):
                if u == me:
                    o.children.append((v, r, self._index(kind, r, pos, in_rows)))
                    o.child_take.append(None if r == in_rows else o.children[-1][2])
            self.origins[j] = o
        self.inbound = {
            j: self._expect(o.path, o.start, o.period, o.event)
            for j, o in self.origins.items()
            if o.my_rows is not None
        }
        self.relays = {
            j: self._expect(o.path, o.start, o.period, o.event)
            for j, o in self.origins.items()
            if o.children
        }
        floats = {f.origin: f.floats for f in flows}  # a full estimate's size (baselines)
        for j, o in self.origins.items():
            o.src = o.path[-2]
            o.size = len(o.in_rows) if o.kind == "z" else floats[j]
            inb = self.inbound.get(j)
            o.arrival = inb.offset[0] if inb is not None and inb.offset is not None else None
        # Links that carry event-triggered rows: (heartbeat H, first sample) of each, out and in.
        self.marks: dict[int, tuple[int, int]] = {}
        self.watch: dict[int, tuple[int, int]] = {}
        for j, t in rows.items():
            H = rate[j][1]
            if H <= 0:
                continue
            for u, v in t:
                side = self.marks if u == me else self.watch if v == me else None
                if side is not None:
                    peer = v if u == me else u
                    h0, s0 = side.get(peer, (H, kinds[j][1]))
                    side[peer] = (min(h0, H), min(s0, kinds[j][1]))
        #: The run's last sample (set by the driver): every marked link carries a bundle then.
        self.end: int | None = None
        self.in_links = sorted({o.path[-2] for o in self.origins.values()})
        self._in_set = frozenset(self.in_links)
        self.out_links = sorted(
            set(self.own_children) | {v for o in self.origins.values() for v, _, _ in o.children}
        )
        self.ys: dict[int, Array] = {}
        self.k = 0  # next sample to step
        self.observed = -1  # newest sample whose own rows were produced
        self.flushed = -1  # newest sample whose bundles were sent
        self._own: dict[int, dict[int, Block]] = {}  # sample -> child -> own block
        self._own_index: dict[
            tuple[tuple[int, tuple[int, ...]], ...], list[tuple[int, tuple[int, ...], int | Index]]
        ] = {}
        self._queued: dict[int, dict[int, list[Block]]] = {}  # forward tick -> child -> blocks
        self.seq: dict[int, int] = defaultdict(int)
        self._last: dict[int, int] = {}  # newest sample received on each in-link
        self.edges: dict[int, EdgeCount] = defaultdict(EdgeCount)
        self.netem_rows: list[NetemRow] = []
        self.late = 0
        self._late: list[Message] = []  # arrived after the step that needed them
        self.relayed = 0
        self.bad = 0
        self.bad_kinds: Counter[str] = Counter()  # drops by kind (fdo.engine.badmsg)

    # --- the static picture -------------------------------------------------------------------

    def _path(self, j: int, node: int) -> tuple[int, ...]:
        p = [node]
        while p[-1] != j:
            p.append(self.parent[j][p[-1]])
        return tuple(reversed(p))

    @staticmethod
    def _index(
        kind: str, want: tuple[int, ...], pos: dict[int, int], have: tuple[int, ...]
    ) -> Index:
        if not have:  # a full estimate (baselines): every value, as it is
            return np.empty(0, dtype=np.intp)
        return np.asarray([pos[r] for r in want], dtype=np.intp)

    def timing(self, path: Sequence[int], s: int) -> tuple[int, int] | None:
        """When the block of sample ``s`` reaches ``path[-1]`` and when it leaves it again.

        Returns ``(arrival, forward)`` sample indices, or ``None`` if a hop loses it. Each hop
        is the bundle its sender sends at the block's forward tick (``s`` at the origin).
        """
        return self.hops.timing(tuple(path), s)

    def _expect(
        self, path: tuple[int, ...], start: int, period: int = 1, event: bool = False
    ) -> _Expect:
        fixed = all(self.hops.fixed(u, v) is not None for u, v in pairwise(path))
        offset = None
        if fixed:
            tm = self.timing(path, 0)
            assert tm is not None
            offset = tm
        # Each (agent, origin) files a block of samples at its own phase (0.3-0.6 ms each in
        # a ring's agent; a key shared by two only puts their work at one sample).
        phase = phase_of(TAG_SCHEDULE, self.id, path[0], period=BLOCK)
        return _Expect(path, offset, start, period=period, event=event, upto=start - 1, phase=phase)

    def _watermark_ok(self, src: int, a: int) -> bool:
        """Whether nothing sent at ``a`` or before on ``src -> self`` is still coming."""
        return self._last.get(src, -1) >= a

    # --- inputs -----------------------------------------------------------------------------

    def on_y(self, k: int, y: Array) -> None:
        """An output sample arrived; produce this agent's own rows for what it can."""
        self.ys[k] = y
        self.observe_ready()

    def observe_ready(self) -> None:
        """Observe every sample whose output is in.

        A kernel core's rows depend on its own outputs only, so it observes as soon as a
        sample arrives. A ``lockstep`` core (the baselines: they send the estimate that the
        previous step's messages produced) observes sample ``k`` only after step ``k - 1``; the
        caller must call this again after every :meth:`step`.
        """
        while self.observed + 1 in self.ys and (not self.lockstep or self.observed < self.k):
            s = self.observed + 1
            msgs = self.core.observe(s, self.ys[s])
            if msgs and self.own_children:
                self._own[s] = self._own_blocks(s, msgs)
            self.observed = s

    def _own_blocks(self, s: int, msgs: list[Message]) -> dict[int, Block]:
        """Each own tree edge's block: the union of the rows behind it, from the core's
        per-destination messages (taken as they are where one message holds exactly those
        rows, the usual case of a one-hop neighbour)."""
        shape = tuple([(m.dest, m.rows) for m in msgs])
        plan = self._own_index.get(shape)
        if plan is None:
            plan = self._own_index[shape] = self._own_plan(msgs)
        me, kind = self.id, msgs[0].kind
        allv: Array | None = None
        out = {}
        for v, rows, how in plan:
            if type(how) is int:  # one message carries exactly these rows
                vals = msgs[how].values
            else:
                if allv is None:
                    allv = np.concatenate([m.values for m in msgs])
                vals = allv[how]
            out[v] = Block(kind, me, s, rows, vals)
        return out

    def _own_plan(self, msgs: list[Message]) -> list[tuple[int, tuple[int, ...], int | Index]]:
        """Each own tree edge ``(child, its rows, where its values come from)``: a message's
        index, or positions in the concatenation of all messages' values."""
        me = self.id
        at: dict[int, int] = {}
        n = 0
        for m in msgs:
            for r in m.rows:
                at.setdefault(r, n)
                n += 1
        plan: list[tuple[int, tuple[int, ...], int | Index]] = []
        for v in self.own_children:
            want = self.rows[me][(me, v)]
            exact = [q for q, m in enumerate(msgs) if m.rows == want]
            if exact or not want:  # a full estimate (no rows) is the same on every edge
                plan.append((v, want, exact[0] if exact else 0))
            else:
                plan.append((v, want, np.asarray([at[r] for r in want], dtype=np.intp)))
        return plan

    def _valid(self, src: int, b: Bundle) -> str | None:
        """Why this edge cannot carry ``b`` (a kind of :mod:`fdo.engine.badmsg`), or None.

        A bundle is carried when every block is of an origin whose tree crosses ``src ->
        self``, with that edge's rows, in (origin, sample) order without repeats, no newer than
        the bundle and not one this agent has used already; samples rising on the link.
        """
        if src not in self._in_set:
            return "unknown_edge"
        last = self._last.get(src, -1)
        if b.sample <= last:
            return "duplicate" if b.sample == last else "reordered"
        if b.sample > max(self.observed, self.k) + HORIZON:  # would shut the link for good
            return "future"
        prev = (-1, -1)
        origins, k = self.origins, self.k
        for x in b.blocks:
            o = origins.get(x.origin)
            if o is None or o.src != src:
                return "unknown_origin"
            if x.kind != o.kind or x.rows != o.in_rows or x.values.size != o.size:
                return "shape"
            s = x.sample
            if s > b.sample:
                return "future"
            if s < o.start or s < b.sample - HORIZON:
                return "stale"
            if (x.origin, s) <= prev:  # senders sort their blocks
                return "duplicate" if (x.origin, s) == prev else "reordered"
            prev = (x.origin, s)
            # Already used at its (fixed) arrival step, and not awaited as late: stored, it
            # would never leave.
            if (
                o.arrival is not None
                and s + o.arrival < k
                and s not in self.inbound[x.origin].missed
            ):
                return "stale"
        return None

    def on_link(self, src: int, b: Bundle, nbytes: int) -> None:
        """A bundle arrived on ``src -> self``: netem, then deliver or queue every block.

        A bundle that this edge cannot carry (:meth:`_valid`) is counted in :attr:`bad` and by
        kind in :attr:`bad_kinds`, and dropped whole, so it never enters the traffic counts.
        """
        me = self.id
        fault = self._valid(src, b)
        if fault is not None:
            self.bad += 1
            self.bad_kinds["link." + fault] += 1
            return
        a = b.sample
        self._last[src] = a
        delay, lost, lag = self.hops.transit(src, me, a)
        self.edges[src].add(b.floats, nbytes, lost)
        self.netem_rows.append((src, me, a, delay, lost))
        if lag is None:  # lost
            return
        A = a + lag  # = due_sample(a, delay, dt)
        F = A + 1 if (a == A and src > me) else A
        # A block due to leave with a bundle already sent (wall clock, late) leaves with the
        # next one: queued at the next tick, so that flush only ever takes one tick's blocks.
        Q = max(F, self.flushed + 1)
        for x in b.blocks:
            o = self.origins[x.origin]
            if o.my_rows is not None:
                vals = x.values if o.my_take is None else x.values[o.my_take]
                self._deliver(Message(x.kind, x.origin, me, x.sample, o.my_rows, vals), A)
            if o.children:
                if o.event:  # nothing to tick off: the watermark says when all is in
                    pass
                elif self.flushed < F:  # else late: not counted as in for its own tick
                    self.relays[x.origin].got.add(x.sample)
                q = self._queued.setdefault(Q, {})
                for (v, rows, _), take in zip(o.children, o.child_take, strict=True):
                    if take is None:  # the child gets every row: the block as it arrived
                        y = x
                    else:
                        vals = x.values[take] if take.size else x.values
                        y = Block(x.kind, x.origin, x.sample, rows, vals)
                    q.setdefault(v, []).append(y)
                self.relayed += 1

    def _deliver(self, m: Message, A: int) -> None:
        inb = self.inbound[m.origin]
        if inb.event:  # used from its due sample A on (at the next step if that has passed)
            heapq.heappush(inb.due, (A, m.sample))
            inb.arrived[m.sample] = m
        elif m.sample in inb.missed:  # it was needed at a step that has already run
            inb.missed.discard(m.sample)
            self.late += 1
            self._late.append(m)
        else:
            inb.arrived[m.sample] = m

    # --- sending ----------------------------------------------------------------------------

    def _advance(self, e: _Expect, k: int, use_forward: bool) -> None:
        """Move the samples whose (arrival or forward) tick is ``<= k`` into ``e.now``."""
        if e.event:  # only what has arrived is in e.due
            pass
        elif e.offset is not None:
            lag = e.offset[1] if use_forward else e.offset[0]
            while e.next_s <= k - lag:
                e.now.append(e.next_s)
                e.next_s += e.period
            return
        else:
            if e.next_s <= k:
                self._schedule(e, k, use_forward)
            if e.upto < k:  # a block never arrives before it is sent: no tick below next_s
                ticks, now = e.ticks, e.now
                for t in range(e.upto + 1, k + 1):
                    got = ticks.pop(t, None)
                    if got is not None:
                        now.extend(got)
                e.upto = k
            return
        while e.due and e.due[0][0] <= k:
            e.now.append(heapq.heappop(e.due)[1])

    def _schedule(self, e: _Expect, k: int, use_forward: bool) -> None:
        """File the samples from ``e.next_s`` to the end of ``k``'s hop-table block (shifted
        by ``e.phase``) under the tick each is due at (in order of sample within a tick, as a
        heap of ``(tick, sample)`` would give them)."""
        end = ((k + e.phase) // BLOCK + 1) * BLOCK - e.phase
        ss = np.arange(e.next_s, end, e.period)
        A, F = self.hops.timings(e.path, ss)
        ticks = e.ticks
        for s, t in zip(ss.tolist(), (F if use_forward else A).tolist(), strict=True):
            if t >= 0:  # else lost on the way
                got = ticks.get(t)
                if got is None:
                    ticks[t] = [s]
                else:
                    got.append(s)
        e.next_s = int(ss[-1]) + e.period

    def can_flush(self) -> bool:
        """Virtual time: the next sample's own rows are made and every block due to be
        relayed with them is in."""
        a = self.flushed + 1
        if self.observed < a:
            return False
        me = self.id
        for r in self.relays.values():
            if r.event:
                src = r.path[-2]
                if a >= self.watch[src][1] and not self._watermark_ok(src, a - (src > me)):
                    return False
                continue
            self._advance(r, a, use_forward=True)
            if r.now and not r.got.issuperset(r.now):
                return False
        return True

    def flush(self) -> list[Forward]:
        """Send the next sample's bundles: own rows plus every queued block due by then."""
        a = self.flushed + 1
        self.flushed = a
        for r in self.relays.values():
            self._advance(r, a, use_forward=True)
            if r.now:
                r.got.difference_update(r.now)
                r.now = []
        own = self._own.pop(a, None)
        due = self._queued.pop(a, None)
        if due is None and not self.marks:  # own rows only, the usual case: one block each
            if own is None:
                return []
            seqs, t_a = self.seq, a * self.dt
            sent = []
            for v, block in own.items():  # in out_links order (both sorted)
                sent.append(Forward(v, Bundle(a, seqs[v], (block,)), t_a))
                seqs[v] += 1
            return sent
        if own is None and due is None and not any(self._marker_due(v, a) for v in self.marks):
            return []  # nothing to send, not even a watermark
        out = []
        release = a * self.dt
        for v in self.out_links:
            blocks = due.get(v, []) if due is not None else []
            ob = own.get(v) if own is not None else None
            if ob is not None:
                blocks.append(ob)
            if not blocks and not self._marker_due(v, a):
                continue
            if len(blocks) > 1:
                blocks.sort(key=lambda x: (x.origin, x.sample))
            seq = self.seq[v]
            self.seq[v] = seq + 1
            out.append(Forward(v, Bundle(a, seq, tuple(blocks)), release))
        return out

    def _marker_due(self, v: int, a: int) -> bool:
        """Whether the link ``self -> v`` carries a bundle at ``a`` even with nothing due: a
        link of event-triggered rows, at ``a = 0 mod H`` or the run's last sample."""
        mk = self.marks.get(v)
        return mk is not None and a >= mk[1] and (a % mk[0] == 0 or a == self.end)

    def complete(self, K: int) -> bool:
        """Every bundle of samples ``< K`` on the links of event-triggered rows is in (their
        count is not known in advance; the bundle of the last sample ``K - 1`` always comes)."""
        return all(self._watermark_ok(src, K - 1) for src in self.watch)

    def expected_in(self, K: int) -> dict[int, int]:
        """Bundles that will cross each in-edge for samples ``< K``, as the receiver counts them.

        The sender ``src`` sends a bundle at sample ``a`` when it has a block to send: its
        own rows (``a >= start``, every ``period``-th sample) or a block relayed at ``a``. A
        process waits for these before reporting, so that nothing still in flight is missing
        from its counts. Event-triggered origins are not counted here (:meth:`complete`).
        """
        me = self.id
        out: dict[int, int] = {}
        for src in self.in_links:
            ticks: set[int] = set()
            for j, t in self.rows.items():
                if (src, me) not in t:
                    continue
                f0 = next(f for f in self.flows if f.origin == j)
                start, period = f0.start, f0.period
                if f0.heartbeat:
                    continue
                if j == src:
                    ticks.update(range(start, K, period))
                    continue
                path = self._path(j, src)
                _, fwd = self.hops.timings(path, np.arange(start, K, period), keep=False)
                ticks.update(fwd[(fwd >= 0) & (fwd < K)].tolist())
            out[src] = len(ticks)
        return out

    # --- stepping ---------------------------------------------------------------------------

    def missing(self, k: int) -> int:
        """Blocks due by sample ``k`` that have not arrived (0 means step ``k`` may run)."""
        n = 0
        for inb in self.inbound.values():
            if inb.event:
                src = inb.path[-2]
                n += k >= self.watch[src][1] and not self._watermark_ok(src, k)
                continue
            self._advance(inb, k, use_forward=False)
            arrived = inb.arrived
            for s in inb.now:
                if s not in arrived:
                    n += 1
        return n

    def ready(self) -> bool:
        """The next sample's output and every block due by then are here."""
        return self.observed >= self.k and self.missing(self.k) == 0

    def step(self) -> tuple[int, Array]:
        """Run the core's estimate for the next sample with the blocks due by then.

        Blocks still missing (only a wall clock steps without them) are remembered: if one
        comes later it is counted as late and handed to the core at the next step.
        """
        k = self.k
        inbox: list[Message] = self._late
        self._late = []
        for inb in self.inbound.values():
            self._advance(inb, k, use_forward=False)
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
