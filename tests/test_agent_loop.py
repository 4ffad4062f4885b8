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
    assert _counts(loops) == [(0, 0)] * sc.system.N


@pytest.mark.parametrize("burst", [150, 400])
def test_pacing_a_starved_agent_s_frames_changes_nothing(tmp_path: Path, burst: int) -> None:
    sc = short_file(tmp_path, "paper", 2.5)
    _, _, paced, lp = run(sc, paced=True, lagger=2, burst=burst)
    _, _, whole, lw = run(sc, paced=False, lagger=2, burst=burst)
    assert np.array_equal(paced.view(np.uint64), whole.view(np.uint64))
    assert _counts(lp) == _counts(lw)
    # The starved agent's frames came late: the others counted it (the case is exercised).
    assert sum(late for late, _ in _counts(lw)) > 0


@pytest.mark.parametrize("example", ["paper", "ring-multihop"])
def test_the_agents_periodic_work_falls_at_samples_of_their_own(
    tmp_path: Path, example: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The kernel channels' tables and the estimate batches come every so many samples;
    when every agent made them at the same sample, the last of them on two cores missed its
    deadline (docs/benchmarks.md, bench_realtime). No more than half of the agents now
    do one kind at one sample, and the estimates are the same."""
    from fdo import compiled

    if compiled.active():  # its classes are C types: nothing here can be patched
        pytest.skip("the compiled build is in use (FDO_COMPILED=0 runs this test)")
    from fdo.agent.fixed_time import KernelAgent
    from fdo.agent.kernel import KernelChannel
    from fdo.net.nodes.agent import _Loop

    work: dict[str, dict[int, set[int]]] = {"tables": {}, "batches": {}}
    tab, flush = KernelChannel._tabulate, _Loop.flush_est

    def tabulate(self: KernelChannel, m: int) -> None:
        work["tables"].setdefault(m, set()).add(id(self))
        tab(self, m)

    def flush_est(self: _Loop) -> None:
        work["batches"].setdefault(self.est_k0 + len(self.est_rows) - 1, set()).add(self.i)
        flush(self)

    monkeypatch.setattr(KernelChannel, "_tabulate", tabulate)
    monkeypatch.setattr(_Loop, "flush_est", flush_est)
    sc = short_file(tmp_path, example, 3.0)
    _, _, xhat, loops = run(sc)
    cores = {i: lp.rt.core for i, lp in loops.items()}
    kernel = {i: c for i, c in cores.items() if isinstance(c, KernelAgent)}
    assert kernel.keys() == cores.keys()
    channels = {id(ch): i for i, c in kernel.items() for _, ch in c.channels}
    start, end = 8, sc.K - 1  # the start-up and the last sample: every agent, by definition
    for kind, at in work.items():
        for k, who in at.items():
            agents = {channels[c] for c in who} if kind == "tables" else who
            if start < k < end:
                assert len(agents) <= sc.system.N // 2, (kind, k, agents)
    assert len(work["tables"]) > 3 * sc.K // 256 and len(work["batches"]) >= 3 * sc.K // 100
    assert np.array_equal(xhat.view(np.uint64), run_scenario(sc, "kernel").xhat.view(np.uint64))
