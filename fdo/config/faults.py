"""The scenario's fault schedule: ``[[fault]]`` tables, checked with one-line errors.

.. code-block:: toml

    [[fault]]
    at = 2.0            # plant time, s (a whole multiple of plant.dt, inside the run)
    action = "kill"     # kill (SIGKILL) | stop (SIGSTOP) | cont (SIGCONT) | restart
    target = "agent 2"  # "agent N" | "plant" | "recorder" | "router"

A fault happens at sample ``k = at / dt``: the target is gone from that sample on (``kill``,
``stop``) or back from it (``cont``, ``restart``). The schedule is sorted by time (ties keep
the file's order), so every process reading the same file acts on the same schedule.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fdo.errors import InputError

__all__ = ["ACTIONS", "FAULT_SCHEMA", "PROCESSES", "Fault", "alive_at", "lifetimes", "parse_faults"]

ACTIONS = ("kill", "stop", "cont", "restart")
#: Targets other than an agent.
PROCESSES = ("plant", "recorder", "router")
FAULT_SCHEMA: list[dict[str, str]] = [{"at*": "num", "action*": "str", "target*": "str"}]


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``action`` on ``target`` at plant time ``at`` (sample ``k``).

    ``agent`` is the target agent's id, or ``None`` for the plant, recorder or router.
    """

    at: float
    k: int
    action: str
    target: str
    agent: int | None

    @property
    def leaves(self) -> bool:
        """The target stops taking part from sample ``k`` on (kill, stop)."""
        return self.action in ("kill", "stop")

    def to_dict(self) -> dict[str, Any]:
        return {"at": self.at, "action": self.action, "target": self.target}


def _target(raw: str, N: int, fld: str, src: str) -> int | None:
    t = raw.strip()
    if t in PROCESSES:
        return None
    head, _, num = t.partition(" ")
    if head == "agent" and num.strip().isdigit() and 1 <= int(num) <= N:
        return int(num)
    raise InputError(
        f'expected "agent N" with N in 1..{N}, or one of {", ".join(PROCESSES)}, found {raw!r}',
        source=src,
        field=fld,
    )


def parse_faults(
    tables: list[dict[str, Any]], N: int, duration: float, dt: float, src: str
) -> tuple[Fault, ...]:
    """The checked fault schedule of a scenario (the schema has checked the types).

    Parameters
    ----------
    tables : the ``[[fault]]`` tables as parsed.
    N : number of agents (a target ``"agent N"`` must exist).
    duration, dt : the run (``at`` in ``(0, duration)``, a whole multiple of ``dt``).
    src : the file, for the error line.

    Returns
    -------
    The faults sorted by ``at`` (stable).

    Raises
    ------
    InputError
        One line naming ``fault[i].<field>``: an unknown action or target, ``at`` outside the
        run or off the sample grid, a ``cont`` of a target that is not stopped, a ``kill`` of
        one that is already gone, or a fault of the plant followed by anything.
    """
    out: list[tuple[Fault, int]] = []
    for i, t in enumerate(tables, 1):
        fld = f"fault[{i}]"
        at = float(t["at"])
        if not 0 < at < duration:
            raise InputError(
                f"expected a time in (0, plant.duration = {duration:g}), found {at:g}",
                source=src,
                field=f"{fld}.at",
            )
        k = round(at / dt)
        if not math.isclose(k * dt, at, rel_tol=1e-9, abs_tol=1e-12):
            raise InputError(
                f"expected a whole multiple of plant.dt = {dt:g}, found {at:g} = {at / dt:g} dt",
                source=src,
                field=f"{fld}.at",
            )
        action = str(t["action"])
        if action not in ACTIONS:
            raise InputError(
                f"expected one of {', '.join(ACTIONS)}, found {action!r}",
                source=src,
                field=f"{fld}.action",
            )
        target = str(t["target"])
        agent = _target(target, N, f"{fld}.target", src)
        name = f"agent {agent}" if agent is not None else target.strip()
        out.append((Fault(at, k, action, name, agent), i))
    out.sort(key=lambda fi: fi[0].k)
    _check_sequence(out, src)
    return tuple(f for f, _ in out)


#: What each action needs its target to be, and what it leaves it.
_NEEDS = {"kill": ("up", "stopped"), "stop": ("up",), "cont": ("stopped",)}
_AFTER = {"kill": "dead", "stop": "stopped", "cont": "up", "restart": "up"}


def _check_sequence(faults: list[tuple[Fault, int]], src: str) -> None:
    """Each target's actions must make sense in time order (a state machine per target)."""
    state: dict[str, str] = {}  # target -> "up" | "stopped" | "dead" | "ended" (the plant)
    for f, i in faults:
        fld = f"fault[{i}].action"
        s = state.get(f.target, "up")
        if state.get("plant") == "ended":
            raise InputError(
                "expected no fault after the plant is gone (the run ends there)",
                source=src,
                field=fld,
            )
        if s not in _NEEDS.get(f.action, (s,)):
            raise InputError(
                f"expected an action that fits {f.target} being {s} at {f.at:g} s, found "
                f"{f.action!r}",
                source=src,
                field=fld,
            )
        ends = f.target == "plant" and f.action == "kill"
        state[f.target] = "ended" if ends else _AFTER[f.action]


def lifetimes(faults: Sequence[Fault], agent: int, K: int) -> list[tuple[int, int]]:
    """The sample ranges ``[a, b)`` in which ``agent``'s process runs (by the schedule).

    A ``kill`` or ``stop`` at ``k`` ends a life at ``k``; a ``restart`` or ``cont`` at ``k``
    starts one (with fresh kernel filters: a frozen process's filters missed samples too).
    """
    out: list[tuple[int, int]] = []
    start: int | None = 0
    for f in faults:
        if f.agent != agent:
            continue
        if f.leaves and start is not None:
            out.append((start, f.k))
            start = None
        elif not f.leaves and start is None:
            start = f.k
    if start is not None and start < K:
        out.append((start, K))
    return [(a, b) for a, b in out if b > a]


def alive_at(faults: Sequence[Fault], agent: int, k: int) -> bool:
    """Whether ``agent``'s process runs at sample ``k`` by the schedule."""
    return any(a <= k < b for a, b in lifetimes(faults, agent, k + 1))
