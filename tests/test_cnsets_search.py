"""The minimum CN-set search and the greedy fallback against brute force (topology/cnsets.py).

The planner's search cuts branches by a rank bound and reuses residuals between nodes; the
greedy skips decompositions it can certify. Here both are checked against the definitions,
computed the slow way: every subset in lexicographic order with ``numpy.linalg.matrix_rank``.
"""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fdo.topology.cnsets import _greedy_cover, _MinCoverSearch, _top_sums
from fdo.topology.observability import orthonormal_rows


def _rank(blocks: list[np.ndarray]) -> int:
    return int(np.linalg.matrix_rank(np.vstack(blocks), tol=1e-8))


def _instance(seed: int) -> tuple[list[int], dict[int, np.ndarray], int]:
    """Candidate subspaces of R^d: sums of coordinate axes (exact overlaps and ties) or
    random combinations of a few axes, as orthonormal rows, with a spanning union."""
    rng = np.random.default_rng(seed)
    d = int(rng.integers(2, 8))
    m = int(rng.integers(2, 9))
    W: dict[int, np.ndarray] = {}
    ids = sorted(rng.choice(np.arange(1, 30), size=m, replace=False).tolist())
    for j in ids:
        axes = rng.choice(d, size=int(rng.integers(1, min(d, 4) + 1)), replace=False)
        if rng.random() < 0.5:
            M = np.eye(d)[axes]
        else:
            k = int(rng.integers(1, axes.size + 1))
            M = rng.normal(size=(k, axes.size)) @ np.eye(d)[axes]
        W[j] = orthonormal_rows(M)
    if _rank([W[j] for j in ids]) < d:  # make the union span: one more candidate
        j = max(ids) + 1
        ids.append(j)
        W[j] = np.eye(d)
    return ids, W, d


def _brute_minimum(ids: list[int], W: dict[int, np.ndarray], d: int) -> list[int]:
    for k in range(1, len(ids) + 1):
        for combo in itertools.combinations(ids, k):
            if _rank([W[j] for j in combo]) == d:
                return list(combo)
    raise AssertionError("no spanning subset")


def _reference_greedy(ids: list[int], W: dict[int, np.ndarray], d: int) -> list[int]:
    chosen: list[int] = []
    while not chosen or _rank([W[j] for j in chosen]) < d:
        base = _rank([W[j] for j in chosen]) if chosen else 0
        gains = [(_rank([W[m] for m in [*chosen, j]]) - base, -j) for j in ids if j not in chosen]
        chosen.append(-max(gains)[1])
    chosen.sort()
    for j in sorted(chosen, reverse=True):
        rest = [m for m in chosen if m != j]
        if rest and _rank([W[m] for m in rest]) == d:
            chosen = rest
    return chosen


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_search_finds_the_lexicographically_first_minimum(seed: int) -> None:
    ids, W, d = _instance(seed)
    expected = _brute_minimum(ids, W, d)
    found, proven = _MinCoverSearch(ids, W, d, budget=10**9).run()
    assert found == expected
    assert proven == len(expected) - 1  # every smaller size shown infeasible


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 6))
def test_a_cut_off_search_proves_only_true_bounds(seed: int, budget: int) -> None:
    ids, W, d = _instance(seed)
    minimum = len(_brute_minimum(ids, W, d))
    found, proven = _MinCoverSearch(ids, W, d, budget).run()
    assert proven < minimum
    if found is not None:
        assert len(found) == minimum


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_greedy_cover_follows_its_definition(seed: int) -> None:
    ids, W, d = _instance(seed)
    assert _greedy_cover(ids, W, d) == _reference_greedy(ids, W, d)


@given(st.lists(st.integers(0, 6), max_size=12), st.integers(0, 8))
def test_top_sums(g: list[int], t: int) -> None:
    a, b = _top_sums(np.asarray(g, dtype=np.int64), t)
    for p in range(len(g) + 1):
        tail = sorted(g[p:], reverse=True)
        assert a[p] == sum(tail[:t])
        assert b[p] == sum(tail[: max(t - 1, 0)])
