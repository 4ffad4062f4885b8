"""The in-process engine counts payload bytes without encoding every bundle: check that the
count is exactly what the wire encoder produces.

Bundle by bundle here (random shapes on both sides of every msgpack integer boundary);
engine-wide, tests/test_runtime.py encodes every bundle for real on its random bus and
finds the in-process engine's per-edge payload bytes equal to those.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fdo.agent.core import KIND_X, KIND_Z
from fdo.engine.bus import PayloadSizes
from fdo.engine.wire import Block, Bundle, decode, encode

# Integers on both sides of every msgpack boundary (fixint, uint8, 16, 32, 64).
EDGES = [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**40, 2**63]
ints = st.one_of(st.sampled_from(EDGES), st.integers(0, 2**64 - 1))

#: One cache for every example, so a stale entry for another bundle would show.
SHARED = PayloadSizes()


@st.composite
def blocks(draw: st.DrawFn) -> Block:
    kind = draw(st.sampled_from([KIND_Z, KIND_X]))
    rows = tuple(draw(st.lists(st.sampled_from(EDGES[:8]), max_size=12)))
    n = len(rows) if kind == KIND_Z else draw(st.integers(0, 20))
    return Block(kind, draw(ints), draw(ints), rows, np.linspace(-1.0, 1.0, n))


@settings(max_examples=400, deadline=None)
@given(sample=ints, seq=ints, bs=st.lists(blocks(), max_size=5))
def test_sizes_equal_the_encoded_length(sample: int, seq: int, bs: list[Block]) -> None:
    b = Bundle(sample, seq, tuple(bs))
    raw = encode(b)
    assert SHARED(b) == len(raw)
    back = decode(raw)
    assert (back.sample, back.seq, len(back.blocks)) == (sample, seq, len(bs))
    for x, y in zip(back.blocks, bs, strict=True):
        assert (x.kind, x.origin, x.sample, x.rows) == (y.kind, y.origin, y.sample, y.rows)
        assert np.array_equal(x.values.view(np.uint64), y.values.view(np.uint64))
