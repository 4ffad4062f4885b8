"""The agent process's wall-clock loop (net/nodes/agent.py ``_Loop``) without Zenoh.

benchmarks/bench_agent_loop.py feeds every agent's loop the plant's output messages and each
other's frames as the processes would (bytes in, bytes out, in-memory publishers). On time,
the estimates are ``fdo simulate``'s bit for bit. With one agent starved (it takes its
outputs 150 or 400 at a time, so its frames reach the others late and theirs reach it early),
pacing the frames in (net/lookahead.py ``Pacer``) changes no estimate and no count against
handing each frame over whole: the same late messages, the same stale estimates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_agent_loop import run
from fdo.engine.inprocess import run_scenario
from tests.helpers import short_file


def _counts(loops: dict) -> list[tuple[int, int]]:  # type: ignore[type-arg]
    return [(lp.rt.late, lp.rt.core.stats.stale_estimates) for _, lp in sorted(loops.items())]


def test_on_time_the_loops_are_simulate_bit_for_bit(tmp_path: Path) -> None:
    sc = short_file(tmp_path, "paper", 2.0)
    _, _, xhat, loops = run(sc)
    ref = run_scenario(sc, "kernel").xhat
    assert np.array_equal(xhat.view(np.uint64), ref.view(np.uint64))
    assert _counts(loops) == [(0, 0)] * sc.N


@pytest.mark.parametrize("burst", [150, 400])
def test_pacing_a_starved_agent_s_frames_changes_nothing(tmp_path: Path, burst: int) -> None:
    sc = short_file(tmp_path, "paper", 2.5)
    _, _, paced, lp = run(sc, paced=True, lagger=2, burst=burst)
    _, _, whole, lw = run(sc, paced=False, lagger=2, burst=burst)
    assert np.array_equal(paced.view(np.uint64), whole.view(np.uint64))
    assert _counts(lp) == _counts(lw)
    # The starved agent's frames came late: the others counted it (the case is exercised).
    assert sum(late for late, _ in _counts(lw)) > 0
