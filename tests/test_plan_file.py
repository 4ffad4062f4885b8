"""The plan file at scale: what it leaves out is derived again exactly; the split linear algebra
makes the choices of the dense one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design
from fdo.config.generate import generate_scenario
from fdo.config.scenario import load_scenario
from fdo.topology import Plan, plan_to_dict, read_plan, write_plan
from fdo.topology.observability import (
    DENSE_COND,
    SPLIT_ROWS,
    cond2,
    pivot_classes,
    pivot_rows,
)
from tests.helpers import example


def _same(a: Plan, b: Plan) -> None:
    assert (a.n, a.objective, a.fuse) == (b.n, b.objective, b.fuse)
    assert np.array_equal(a.adjacency, b.adjacency)
    assert a.flows == b.flows
    for x, y in zip(a.agents, b.agents, strict=True):
        assert (x.id, x.cn, x.rows, x.routes, x.own_rows, x.cond_M) == (
            y.id,
            y.cn,
            y.rows,
            y.routes,
            y.own_rows,
            y.cond_M,
        )
        assert x.M.tobytes() == y.M.tobytes()  # bit for bit
        assert len(x.channels) == len(y.channels)
        for c, d in zip(x.channels, y.channels, strict=True):
            assert c.T_alpha.tobytes() == d.T_alpha.tobytes()
    assert a.edge_loads() == b.edge_loads()
    assert {j: t.rows for j, t in a.trees.items()} == {j: t.rows for j, t in b.trees.items()}


@pytest.mark.parametrize("name", ["paper", "ring-multihop", "paper-noisy"])
def test_plan_file_round_trip_rebuilds_M_bit_for_bit(name: str, tmp_path: Path) -> None:
    sc = load_scenario(example(name))
    p = design(sc)
    write_plan(p, tmp_path / "plan.json")
    q, raw = read_plan(tmp_path / "plan.json")
    assert raw["version"] == 2
    assert all("M" not in a for a in raw["agents"]) and "trees" not in raw
    _same(p, q)


def test_version_1_file_still_loads(tmp_path: Path) -> None:
    # A version 1 file held every M and the trees; the reader derives both again.
    p = design(load_scenario(example("paper")))
    d = plan_to_dict(p)
    d["version"] = 1
    for a, ap in zip(d["agents"], p.agents, strict=True):
        a["M"] = ap.M.tolist()
    d["trees"] = []
    (tmp_path / "v1.json").write_text(json.dumps(d, indent=1))
    q, _ = read_plan(tmp_path / "v1.json")
    _same(p, q)


def test_unknown_version_is_one_clear_line(tmp_path: Path) -> None:
    d = plan_to_dict(design(load_scenario(example("paper"))))
    d["version"] = 7
    (tmp_path / "v7.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"^plan version 7 is not one of \(1, 2\)") as e:
        read_plan(tmp_path / "v7.json")
    assert "\n" not in str(e.value)


def test_generated_plan_file_is_small_and_round_trips(tmp_path: Path) -> None:
    # N = 100: the dense M of every agent alone would be 100 x 50 x 50 floats.
    src = tmp_path / "g.toml"
    src.write_text(generate_scenario(100, 0))
    p = design(load_scenario(src), "bandwidth")
    write_plan(p, tmp_path / "plan.json")
    dense_M = sum(a.M.size for a in p.agents) * len("-0.12345678901234567,")
    assert (tmp_path / "plan.json").stat().st_size < dense_M / 4
    _same(p, read_plan(tmp_path / "plan.json")[0])


def _block_sparse(rng: np.random.Generator, sizes: list[int]) -> np.ndarray:
    """A square matrix that is block diagonal up to a random permutation of rows and columns."""
    n = sum(sizes)
    B = np.zeros((n, n))
    o = 0
    for s in sizes:
        B[o : o + s, o : o + s] = rng.normal(size=(s, s)) * rng.uniform(0.1, 10.0)
        o += s
    return B[rng.permutation(n)][:, rng.permutation(n)]


def test_cond2_of_a_split_matrix_is_its_dense_condition_number() -> None:
    rng = np.random.default_rng(3)
    sizes = [int(s) for s in rng.integers(1, 9, size=80)]
    M = _block_sparse(rng, sizes)
    assert M.shape[0] > DENSE_COND
    s = np.linalg.svd(M, compute_uv=False)
    assert cond2(M) == pytest.approx(s[0] / s[-1], rel=1e-9)
    # A matrix that does not split, and a small one, get numpy's own value.
    D = rng.normal(size=(DENSE_COND + 5, DENSE_COND + 5))
    assert cond2(D) == float(np.linalg.cond(D))
    assert cond2(M[:20, :20]) == float(np.linalg.cond(M[:20, :20]))
    # A singular block makes the whole matrix singular.
    M2 = M.copy()
    M2[np.flatnonzero(M2[:, 0])[0]] = 0.0
    assert cond2(M2) == float("inf") or cond2(M2) > 1e15


def test_split_pivoting_chooses_the_dense_pivoting_rows() -> None:
    rng = np.random.default_rng(5)
    n = 60
    # Rows supported on random small groups of states, some repeated (rank-deficient classes).
    groups = [rng.choice(n, size=int(rng.integers(1, 4)), replace=False) for _ in range(25)]
    rows = []
    for _ in range(3 * SPLIT_ROWS):
        g = groups[int(rng.integers(len(groups)))]
        r = np.zeros(n)
        r[g] = rng.normal(size=g.size)
        rows.append(r)
    X = np.array(rows)
    classes = [X[:40], X[40:110], X[110:]]
    Q = np.zeros((0, n))
    q0 = np.zeros((1, n))
    q0[0, groups[0]] = 1.0 / np.sqrt(groups[0].size)
    for start, need in ((Q, 45), (q0, 30), (Q, 200)):
        got = pivot_classes(start, classes, need)
        assert got is not None
        want = []
        taken = 0
        basis = start
        for c in classes:
            picked, basis = (
                pivot_rows(basis, c, limit=need - taken) if taken < need else ([], basis)
            )
            want.append(picked)
            taken += len(picked)
        assert got == want


def test_split_best_response_is_the_dense_one() -> None:
    # The joint planner's best response, block by block and on the dense residual rows, for
    # random additive weights: the same basis.
    import dataclasses

    from fdo.config.generate import generate_system
    from fdo.topology.cnsets import choose_cn_sets
    from fdo.topology.joint import _agents, _greedy_basis
    from fdo.topology.observability import agent_observability

    g = generate_system(60, 1)
    obs = [agent_observability(g.A, c, i + 1) for i, c in enumerate(g.C)]
    start = choose_cn_sets(obs, g.adjacency, "float-hops", A=g.A)
    agents, *_ = _agents(obs, g.adjacency, start)
    rng = np.random.default_rng(0)
    split = [a for a in agents if a.split is not None]
    assert split  # the generated plant splits
    for a in split[:15]:
        assert a.split is not None
        dense = dataclasses.replace(a, R=a.split.dense(), split=None)
        for _ in range(3):
            w = rng.integers(0, 4, size=a.cand.size).astype(np.int64)
            assert _greedy_basis(a, w).tolist() == _greedy_basis(dense, w).tolist()
