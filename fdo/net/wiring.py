"""Who listens where and connects to whom: loopback ports, endpoints, one ZenohOptions each.

Peer mode (no multicast, no gossip): every process listens on its own loopback endpoint;
agent ``i`` connects to each graph neighbour ``j > i``; the plant connects to every agent; the
recorder to the plant and every agent; the launcher to everyone. So the agent-to-agent TCP
links are exactly the graph's edges. Through a router every process is a client of it; hosts
that share no loopback (``--netns``, ``fdo compose``) reach one router that listens on every
interface. :func:`secure` turns any of them into mutual TLS with the run's access control.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.net import security
from fdo.net.protocol import ROUTER_PORT, Keys
from fdo.net.transport import ZenohOptions

__all__ = [
    "Wiring",
    "endpoint",
    "free_ports",
    "peer_wiring",
    "router_wiring",
    "secure",
    "served_wiring",
    "tls_endpoint",
]


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on loopback (held open together, then released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


def tls_endpoint(ep: str) -> str:
    """The same address over TLS: ``tcp/h:p`` -> ``tls/h:p``."""
    return "tls/" + ep.split("/", 1)[1]


@dataclass
class Wiring:
    """Who listens where and connects to whom (one ZenohOptions per process)."""

    agents: dict[int, ZenohOptions] = field(default_factory=dict)
    plant: ZenohOptions = field(default_factory=ZenohOptions)
    recorder: ZenohOptions = field(default_factory=ZenohOptions)
    launcher: ZenohOptions = field(default_factory=ZenohOptions)
    router: ZenohOptions | None = None

    def by_process(self) -> dict[tuple[str, int], ZenohOptions]:
        """Every process's options, keyed by (role, id); the launcher's own included."""
        out = {("agent", i): z for i, z in self.agents.items()}
        out |= {("plant", 0): self.plant, ("recorder", 0): self.recorder}
        out[("launcher", 0)] = self.launcher
        if self.router is not None:
            out[("router", 0)] = self.router
        return out


def peer_wiring(adjacency: Any, ports: list[int], host: str = "127.0.0.1") -> Wiring:
    N = adjacency.shape[0]
    ep = {i: endpoint(ports[i - 1], host) for i in range(1, N + 1)}
    ep_plant, ep_rec = endpoint(ports[N], host), endpoint(ports[N + 1], host)
    w = Wiring()
    for i in range(1, N + 1):
        nbrs = [
            j for j in range(i + 1, N + 1) if adjacency[i - 1, j - 1] or adjacency[j - 1, i - 1]
        ]
        w.agents[i] = ZenohOptions(listen=[ep[i]], connect=[ep[j] for j in nbrs])
    w.plant = ZenohOptions(listen=[ep_plant], connect=list(ep.values()))
    w.recorder = ZenohOptions(listen=[ep_rec], connect=[ep_plant, *ep.values()])
    w.launcher = ZenohOptions(connect=[ep_plant, ep_rec, *ep.values()])
    return w


def router_wiring(N: int, port: int, host: str = "127.0.0.1") -> Wiring:
    ep = endpoint(port, host)
    client = ZenohOptions(mode="client", connect=[ep])
    w = Wiring(
        agents={i: ZenohOptions(mode="client", connect=[ep]) for i in range(1, N + 1)},
        plant=ZenohOptions(mode="client", connect=[ep]),
        recorder=ZenohOptions(mode="client", connect=[ep]),
        launcher=client,
        router=ZenohOptions(mode="router", listen=[endpoint(port, "127.0.0.1")]),
    )
    return w


def served_wiring(N: int, router_host: str, port: int = ROUTER_PORT) -> Wiring:
    """Every node a client of one router at ``router_host``, which listens on all interfaces.

    The wiring of hosts that do not share a loopback: ``--netns`` and ``fdo compose``.
    """
    ep = endpoint(port, router_host)
    return Wiring(
        agents={i: ZenohOptions(mode="client", connect=[ep]) for i in range(1, N + 1)},
        plant=ZenohOptions(mode="client", connect=[ep]),
        recorder=ZenohOptions(mode="client", connect=[ep]),
        launcher=ZenohOptions(mode="client", connect=[ep]),
        router=ZenohOptions(mode="router", listen=[endpoint(port, "0.0.0.0")]),
    )


def secure(
    w: Wiring,
    pki: Path,
    keys: Keys,
    adjacency: Any,
    hosts: dict[tuple[str, int], str] | None = None,
) -> Wiring:
    """``w`` over mutual TLS: a certificate per process, ``tls/`` endpoints, access control.

    Parameters
    ----------
    w : the wiring to secure (changed in place and returned).
    pki : the directory for the run's CA, certificates, keys and acl.json.
    keys : the run's key expressions (the access control names them).
    adjacency : the graph (who may publish to whom).
    hosts : the address each listener is reached at, by (role, id), where it is not
        loopback (a certificate must name it).

    Returns
    -------
    Wiring
        ``w`` itself.
    """
    procs = w.by_process()
    cn = {p: security.common_name(*p) for p in procs}
    names = {cn[p]: [a] for p, a in (hosts or {}).items() if p in cn}
    ids = security.make_pki(pki, list(cn.values()), names, run=keys.run)
    acl_file = security.write_acl(pki / "acl.json", security.access_control(keys, adjacency))
    for p, z in procs.items():
        ident = ids[cn[p]]
        z.listen = [tls_endpoint(e) for e in z.listen]
        z.connect = [tls_endpoint(e) for e in z.connect]
        z.tls_ca, z.tls_cert, z.tls_key, z.acl_file = ident.ca, ident.cert, ident.key, acl_file
    return w
