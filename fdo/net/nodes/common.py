"""What every node process shares: an event queue, process hygiene, real-time scheduling.

Its command line is :class:`fdo.net.nodeargs.NodeArgs`.

Real time (wall clock): :func:`realtime_start` runs before the node opens its Zenoh session,
so that every thread Zenoh starts inherits the process's scheduling: SCHED_FIFO at the
priority the launcher asks for in ``$FDO_RT_PRIORITY`` (root or CAP_SYS_NICE; refused, the
node says so in its log and runs as before), and a 1 us timer slack (the default 50 us blurs
every sleep). :func:`settle` freezes what start-up allocated out of the garbage collector's
reach, so a collection in the run never walks the modules and the plan.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import queue
import resource
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import psutil

from fdo import compiled
from fdo.engine.record import ProcessStats
from fdo.net.transport import Transport, ZenohOptions
from fdo.net.zygote import PROFILE_ENV

if TYPE_CHECKING:
    from fdo.config.scenario import Scenario

#: The SCHED_FIFO priority a node asks for (set by the launcher in wall clock; unset: none).
REALTIME_ENV = "FDO_RT_PRIORITY"
#: The highest priority a run may ask for: Linux's SCHED_FIFO tops at 99, the plant asks one up.
RT_MAX = 98
#: The sample a restarted agent's process starts its new life at (set by the launcher on a
#: scheduled restart; unset: the run's start). It waits only for the links of that sample's
#: plan: a peer gone by then never listens.
LIFE_ENV = "FDO_LIFE_START"


class Events:
    """One queue that every Zenoh callback feeds and the node's own thread drains.

    Callbacks only enqueue (they must not call Zenoh); SIGINT and SIGTERM enqueue a stop.
    """

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
        self.stopping = False

    def put(self, kind: str, key: str, data: bytes) -> None:
        self.q.put((kind, key, data))

    def handler(self, kind: str) -> Any:
        return lambda key, data: self.q.put((kind, key, data))

    def get(self, timeout: float) -> tuple[str, str, bytes] | None:
        try:
            return self.q.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def install_signals(self) -> None:
        def on_signal(signum: int, frame: object) -> None:
            self.stopping = True
            self.q.put(("signal", signal.Signals(signum).name, b""))

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)


def realtime_start(role: str, offset: int = 0) -> str:
    """Ask for real-time scheduling and tight timers; returns the policy this process got.

    SCHED_FIFO at priority ``$FDO_RT_PRIORITY + offset`` if it is set: a runnable node then
    preempts every ordinary process, so other load on the host cannot delay a sample (the
    kernel still keeps 5 % of each second for ordinary processes, ``sched_rt_runtime_us``).
    Equal FIFO priorities never preempt each other, so the plant asks one above the agents
    (its tick is the clock); the recorder asks the agents' priority (one below, it was seen to
    never complete a run). Call it before opening the Zenoh session: threads inherit the
    policy of the thread that starts them.
    """
    with contextlib.suppress(OSError, AttributeError):  # 1 us timer slack (PR_SET_TIMERSLACK)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(29, 1000)
    want = os.environ.get(REALTIME_ENV, "")
    if not want:
        return "other"
    try:
        prio = max(1, int(want) + offset)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (ValueError, OSError, AttributeError) as e:
        why = f"SCHED_FIFO {want}: {(e.strerror if isinstance(e, OSError) else None) or e}"
        _SCHEDULING[:] = ["other", why]
        log(role, f"note: real-time scheduling refused ({why}); running as usual")
        return "other"
    _SCHEDULING[:] = [f"fifo:{prio}", None]
    return f"fifo:{prio}"


#: What :func:`realtime_start` got (``[scheduling, why refused]``), for the process's stats.
_SCHEDULING: list[str | None] = ["other", None]


def realtime_stop() -> None:
    """This thread back to ordinary scheduling (before long CPU-bound work, e.g. the figures)."""
    with contextlib.suppress(OSError, AttributeError):
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def settle() -> None:
    """After start-up: collect once, then keep everything alive now out of later collections."""
    gc.collect()
    gc.freeze()


def die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when the launcher that spawned it dies (no orphans)."""
    parent = os.environ.get("FDO_PARENT_PID")
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        return
    if os.getppid() != int(parent):  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


