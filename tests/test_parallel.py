"""The in-process engine over several worker processes: the very run of one process."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fdo.agent.core import EstimatorCore, Message, Method, MethodFlow
from fdo.config.design import design, method_for
from fdo.config.generate import generate_scenario
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_method, run_scenario
from fdo.engine.partition import cut_weight, groups_of, link_weights
from fdo.engine.record import RunRecord
from fdo.errors import RunError
from fdo.types import Array
from tests.helpers import run_fdo, short_file


def test_groups_without_flows_are_contiguous_balanced_and_cover_every_agent() -> None:
    assert groups_of(7, 3) == [[1, 2, 3], [4, 5], [6, 7]]
    assert groups_of(4, 9) == [[1], [2], [3], [4]]  # never an empty group
    assert groups_of(5, 1) == [[1, 2, 3, 4, 5]]
    for N in range(1, 20):
        for w in range(1, 6):
            gs = groups_of(N, w)
            assert [i for g in gs for i in g] == list(range(1, N + 1))
            assert max(map(len, gs)) - min(map(len, gs)) <= 1


def _flows(edges: Sequence[tuple[int, int]], period: int = 1) -> list[MethodFlow]:
    return [MethodFlow(u, v, (u, v), 1, 0, "z", period=period) for u, v in edges]


def test_groups_cut_the_fewest_links_the_flows_use() -> None:
    # Two cliques with interleaved ids (odd, even): contiguous halves cut 8 of their 12
    # undirected links; the odd and the even ids cut none, and are the only split that doesn't.
    odd, even = [1, 3, 5, 7], [2, 4, 6, 8]
    edges = [(u, v) for c in (odd, even) for u in c for v in c if u != v]
    flows = _flows(edges)
    assert cut_weight(groups_of(8, 2), link_weights(flows)) == 16  # both directions
    assert groups_of(8, 2, flows) == [odd, even]
    # A flow relayed over two hops uses both links; a link shared by flows is one bundle per
    # sample, at the fastest flow's rate.
    relayed = [
        MethodFlow(1, 3, (1, 2, 3), 2, 0, "z"),
        MethodFlow(2, 3, (2, 3), 1, 0, "z", period=4),
    ]
    assert link_weights(relayed) == {(1, 2): 1.0, (2, 3): 1.0}
    assert link_weights(_flows([(1, 2)], period=4)) == {(1, 2): 0.25}
    # Any graph: balanced groups of every agent, never a larger cut than contiguous ranges.
    rng = np.random.default_rng(7)
    for N, w in [(9, 2), (16, 3), (25, 4)]:
        pairs = {(int(u), int(v)) for u, v in rng.integers(1, N + 1, size=(3 * N, 2)) if u != v}
        flows = _flows(sorted(pairs))
        gs = groups_of(N, w, flows)
        assert sorted(i for g in gs for i in g) == list(range(1, N + 1))
        assert max(map(len, gs)) - min(map(len, gs)) <= 1
        weights = link_weights(flows)
        assert cut_weight(gs, weights) < cut_weight(groups_of(N, w), weights)


def _same(a: RunRecord, b: RunRecord) -> None:
    assert np.array_equal(a.xhat, b.xhat, equal_nan=True)
    assert [r.to_dict() for r in a.agents] == [r.to_dict() for r in b.agents]
    assert a.edges == b.edges
    na, nb = a.netem.arrays(), b.netem.arrays()
    assert na.keys() == nb.keys() and all(np.array_equal(na[k], nb[k]) for k in na)


def _generated(tmp: Path, N: int) -> Scenario:
    f = tmp / f"generated-{N}.toml"
    f.write_text(generate_scenario(N, seed=4, duration=1.3))
    return load_scenario(f)


@pytest.mark.parametrize(
    ("case", "method", "workers"),
    [
        ("paper", "kernel", 2),
        ("ring-multihop", "kernel", 3),  # relays across groups, zero-delay hops
        ("paper", "luenberger", 2),  # lock-step cores: each step waits for the last
        ("generated", "kernel", 3),
    ],
)
def test_workers_give_the_run_of_one_process_to_the_last_bit(
    tmp_path: Path, case: str, method: str, workers: int
) -> None:
    sc = _generated(tmp_path, 10) if case == "generated" else short_file(tmp_path, case, 1.6)
    one = run_scenario(sc, method)
    many = run_scenario(sc, method, workers=workers)
    _same(many, one)
    # ... and both are the run itself: every estimate there after the fixed time, exact for
    # the kernel method (the examples are noise-free), as one process was before workers.
    k = sc.system.k_delta + sc.system.D
    assert np.isfinite(one.xhat[:, k:]).all()
    if method == "kernel":
        assert np.abs(one.xhat[:, k:] - one.x[None, k:]).max() < 1e-6
    flows = method_for(sc, design(sc), method).flows()
    owner = {i: g for g, ids in enumerate(groups_of(sc.system.N, workers, flows)) for i in ids}
    across = sum(e.messages for (u, v), e in many.edges.items() if owner[u] != owner[v])
    # Bundles crossed between the processes, and were counted the same: at least one per
    # sample from its start on every link between groups that carries an origin's own rows
    # every sample (relayed blocks may share those bundles).
    direct = {(f.origin, f.dest): f.start for f in flows if len(f.route) == 2 and f.period == 1}
    cut = [start for (u, v), start in direct.items() if owner[u] != owner[v]]
    assert cut and across >= sum(sc.K - start for start in cut)


@dataclass
class _Dying:
    """A core that fails (or makes its process exit) at one sample."""

    inner: EstimatorCore
    at: int
    how: str

    @property
    def id(self) -> int:
        return self.inner.id

    @property
    def stats(self) -> object:
        return self.inner.stats

    def observe(self, k: int, y: Array) -> list[Message]:
        if k == self.at:
            if self.how == "exit":
                os._exit(3)
            raise ValueError("a core failed on purpose")
        return self.inner.observe(k, y)

    def estimate(self, k: int, inbox: Sequence[Message]) -> Array:
        return self.inner.estimate(k, inbox)


@dataclass
class _DyingMethod:
    inner: Method
    victim: int
    how: str
    name: str = "kernel"

    def flows(self) -> list[MethodFlow]:
        return self.inner.flows()

    def core(self, i: int) -> EstimatorCore:
        c = self.inner.core(i)
        return _Dying(c, 600, self.how) if i == self.victim else c  # type: ignore[return-value]


@pytest.mark.parametrize(
    ("how", "said"),
    [
        ("raise", r"(?s)engine worker 1 failed:.*ValueError: a core failed on purpose"),
        ("exit", r"engine worker 1 (exited with code 3|ended before the run did)"),
    ],
)
def test_a_failing_worker_is_a_clear_error_not_a_hang(tmp_path: Path, how: str, said: str) -> None:
    sc = short_file(tmp_path, "paper", 1.6)
    inner = method_for(sc, design(sc), "kernel")
    victim = groups_of(sc.system.N, 2, inner.flows())[1][0]  # an agent of the child's group
    m = _DyingMethod(inner, victim=victim, how=how)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    with pytest.raises(RunError, match=said):
        run_method(m, X, Y, sc.netem, sc.system.dt, sc.system.adjacency, workers=2)


def test_fdo_simulate_with_workers_writes_the_same_trace(tmp_path: Path) -> None:
    sc = short_file(tmp_path, "ring-multihop", 1.6)
    traces = []
    for w in ("1", "2"):
        out = tmp_path / f"w{w}"
        r = run_fdo("simulate", str(sc.path), "--out", str(out), "--no-figures", "--workers", w)
        assert r.returncode == 0, r.stderr
        traces.append(np.load(out / "trace.npz"))
    assert traces[0].files == traces[1].files
    for k in traces[0].files:
        assert np.array_equal(traces[0][k], traces[1][k], equal_nan=True), k
    r = run_fdo("simulate", str(sc.path), "--out", str(tmp_path / "w0"), "--workers", "0")
    assert r.returncode == 2 and "--workers" in r.stderr


def test_a_run_with_faults_says_it_runs_in_one_process(tmp_path: Path) -> None:
    sc = short_file(tmp_path, "paper-kill", 3.0)
    r = run_fdo(
        "simulate", str(sc.path), "--out", str(tmp_path / "o"), "--no-figures", "--workers", "2"
    )
    assert r.returncode == 0, r.stderr
    assert "--workers: a run with [[faults]] runs in one process" in r.stderr


def test_a_run_collects_less_often_and_leaves_the_collector_as_it_was() -> None:
    import gc

    from fdo.engine.parallel import GC_YOUNG, few_collections

    gc.unfreeze()  # whatever an earlier test in this process froze
    before = gc.get_threshold()
    with few_collections():
        assert gc.get_threshold() == (max(GC_YOUNG, before[0]), *before[1:])
        assert gc.get_freeze_count() > 0  # what existed before the run is not traversed
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0
    with pytest.raises(ValueError), few_collections():  # a failing run too
        raise ValueError
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0
