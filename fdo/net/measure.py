"""What the launcher measures of a swarm once the recorder has everything: the bytes each
link carried (from the kernel's sockets, net/wirebytes.py) and the process list.

Peers: every agent-to-agent TCP link is one graph edge, so the per-edge wire bytes are
measured. Through a router the links do not separate edges: what each agent's socket to the
router sent is measured instead (inside each namespace with ``--netns``), and the recorder
checks its per-edge estimate against it.
"""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from fdo.config.scenario import Scenario
from fdo.net import netns, wirebytes
from fdo.topology.routes import edges as graph_edges

if TYPE_CHECKING:
    from fdo.net.supervise import Proc, SwarmOptions

__all__ = ["info"]


def info(
    sc: Scenario, opts: SwarmOptions, procs: Sequence[Proc], net: netns.Net | None
) -> dict[str, Any]:
    """The fields of the launcher's ``info`` message to the recorder (bar the faults)."""
    agents = {p.popen.pid: p.id for p in procs if p.role == "agent" and p.popen}
    wire: dict[str, int] | None = None
    links: list[list[int]] | None = None
    if not (opts.router or opts.netns) and wirebytes.available():
        socks = wirebytes.snapshot()
        per = wirebytes.per_edge(socks, agents)
        wire = {f"{s}->{d}": per.get((s, d), 0) for s, d in graph_edges(sc.system.adjacency)}
        links = [list(p) for p in sorted(wirebytes.agent_links(socks, agents))]
    agent_sent: dict[str, int] | None = None
    if opts.router and wirebytes.available():
        sent = wirebytes.sent_per_process(wirebytes.snapshot(), agents)
        agent_sent = {str(i): b for i, b in sent.items()}
    if net is not None and wirebytes.available():
        agent_sent = {str(i): b for i, b in _netns_sent(procs, net, agents).items()}
    processes: list[dict[str, Any]] = [
        {"role": p.role, "id": p.id, "pid": p.popen.pid if p.popen else None}
        | {"endpoints": p.endpoints}
        for p in procs
    ]
    if net is not None:
        for d in processes:
            h = net.host(d["role"], d["id"])
            d.update(netns=h.netns, address=h.address)
    return {
        "secure": opts.secure,
        "wire": wire,
        "processes": processes,
        "links": links,
        "agent_sent": agent_sent,
        "wire_method": wirebytes.METHOD
        if wire is not None
        else "not measured (all traffic through one router: links do not separate edges)",
    }


def _netns_sent(procs: Sequence[Proc], net: netns.Net, agents: dict[int, int]) -> dict[int, int]:
    """Bytes each agent's socket to the router sent (``ss`` run inside its namespace).

    A namespace's sockets are invisible from the root namespace, where this runs.
    """
    socks: list[wirebytes.Socket] = []
    for p in procs:
        if p.role == "agent":
            r = subprocess.run(
                [*net.exec_prefix("agent", p.id), "ss", "-tinpH", "state", "established"],
                capture_output=True,
                text=True,
                timeout=10,
            )
            socks += wirebytes.parse_ss(r.stdout)
    return wirebytes.sent_per_process(socks, agents)