#: A file a node touches once its liveliness token is declared (a container healthcheck).
READY_ENV = "FDO_READY_FILE"


def declare_alive(tr: Transport, key: str) -> None:
    """Declare this node's liveliness token, then mark it ready for healthchecks."""
    tr.token(key)
    mark_ready()


def mark_ready() -> None:
    """Touch ``$FDO_READY_FILE`` if it is set (``fdo compose`` sets it; nothing else needs it)."""
    path = os.environ.get(READY_ENV)
    if path:
        Path(path).touch()


def process_stats(t_start: float) -> ProcessStats:
    """CPU seconds, peak and current RSS, unique memory and wall seconds of this process."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    me = psutil.Process()
    try:
        uss: float | None = me.memory_full_info().uss / 2**20
    except (psutil.Error, AttributeError):  # no smaps here (not Linux, or no permission)
        uss = None
    return ProcessStats(
        cpu_seconds=ru.ru_utime + ru.ru_stime,
        max_rss_mb=ru.ru_maxrss / 1024.0,
        rss_mb=me.memory_info().rss / 2**20,
        wall_seconds=time.time() - t_start,
        uss_mb=uss,
        scheduling=_SCHEDULING[0] or "other",
        refused=_SCHEDULING[1],
        core=compiled.core(),
    )


def log(role: str, msg: str) -> None:
    t = time.time()
    stamp = time.strftime("%H:%M:%S", time.localtime(t)) + f".{int(t * 1000) % 1000:03d}"
    print(f"{stamp} [{role}] {msg}", file=sys.stderr, flush=True)


#: The Zenoh lease (ms) of every process of a run with a fault schedule. A peer that stops
#: answering (SIGSTOP, a partition) is dropped, and its liveliness token with it, within
#: about one lease (0.79 s measured at 1 s, docs/network.md); a killed one as soon as its
#: connection closes. Keep-alives go every lease / 4: 4 tiny messages per second per link.
FAULT_LEASE_MS = 800
#: Through a router: a token gone is taken for an agent's loss only if this session still has
#: the router this long after (s); the router's own loss takes every token, and the session
#: may report some of them before it drops the router.
ROUTER_SETTLE = 0.05


def fault_lease(sc: Scenario, zopts: ZenohOptions) -> ZenohOptions:
    """``zopts`` with the fault lease when the scenario schedules faults (else unchanged)."""
    if sc.faults:
        zopts.lease_ms = min(zopts.lease_ms, FAULT_LEASE_MS)
    return zopts


class ThreadProfiles:
    """CPU profiles of the threads Zenoh calls back on (``$FDO_PROFILE_DIR``; the zygote
    profiles only a node's main thread, and an agent's inputs are handled on others).

    ``wrap(fn)`` profiles every call of ``fn`` per calling thread; :meth:`dump` writes one
    pstats file per thread, ``<dir>/<label>-cb<n>.prof``. Without the variable both are
    no-ops and ``wrap`` returns ``fn`` itself.
    """

    def __init__(self, label: str) -> None:
        self.dir = os.environ.get(PROFILE_ENV)
        self.label = label
        self._profiles: dict[int, Any] = {}

    def wrap(self, fn: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
        if not self.dir:
            return fn
        import cProfile
        import threading

        def on(key: str, data: bytes) -> None:
            p = self._profiles.get(threading.get_ident())
            if p is None:
                # CPU time of this thread: wall time would count every wait for the GIL.
                p = self._profiles[threading.get_ident()] = cProfile.Profile(time.thread_time)
            p.enable()
            try:
                fn(key, data)
            finally:
                p.disable()

        return on

    def dump(self) -> None:
        for n, p in enumerate(self._profiles.values()):
            p.dump_stats(f"{self.dir}/{self.label}-cb{n}.prof")
