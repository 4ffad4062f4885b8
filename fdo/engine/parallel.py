"""The in-process engine's loop, and the same loop over several cores.

:meth:`Group.run` drives a group of agents sample by sample over its own in-memory bus: every
agent gets its output and emits its bundles, the bus delivers them hop by hop, every agent
steps with what is due. :func:`fdo.engine.inprocess.run_method` runs one group of every
agent. ``fdo simulate --workers W`` runs the ids ``1 .. N`` in ``W`` groups that cut few of the
run's links (:mod:`fdo.engine.partition`), the first in the calling process and each other
one in a child (``python -m fdo.engine.worker``); a bundle for an agent of another group
goes there as its fields and raw float64 bytes (:func:`_flat`), with its length on the wire
(:mod:`fdo.engine.wire`), which the receiver counts. It is not re-checked the way a bundle
off the network is: it was made by this run's own runtimes, and the strict decode was a
third of what a second group added to the run (0.5 s of 1.5 s at ``fdo generate 32``).
Nothing else is shared: a runtime's outcome is a pure function of the
bundles it is given, whatever order they come in (what a virtual-clock swarm relies on too),
so the run is bit-identical for any ``W``, and to the swarm.

**Between groups.** Each pair of groups shares a socket pair, driven without blocking from
the group's own thread (:class:`_Peers`), so two groups sending to each other never wait on
each other. A group sends what it produced for the others at the end of every sample
(a frame costs less than the waits that fewer frames make: one every 32 samples left a
32-agent run of 3 s 1.1 s of waiting here, against 0.2-0.6 s), whenever it must wait, and at
once to a group that says it waits; it waits only when one of
its agents cannot step without a bundle from another group. It stays within :data:`AHEAD`
samples of the slowest (a receiver drops a bundle more than
:data:`~fdo.engine.badmsg.HORIZON` samples ahead of it). At the end every group tells the
others it is done and keeps taking their bundles until all are: a bundle nobody needs any
more is still counted by its receiver, as in one process.
"""

from __future__ import annotations

import contextlib
import gc
import pickle
import selectors
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from fdo.agent.core import Method
from fdo.engine.badmsg import HORIZON
from fdo.engine.bus import Bus, PayloadSizes
from fdo.engine.driver import AgentDriver, Driver
from fdo.engine.epoch_driver import driver_for
from fdo.engine.hops import HopTable
from fdo.engine.membership import Schedule
from fdo.engine.partition import groups_of
from fdo.engine.record import AgentRecord
from fdo.engine.runtime import AgentRuntime, Forward
from fdo.engine.traffic import EdgeCount, NetemRow
from fdo.engine.wire import Block, Bundle, block_fields
from fdo.errors import RunError
from fdo.netem import Netem
from fdo.types import Array

__all__ = ["AHEAD", "Group", "GroupResult", "run_groups"]

#: Allocations between two collections of the youngest generation during a run (Python's
#: default is 700).
GC_YOUNG = 20_000
#: Samples a group may run ahead of the slowest other group.
AHEAD = HORIZON // 4
#: Seconds a group waits for a frame before it checks that its peers' processes still run.
_POLL = 1.0
#: Socket buffer sizes asked for (bytes): a frame of 32 samples' bundles fits at once.
_SOCKBUF = 1 << 22

Progress = Callable[[int], None]

_F8 = np.dtype("<f8")


def _flat(b: Bundle) -> list[Any]:
    """A bundle as msgpack takes it: ``[sample, seq, blocks]`` (the blocks as on the wire,
    :func:`~fdo.engine.wire.block_fields`)."""
    return [b.sample, b.seq, block_fields(b)]


def _unflat(f: list[Any]) -> Bundle:
    """The bundle :func:`_flat` made (values: read-only views of the bytes, as decoded)."""
    return Bundle(
        f[0],
        f[1],
        tuple(Block(k, o, s, tuple(r), np.frombuffer(v, _F8)) for k, o, s, r, v in f[2]),
    )


