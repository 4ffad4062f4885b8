"""Eigenvalue-set ranks (topology/modes.py) against direct SVD ranks, and the planner with and
without them.

When ``A`` has distinct eigenvalues the planner decides every rank of Algorithm 1 by
counting eigenvalues instead of decomposing stacked bases. Here the counts are compared with
``numpy.linalg.matrix_rank`` of the stacked bases, the search and the greedy on sets with the
residual ones step for step (same sets, same proven bounds, same evaluation counts), and whole
plans with the shortcut against plans without it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fdo.config.scenario import load_scenario
from fdo.topology.cnsets import (
    NoComplementarySet,
    Objective,
    _greedy_cover,
    _MinCoverSearch,
    choose_cn_sets,
)
from fdo.topology.modes import modal_masks
from fdo.topology.observability import agent_observability, orthonormal_rows
from tests.helpers import example


def _system(seed: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Block-triangular ``A`` (oscillators and real modes, some driven by others) and agents
    that each measure one or two blocks: partial, overlapping observable subspaces."""
    rng = np.random.default_rng(seed)
    sizes = [int(s) for s in rng.choice([1, 2], size=int(rng.integers(2, 5)))]
    n = sum(sizes)
    A = np.zeros((n, n))
    starts = np.cumsum([0, *sizes])
    for b, s in enumerate(sizes):
        i = starts[b]
        if s == 1:
            A[i, i] = -rng.uniform(0.1, 3.0)
        else:
            w, z = rng.uniform(0.5, 5.0), rng.uniform(0.0, 0.3)
            A[i : i + 2, i : i + 2] = [[-z, w], [-w, -z]]
        if b and rng.random() < 0.6:  # driven by an earlier block
            a = int(rng.integers(0, b))
            A[i : i + s, starts[a] : starts[a] + sizes[a]] = rng.normal(size=(s, sizes[a]))
    N = int(rng.integers(2, 6))
    C = []
    for _ in range(N):
        rows = []
        for _ in range(int(rng.integers(1, 3))):
            b = int(rng.integers(0, len(sizes)))
            c = np.zeros(n)
            c[starts[b] : starts[b + 1]] = rng.normal(size=sizes[b])
            rows.append(c)
        C.append(np.vstack(rows))
    adj = (rng.random((N, N)) < 0.5).astype(np.int64)
    np.fill_diagonal(adj, 0)
    for i in range(N):
        adj[i, (i + 1) % N] = 1
    return A, C, adj


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6))
def test_counted_ranks_equal_svd_ranks(seed: int) -> None:
    A, C, _ = _system(seed)
    obs = [agent_observability(A, c, i + 1) for i, c in enumerate(C)]
    masks = modal_masks(A, [o.basis for o in obs])
    # A refusal is always safe (the SVD path decides): what must hold is that a count, when
    # made, is right. Draws with two eigenvalues close together are refused (seed 476 below).
    assume(masks is not None)
    assert masks is not None  # (for the type checker: assume does not narrow)
    for o, m in zip(obs, masks, strict=True):
        assert m.bit_count() == o.n_i
    for k in range(1, len(obs) + 1):
        for J in itertools.combinations(range(len(obs)), k):
            union = 0
            for j in J:
                union |= masks[j]
            stacked = np.vstack([obs[j].basis for j in J])
            assert union.bit_count() == np.linalg.matrix_rank(stacked, tol=1e-8)


def test_no_sets_where_eigenvalues_repeat_or_blur() -> None:
    sc = load_scenario(example("paper"))  # a repeated eigenvalue
    obs = [agent_observability(sc.system.A, c, i + 1) for i, c in enumerate(sc.system.C)]
    assert modal_masks(sc.system.A, [o.basis for o in obs]) is None
    # Two real modes 2.9e-4 apart (-0.59151, -0.59122): distinct, but their eigenvectors are
    # too close to say which subspace holds which.
    A, C, _ = _system(476)
    lam = np.sort(np.linalg.eigvals(A).real)
    assert np.min(np.diff(lam)) < 1e-3
    assert modal_masks(A, [agent_observability(A, c, i + 1).basis for i, c in enumerate(C)]) is None
    # Every subspace is invariant under the identity: no eigenvector basis to count in.
    assert modal_masks(np.eye(3), [orthonormal_rows(np.array([[1.0, 1.0, 0.0]]))]) is None
    # A Jordan block: one eigenvector for two states.
    J = np.array([[1.0, 1.0], [0.0, 1.0]])
    assert modal_masks(J, [np.array([[0.0, 1.0]])]) is None
    # Distinct eigenvalues, but a basis that is no sum of eigenvectors (not invariant).
    D = np.diag([1.0, 2.0, 3.0])
    assert modal_masks(D, [orthonormal_rows(np.array([[1.0, 1.0, 0.0]]))]) is None
    assert modal_masks(D, [np.array([[0.0, 1.0, 0.0]])]) == [0b010]


