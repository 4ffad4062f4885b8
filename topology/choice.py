"""What Algorithm 1 and the joint planner both produce: one agent's choice, the objectives.

Shared by :mod:`fdo.topology.cnsets` (per agent) and :mod:`fdo.topology.joint` (the
bandwidth objective, which starts from the per-agent plan), so that neither imports the
other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["OBJECTIVES", "CNChoice", "NoComplementarySet", "Objective"]

#: ``paper``: Algorithm 1 (fewest CN members); ``float-hops``: per agent, fewest rows x hops;
#: ``bandwidth``: fewest floats on the edges with shared delivery, jointly (topology/joint.py).
Objective = Literal["paper", "bandwidth", "float-hops"]
OBJECTIVES: tuple[Objective, ...] = ("paper", "bandwidth", "float-hops")


class NoComplementarySet(ValueError):
    """Assumption 2 fails for at least one agent (one line per agent in ``lines``).

    Assumption 2: the agents that can reach ``i`` give
    ``rank [T_i_alpha; col_{j -> i} T_j_alpha] = n``. The message is the lines joined by
    ``"; "``.

    Parameters
    ----------
    lines : one ``"agent i: no complementary set: ..."`` line per failing agent.
    """

    def __init__(self, lines: list[str]) -> None:
        super().__init__("; ".join(lines))
        self.lines = lines


@dataclass
class CNChoice:
    """The design for one consumer agent ``i``: its CN set, the rows ``T*`` and their routes.

    Attributes
    ----------
    id : the consumer ``i``.
    P : the hop radius of Algorithm 1 (``N_i^P`` completes the rank); 0 if ``n_i = n``.
        Under the float-hops and bandwidth objectives, the largest hop count of a member.
    cn : ``CN_i``, sorted ids (empty if ``n_i = n``).
    exact : the CN set is proven minimum-size (paper objective); always true for the
        float-hops objective; for the bandwidth objective, the whole plan is proven optimal.
    rows : ``{j: row indices into T_j_alpha}`` forming ``T*``; ``n - n_i`` rows in total.
    hops : ``{j: hops j -> i}`` for every member.
    routes : ``{j: shortest_route(adj, j, i)}`` (ids, inclusive) for every member.
    visited : rank evaluations the exhaustive search spent (0 if none ran).
    """

    id: int
    P: int
    cn: list[int]
    exact: bool
    rows: dict[int, list[int]] = field(default_factory=dict)
    hops: dict[int, int] = field(default_factory=dict)
    routes: dict[int, list[int]] = field(default_factory=dict)
    visited: int = 0

    @property
    def inflow_floats(self) -> int:
        """Floats ``i`` receives per sample: ``sum_j |rows_j|`` (``= n - n_i``)."""
        return sum(len(r) for r in self.rows.values())

    @property
    def float_hops(self) -> int:
        """Network load of ``i``'s inflow per sample: ``sum_j |rows_j| * hops_j``."""
        return sum(len(r) * self.hops[j] for j, r in self.rows.items())
