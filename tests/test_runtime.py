"""The networked agent's logic on an in-memory bus that delivers in a random order.

Whatever the order in which samples and link messages reach the agents (per-link FIFO, as
Zenoh guarantees, but arbitrary interleaving across links and agents), the runtimes must
step their cores with exactly the in-process engine's inputs: bit-identical estimates.
This is the logic proof; the Zenoh swarm tests prove it over real processes.
"""

from __future__ import annotations

import random
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.engine.runtime import AgentRuntime
from fdo.engine.wire import decode, encode
from tests.helpers import edge, short_file


def run_on_random_bus(sc: Scenario, method: str, seed: int) -> np.ndarray:
    rng = random.Random(seed)
    plan = design(sc)
    m = make_method(method, sc.spec(), plan)
    flows = m.flows()
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    rts = {i: AgentRuntime(m.core(i), flows, sc.netem, sc.dt) for i in range(1, sc.N + 1)}
    links: dict[tuple[int, int], deque[bytes]] = {}
    ys = dict.fromkeys(rts, 0)
    xhat = np.full((sc.N, sc.K, sc.n), np.nan)
    done = 0
    while done < sc.N:
        choice = rng.random()
        busy = [e for e, q in links.items() if q]
        if busy and choice < 0.6:
            src, dst = rng.choice(busy)
            raw = links[(src, dst)].popleft()
            for f in rts[dst].on_link(src, decode(raw), len(raw)):
                links.setdefault((dst, f.dst), deque()).append(encode(f.msg))
        else:
            i = rng.choice(list(rts))
            rt = rts[i]
            if ys[i] < sc.K and (rt.observed < rt.k + 50):  # the plant's window
                for f in rt.on_y(ys[i], Y[i - 1][ys[i]]):
                    links.setdefault((i, f.dst), deque()).append(encode(f.msg))
                ys[i] += 1
            while rt.k < sc.K and rt.ready():
                k, x = rt.step()
                for f in rt.observe_ready():
                    links.setdefault((i, f.dst), deque()).append(encode(f.msg))
                xhat[i - 1, k] = x
                if k == sc.K - 1:
                    done += 1
    return xhat


def _short(
    name: str, tmp: Path, extra: dict[str, Any] | None = None, duration: float = 1.6
) -> Scenario:
    return short_file(tmp, name, duration, extra)


@pytest.mark.parametrize(
    ("name", "extra"),
    [
        ("paper", None),
        ("paper-delay-free", None),
        ("ring-multihop", None),
        ("ring-multihop", {"network": {"edge": [edge(4, 1, loss=0.2)]}}),
    ],
    ids=["paper", "delay-free", "multihop", "multihop-lossy"],
)
@pytest.mark.parametrize("method", ["kernel", "luenberger", "finite-time"])
def test_random_bus_is_bit_identical_to_simulate(
    tmp_path: Path, name: str, extra: dict[str, Any] | None, method: str
) -> None:
    sc = _short(name, tmp_path, extra)
    ref = run_scenario(sc, method).xhat
    got = run_on_random_bus(sc, method, seed=1)
    assert np.array_equal(ref.view(np.uint64), got.view(np.uint64))
    assert not np.isnan(got[:, -1]).any()


def test_relays_forward_and_lost_messages_are_not_awaited(tmp_path: Path) -> None:
    sc = _short("ring-multihop", tmp_path, {"network": {"edge": [edge(4, 1, loss=0.3)]}})
    plan = design(sc)
    m = make_method("kernel", sc.spec(), plan)
    rt1 = AgentRuntime(m.core(1), m.flows(), sc.netem, sc.dt)
    # Agent 1 relays 3 -> 4 -> 1 -> 2 and receives from 3 (via 4) and from 4.
    assert rt1.next_hop == {(3, 2): 2}
    assert rt1.prev_hop == {(3, 1): 4, (3, 2): 4, (4, 1): 4}
    # A message from a sender that is not the route's previous hop is counted and dropped.
    from fdo.agent.core import KIND_Z, Message
    from fdo.engine.wire import LinkMessage

    bogus = LinkMessage(Message(KIND_Z, 3, 1, 0, (0, 1), np.zeros(2)), 0.0)
    assert rt1.on_link(2, bogus, 10) == [] and rt1.bad == 1
