"""The in-process engine counts payload bytes without encoding every message: check that the
count is exactly what the wire encoder produces, message by message and edge by edge."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fdo.agent.core import KIND_X, KIND_Z, Message
from fdo.config.scenario import load_scenario
from fdo.engine.bus import PayloadSizes
from fdo.engine.inprocess import run_scenario
from fdo.engine.wire import LinkMessage, encode
from fdo.netem import EdgeModel, Netem, Uniform
from tests.helpers import example

# Integers on both sides of every msgpack boundary (fixint, uint8, 16, 32, 64).
EDGES = [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**40, 2**63]
ints = st.one_of(st.sampled_from(EDGES), st.integers(0, 2**64 - 1))

#: One cache for every example, so a stale entry for another message would show.
SHARED = PayloadSizes()


@settings(max_examples=400, deadline=None)
@given(
    kind=st.sampled_from([KIND_Z, KIND_X]),
    origin=ints,
    dest=ints,
    sample=ints,
    seq=ints,
    rows=st.lists(st.sampled_from(EDGES[:8]), max_size=20).map(tuple),
    floats=st.integers(0, 40),
    delay=st.floats(0.0, 1e3, allow_nan=False),
)
def test_sizes_equal_the_encoded_length(
    kind: str,
    origin: int,
    dest: int,
    sample: int,
    seq: int,
    rows: tuple[int, ...],
    floats: int,
    delay: float,
) -> None:
    m = Message(kind, origin, dest, sample, rows, np.linspace(-1.0, 1.0, floats))
    assert SHARED(m, delay, seq) == len(encode(LinkMessage(m, delay, seq)))


def _expected_bytes(
    run_rows: list[tuple[int, int, int, int, int, float, bool]],
    flows: dict[tuple[int, int], tuple[int, ...]],
) -> dict[tuple[int, int], int]:
    """Re-encode every hop of the netem log, with the per-edge sequence numbers it implies."""
    out: dict[tuple[int, int], int] = {}
    seq: dict[tuple[int, int], int] = {}
    for src, dst, origin, dest, sample, delay, _lost in run_rows:
        e = (src, dst)
        rows = flows[(origin, dest)]
        m = Message(KIND_Z, origin, dest, sample, rows, np.zeros(len(rows)))
        out[e] = out.get(e, 0) + len(encode(LinkMessage(m, delay, seq.get(e, 0))))
        seq[e] = seq.get(e, 0) + 1
    return out


def _check(sc_name: str, netem: Netem | None = None) -> None:
    sc = load_scenario(example(sc_name))
    if netem is not None:
        sc = dataclasses.replace(sc, netem=netem)
    run = run_scenario(sc, "kernel")
    from fdo.agent.methods import make_method
    from fdo.config.design import design

    method = make_method("kernel", sc.spec(), design(sc))
    flows = {(f.origin, f.dest): f.rows for f in method.flows()}
    expected = _expected_bytes(run.netem.rows, flows)
    got = {e: c.payload_bytes for e, c in run.edges.items() if c.messages}
    assert got == expected
    assert sum(got.values()) > 0


def test_engine_bytes_constant_delays() -> None:
    # Constant, lossless edges take the engine's precomputed-transit path.
    _check("paper")


def test_engine_bytes_random_delays_and_loss() -> None:
    # Random delays, 20 % loss and 3-hop routes take the general path.
    _check("ring-multihop", Netem(EdgeModel(Uniform(0.01, 0.05), loss=0.2), seed=7))
