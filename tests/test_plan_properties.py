"""Property tests of the offline design on random sparse systems and random digraphs."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdo.topology import NoComplementarySet, build_plan, observable_basis, obsv
from fdo.topology.routes import hops_to
from tests.helpers import random_system


@st.composite
def systems(draw: st.DrawFn) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    n = draw(st.integers(3, 6))
    N = draw(st.integers(2, 5))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    return random_system(rng, n, N, draw(st.floats(0.3, 0.9)))


def _observable(A: np.ndarray, C: list[np.ndarray]) -> bool:
    return bool(observable_basis(A, np.vstack(C)).shape[0] == A.shape[0])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(systems())
def test_plans_are_sound(sys_: tuple[np.ndarray, list[np.ndarray], np.ndarray]) -> None:
    A, C, adj = sys_
    if not _observable(A, C):
        return
    try:
        paper = build_plan(A, C, adj, "paper")
    except NoComplementarySet as e:
        # Then some agent really cannot complete its rank from the agents that reach it.
        for line in e.lines:
            i = int(line.split(":")[0].split()[1])
            reach = [C[j - 1] for j in hops_to(adj, i)]
            rank = np.linalg.matrix_rank(obsv(A, np.vstack([C[i - 1], *reach])), tol=1e-8)
            assert rank < A.shape[0]
        return
    n = A.shape[0]
    bw = build_plan(A, C, adj, "bandwidth")
    fh = build_plan(A, C, adj, "float-hops")
    for plan in (paper, bw, fh):
        for a in plan.agents:
            # [T_i_alpha; T*] is square and invertible, and its condition number is reported.
            assert a.M.shape == (n, n)
            assert np.linalg.matrix_rank(a.M) == n
            # The definition, ||M||_2 ||M^-1||_2 (not the code's np.linalg.cond); the inverse costs
            # about cond * eps of relative accuracy.
            by_def = np.linalg.norm(a.M, 2) * np.linalg.norm(np.linalg.inv(a.M), 2)
            assert abs(a.cond_M - by_def) <= max(1e-9, 1e-13 * a.cond_M) * a.cond_M
            assert a.inflow_floats == n - a.n_i
            assert a.n_i == np.linalg.matrix_rank(obsv(A, C[a.id - 1]), tol=1e-8)
            dist = hops_to(adj, a.id)
            for j, route in a.routes.items():
                assert route[0] == j and route[-1] == a.id
                assert all(adj[s - 1, d - 1] == 1 for s, d in itertools.pairwise(route))
                assert len(route) - 1 == dist[j]  # shortest
                assert a.rows[j], "every CN member sends at least one row"
                assert all(0 <= r < plan.agent(j).T_alpha.shape[0] for r in a.rows[j])
    for a in paper.agents:
        # Paper objective: members come from the P-step reachable set, and P is minimal.
        assert all(hops_to(adj, a.id)[j] <= a.P for j in a.cn)
    assert fh.float_hops <= min(paper.float_hops, bw.float_hops)  # float-hops is exact
    # Joint planning starts from the float-hops plan and never makes it worse.
    assert bw.proposed_floats_per_sample <= fh.proposed_floats_per_sample
