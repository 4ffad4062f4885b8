"""``fdo swarm up``: plan, start every process, watch them, collect the run, tear down.

The run loop alone: the wiring is net/wiring.py, the processes net/supervise.py
(:class:`Swarm`), the fault schedule net/faultrun.py (:class:`FaultRunner`). With
``--router`` every process is a client of one ``fdo router``; with ``--netns`` (Linux, root)
every process, the router included, runs in a network namespace of its own with its own
address (net/netns.py), a client of the router over TCP across a bridge, with the command
lines of the compose services.

Any process dying, or Ctrl-C, stops all of them and the launcher exits non-zero naming the
process and its last output line.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from fdo.config.design import design
from fdo.config.scenario import Scenario
from fdo.engine.runspec import RunSpec, save_design
from fdo.errors import InputError, Interrupted, RunError
from fdo.net.faultrun import FaultRunner
from fdo.net.nodeargs import NodeArgs
from fdo.net.supervise import STOP_GRACE, Proc, Swarm, SwarmOptions, describe_exit
from fdo.net.wiring import Wiring, free_ports, peer_wiring, router_wiring, secure
from fdo.study.metrics import RunMetrics

__all__ = [
    "FaultRunner",
    "NodeArgs",
    "Proc",
    "Swarm",
    "SwarmOptions",
    "free_ports",
    "sigterm_interrupts",
    "swarm_up",
]


def _plan(sc: Scenario, out: Path, opts: SwarmOptions, run: str) -> tuple[NodeArgs, RunSpec]:
    """Design the plan and the run's decisions into ``out`` (plan.json, run.json); returns
    the command line every node shares and the decisions."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    plan_file, spec_file, spec = save_design(sc, design(sc), out, run, opts.clock, opts.method)
    na = NodeArgs(
        "agent",
        sc.path.resolve(),
        plan_file.resolve(),
        run,
        opts.clock,
        opts.method,
        spec=spec_file.resolve(),
        figures=opts.figures,
    )
    return na, spec


def _wire(sw: Swarm) -> Wiring:
    """The swarm's wiring for its options: peers, one router, or one namespace each."""
    sc, opts = sw.sc, sw.opts
    if opts.netns:
        w = sw.open_netns()
    elif opts.router:
        w = router_wiring(sc.system.N, free_ports(1)[0])
    else:
        w = peer_wiring(sc.system.adjacency, free_ports(sc.system.N + 2))
    if not opts.secure:
        return w
    net = sw.net
    hosts = {}
    if net is not None:  # a listener's certificate must name the address it is reached at
        hosts = {p: net.host(*p).address for p in w.by_process() if p[0] != "launcher"}
    return secure(w, sw.out / "secure", sw.keys, sc.system.adjacency, hosts)


def swarm_up(
    sc: Scenario,
    out: Path,
    opts: SwarmOptions,
    on_status: Callable[[Swarm], None] | None = None,
    on_session: Callable[[Swarm], None] | None = None,
) -> RunMetrics:
    """Run the whole swarm; returns its metrics (metrics.json). Raises RunError when a process
    fails. ``on_status`` is called with the swarm every poll of the run, ``on_session`` once
    the launcher's session is open and before the plant may start (:attr:`Swarm.on_session`)."""
    if opts.netns:
        # Kernel objects outlive a killed launcher: make SIGTERM unwind (and tear down) too.
        with sigterm_interrupts():
            return _swarm_up(sc, out, opts, on_status, on_session)
    return _swarm_up(sc, out, opts, on_status, on_session)


def _swarm_up(
    sc: Scenario,
    out: Path,
    opts: SwarmOptions,
    on_status: Callable[[Swarm], None] | None = None,
    on_session: Callable[[Swarm], None] | None = None,
) -> RunMetrics:
    for n, f in enumerate(sc.faults, 1):
        if f.target == "router" and not (opts.router or opts.netns):
            raise InputError(
                "expected a router to fault: run with --router (or --netns), found a peer swarm",
                source=str(sc.path),
                field=f"fault[{n}].target",
            )
        if f.target == "router" and opts.clock == "virtual":
            raise InputError(
                "expected --clock wall for a router fault (what is in flight when the router "
                "goes is lost, and virtual time waits for every message)",
                source=str(sc.path),
                field=f"fault[{n}].target",
            )
    sw = Swarm(sc, out, opts)
    sw.on_session = on_session
    sw.start_zygote()
    try:
        na, spec = _plan(sc, out, opts, sw.run)
        wiring = _wire(sw)
    except BaseException:
        sw.stop()
        raise
    faults = sw.faults = FaultRunner(sw)
    # failover: the plant time of a loss outside the schedule (Swarm.died)
    listeners = [faults.subscribe] if spec.scheduled or spec.failover else []
    limit = opts.run_timeout
    t_end = time.time() + opts.up_timeout + (limit or 0.0)
    seen, t_seen = _progress(sw, faults), time.time() + opts.up_timeout  # start-up has its own time
    try:
        sw.start(wiring, na, spec.failover, listeners)
        while sw.written is None or not sw.all_exited():
            time.sleep(faults.nap(0.05))
            if on_status is not None:
                on_status(sw)
            if sw.status.get("complete") and not sw.info_sent:
                sw.send_info(faults.carried_out())
            faults.poll()
            why = faults.ended()
            if why is not None:
                raise RunError(why)
            bad = sw.dead(faults.t0)
            if bad is not None:
                raise RunError(describe_exit(bad))
            now, now_seen = time.time(), _progress(sw, faults)
            if limit is not None and now > t_end:
                raise RunError(f"the run did not finish within {limit:g} s (see {out}/logs)")
            if now_seen != seen:
                seen, t_seen = now_seen, now
            elif limit is None and now > t_seen + opts.stall:
                raise RunError(
                    f"the run made no progress for {opts.stall:g} s (plant time "
                    f"{sw.status.get('t', 0.0):g} s of {sc.duration:g} s{_waiting(out)}; "
                    f"see {out}/logs)"
                )
            if sw.written is not None and not sw.all_exited():
                _wait_exit(sw, STOP_GRACE + 3.0)
    except KeyboardInterrupt:
        sw.stop()
        raise Interrupted(f"stopped all {len(sw.procs)} processes of run {sw.run}") from None
    finally:
        sw.stop()
    return RunMetrics.from_dict(json.loads((out / "metrics.json").read_text()))


def _progress(sw: Swarm, faults: FaultRunner) -> tuple[Any, ...]:
    """What moves while a run is alive: the plant's time, each agent's newest estimate, the
    recorder's completion and writing (from the recorder's status, every 0.5 s) and, with a
    fault schedule, the newest sample an agent reports stepped (the recorder may be down)."""
    st = sw.status
    agents = st.get("agents") or {}
    newest = tuple(sorted((str(a), v.get("k")) for a, v in agents.items() if isinstance(v, dict)))
    return st.get("t"), newest, st.get("complete"), sw.written, faults.k_stepped


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt here (main thread only): both end in one teardown."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _wait_exit(sw: Swarm, timeout: float) -> None:
    t_end = time.time() + timeout
    while time.time() < t_end and not sw.all_exited():
        time.sleep(0.02)


def _waiting(out: Path) -> str:
    """``"; the recorder still waits for ..."``: its newest such log line, if it wrote one."""
    try:
        lines = (out / "logs" / "recorder.log").read_text(errors="replace").splitlines()
    except OSError:
        return ""
    said = [ln.split("still waiting for ", 1)[1] for ln in lines if "still waiting for " in ln]
    return f"; the recorder still waits for {said[-1]}" if said else ""
