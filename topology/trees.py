"""Shared delivery: one out-tree of shortest paths per origin, and what each tree edge carries.

Every origin ``j`` sends its rows down one deterministic tree: a breadth-first search from
``j`` in which each agent's parent is its smallest-id in-neighbour one hop closer to ``j``.
Every path of that tree is a shortest path, so a route never gets longer than unicast
routing would make it, and every process derives the same tree from the graph alone.

A tree edge ``(u, v)`` carries, once per sample, the union of the rows that the destinations
in ``v``'s subtree need from ``j``:

.. math::

    U_j(u, v) = \\bigcup_{i \\in \\mathrm{sub}_j(v)} R_j(i),

so a row that two destinations behind the same relay both need crosses the shared edges
once, not once per destination.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fdo.topology.routes import Adjacency, Graph, graph_of, out_lists

__all__ = ["OriginTree", "out_tree", "shared_loads"]


@dataclass(frozen=True)
class OriginTree:
    """The delivery tree of one origin, pruned to the paths that lead to its destinations.

    ``parent[v]`` is ``v``'s parent; ``rows[(u, v)]`` the sorted union of rows the edge
    carries; ``children[u]`` the tree children of ``u`` (sorted ids).
    """

    origin: int
    parent: dict[int, int]
    rows: dict[tuple[int, int], tuple[int, ...]]
    children: dict[int, tuple[int, ...]] = field(default_factory=dict)

    def path(self, dest: int) -> tuple[int, ...]:
        """The tree path ``origin -> ... -> dest`` (ids, both ends included)."""
        p = [dest]
        while p[-1] != self.origin:
            p.append(self.parent[p[-1]])
        return tuple(reversed(p))


def bfs_parents(
    adj: Adjacency, origin: int, out: Sequence[Sequence[int]] | None = None
) -> dict[int, int]:
    """Parent of every agent reachable from ``origin``: the smallest-id in-neighbour one hop
    closer to ``origin`` (a breadth-first search, one whole frontier per step).

    ``out[u - 1]`` may pass ``out_neighbours(adj, u)`` for every ``u`` when the caller
    already has them; it is not needed (the lists of the latest adjacency are kept,
    :func:`~fdo.topology.routes.graph_of`), and neither are the trees: both objectives, the
    joint planner and ``Plan.trees`` ask for the same ones.
    """
    return dict(tree_parents(graph_of(adj), origin))  # a copy: the kept one stays as computed


def tree_parents(g: Graph, origin: int) -> dict[int, int]:
    """:func:`bfs_parents` of a :class:`~fdo.topology.routes.Graph`, remembered in it (the
    kept dict itself: do not change it)."""
    known = g.parents.get(origin)
    if known is None:
        known = g.parents[origin] = _bfs_parents(g.adj, origin, g.out)
    return known


def _bfs_parents(
    adj: Adjacency, origin: int, out: Sequence[Sequence[int]] | None
) -> dict[int, int]:
    N = adj.shape[0]
    if out is None:  # every node's out-neighbours at once: one pass over adj, not N
        out = out_lists(adj)
    dist = np.full(N, -1, dtype=np.int64)
    dist[origin - 1] = 0
    parent: dict[int, int] = {}
    frontier = [origin]
    while frontier:
        nxt: list[int] = []
        for u in frontier:  # ascending ids: the first to reach v is its smallest parent
            for v in out[u - 1]:
                if dist[v - 1] < 0:
                    dist[v - 1] = dist[u - 1] + 1
                    parent[v] = u
                    nxt.append(v)
        frontier = sorted(nxt)
    return parent


def out_tree(
    adj: Adjacency, origin: int, needs: Mapping[int, Sequence[int]], g: Graph | None = None
) -> OriginTree:
    """The tree of ``origin`` for destinations ``needs = {dest: rows it needs}``.

    The :func:`bfs_parents` tree pruned to the paths to the destinations; edge ``(u, v)``
    carries ``U_j(u, v)``, the union of the rows of the destinations behind ``v``.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.
    origin : the sending agent ``j``.
    needs : ``{dest: row indices into T_j_alpha}``.
    g : ``graph_of(adj)`` when the caller builds many trees of one graph.

    Returns
    -------
    The :class:`OriginTree`.

    Raises

    ------
    ValueError
        If a destination cannot be reached from ``origin``.
    """
    parent_all = tree_parents(graph_of(adj) if g is None else g, origin)
    rows: dict[tuple[int, int], set[int]] = {}
    for dest, r in needs.items():
        if dest != origin and dest not in parent_all:
            raise ValueError(f"agent {dest} is not reachable from agent {origin}")
        v = dest
        while v != origin:
            u = parent_all[v]
            rows.setdefault((u, v), set()).update(r)
            v = u
    parent = {v: u for (u, v) in rows}
    children: dict[int, list[int]] = {}
    for u, v in rows:
        children.setdefault(u, []).append(v)
    return OriginTree(
        origin,
        parent,
        {e: tuple(sorted(s)) for e, s in sorted(rows.items())},
        {u: tuple(sorted(vs)) for u, vs in sorted(children.items())},
    )


def shared_loads(trees: Sequence[OriginTree]) -> dict[tuple[int, int], int]:
    """Floats per sample on every edge that some tree uses (each origin's union counted once).

    .. math:: \\mathrm{load}(u, v) = \\sum_j |U_j(u, v)|

    Parameters
    ----------
    trees : one :class:`OriginTree` per origin.

    Returns
    -------
    ``{(u, v): floats per sample}`` for the used edges only.
    """
    load: dict[tuple[int, int], int] = {}
    for t in trees:
        for e, r in t.rows.items():
            load[e] = load.get(e, 0) + len(r)
    return load
