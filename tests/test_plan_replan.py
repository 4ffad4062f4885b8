"""Re-planning over the agents still alive: choices the failure cannot touch are kept, and the
view's plan is the one designed from scratch."""

from __future__ import annotations

import numpy as np

from fdo.config.generate import generate_system
from fdo.topology.replan import Replanner, ViewPlan, restrict


def _fresh(r: Replanner) -> Replanner:
    """The same planner with nothing kept: every view designed from scratch."""
    f = Replanner.__new__(Replanner)
    f.__dict__.update(r.__dict__)
    f._cache = {}
    f._unchanged = lambda alive, adj: {}  # type: ignore[method-assign]
    return f


def _same(a: ViewPlan, b: ViewPlan) -> None:
    assert a.alive == b.alive
    assert a.unseen.keys() == b.unseen.keys()
    for i in a.unseen:
        assert a.unseen[i].tobytes() == b.unseen[i].tobytes()
    assert a.plan.flows == b.plan.flows
    for x, y in zip(a.plan.agents, b.plan.agents, strict=True):
        assert (x.cn, x.rows, x.routes, x.P, x.exact, x.cond_M) == (
            y.cn,
            y.rows,
            y.routes,
            y.P,
            y.exact,
            y.cond_M,
        )
        assert x.M.tobytes() == y.M.tobytes()


def test_local_failures_keep_choices_and_give_the_fresh_plan() -> None:
    g = generate_system(40, 2)
    r = Replanner(g.A, g.C, g.adjacency)
    fresh = _fresh(r)
    rng = np.random.default_rng(1)
    everyone = set(range(1, 41))
    kept_total = 0
    views = [{5}, {17}, {3, 29}, *({int(x) for x in rng.choice(40, 2) + 1} for _ in range(4))]
    for dead in views:
        alive = frozenset(everyone - dead)
        kept_total += len(r._unchanged(alive, restrict(g.adjacency, alive)))
        _same(r.view(alive), fresh.view(alive))
    assert kept_total > 0  # some failures left some neighbourhoods alone