def test_a_row_in_millivolts_is_the_same_set() -> None:
    A, C, _ = _system(7)
    obs = [agent_observability(A, c, i + 1) for i, c in enumerate(C)]
    units = [1e-3, 1e3, 1.0, 1e-6, 1e6]
    scaled = [agent_observability(A, c * units[i % 5], i + 1) for i, c in enumerate(C)]
    assert modal_masks(A, [o.basis for o in obs]) == modal_masks(A, [o.basis for o in scaled])


def _axis_instance(seed: int) -> tuple[list[int], dict[int, np.ndarray], dict[int, int], int]:
    """Candidates that are sums of coordinate axes: their sets are the axes they hold."""
    rng = np.random.default_rng(seed)
    d = int(rng.integers(2, 9))
    m = int(rng.integers(2, 11))
    ids = sorted(rng.choice(np.arange(1, 40), size=m, replace=False).tolist())
    W: dict[int, np.ndarray] = {}
    M: dict[int, int] = {}
    for j in ids:
        axes = sorted(rng.choice(d, size=int(rng.integers(1, min(d, 4) + 1)), replace=False))
        W[j] = np.eye(d)[axes]
        M[j] = sum(1 << int(a) for a in axes)
    if bin(np.bitwise_or.reduce([M[j] for j in ids])).count("1") < d:
        j = max(ids) + 1
        ids.append(j)
        W[j], M[j] = np.eye(d), (1 << d) - 1
    return ids, W, M, d


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([1, 3, 10, 40, 10**6]))
def test_search_on_sets_is_the_search_on_residuals(seed: int, budget: int) -> None:
    ids, W, M, d = _axis_instance(seed)
    on_rows = _MinCoverSearch(ids, W, d, budget)
    on_sets = _MinCoverSearch(ids, W, d, budget, M)
    assert on_sets.run() == on_rows.run()
    assert on_sets.visited == on_rows.visited
    assert _greedy_cover(ids, W, d, M) == _greedy_cover(ids, W, d)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6))
def test_plans_with_counted_ranks_equal_plans_without(seed: int) -> None:
    A, C, adj = _system(seed)
    obs = [agent_observability(A, c, i + 1) for i, c in enumerate(C)]
    runs: list[tuple[Objective, int]] = [
        ("paper", 1),
        ("paper", 4),
        ("paper", 1000),
        ("float-hops", 1000),
    ]
    for objective, budget in runs:
        try:
            plain = choose_cn_sets(obs, adj, objective, budget)
        except NoComplementarySet as e:
            with pytest.raises(NoComplementarySet) as got:
                choose_cn_sets(obs, adj, objective, budget, A=A)
            assert got.value.lines == e.lines
            continue
        fast = choose_cn_sets(obs, adj, objective, budget, A=A)
        assert fast == plain


def test_remembered_observability_and_distances_are_what_a_fresh_call_computes() -> None:
    from fdo.topology.observability import _agent_observability
    from fdo.topology.routes import _hops_to, hops_to
    from fdo.topology.trees import _bfs_parents, bfs_parents

    A, C, adj = _system(11)
    C0 = C[0].copy()
    ob = agent_observability(A, C[0], 1)
    assert agent_observability(A, C[0], 1) is ob  # the same bytes: the remembered one
    assert not ob.basis.flags.writeable  # shared, so nobody can change it
    C[0] *= 2.0  # the caller's matrix changes: other bytes, a fresh result
    fresh = _agent_observability(A, C0, 1)
    np.testing.assert_array_equal(ob.basis, fresh.basis)
    np.testing.assert_array_equal(ob.T_alpha, fresh.T_alpha)
    for i in range(1, adj.shape[0] + 1):
        got = hops_to(adj, i)
        got[i] = 99  # a copy: the next caller is not affected
        assert hops_to(adj, i) == _hops_to(adj, i)
        par = bfs_parents(adj, i)
        par.clear()
        assert bfs_parents(adj, i) == _bfs_parents(adj, i, None)
    other = adj.copy()
    other[0, :] = 0  # another graph: its own distances
    assert hops_to(other, 2) == _hops_to(other, 2)
