"""The real-time rule the wall-clock tests share (tests/helpers.py): a run behind real time
is excused only by CPU time the host measurably stole."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import BEHIND_MS, STEAL_XFAIL, CpuSteal, real_time_or_xfail


def _metrics(worst_ms: float) -> dict[str, Any]:
    """metrics.json's agents, the slowest ``worst_ms`` behind real time."""
    lat = [{"max": 1.0}, {"max": worst_ms}, {"max": 2.0}]
    return {"agents": [{"id": i, "latency_ms": x} for i, x in enumerate(lat, 1)]}


def _steal(stolen: float, elapsed: float, cpus: int) -> CpuSteal:
    s = CpuSteal()
    s.stolen, s.elapsed, s.share = stolen, elapsed, stolen / (elapsed * cpus)
    return s


def test_a_run_behind_real_time_with_cpu_stolen_xfails_naming_the_steal() -> None:
    with pytest.raises(pytest.xfail.Exception) as e:
        real_time_or_xfail(_metrics(BEHIND_MS + 50), _steal(3.0, 5.0, 2))
    why = str(e.value)
    assert f"fell {BEHIND_MS + 50:.0f} ms behind" in why
    assert "stole 3.00 s of CPU in 5.0 s (30% of" in why


def test_a_run_behind_real_time_with_little_steal_is_not_excused() -> None:
    # Just under the share allowed, and no counter at all: the test's own bounds decide.
    stolen = 0.9 * STEAL_XFAIL * 5.0 * 2
    real_time_or_xfail(_metrics(BEHIND_MS * 5), _steal(stolen, 5.0, 2))
    real_time_or_xfail(_metrics(BEHIND_MS * 5), CpuSteal())


def test_a_run_in_real_time_is_not_excused_whatever_was_stolen() -> None:
    real_time_or_xfail(_metrics(BEHIND_MS - 1), _steal(9.0, 5.0, 2))
    # An agent frozen by the schedule is not counted.
    m = _metrics(BEHIND_MS * 3)
    real_time_or_xfail(m, _steal(9.0, 5.0, 2), frozen=2)


def _steal_by_name() -> float:
    """The ``steal`` column of the ``cpu`` line, found by its name in proc(5)'s order."""
    names = ["user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"]
    with open("/proc/stat") as f:
        label, *values = f.readline().split()
    assert label == "cpu"
    return int(dict(zip(names, values, strict=False))["steal"]) / os.sysconf("SC_CLK_TCK")


def test_the_steal_counter_is_read_from_proc_stat() -> None:
    if not Path("/proc/stat").exists():
        pytest.skip("no /proc/stat on this host")
    before = _steal_by_name()
    with CpuSteal() as s:
        t = time.monotonic()
        while time.monotonic() - t < 0.2:  # busy: a block of CPU time to measure against
            pass
    after = _steal_by_name()
    assert s.elapsed is not None and s.elapsed >= 0.2
    assert s.stolen is not None and 0.0 <= s.stolen <= after - before
    assert s.share is not None and 0.0 <= s.share <= 1.0
