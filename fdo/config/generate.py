"""Random scenarios of any size, valid by construction, for benchmarks and swarm runs.

``generate_scenario(N, seed)`` returns the TOML text of a scenario with ``N`` agents and
``n = N // 2`` states (at least 2) that loads, plans, and can be *run* by the kernel observer:

- ``A`` is block-diagonal in lightly damped oscillators
  ``[[-zeta_b, w_b], [-w_b, -zeta_b]]`` (eigenvalues ``-zeta_b +- i w_b``, the ``w_b``
  distinct) plus one scalar block ``-lambda`` when ``n`` is odd. A block is either a *root*
  or the *child* of one root, which drives it through a single entry
  ``A[child state, parent state]``. Couplings are therefore acyclic and one level deep, so
  an output row on one state observes its block and at most its parent: every channel has
  observability order ``r <= 4`` (2 for a root, 4 for a child, 1 or 3 with the scalar
  block), which keeps the kernel observer's ``Gamma(t)`` well conditioned.
- Agent ``i`` has one or two output rows, each ``c = k e_s`` on one state ``s``
  (``|k|`` in [0.5, 2]), the second on a block unrelated to the first's (so it adds rank);
  the first ``B`` agents of a random order each see a different block, so ``(A, C)`` is
  observable; no two ``C_i`` are equal.
- The digraph is a random Hamiltonian cycle (strong connectivity, hence Assumption 2 with
  joint observability) plus, per agent, 1 or 2 further random out-edges: every out-degree,
  the cycle edge included, is 2 or 3 (bounded by ``N - 1``).
- Per-hop delay uniform in ``[delay_low, delay_high]``; ``tau_bar = h * delay_high`` rounded
  up to a whole number of ``dt``, with ``h`` the longest CN route of the paper-objective
  plan (Algorithm 1 gives agent ``i`` members within ``P_i`` hops and at least one at
  ``P_i``, so ``h = max_i P_i``; the bandwidth objective completes its rank at the same hop
  count).

Everything is drawn from ``numpy.random.default_rng(seed)`` in a fixed order, and numbers are
rounded to 3 decimals before they are written, so one seed gives one text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdo.topology.observability import observable_basis
from fdo.topology.plan import build_plan
from fdo.topology.routes import Adjacency
from fdo.types import Array

#: Fixed by the brief: the kernel observer's parameters and the sample period.
T_DELTA = 1.0
OMEGA_BAR = 2.0
DT = 0.001


@dataclass(frozen=True)
class Block:
    """One diagonal block of ``A``: states ``start .. start + size - 1``."""

    start: int
    size: int
    parent: int | None  # index of the driving root block, or None for a root


@dataclass(frozen=True)
class GeneratedSystem:
    A: Array
    C: list[Array]
    adjacency: Adjacency
    x0: Array
    blocks: tuple[Block, ...]

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def N(self) -> int:
        return len(self.C)


def _r3(x: float) -> float:
    return round(float(x), 3)


def _plant(n: int, rng: np.random.Generator) -> tuple[Array, tuple[Block, ...]]:
    m = n // 2
    sizes = [2] * m + ([1] if n % 2 else [])
    A = np.zeros((n, n))
    # Frequencies 0.4 apart (plus jitter < 0.1): distinct, so a child and its parent never
    # share a mode and a row on the child really observes both blocks.
    rank = rng.permutation(m)
    blocks: list[Block] = []
    roots: list[int] = []
    start = 0
    for b, size in enumerate(sizes):
        if size == 2:
            w = _r3(0.8 + 0.4 * rank[b] + rng.uniform(0.0, 0.1))
            zeta = _r3(rng.uniform(0.05, 0.2))
            A[start : start + 2, start : start + 2] = [[-zeta, w], [-w, -zeta]]
        else:
            A[start, start] = -_r3(rng.uniform(0.5, 1.5))
        parent: int | None = None
        if roots and rng.random() < 0.5:
            parent = roots[int(rng.integers(len(roots)))]
        else:
            roots.append(b)
        blocks.append(Block(start, size, parent))
        start += size
    for blk in blocks:
        if blk.parent is not None:
            p = blocks[blk.parent]
            dst = blk.start + int(rng.integers(blk.size))
            src = p.start + int(rng.integers(p.size))
            A[dst, src] = _r3(rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.8))
    return A, tuple(blocks)


def _sensors(N: int, n: int, blocks: tuple[Block, ...], rng: np.random.Generator) -> list[Array]:
    state_block = [b for b, blk in enumerate(blocks) for _ in range(blk.size)]
    order = rng.permutation(N)
    first: list[int] = [0] * N
    for pos, i in enumerate(order):
        if pos < len(blocks):  # coverage: every block is seen directly by someone
            blk = blocks[pos]
            first[i] = blk.start + int(rng.integers(blk.size))
        else:
            first[i] = int(rng.integers(n))
    seen: set[tuple[tuple[int, float], ...]] = set()
    C: list[Array] = []

    def related(a: int, b: int) -> bool:
        return a == b or blocks[a].parent == b or blocks[b].parent == a

    for i in range(N):
        states = [first[i]]
        # On the same block or its parent a second row adds no rank; on its child it would
        # make the first row redundant.
        others = [s for s in range(n) if not related(state_block[s], state_block[first[i]])]
        if others and rng.random() < 0.4:
            states.append(others[int(rng.integers(len(others)))])
        while True:
            coef = [_r3(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0)) for _ in states]
            key = tuple(zip(states, coef, strict=True))
            if key not in seen:
                break
        seen.add(key)
        Ci = np.zeros((len(states), n))
        for r, (s, k) in enumerate(key):
            Ci[r, s] = k
        C.append(Ci)
    return C


def _digraph(N: int, rng: np.random.Generator) -> Adjacency:
    adj = np.zeros((N, N), dtype=np.int64)
    cycle = rng.permutation(N)
    succ = {int(cycle[k]): int(cycle[(k + 1) % N]) for k in range(N)}
    lo, hi = min(2, N - 1), min(3, N - 1)
    for i in range(N):
        adj[i, succ[i]] = 1
        extra = int(rng.integers(lo, hi + 1)) - 1
        free = [j for j in range(N) if j != i and j != succ[i]]
        if extra:
            adj[i, rng.choice(free, size=extra, replace=False)] = 1
    return adj


def generate_system(N: int, seed: int = 0, n: int | None = None) -> GeneratedSystem:
    """The random system, sensors, graph and initial state behind :func:`generate_scenario`."""
    if N < 2:
        raise ValueError(f"N: expected at least 2 agents, found {N}")
    n = max(2, N // 2) if n is None else n
    if not 1 <= n <= 2 * N:
        raise ValueError(f"n: expected 1 .. 2N = {2 * N} states, found {n}")
    if seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, found {seed}")
    rng = np.random.default_rng(seed)
    A, blocks = _plant(n, rng)
    C = _sensors(N, n, blocks, rng)
    adj = _digraph(N, rng)
    x0 = np.round(rng.uniform(-1.0, 1.0, n), 3)
    if observable_basis(A, np.vstack(C)).shape[0] < n:  # pragma: no cover - by construction
        raise AssertionError(f"generated (A, C) is not observable (N={N}, seed={seed})")
    return GeneratedSystem(A=A, C=C, adjacency=adj, x0=x0, blocks=blocks)


def longest_route_hops(sys_: GeneratedSystem) -> tuple[int, int]:
    """(hops of the longest CN route, largest channel order) of the paper-objective plan."""
    plan = build_plan(sys_.A, sys_.C, sys_.adjacency, "paper")
    hops = max((f.hops for f in plan.flows), default=0)
    order = max(ch.order for a in plan.agents for ch in a.channels)
    return hops, order


def tau_bar_for(hops: int, per_hop: float, dt: float = DT) -> float:
    """``hops * per_hop`` rounded up to a whole number of ``dt``."""
    k = math.ceil(hops * per_hop / dt - 1e-9)
    return round(k * dt, 12)


def _count(k: int, noun: str) -> str:
    return f"{k} {noun}{'' if k == 1 else 's'}"


def _num(x: float) -> str:
    x = float(x)
    return repr(0.0 if x == 0 else x)


def _row(v: NDArray[np.float64]) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def _matrix(M: NDArray[np.float64]) -> str:
    return "[\n" + "".join(f"  {_row(r)},\n" for r in M) + "]"


def _int_matrix(M: Adjacency) -> str:
    return "[\n" + "".join(f"  [{', '.join(str(int(x)) for x in r)}],\n" for r in M) + "]"


def generate_scenario(
    N: int,
    seed: int = 0,
    *,
    n: int | None = None,
    duration: float = 5.0,
    delay_low: float = 0.005,
    delay_high: float = 0.020,
) -> str:
    """TOML text of a random valid scenario with ``N`` agents (see the module docstring)."""
    if not 0 <= delay_low <= delay_high:
        raise ValueError(f"delay: expected 0 <= low <= high, found [{delay_low}, {delay_high}]")
    if not duration > T_DELTA or abs(duration / DT - round(duration / DT)) > 1e-6:
        raise ValueError(
            f"duration: expected a multiple of dt = {DT:g} above t_delta = {T_DELTA:g}, "
            f"found {duration}"
        )
    g = generate_system(N, seed, n)
    hops, order = longest_route_hops(g)
    tau_bar = tau_bar_for(hops, delay_high)
    roots = sum(b.parent is None for b in g.blocks)
    route = f"{_count(hops, 'hop')} x {delay_high:g} s"
    agents = "".join(
        f"\n[[agent]]   # sees {', '.join(f'x{int(s) + 1}' for s in np.flatnonzero(Ci.any(0)))}\n"
        f"C = {_matrix(Ci)}\n"
        for Ci in g.C
    )
    return f"""\
