"""The fault runner: carries out a scenario's ``[[fault]]`` schedule on a swarm's processes.

It watches the agents' progress and the plant's start, decides when each fault is due, and
acts through the swarm's own methods (:meth:`Swarm.signal`, :meth:`Swarm.replace`); what it
carried out it hands to the recorder once, with each fault's place in the schedule
(:meth:`FaultRunner.carried_out`).
"""

from __future__ import annotations

import signal
import time
from typing import Any

from fdo.config.faults import Fault
from fdo.net.protocol import ProtocolError, unpack
from fdo.net.supervise import Swarm
from fdo.net.transport import Transport


class FaultRunner:
    """Carries out the scenario's ``[[fault]]`` schedule on the swarm's processes.

    Virtual clock: an agent to be killed or stopped at sample ``k`` first hands over every
    sample before ``k`` and says so (a ``parked`` progress message with the bundles it sent
    per out-link); once its out-neighbours report (progress) that they hold every one, it
    gets SIGKILL (SIGSTOP), so what it sent is a function of the schedule alone and the run
    stays bit-identical to ``fdo simulate``. Wall clock: the signal goes at plant time ``at``
    (``t0 + at``, from the plant's start message).
    """

    def __init__(self, sw: Swarm) -> None:
        self.sw = sw  # read here; changed only through its methods
        self.pending = list(sw.sc.faults)
        self.parked: dict[int, int] = {}  # agent -> the sample it is parked at
        self.sent: dict[int, dict[int, int]] = {}  # parked agent -> bundles sent per out-link
        self.got: dict[tuple[int, int], int] = {}  # (src, dst) -> bundles dst has received
        #: The newest sample any agent reports stepped (virtual: plant time without the
        #: recorder's status, which a stopped or restarting recorder does not send).
        self.k_stepped = -1
        self.t0: float | None = None
        #: What was carried out, when (wall time), with the fault's place in the schedule.
        self.done: list[dict[str, Any]] = []

    def subscribe(self, tr: Transport) -> None:
        tr.subscribe(self.sw.keys.progress("*"), self._on_progress)
        tr.subscribe(self.sw.keys.ctl, self._on_ctl)

    def _on_progress(self, key: str, data: bytes) -> None:  # Zenoh thread: no Zenoh calls
        try:
            d = unpack(data, "progress")
            i = int(d["i"])
            self.k_stepped = max(self.k_stepped, int(d["k"]))
            for src, n in d["edges"].items():
                self.got[(int(src), i)] = int(n)
            if "parked" in d:
                self.sent[i] = {int(v): int(n) for v, n in d["sent"].items()}
                self.parked[i] = int(d["parked"])
        except (ProtocolError, KeyError, ValueError, TypeError):
            return

    def _on_ctl(self, key: str, data: bytes) -> None:  # Zenoh thread: no Zenoh calls
        try:
            d = unpack(data, "ctl")
            if d.get("cmd") == "start" and self.t0 is None:
                self.t0 = float(d["t0"])
        except (ProtocolError, KeyError, ValueError, TypeError):
            return

    def carried_out(self) -> list[dict[str, Any]]:
        """What was done and when, in plant time (``signalled_at``; ``None`` before t0), each
        with ``fault``, its place in the scenario's schedule (0-based).

        For the plant, recorder and router also what the launcher's own session saw (wall
        clock): ``detected_at``, its first token change after the signal (a router loss
        takes every token), and ``back_at``, the first token back after a restart.
        """
        t0 = self.t0 if self.sw.opts.clock == "wall" else None  # virtual: no plant time
        out = []
        for d in self.done:
            e = {k: v for k, v in d.items() if k != "t"}
            e["signalled_at"] = d["t"] - t0 if t0 is not None else None
            if t0 is not None and d["target"] in ("plant", "recorder", "router"):
                role = None if d["target"] == "router" else d["target"]
                up = d["action"] not in ("kill", "stop")
                seen = [
                    t
                    for r, _, u, t in self.sw.alive_log
                    if t >= d["t"] and u == up and r in (role or r,) and r != "launcher"
                ]
                e["detected_at" if not up else "back_at"] = min(seen) - t0 if seen else None
            out.append(e)
        return out

    def nap(self, idle: float) -> float:
        """How long the launcher may sleep: up to the next wall-clock fault (1 ms early)."""
        if self.pending and self.t0 is not None and self.sw.opts.clock == "wall":
            return max(0.0005, min(idle, self.t0 + self.pending[0].at - time.time()))
        return idle

    def poll(self) -> None:
        """Carry out every fault that is due now."""
        while self.pending and self._due(self.pending[0]):
            f = self.pending.pop(0)
            self._apply(f, len(self.sw.sc.faults) - len(self.pending) - 1)

    def ended(self) -> str | None:
        """Why the run cannot go on after a scheduled fault of a process it needs, or None.

        The plant is the clock: its loss ends the run. The recorder writes the run and in
        router mode every link goes through the router: their loss ends it unless the
        schedule restarts them (a restarted recorder replays its journal and is sent what the
        nodes still hold; clients reconnect to a restarted router).
        """
        back = {f.target for f in self.pending if f.action == "restart"}
        for d in self.done:
            if d["target"] in back or self.sw.procs_by_name(d["target"]).fault != "killed":
                continue
            if d["action"] == "kill" and d["target"] in ("plant", "recorder", "router"):
                at = d["at"]
                return {
                    "plant": f"the plant was killed at plant time {at:g} s as scheduled: the "
                    "run ends there (no plant, no samples; nothing is written)",
                    "recorder": f"the recorder was killed at plant time {at:g} s as scheduled "
                    "and not restarted: the run ends there (nothing is written)",
                    "router": f"the router was killed at plant time {at:g} s as scheduled and not "
                    "restarted: every link went through it, so the run ends there",
                }[d["target"]]
        return None

    def _due(self, f: Fault) -> bool:
        p = self.sw.find(f.target)
        if f.agent is None and f.action == "restart" and p is not None and p.fault == "killed":
            # Virtual: at once (no plant time without a recorder); wall: not before ``at``.
            gone = p.popen is not None and p.popen.poll() is not None
            if not gone or self.sw.opts.clock == "virtual":
                return gone
        if self.sw.opts.clock == "virtual" and f.agent is None:
            # Plant time from the recorder's status, or from the agents' progress (the plant
            # has published every sample an agent has stepped) while the recorder is frozen.
            t = max(float(self.sw.status.get("t", 0.0)), self.k_stepped * self.sw.sc.system.dt)
            return t >= f.at
        if self.sw.opts.clock == "virtual" and f.agent is not None and not f.leaves:
            # A new process as soon as the old one is gone: the plant holds sample k for it.
            # A stopped one is ended first (below): the schedule restarts its filters anyway.
            p = next(p for p in self.sw.procs if p.name == f.target)
            if p.fault == "stopped":
                return True
            return p.fault == "killed" and p.popen is not None and p.popen.poll() is not None
        if self.sw.opts.clock == "virtual" and f.agent is not None and f.leaves:
            # Parked, and every bundle it sent is in: killing it now loses nothing it sent.
            j = f.agent
            return self.parked.get(j) == f.k and all(
                self.got.get((j, v), 0) >= n for v, n in self.sent[j].items()
            )
        return self.t0 is not None and time.time() >= self.t0 + f.at

    def _apply(self, f: Fault, n: int) -> None:
        p = self.sw.find(f.target)
        if p is None or p.popen is None:
            return
        sig = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}.get(f.action)
        if f.action == "cont" and f.agent is not None and self.sw.opts.clock == "virtual":
            # Virtual time: the schedule gives a continued agent fresh filters at its sample,
            # as a restart (config/faults.py); the plant waits for a new process's token.
            self.sw.replace(p, f.k)
        elif sig is not None:
            self.sw.signal(p, sig, {"kill": "killed", "stop": "stopped", "cont": None}[f.action])
        elif f.action == "restart":
            self.sw.replace(p, f.k)
        self.done.append(
            {"fault": n, "at": f.at, "action": f.action, "target": f.target, "t": time.time()}
        )
