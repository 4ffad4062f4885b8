"""Which agents share a worker process (``fdo simulate --workers W``).

Every bundle between two groups is encoded, framed, sent over a socket and decoded again,
and a group that needs one waits for the other; a bundle within a group is a reference on
the group's bus. So the groups are chosen to cut few of the links the run uses: on
``fdo generate 32`` contiguous halves of the ids cut 65 % of the run's bundles, a cut found
here 23 %. The groups keep sizes that differ by at most one (each agent costs about the same
per sample), and the split depends on the flows alone: the same scenario, the same groups.

The search is Kernighan-Lin's exchange: from the contiguous groups, swap the pair of agents
in two groups that lowers the cut most, while one does. A swap's gain comes from each
agent's weight towards each group, kept up to date (no cut is recomputed), and is looked
for among the agents that gain most on their own, so a round costs ``O(N log N)``.
"""

from __future__ import annotations

from collections.abc import Sequence

from fdo.agent.core import MethodFlow

__all__ = ["cut_weight", "groups_of", "link_weights"]

#: Rounds of exchanges at most, per agent (each round makes the best swap of every pair of
#: groups; the search stops at the first round without one).
SWAPS_PER_AGENT = 4
#: Agents of each group among which a round looks for its swap.
CANDIDATES = 24


def link_weights(flows: Sequence[MethodFlow]) -> dict[tuple[int, int], float]:
    """Bundles per sample on each link the flows use (a link carries one bundle per sample
    however many flows share it: the fastest of them sets its rate)."""
    w: dict[tuple[int, int], float] = {}
    for f in flows:
        rate = 1.0 / max(1, f.heartbeat or f.period)
        for e in f.links():
            w[e] = max(w.get(e, 0.0), rate)
    return w


def cut_weight(groups: Sequence[Sequence[int]], weights: dict[tuple[int, int], float]) -> float:
    """Bundles per sample that cross between groups."""
    owner = {i: g for g, ids in enumerate(groups) for i in ids}
    return sum(w for (u, v), w in weights.items() if owner.get(u) != owner.get(v))


def groups_of(N: int, workers: int, flows: Sequence[MethodFlow] = ()) -> list[list[int]]:
    """Agent ids ``1 .. N`` in ``min(workers, N)`` groups of sizes differing by at most 1.

    Without ``flows``: contiguous ranges of ids. With them: the groups the exchange search
    above ends at, which cut no more bundles per sample than the ranges (a local optimum, not
    always the least cut); each group's ids sorted, the groups in order of their first id.
    """
    w = max(1, min(workers, N))
    q, r = divmod(N, w)
    groups, i = [], 1
    for g in range(w):
        size = q + (g < r)
        groups.append(list(range(i, i + size)))
        i += size
    if w == 1 or not flows:
        return groups
    weights = link_weights(flows)
    adj: dict[int, dict[int, float]] = {i: {} for i in range(1, N + 1)}
    for (u, v), x in weights.items():
        if u != v and u in adj and v in adj:
            adj[u][v] = adj[u].get(v, 0.0) + x
            adj[v][u] = adj[v].get(u, 0.0) + x
    owner = {i: g for g, ids in enumerate(groups) for i in ids}
    to = {i: [0.0] * w for i in adj}  # each agent's weight towards each group
    for u, nbrs in adj.items():
        for v, x in nbrs.items():
            to[u][owner[v]] += x
    for _ in range(SWAPS_PER_AGENT * N):
        moved = False
        for ga in range(w):
            for gb in range(ga + 1, w):
                # The best swap is among the agents that gain most from moving alone (a pair's
                # own link only lowers a gain): the first CANDIDATES of each side.
                side_a = sorted(groups[ga], key=lambda a: to[a][ga] - to[a][gb])[:CANDIDATES]
                side_b = sorted(groups[gb], key=lambda b: to[b][gb] - to[b][ga])[:CANDIDATES]
                best, pair = 1e-12, None
                for a in side_a:
                    ta = to[a]
                    da = ta[gb] - ta[ga]
                    for b in side_b:
                        tb = to[b]
                        gain = da + tb[ga] - tb[gb] - 2.0 * adj[a].get(b, 0.0)
                        if gain > best:
                            best, pair = gain, (a, b)
                if pair is None:
                    continue
                a, b = pair
                for x, src, dst in ((a, ga, gb), (b, gb, ga)):
                    groups[src].remove(x)
                    groups[dst].append(x)
                    owner[x] = dst
                    for v, y in adj[x].items():
                        to[v][src] -= y
                        to[v][dst] += y
                moved = True
        if not moved:
            break
    return sorted(sorted(g) for g in groups)  # the group of agent 1 first, and so on
