"""Prometheus metrics of one node (``--metrics-port``), served with ``prometheus_client``.

The nodes keep their own counters (they end up in metrics.json); this module only mirrors
them for an operator's scraper while the run goes on. A node calls one method once per sample
or per batch of messages; without a port every method does nothing, so the hooks cost nothing
in ``fdo swarm up`` and the tests.

Exposed (all labelled with ``role`` and ``node``):

- ``fdo_samples_total``: samples processed (agent: stepped; plant: published; recorder:
  true states received);
- ``fdo_edge_messages_total``, ``fdo_edge_bytes_total`` (``src``, ``dst``): link messages and
  their payload bytes that arrived on graph edge ``src -> dst`` (lost ones included);
- ``fdo_late_messages_total``, ``fdo_deadline_misses_total``, ``fdo_stale_estimates_total``;
- ``fdo_bad_messages_total`` (``kind``: y, link, ctl, truth, est, ...): counted and dropped;
- ``fdo_estimation_error`` (``agent``): the recorder's ``||xhat_i(t_k) - x(t_k)||`` at the
  newest sample where it has both (it alone knows the truth).

Short-lived nodes end before a scraper's next visit: ``$FDO_METRICS_LINGER`` (seconds) keeps
the final values served that long after the node's work is done.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from prometheus_client import CollectorRegistry, Counter, Gauge, start_http_server

if TYPE_CHECKING:
    from fdo.engine.runtime import AgentRuntime

from fdo.errors import InputError

LINGER_ENV = "FDO_METRICS_LINGER"
#: The port the compose and stack files give every node (each container has its own).
DEFAULT_PORT = 9464


class NodeMetrics:
    """The metrics endpoint of one node; ``port=None`` makes every method a no-op.

    Parameters
    ----------
    port
        TCP port to serve ``/metrics`` on (all interfaces), or None for no endpoint.
    role
        ``agent``, ``plant`` or ``recorder``.
    node
        The node's id within its role (agent i; 0 for the plant and the recorder).
    """

    def __init__(self, port: int | None, role: str, node: int = 0) -> None:
        self.on = port is not None
        self._seen: dict[tuple[object, ...], float] = {}
        if port is None:
            return
        self.reg = CollectorRegistry()
        lab = ["role", "node"]
        self._base = {"role": role, "node": str(node)}
        r = self.reg
        self.samples = Counter("fdo_samples", "Samples processed", lab, registry=r)
        self.edge_msgs = Counter(
            "fdo_edge_messages", "Link messages in on an edge", [*lab, "src", "dst"], registry=r
        )
        self.edge_bytes = Counter(
            "fdo_edge_bytes", "Payload bytes in on an edge", [*lab, "src", "dst"], registry=r
        )
        self.late = Counter("fdo_late_messages", "Messages later than tau_bar", lab, registry=r)
        self.misses = Counter("fdo_deadline_misses", "Wall-clock deadline misses", lab, registry=r)
        self.stale = Counter(
            "fdo_stale_estimates", "Estimates predicted from an older set", lab, registry=r
        )
        self.bad_msgs = Counter(
            "fdo_bad_messages", "Bad messages dropped", [*lab, "kind"], registry=r
        )
        self.error = Gauge(
            "fdo_estimation_error",
            "||xhat_i - x|| at the newest sample",
            [*lab, "agent"],
            registry=r,
        )
        try:
            self.server, _ = start_http_server(port, registry=r)
        except OSError as e:
            msg = f"cannot serve metrics on port {port} ({e})"
            raise InputError(msg, field="--metrics-port") from None

    def _to(self, c: Counter, value: float, **labels: str) -> None:
        """Advance counter ``c`` to a node's cumulative ``value`` (counters only move up)."""
        key = (id(c), *labels.values())
        delta = value - self._seen.get(key, 0.0)
        if delta > 0:
            c.labels(**self._base, **labels).inc(delta)
            self._seen[key] = value

    def count(self, samples: int) -> None:
        """The node has processed ``samples`` samples in all."""
        if self.on:
            self._to(self.samples, samples)

    def bad(self, kind: str) -> None:
        """One bad message of ``kind`` was dropped."""
        if self.on:
            self.bad_msgs.labels(**self._base, kind=kind).inc()

    def agent(self, rt: AgentRuntime, deadline_misses: int) -> None:
        """An agent's cumulative counters: its runtime's (``rt``) and its loop's misses."""
        if not self.on:  # (with a port: a few dict look-ups per loop turn)
            return
        st = rt.core.stats
        self._to(self.samples, rt.k)
        for s, e in rt.edges.items():
            self._to(self.edge_msgs, e.messages, src=str(s), dst=str(rt.id))
            self._to(self.edge_bytes, e.payload_bytes, src=str(s), dst=str(rt.id))
        self._to(self.late, rt.late)
        self._to(self.misses, deadline_misses)
        self._to(self.stale, st.stale_estimates)
        self._to(self.bad_msgs, rt.bad + st.bad_messages, kind="link")

    def errors(self, status: Mapping[str, Any]) -> None:
        """The recorder's status (``{"agents": {i: {"err": e}}}``): each agent's error norm."""
        if not self.on:
            return
        for i, a in status.get("agents", {}).items():
            if a.get("err") is not None:
                self.error.labels(**self._base, agent=str(i)).set(float(a["err"]))

    def close(self) -> None:
        """Serve the final values ``$FDO_METRICS_LINGER`` seconds more, then stop serving."""
        if not self.on:
            return
        time.sleep(max(0.0, float(os.environ.get(LINGER_ENV) or 0)))
        self.server.shutdown()
        self.server.server_close()
        self.on = False
