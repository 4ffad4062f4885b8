"""Directed-graph helpers: who can reach whom, and deterministic shortest routes.

Convention (the paper's): ``adjacency[i][j] = 1`` iff agent ``i+1`` sends to agent ``j+1``.
Agent ids are 1-based everywhere outside this module's index arithmetic.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Adjacency",
    "Graph",
    "edges",
    "graph_of",
    "hops_to",
    "in_neighbours",
    "is_strongly_connected",
    "out_lists",
    "out_neighbours",
    "shortest_route",
]

Adjacency = NDArray[np.int64]


def out_neighbours(adj: Adjacency, i: int) -> list[int]:
    """Agents that ``i`` sends to (sorted ids): ``{j : adj[i-1][j-1] = 1}``.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.
    i : the agent (1-based).

    Returns
    -------
    Sorted 1-based ids.
    """
    return [int(j) + 1 for j in np.flatnonzero(adj[i - 1])]


def out_lists(adj: Adjacency) -> list[list[int]]:
    """``out_neighbours(adj, u)`` for every ``u = 1 .. N``, from one pass over ``adj``.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.

    Returns
    -------
    ``out[u - 1]``: the sorted 1-based ids that ``u`` sends to.
    """
    out: list[list[int]] = [[] for _ in range(adj.shape[0])]
    for u, v in zip(*np.nonzero(adj), strict=True):  # row-major: each list comes out sorted
        out[int(u)].append(int(v) + 1)
    return out


def in_neighbours(adj: Adjacency, i: int) -> list[int]:
    """Agents that send to ``i`` (sorted ids): the paper's ``N_i = {j : adj[j-1][i-1] = 1}``.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.
    i : the agent (1-based).

    Returns
    -------
    Sorted 1-based ids.
    """
    return [int(j) + 1 for j in np.flatnonzero(adj[:, i - 1])]


def hops_to(adj: Adjacency, i: int) -> dict[int, int]:
    """``{j: length of the shortest path j -> i}`` for every ``j != i`` that can reach ``i``.

    Breadth-first backwards from ``i``; keys in order of (hops, id).
    ``N_i^P = {j : hops_to(adj, i)[j] <= P}``. Remembered for the latest adjacency (every
    objective asks for the same distances, :func:`graph_of`); the caller gets a copy.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.
    i : the destination (1-based).

    Returns
    -------
    ``{j: hops}``, ``i`` itself excluded.
    """
    return dict(graph_of(adj).hops_to(i))


class Graph:
    """One adjacency's neighbour lists, built once, and the distances asked of it.

    A planner asks for the distances to every agent and the tree of every origin; walking
    the lists costs the edges, where a pass over the dense matrix costs ``N`` per agent.
    """

    def __init__(self, adj: Adjacency) -> None:
        self.adj = adj
        self.out = out_lists(adj)
        self.inn = out_lists(np.asarray(adj).T)
        self._hops: dict[int, dict[int, int]] = {}
        #: ``{origin: {v: parent}}``, the delivery trees (topology/trees.py).
        self.parents: dict[int, dict[int, int]] = {}

    def hops_to(self, i: int) -> dict[int, int]:
        """:func:`hops_to` of this graph (the remembered dict itself: do not change it)."""
        known = self._hops.get(i)
        if known is None:
            dist = {i: 0}
            frontier = [i]
            h = 0
            while frontier:
                h += 1
                nxt = []
                for v in frontier:
                    for u in self.inn[v - 1]:
                        if u not in dist:
                            dist[u] = h
                            nxt.append(u)
                frontier = nxt
            del dist[i]
            known = self._hops[i] = dict(sorted(dist.items(), key=lambda kv: (kv[1], kv[0])))
        return known


def _hops_to(adj: Adjacency, i: int) -> dict[int, int]:
    """:func:`hops_to` computed afresh on the dense matrix, one frontier per step."""
    N = adj.shape[0]
    dist = np.full(N, -1, dtype=np.int64)
    dist[i - 1] = 0
    frontier = np.zeros(N, dtype=bool)
    frontier[i - 1] = True
    h = 0
    while frontier.any():
        h += 1
        frontier = adj[:, frontier].any(axis=1) & (dist < 0)
        dist[frontier] = h
    order = np.lexsort((np.arange(N), dist))
    return {int(j) + 1: int(dist[j]) for j in order if dist[j] > 0}


def graph_of(adj: Adjacency) -> Graph:
    """The :class:`Graph` of ``adj``, remembered for the latest adjacency (equal bytes)."""
    a = np.asarray(adj)
    g = _GRAPH[0]
    if g is None or g.adj.shape != a.shape or not np.array_equal(g.adj, a):
        g = _GRAPH[0] = Graph(a.copy())
    return g


#: The latest adjacency's :class:`Graph`.
_GRAPH: list[Graph | None] = [None]


def shortest_route(
    adj: Adjacency,
    src: int,
    dst: int,
    dist_to_dst: dict[int, int] | None = None,
    out: list[list[int]] | None = None,
) -> list[int]:
    """The lexicographically smallest among the shortest paths ``src -> dst`` (ids, inclusive).

    Walks forward from ``src``, always to the smallest-id out-neighbour that is one hop
    closer to ``dst``; that is the deterministic tie-break every process reproduces.
    ``dist_to_dst`` may pass ``hops_to(adj, dst)`` when the caller already has it.

    Parameters
    ----------
    adj : adjacency, shape ``(N, N)``.
    src, dst : the ends (1-based).
    dist_to_dst : ``hops_to(adj, dst)``, optional.
    out : ``out_lists(adj)``, optional (a caller routing many pairs computes it once).

    Returns
    -------
    ``[src, ..., dst]`` (``[src]`` if ``src == dst``).

    Raises
    ------
    ValueError
        If ``dst`` cannot be reached from ``src``.
    """
    if src == dst:
        return [src]
    dist = dict(hops_to(adj, dst) if dist_to_dst is None else dist_to_dst)
    dist[dst] = 0
    if src not in dist:
        raise ValueError(f"agent {dst} is not reachable from agent {src}")
    path = [src]
    v = src
    while v != dst:
        nbrs = out_neighbours(adj, v) if out is None else out[v - 1]
        v = min(u for u in nbrs if dist.get(u, -1) == dist[v] - 1)
        path.append(v)
    return path


def edges(adj: Adjacency) -> list[tuple[int, int]]:
    """All directed edges ``(src, dst)``, sorted (1-based ids, ``adj[src-1][dst-1] = 1``)."""
    return [(int(i) + 1, int(j) + 1) for i, j in zip(*np.nonzero(adj), strict=True)]


def is_strongly_connected(adj: Adjacency) -> bool:
    """Every agent can reach every other: ``|hops_to(adj, i)| = N - 1`` for every ``i``."""

    N = adj.shape[0]
    return all(len(hops_to(adj, i)) == N - 1 for i in range(1, N + 1))