# Generated by fdo generate (fdo generate {N} --seed {seed} --duration {duration:g}).
# {len(g.blocks)} blocks: {_count(roots, "root")}, {len(g.blocks) - roots} driven by one root each;
# channel orders <= {order}; a random Hamiltonian cycle plus 1-2 random out-edges per agent;
# longest CN route {route} per hop <= tau_bar = {tau_bar:g} s.
name = "generated-N{N}-seed{seed}"
description = "Random scenario: {N} agents, {g.n} states, out-degree 2-3, uniform \
{delay_low * 1e3:g}-{delay_high * 1e3:g} ms per hop."

[system]
A = {_matrix(g.A)}
{agents}
[graph]
# adjacency[i][j] = 1 iff agent i+1 sends to agent j+1
adjacency = {_int_matrix(g.adjacency)}

[observer]
t_delta = {_num(T_DELTA)}
omega = {_row(np.arange(1.0, order + 1.0))}
omega_bar = {_num(OMEGA_BAR)}

[network]
tau_bar = {_num(tau_bar)}
delay = {{ profile = "uniform", low = {_num(delay_low)}, high = {_num(delay_high)} }}

[plant]
dt = {_num(DT)}
duration = {_num(duration)}
x0 = {_row(g.x0)}
seed = {seed}
"""
