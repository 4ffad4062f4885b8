"""The scenario's ``[rate]`` section and ``[[agent]] send_every``: how often rows go out.

Kept apart from :mod:`fdo.config.scenario` (which calls :func:`rate_policies`) so that the
loader's edit stays one call; the rules themselves are :mod:`fdo.agent.rate`.
"""

from __future__ import annotations

from typing import Any

from fdo.agent.rate import MAX_HEARTBEAT, TRIGGERS, RatePolicy
from fdo.errors import InputError

__all__ = ["RATE_SCHEMA", "rate_policies"]

#: The ``[rate]`` table's keys (leaf kinds of the scenario schema).
RATE_SCHEMA = {
    "send_every": "int",
    "trigger": "str",
    "threshold": "num",
    "relative": "bool",
    "heartbeat": "int",
}


def _fail(src: str, fld: str, expected: str, found: object) -> InputError:
    return InputError(f"expected {expected}, found {found}", source=src, field=fld)


def rate_policies(doc: dict[str, Any], src: str) -> tuple[RatePolicy, ...]:
    """Each agent's :class:`~fdo.agent.rate.RatePolicy` from a parsed, schema-checked file.

    ``[rate]`` gives the defaults (``send_every``, ``trigger``, ``threshold``, ``relative``,
    ``heartbeat``); ``[[agent]] send_every`` overrides the period per agent.

    Parameters
    ----------
    doc : the scenario file as parsed (keys and leaf types already checked).
    src : the file name, for the error line.

    Returns
    -------
    One policy per agent, or ``()`` when every agent sends every sample (the paper).

    Raises
    ------
    InputError
        Naming the field: ``send_every`` and ``heartbeat`` not in range, an unknown
        ``trigger``, a negative ``threshold``.
    """
    rt = doc.get("rate", {})
    agents = doc.get("agent", [])
    trigger = rt.get("trigger", "periodic")
    if trigger not in TRIGGERS:
        raise _fail(src, "rate.trigger", f"one of {', '.join(TRIGGERS)}", repr(trigger))
    m = rt.get("send_every", 1)
    if m < 1:
        raise _fail(src, "rate.send_every", "an integer >= 1", m)
    thr = float(rt.get("threshold", 0.0))
    if not thr >= 0:
        raise _fail(src, "rate.threshold", "a number >= 0", thr)
    H = rt.get("heartbeat", RatePolicy.heartbeat)
    if not 1 <= H <= MAX_HEARTBEAT:
        raise _fail(src, "rate.heartbeat", f"an integer in 1..{MAX_HEARTBEAT} (samples)", H)
    rel = bool(rt.get("relative", False))
    out = []
    for i, ag in enumerate(agents, 1):
        mi = ag.get("send_every", m)
        if mi < 1:
            raise _fail(src, f"agent[{i}].send_every", "an integer >= 1", mi)
        if trigger == "event" and "send_every" in ag:
            raise _fail(src, f"agent[{i}].send_every", 'no period with rate.trigger = "event"', mi)
        out.append(RatePolicy(mi, trigger, thr, rel, H))
    if all(p.every_sample for p in out):
        return ()
    return tuple(out)