@contextlib.contextmanager
def few_collections() -> Iterator[None]:
    """The garbage collector for a run: what exists before it frozen, and a larger youngest
    generation while it lasts (both as they were after, unless something was frozen before).

    A run allocates millions of small objects that hold no cycles (bundles, blocks, messages,
    rows of counts); at Python's default the collector went through them 968 times in a
    3 s run of ``fdo generate 32``, 0.6 s of the engine's 9 s, and six of those passes went
    through everything alive, the run's arrays and tables included.
    """
    threshold, frozen = gc.get_threshold(), gc.get_freeze_count()
    gc.freeze()
    gc.set_threshold(max(GC_YOUNG, threshold[0]), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        if not frozen:  # else the caller's own freeze, which cannot be told apart: left so
            gc.unfreeze()


@dataclass
class GroupResult:
    """What one group's agents produced: their estimates and their runtimes' counts."""

    xhat: dict[int, Array] = field(default_factory=dict)
    agents: dict[int, AgentRecord] = field(default_factory=dict)
    edges: dict[int, dict[int, EdgeCount]] = field(default_factory=dict)
    netem_rows: dict[int, list[NetemRow]] = field(default_factory=dict)


class _Peers:
    """The sockets to the other groups, driven from the group's own thread without blocking.

    Frames are length-prefixed msgpack. A send is queued and written as far as the socket
    takes it; whenever the group reads, it writes what is still queued too, so two groups
    sending to each other at once never wait on each other (no reader thread: a thread would
    have to win the GIL from the group's loop first, 5 ms at a time).
    """

    def __init__(self, me: int, socks: dict[int, socket.socket]) -> None:
        self.me = me
        self.socks = socks
        self.sel = selectors.DefaultSelector()
        for g, sk in socks.items():
            sk.setblocking(False)
            for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
                with contextlib.suppress(OSError):
                    sk.setsockopt(socket.SOL_SOCKET, opt, _SOCKBUF)
            self.sel.register(sk, selectors.EVENT_READ, g)
        self._tx: dict[int, bytearray] = {g: bytearray() for g in socks}
        self._rx: dict[int, bytearray] = {g: bytearray() for g in socks}
        self.out: dict[int, list[tuple[int, int, int, list[Any]]]] = {g: [] for g in socks}
        self.progress = dict.fromkeys(socks, 0)  # the newest sample each peer has begun
        self.done: set[int] = set()
        self.closed: set[int] = set()
        self.results: dict[int, bytes] = {}
        self.waiting: set[int] = set()  # peers that wait on a bundle and have not had ours since

    def send(self, g: int, src: int, dst: int, nbytes: int, bundle: list[Any]) -> None:
        """Queue ``bundle`` (:func:`_flat`) for ``dst`` in group ``g``; ``nbytes``: its length
        on the wire."""
        self.out[g].append((src, dst, nbytes, bundle))

    def flush(self, k: int, waiting: bool = False) -> None:
        """Send every peer what it is owed, the sample this group is at and whether it waits."""
        self.waiting.clear()  # they have all this group has
        for g in self.socks:
            batch = self.out[g]
            self.out[g] = []
            self.tell(g, "b", k, waiting, batch)

    def tell(self, g: int, *frame: object) -> None:
        body = msgpack.packb(list(frame))
        self._tx[g] += len(body).to_bytes(4, "little") + body
        self._write(g)

    def _write(self, g: int) -> None:
        tx = self._tx[g]
        if not tx or g in self.closed:
            return
        try:
            n = self.socks[g].send(tx)
        except BlockingIOError:
            n = 0
        except OSError:  # the peer is gone: what it would have read no longer matters
            self.closed.add(g)
            tx.clear()
            return
        del tx[:n]
        mask = selectors.EVENT_READ | (selectors.EVENT_WRITE if tx else 0)
        self.sel.modify(self.socks[g], mask, g)

    def frames(self, block: bool, alive: Callable[[], None]) -> list[tuple[int, Any]]:
        """Frames in (``(peer, frame)``, ``None`` for a closed socket): at least one when
        ``block``; ``alive`` raises if a peer's process is gone."""
        got: list[tuple[int, Any]] = []
        while True:
            for key, ev in self.sel.select(_POLL if block and not got else 0):
                g = key.data
                if ev & selectors.EVENT_WRITE:
                    self._write(g)
                if ev & selectors.EVENT_READ:
                    self._read(g, got)
            if got or not block:
                return got
            alive()

    def _read(self, g: int, got: list[tuple[int, Any]]) -> None:
        sk, rx = self.socks[g], self._rx[g]
        try:
            chunk = sk.recv(_SOCKBUF)
        except BlockingIOError:
            return
        except OSError:
            chunk = b""
        if not chunk:
            self.sel.unregister(sk)
            self.closed.add(g)
            got.append((g, None))
            return
        rx += chunk
        at = 0
        while len(rx) - at >= 4:
            size = int.from_bytes(rx[at : at + 4], "little")
            if len(rx) - at - 4 < size:
                break
            try:
                got.append((g, msgpack.unpackb(rx[at + 4 : at + 4 + size])))
            except Exception as e:  # a garbled frame: the run cannot go on, say so
                got.append((g, ["error", f"unreadable frame from worker {g}: {e!r}"]))
            at += 4 + size
        del rx[:at]

    def close(self) -> None:
        """Write what is still queued (a peer may still read it), then close."""
        end = time.monotonic() + 10
        while any(self._tx[g] for g in self.socks if g not in self.closed):
            if time.monotonic() > end:
                break
            self.frames(False, lambda: None)
            for g in self.socks:
                self._write(g)
        self.sel.close()
        for sk in self.socks.values():
            sk.close()


@dataclass
class Group:
    """One group's agents and how it reaches the others (the calling process's or a child's)."""

    method: Method
    ids: list[int]
    Y: dict[int, Array]
    netem: Netem
    dt: float
    K: int
    n: int
    owner: dict[int, int]  # agent id -> its group
    me: int = 0
    #: A fault schedule's epochs (one group only): each agent an epoch driver.
    schedule: Schedule | None = None
    #: The samples run: ``K``, or fewer where the plant's end cuts the run short.
    end: int | None = None

    def run(
        self,
        peers: _Peers | None,
        progress: Progress | None = None,
        alive: Callable[[], None] = lambda: None,
    ) -> GroupResult:
        """Drive this group's agents through every sample (module docstring)."""
        with few_collections():
            return self._run(peers, progress, alive)

    def _run(
        self, peers: _Peers | None, progress: Progress | None, alive: Callable[[], None]
    ) -> GroupResult:
        drivers = self._drivers()
        end = self.K if self.end is None else self.end
        by_id = {d.rt.id: d for d in drivers}
        est = {i: np.full((self.K, self.n), np.nan) for i in self.ids}
        # Outputs as a list of rows (a 2-D index per sample costs more than the loop around it);
        # estimates written into each agent's (K, n) array.
        order = [(d, list(self.Y[d.rt.id]), est[d.rt.id]) for d in drivers]
        bus = Bus()
        sizes = PayloadSizes()
        owner, me = self.owner, self.me

        def post(src: int, fwds: Sequence[Forward]) -> None:
            if peers is None:  # one group: every link is on this bus
                bus.post(src, fwds)
                return
            for f in fwds:
                g = owner[f.dst]
                if g == me:
                    bus.post(src, (f,))
                else:
                    peers.send(g, src, f.dst, sizes(f.msg), _flat(f.msg))

        def drain() -> None:
            while (item := bus.pop()) is not None:
                src, dst, lm, nbytes = item
                d = by_id[dst]
                d.on_link(src, lm, nbytes)
                if d.pending:
                    post(dst, d.sends())

        def step_all() -> None:
            for d, _, xhat in order:
                for kk, x in d.steps():
                    xhat[kk] = x
                if d.pending:
                    post(d.rt.id, d.sends())

        def settle() -> None:  # before waiting: every step and delivery this group can do
            while True:
                step_all()
                if not bus:
                    return
                drain()

        def take(frames: list[tuple[int, Any]]) -> None:
            assert peers is not None
            for g, f in frames:
                if f is None:
                    if g not in peers.done:
                        raise RunError(f"engine worker {g} ended before the run did")
                    continue
                if f[0] == "b":
                    peers.progress[g] = f[1]
                    if f[2]:
                        peers.waiting.add(g)
                    for src, dst, nbytes, bundle in f[3]:
                        bus.arrived(src, dst, _unflat(bundle), nbytes)
                elif f[0] == "done":
                    peers.done.add(g)
                elif f[0] == "result":
                    peers.results[g] = f[1]
                elif f[0] == "error":
                    raise RunError(f"engine worker {g} failed:\n{f[1]}")
                else:
                    raise RunError(f"engine worker {g} sent a frame of unknown kind {f[0]!r}")
            drain()

        for k in range(end):
            if peers is not None:
                take(peers.frames(False, alive))
                if peers.waiting:
                    peers.flush(k)
                while min(peers.progress.values(), default=k) < k - AHEAD:
                    peers.flush(k, waiting=True)
                    take(peers.frames(True, alive))
            for d, y, _ in order:
                d.on_y(k, y[k])
                if d.pending:
                    post(d.rt.id, d.sends())
            drain()
            step_all()
            if peers is not None:
                while any(d.rt.k <= k for d in drivers):  # waits on another group's bundle
                    settle()
                    if all(d.rt.k > k for d in drivers):
                        break
                    peers.flush(k, waiting=True)
                    take(peers.frames(True, alive))
                peers.flush(k)
            if progress is not None and (k % 100 == 0 or k == end - 1):
                progress(k)
        if peers is not None:
            last = self.K - 1
            while not all(d.done and d.rt.flushed >= last for d in drivers):
                settle()
                if all(d.done and d.rt.flushed >= last for d in drivers):
                    break
                peers.flush(self.K, waiting=True)
                take(peers.frames(True, alive))
            peers.flush(self.K)
            for g in peers.socks:
                peers.tell(g, "done", me)
            while len(peers.done) < len(peers.socks):  # their last bundles are counted too
                take(peers.frames(True, alive))
            if me == 0:  # the caller: every other group's result, sent after its "done"
                while len(peers.results) < len(peers.socks):
                    take(peers.frames(True, alive))
            if any(d.pending for d in drivers) or bus:
                raise RuntimeError("an agent sent a bundle after it was done")
        stuck = [d.rt.id for d in drivers if not d.done]
        if stuck and end == self.K:  # every message due by k was sent by k: a bug
            raise RuntimeError(f"agents {stuck} could not step every sample")
        return GroupResult(
            xhat=est,
            agents={d.rt.id: d.record() for d in drivers},
            edges={d.rt.id: dict(d.edges()) for d in drivers},
            netem_rows={d.rt.id: d.netem_rows() for d in drivers},
        )

    def _drivers(self) -> list[Driver]:
        """One driver per agent of the group: over the schedule's epochs, or one runtime."""
        if self.schedule is not None:
            return [driver_for(self.schedule, i, self.K) for i in self.ids]
        flows = self.method.flows()
        hops = HopTable(self.netem, self.dt)
        return [
            AgentDriver(AgentRuntime(self.method.core(i), flows, self.netem, self.dt, hops), self.K)
            for i in self.ids
        ]


def run_groups(
    method: Method,
    Y: list[Array],
    netem: Netem,
    dt: float,
    K: int,
    n: int,
    workers: int,
    progress: Progress | None = None,
    schedule: Schedule | None = None,
    end: int | None = None,
) -> GroupResult:
    """Run every agent in ``workers`` groups (module docstring); their results merged.

    ``schedule``: a fault schedule's epochs, run in one group whatever ``workers`` says;
    ``end``: the samples run, where the plant's end comes before ``K``.
    """
    gs = groups_of(len(Y), 1 if schedule is not None else workers, method.flows())
    owner = {i: g for g, ids in enumerate(gs) for i in ids}

    def group(g: int) -> Group:
        Yg = {i: Y[i - 1] for i in gs[g]}
        return Group(method, gs[g], Yg, netem, dt, K, n, owner, g, schedule, end)

    if len(gs) == 1:
        return group(0).run(None, progress)
    pairs = {(a, b): socket.socketpair() for a in range(len(gs)) for b in range(a + 1, len(gs))}
    procs: dict[int, subprocess.Popen[bytes]] = {}
    mine: dict[int, socket.socket] = {}
    peers: _Peers | None = None
    try:
        for g in range(1, len(gs)):
            ends = {h: pairs[min(g, h), max(g, h)][int(g > h)] for h in range(len(gs)) if h != g}
            fds = ",".join(f"{h}:{sk.fileno()}" for h, sk in ends.items())
            procs[g] = subprocess.Popen(
                [sys.executable, "-m", "fdo.engine.worker", fds],
                pass_fds=[sk.fileno() for sk in ends.values()],
            )
        for (a, b), (sa, sb) in pairs.items():  # each child holds its own copies now
            if a == 0:
                mine[b] = sa
            else:
                sa.close()
            sb.close()
        for g, sk in mine.items():  # a child's first frame: its group, pickled
            job = pickle.dumps(group(g), protocol=pickle.HIGHEST_PROTOCOL)
            sk.sendall(len(job).to_bytes(4, "little") + job)

        def alive() -> None:
            for g, p in procs.items():
                if p.poll() is not None:
                    raise RunError(
                        f"engine worker {g} exited with code {p.returncode} before the run ended"
                    )

        peers = _Peers(0, mine)
        out = group(0).run(peers, progress, alive)
        for g in sorted(peers.results):
            res: GroupResult = pickle.loads(peers.results[g])
            out.xhat.update(res.xhat)
            out.agents.update(res.agents)
            out.edges.update(res.edges)
            out.netem_rows.update(res.netem_rows)
        return out
    finally:
        if peers is not None:
            peers.close()
        else:
            for sk in mine.values():
                sk.close()
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _recv_job(sk: socket.socket) -> Group:
    """The first frame on the socket to the caller: this child's group."""
    head = b""
    while len(head) < 4:
        more = sk.recv(4 - len(head))
        if not more:
            raise EOFError("the caller closed before sending a group")
        head += more
    size = int.from_bytes(head, "little")
    body = bytearray()
    while len(body) < size:
        more = sk.recv(min(size - len(body), _SOCKBUF))
        if not more:
            raise EOFError("the caller closed while sending a group")
        body += more
    job: Group = pickle.loads(body)
    return job


def child(fds: str) -> int:
    """A worker's life (``python -m fdo.engine.worker FDS``): its group, run; exit status."""
    socks = {
        int(h): socket.socket(fileno=int(fd)) for h, fd in (x.split(":") for x in fds.split(","))
    }
    job = _recv_job(socks[0])
    peers = _Peers(job.me, socks)
    try:
        res = job.run(peers)
        peers.tell(0, "result", pickle.dumps(res, protocol=pickle.HIGHEST_PROTOCOL))
    except Exception:
        for h in socks:
            peers.tell(h, "error", traceback.format_exc())
        return 1
    finally:
        peers.close()
    return 0
