"""Wire bytes per graph edge, measured below Zenoh from the kernel's TCP socket counters.

When every agent's Zenoh links mirror the graph (one TCP connection per pair of neighbours,
nothing brokered), the socket that agent ``a`` holds towards agent ``b`` carries exactly the
``a -> b`` traffic: ``bytes_sent`` on it (TCP payload: Zenoh framing, link messages, and the
session's own keep-alives and declarations) is the wire volume of edge ``a -> b``. ``ss -tinp``
reports those counters per socket with the owning process, which is all it takes.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass

_ADDR = re.compile(r"^\S+\s+\S+\s+(\S+)\s+(\S+)\s+users:\(\(\"[^\"]*\",pid=(\d+),")
_SENT = re.compile(r"bytes_sent:(\d+)")
_RECV = re.compile(r"bytes_received:(\d+)")

METHOD = (
    "per-link TCP counters (ss -tinp bytes_sent) of the socket each agent holds towards each "
    "neighbour; includes Zenoh framing, keep-alives and declarations"
)


@dataclass(frozen=True)
class Socket:
    local: str
    peer: str
    pid: int
    sent: int
    received: int


def parse_ss(text: str) -> list[Socket]:
    """Parse ``ss -tinpH`` output (a header line per socket, its counters on the next)."""
    out = []
    lines = text.splitlines()
    for head, info in zip(lines[::2], lines[1::2], strict=False):
        m = _ADDR.match(head.strip())
        s = _SENT.search(info)
        r = _RECV.search(info)
        if m:
            out.append(Socket(m[1], m[2], int(m[3]), int(s[1]) if s else 0, int(r[1]) if r else 0))
    return out


def available() -> bool:
    return shutil.which("ss") is not None


def snapshot() -> list[Socket]:
    res = subprocess.run(
        ["ss", "-tinpH", "state", "established"], capture_output=True, text=True, timeout=10
    )
    return parse_ss(res.stdout)


def agent_links(sockets: list[Socket], agent_pids: dict[int, int]) -> set[tuple[int, int]]:
    """Pairs ``(a, b)``, ``a < b``, of agent processes joined by an established TCP socket."""
    return {(min(a, b), max(a, b)) for a, b in per_edge(sockets, agent_pids)}


def per_edge(sockets: list[Socket], agent_pids: dict[int, int]) -> dict[tuple[int, int], int]:
    """``{(a, b): bytes a sent to b}`` over the sockets that join two agent processes.

    ``agent_pids`` maps pid -> agent id. A socket belongs to agent ``a`` by its pid; its peer
    is the agent owning the socket at the other end (matched by the address pair).
    """
    owner = {(s.local, s.peer): agent_pids.get(s.pid) for s in sockets}
    out: dict[tuple[int, int], int] = {}
    for s in sockets:
        a = agent_pids.get(s.pid)
        b = owner.get((s.peer, s.local))
        if a is not None and b is not None and a != b:
            out[(a, b)] = out.get((a, b), 0) + s.sent
    return out


#: Zenoh's framing per message on a TCP link, measured in peer mode with the per-link
#: counters above on the paper example (bytes_sent - payload over thousands of messages):
#: 20.2 B when every message leaves alone (express, the wall clock), 16.5 B when Zenoh batches
#: (the virtual clock). A link that carries nothing costs about 300 B (open, declarations).
FRAMING = {"wall": 20.2, "virtual": 16.5}
SESSION_BYTES = 300.0

ESTIMATE = (
    "estimated: payload + messages x {c:g} B of framing per message (measured in peer mode); "
    "checked against each agent's measured socket total"
)


def sent_per_process(sockets: list[Socket], pids: dict[int, int]) -> dict[int, int]:
    """``{id: bytes sent}`` over all the sockets each process holds (its link to a router)."""
    out: dict[int, int] = {}
    for s in sockets:
        i = pids.get(s.pid)
        if i is not None:
            out[i] = out.get(i, 0) + s.sent
    return out


def estimate(payload: int, messages: int, clock: str) -> float:
    """Wire bytes of ``messages`` Zenoh messages carrying ``payload`` bytes in all."""
    return payload + FRAMING[clock] * messages
