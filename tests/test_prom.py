"""net/prom.py: a node's Prometheus endpoint, scraped over real HTTP."""

from __future__ import annotations

import socket
import urllib.request
from dataclasses import dataclass, field
from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from fdo.agent.core import CoreStats
from fdo.engine.traffic import EdgeCount
from fdo.errors import InputError
from fdo.net.launcher import free_ports
from fdo.net.prom import NodeMetrics


@dataclass
class _Core:
    stats: CoreStats = field(default_factory=CoreStats)


@dataclass
class _Runtime:  # the attributes of AgentRuntime that NodeMetrics.agent reads
    id: int = 3
    k: int = 0
    late: int = 0
    bad: int = 0
    edges: dict[int, EdgeCount] = field(default_factory=dict)
    core: _Core = field(default_factory=_Core)


def _scrape(port: int) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as r:
        text = r.read().decode()
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for fam in text_string_to_metric_families(text)
        for s in fam.samples
    }


def test_agent_counters_mirror_the_runtime(monkeypatch: pytest.MonkeyPatch) -> None:
    (port,) = free_ports(1)
    m = NodeMetrics(port, "agent", 3)
    rt = _Runtime(edges={1: EdgeCount(), 4: EdgeCount()})
    for k in range(1, 11):  # ten samples; edge 1 -> 3 carries one 40-byte message each
        rt.k = k
        rt.edges[1].add(2, 40, lost=False)
        m.agent(rt, deadline_misses=k // 5)  # type: ignore[arg-type]
    rt.late, rt.bad = 2, 1
    rt.core.stats.stale_estimates = 7
    rt.core.stats.bad_messages = 2
    m.agent(rt, deadline_misses=2)  # type: ignore[arg-type]
    m.bad("y")
    m.bad("y")
    got = _scrape(port)
    lab = (("node", "3"), ("role", "agent"))
    e13 = tuple(sorted({**dict(lab), "src": "1", "dst": "3"}.items()))
    assert got[("fdo_samples_total", lab)] == 10
    assert got[("fdo_edge_messages_total", e13)] == 10
    assert got[("fdo_edge_bytes_total", e13)] == 400
    assert got[("fdo_late_messages_total", lab)] == 2
    assert got[("fdo_deadline_misses_total", lab)] == 2
    assert got[("fdo_stale_estimates_total", lab)] == 7
    assert got[("fdo_bad_messages_total", (("kind", "link"), *lab))] == 3  # runtime + core
    assert got[("fdo_bad_messages_total", (("kind", "y"), *lab))] == 2
    # An edge with no message yet has no sample (a counter is made on its first increment).
    assert not any(k[0] == "fdo_edge_messages_total" and ("src", "4") in k[1] for k in got)
    monkeypatch.setenv("FDO_METRICS_LINGER", "0")
    m.close()
    with pytest.raises(OSError):
        _scrape(port)


def test_recorder_error_gauge_and_samples() -> None:
    (port,) = free_ports(1)
    m = NodeMetrics(port, "recorder")
    status: dict[str, Any] = {"agents": {"1": {"k": 5, "err": 0.25}, "2": {"k": -1, "err": None}}}
    m.count(6)
    m.errors(status)
    got = _scrape(port)
    lab = (("node", "0"), ("role", "recorder"))
    assert got[("fdo_samples_total", lab)] == 6
    assert got[("fdo_estimation_error", (("agent", "1"), *lab))] == 0.25
    assert not any(k[0] == "fdo_estimation_error" and ("agent", "2") in k[1] for k in got)
    m.close()


def test_without_a_port_nothing_listens_and_a_taken_port_is_an_input_error() -> None:
    m = NodeMetrics(None, "plant")
    m.count(3)
    m.bad("ctl")
    m.close()
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(InputError, match="--metrics-port"):
            NodeMetrics(port, "plant")
