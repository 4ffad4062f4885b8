"""Bad messages never crash an agent: the v2 wire decoder, the node checks and the runtime, fuzzed.

Three levels, each with its expectation derived from how the junk was made, not from the code
under test:

- the decoder (``engine.wire.decode``) and the node protocol on arbitrary bytes, arbitrary
  msgpack values and single-field mutations of a real bundle: only their own error, with the
  kind the mutation stands for;
- the runtime on tests/test_runtime.py's random in-memory bus, with junk made from the real
  traffic put among it: duplicates, replays of older bundles, malformed, oversized, other
  versions, wrong types, NaN/Inf, wrong sizes, unknown edges and origins, stale and far-future
  samples, bad output samples. The estimates stay bit-identical to ``fdo simulate``, every
  junk message is counted once under the kind it was made as, no real message is counted
  twice, and a flood of junk leaves no state behind (memory bounded);
- a real swarm (Zenoh, one process per agent) fed junk on its keys: metrics.json counts it
  by kind in ``bad_messages_by_kind`` and the trace is bit-identical to ``fdo simulate``.

``FDO_FUZZ_EXAMPLES`` scales the hypothesis example counts (CI keeps the defaults).
"""

from __future__ import annotations

import json
import math
import os
import random
import tracemalloc
from collections import Counter, deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from fdo.agent.core import KIND_X, KIND_Z
from fdo.agent.methods import make_method
from fdo.config.design import design
from fdo.config.scenario import Scenario
from fdo.engine.badmsg import HORIZON, KINDS, MAX_BUNDLE_BYTES, by_kind, y_fault
from fdo.engine.driver import AgentDriver
from fdo.engine.inprocess import run_scenario
from fdo.engine.runtime import AgentRuntime
from fdo.engine.wire import Block, Bundle, WireError, decode, encode
from fdo.net.protocol import ProtocolError, finite, pack, uint, unpack
from tests.helpers import edge, short_file

SCALE = float(os.environ.get("FDO_FUZZ_EXAMPLES", "1"))


def examples(n: int, shrink: bool = True) -> settings:
    phases = [Phase.explicit, Phase.reuse, Phase.generate, *([Phase.shrink] if shrink else [])]
    return settings(
        max_examples=max(1, int(n * SCALE)),
        deadline=None,
        phases=phases,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# --- the decoder ----------------------------------------------------------------------------

REAL = Bundle(
    1234,
    7,
    (
        Block(KIND_Z, 2, 1230, (0, 2), np.array([0.5, -2.0])),
        Block(KIND_Z, 3, 1234, (1,), np.array([4.0])),
    ),
)
_DROP = object()


def _raw(**changes: Any) -> dict[str, Any]:
    """The real bundle as a msgpack map, with fields replaced (``_DROP``: removed)."""
    d: dict[str, Any] = msgpack.unpackb(encode(REAL), raw=False)
    for k, v in changes.items():
        if v is _DROP:
            del d[k]
        else:
            d[k] = v
    return d


def _block(**changes: Any) -> list[Any]:
    """Block 0 of the real bundle as its wire list, with positions replaced."""
    b: list[Any] = _raw()["b"][0]
    pos = {"kind": 0, "origin": 1, "sample": 2, "rows": 3, "x": 4}
    for k, v in changes.items():
        b[pos[k]] = v
    return b


NAN_X = np.array([0.5, math.nan]).tobytes()
INF_X = np.array([-math.inf, 1.0]).tobytes()

# (field changes, the kind of fault they make)
MUTATIONS: list[tuple[dict[str, Any], str]] = [
    ({"v": 1}, "version"),
    ({"v": 3}, "version"),
    ({"v": True}, "version"),
    ({"v": 2.0}, "version"),
    ({"v": "2"}, "version"),
    ({"v": _DROP}, "version"),
    ({"k": -1}, "schema"),
    ({"k": 1.0}, "schema"),
    ({"k": True}, "schema"),
    ({"k": _DROP}, "schema"),
    ({"q": [1]}, "schema"),
    ({"q": None}, "schema"),
    ({"b": "blocks"}, "schema"),
    ({"b": {"0": 1}}, "schema"),
    ({"b": [[1, 2, 3]]}, "schema"),
    ({"b": [_block(kind="y")]}, "schema"),
    ({"b": [_block(kind=1)]}, "schema"),
    ({"b": [_block(origin=-1)]}, "schema"),
    ({"b": [_block(origin=2.0)]}, "schema"),
    ({"b": [_block(sample=None)]}, "schema"),
    ({"b": [_block(rows=[0, -1], x=np.zeros(2).tobytes())]}, "schema"),
    ({"b": [_block(rows=[0, True], x=np.zeros(2).tobytes())]}, "schema"),
    ({"b": [_block(rows="02")]}, "schema"),
    ({"b": [_block(x=[0.5, -2.0])]}, "schema"),
    ({"b": [_block(x=b"\x00" * 15)]}, "schema"),
    ({"extra": 1}, "schema"),
    ({"b": [_block(x=NAN_X)]}, "non_finite"),
    ({"b": [_block(x=INF_X)]}, "non_finite"),
    ({"b": [_block(rows=[0])]}, "shape"),
    ({"b": [_block(x=np.zeros(3).tobytes())]}, "shape"),
]


@pytest.mark.parametrize(("changes", "kind"), MUTATIONS, ids=[str(m[0])[:40] for m in MUTATIONS])
def test_each_field_mutation_is_its_kind(changes: dict[str, Any], kind: str) -> None:
    data = msgpack.packb(_raw(**changes), use_bin_type=True)
    with pytest.raises(WireError) as e:
        decode(data)
    assert e.value.kind == kind


def test_real_bundle_round_trips_and_huge_finite_values_are_not_non_finite() -> None:
    b = decode(encode(REAL))
    assert (b.sample, b.seq, len(b.blocks)) == (1234, 7, 2)
    for got, want in zip(b.blocks, REAL.blocks, strict=True):
        assert (got.kind, got.origin, got.sample, got.rows) == (
            want.kind,
            want.origin,
            want.sample,
            want.rows,
        )
        assert np.array_equal(got.values, want.values)
    big = Block(KIND_X, 1, 5, (), np.array([1.7e308, 1.7e308, -1.0]))  # the sum overflows
    assert np.array_equal(decode(encode(Bundle(5, 0, (big,)))).blocks[0].values, big.values)


def test_malformed_and_oversized() -> None:
    data = encode(REAL)
    for cut in range(len(data)):
        with pytest.raises(WireError) as e:
            decode(data[:cut])
        assert e.value.kind == "malformed", cut
    with pytest.raises(WireError, match="not msgpack") as e:
        decode(data + b"\x00")  # trailing bytes
    assert e.value.kind == "malformed"
    for other in ([1, 2], 5, "z", None, b"\x01"):
        with pytest.raises(WireError) as e:
            decode(msgpack.packb(other))
        assert e.value.kind == "malformed"
    with pytest.raises(WireError) as e:
        decode(msgpack.packb({1: 2}))  # a map, but not with string keys
    assert e.value.kind == "malformed"
    # Refused by its length alone: these bytes would be a valid bundle's prefix.
    with pytest.raises(WireError) as e:
        decode(data + b"\x00" * MAX_BUNDLE_BYTES)
    assert e.value.kind == "oversized"


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=40),
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.sampled_from(["v", "k", "q", "b", "m", "y", "t0"]), inner, max_size=6)
    ),
    max_leaves=10,
)


@examples(300)
@given(st.binary(max_size=200))
def test_decode_arbitrary_bytes_raises_only_wire_errors(data: bytes) -> None:
    try:
        decode(data)
    except WireError as e:
        assert e.kind in KINDS
    try:
        unpack(data, "y")
    except ProtocolError as e:
        assert e.kind in KINDS


def _well_formed(b: Bundle) -> None:
    """What decodes is exactly a well-formed bundle."""
    assert all(type(v) is int and v >= 0 for v in (b.sample, b.seq))
    for x in b.blocks:
        assert x.kind in (KIND_Z, KIND_X)
        assert all(type(v) is int and v >= 0 for v in (x.origin, x.sample, *x.rows))
        assert x.values.dtype == np.float64 and np.isfinite(x.values).all()
        assert x.kind == KIND_X or len(x.rows) == x.values.size


@examples(150)
@given(
    msgpack_values,
    st.dictionaries(st.sampled_from(["v", "k", "q", "b"]), msgpack_values),
    st.lists(msgpack_values, max_size=5),
)
def test_decode_arbitrary_msgpack_raises_only_wire_errors(
    value: Any, changes: dict[str, Any], block: list[Any]
) -> None:
    for obj in (value, _raw(**changes), _raw(b=[block]), _raw(b=[_block(), block])):
        try:
            _well_formed(decode(msgpack.packb(obj, use_bin_type=True)))
        except WireError as e:
            assert e.kind in KINDS


@examples(100)
@given(msgpack_values)
def test_node_messages_raise_only_protocol_errors(value: Any) -> None:
    for data in (msgpack.packb(value, use_bin_type=True), pack("y", k=value, t0=value, y=value)):
        try:
            got = unpack(data, "y")
        except ProtocolError as e:
            assert e.kind in ("malformed", "version", "schema")
            continue
        for f, key in ((uint, "k"), (finite, "t0")):
            try:
                f(got, key)
            except ProtocolError as e:
                assert e.kind in ("schema", "non_finite")


# --- scenarios and the output-sample check ----------------------------------------------------
# dt = 0.01 and 1.6 s: 160 samples, the estimates exact from sample 127 on; a bus run takes
# a fraction of a second.

EXTRA: dict[str, dict[str, Any]] = {
    "paper": {},  # constant delay: every path has a fixed lag
    "ring-multihop": {"network": {"edge": [edge(4, 1, loss=0.2)]}},  # random delay and loss
}


def _scenario(name: str, tmp: Path) -> Scenario:
    extra = {"plant": {"dt": 0.01}, **EXTRA[name]}
    return short_file(tmp, name, 1.6, extra)


def _runtimes(sc: Scenario, method: str) -> dict[int, AgentRuntime]:
    m = make_method(method, sc.system, design(sc))
    flows = m.flows()
    return {
        i: AgentRuntime(m.core(i), flows, sc.netem, sc.system.dt) for i in range(1, sc.system.N + 1)
    }


def test_output_sample_faults(tmp_path: Path) -> None:
    sc = _scenario("paper", tmp_path)
    rt = _runtimes(sc, "kernel")[1]
    y = np.array([1.0, 2.0])
    assert y_fault(rt, 0, y, 2) is None
    rt.on_y(0, y)
    rt.on_y(1, y)  # observed at once (a kernel core is not lock-step)
    assert rt.observed == 1
    cases: list[tuple[Any, Any, str]] = [
        (1, y, "duplicate"),
        (0, y, "duplicate"),
        (HORIZON + 2, y, "future"),  # the agent is at sample 0, observed 1
        (2**62, y, "future"),
        (2, np.zeros(3), "shape"),
        (2, np.zeros((2, 1)), "shape"),
        (2, np.array([1.0, math.nan]), "non_finite"),
        (2, np.array([math.inf, 1.0]), "non_finite"),
        (-1, y, "schema"),
        (True, y, "schema"),
        (2.0, y, "schema"),
        (2, [1.0, 2.0], "schema"),
    ]
    for k, v, kind in cases:
        assert y_fault(rt, k, v, 2) == kind, (k, v)
    assert y_fault(rt, HORIZON + 1, y, 2) is None  # the edge of the window
    assert y_fault(rt, 2, np.array([1.7e308, 1.7e308]), 2) is None  # finite, the sum is not


# --- the runtime on a bus with junk -----------------------------------------------------------

JUNK = (
    "link.duplicate",
    "link.reordered",
    "link.malformed",
    "link.oversized",
    "link.version",
    "link.schema",
    "link.non_finite",
    "link.shape",
    "link.unknown_edge",
    "link.unknown_origin",
    "link.stale",
    "link.future",
    "y.duplicate",
    "y.future",
    "y.shape",
    "y.non_finite",
    "y.schema",
)


@dataclass
class _Bus:
    sc: Scenario
    rts: dict[int, AgentRuntime]
    Y: list[np.ndarray]
    rng: random.Random
    links: dict[tuple[int, int], deque[bytes]] = field(default_factory=dict)
    real: dict[tuple[int, int], list[bytes]] = field(default_factory=dict)  # delivered, in order
    fed: dict[int, int] = field(default_factory=dict)  # next output sample per agent
    expected: dict[int, Counter[str]] = field(default_factory=dict)


def deliver(d: AgentDriver, src: int, raw: bytes) -> bool:
    """What the agent node does with a link payload; whether the runtime kept it."""
    try:
        b = decode(raw)
    except WireError as e:
        d.rt.bad_kinds["link." + e.kind] += 1
        return False
    before = d.rt.bad
    d.on_link(src, b, len(raw))
    return d.rt.bad == before


def feed_y(d: AgentDriver, k: Any, y: Any, outputs: int) -> bool:
    """What the agent node does with an output sample; whether the runtime took it."""
    fault = y_fault(d.rt, k, y, outputs)
    if fault is not None:
        d.rt.bad_kinds["y." + fault] += 1
        return False
    d.on_y(k, y)
    return True


def _mutate(raw: bytes, **changes: Any) -> bytes:
    d = msgpack.unpackb(raw, raw=False)
    d.update(changes)
    return bytes(msgpack.packb(d, use_bin_type=True))


def _one_block(rt: AgentRuntime, src: int, x: Block, **changes: Any) -> bytes:
    """A bundle holding one (changed) block, at the link's next sample: only the change is bad."""
    return encode(Bundle(rt._last[src] + 1, 0, (replace(x, **changes),)))


def _link_junk(bus: _Bus, junk: str) -> tuple[int, int, bytes] | None:
    """One junk payload made from a real bundle delivered on some link: ``(src, dst, bytes)``."""
    rng = bus.rng
    if not bus.real:
        return None
    (src, dst), history = rng.choice(sorted(bus.real.items()))
    rt, raw = bus.rts[dst], history[-1]
    b = decode(raw)
    x = rng.choice(b.blocks)
    o = rt.origins[x.origin]
    kind = junk.split(".")[1]
    if kind == "duplicate":
        return src, dst, raw  # the newest real bundle on the link, again
    if kind == "reordered":
        older = [h for h in history if decode(h).sample < b.sample]
        return (src, dst, rng.choice(older)) if older else None
    if kind == "malformed":
        return src, dst, raw[: rng.randrange(len(raw))] if rng.random() < 0.5 else raw + b"\x01"
    if kind == "oversized":
        return src, dst, raw + b"\x00" * MAX_BUNDLE_BYTES
    if kind == "version":
        return src, dst, _mutate(raw, v=rng.choice([0, 1, 3, "2", None, 2.5]))
    if kind == "schema":
        f, v = rng.choice([("k", -1), ("q", "s"), ("b", None), ("b", [[1]]), ("x", 0)])
        return src, dst, _mutate(raw, **{f: v})
    if kind == "non_finite":
        vals = np.array(x.values, copy=True)
        vals[rng.randrange(vals.size)] = rng.choice([math.nan, math.inf, -math.inf])
        return src, dst, _one_block(rt, src, x, values=vals)
    if kind == "shape":
        if x.kind == KIND_Z and len(x.rows) > 1:  # a subset of the edge's rows
            return src, dst, _one_block(rt, src, x, rows=x.rows[:-1], values=x.values[:-1])
        if x.kind == KIND_Z:
            return src, dst, _one_block(rt, src, x, rows=(x.rows[0] + 1,))
        return src, dst, _one_block(rt, src, x, values=np.zeros(x.values.size + 1))
    if kind == "unknown_edge":
        return rng.choice([s for s in range(1, 60) if s not in rt.in_links]), dst, raw
    if kind == "unknown_origin":
        foreign = [dst, len(bus.rts) + 1, 2**40, *(j for j in bus.rts if j not in rt.origins)]
        return src, dst, _one_block(rt, src, x, origin=rng.choice(foreign))
    if kind == "stale":
        if o.start > 0:
            return src, dst, _one_block(rt, src, x, sample=rng.randrange(o.start))
        inb = rt.inbound.get(x.origin)
        if inb is not None and inb.offset is not None and o.start + inb.offset[0] < rt.k:
            return src, dst, _one_block(rt, src, x, sample=o.start)  # used long ago
        return None
    if kind == "future":
        far = max(rt.k, rt.observed) + HORIZON + rng.choice([1, 10**6, 2**62])
        if rng.random() < 0.5:
            return src, dst, _mutate(raw, k=far)
        nxt = rt._last[src] + 1
        return src, dst, encode(Bundle(nxt, 0, (replace(x, sample=nxt + 1),)))
    raise AssertionError(junk)


def _inject(bus: _Bus, drv: dict[int, AgentDriver], junk: str) -> None:
    """Hand one junk message to an agent, as its node would; record the kind it was made as."""
    rng = bus.rng
    if junk.startswith("y."):
        i = rng.choice(sorted(bus.rts))
        rt, Y = bus.rts[i], bus.Y[i - 1]
        m, k = Y.shape[1], bus.fed[i]
        args: tuple[Any, Any]
        if junk == "y.duplicate":
            if rt.observed < 0:
                return
            j = rng.randint(0, rt.observed)
            args = (j, Y[j])
        elif junk == "y.future":
            args = (max(rt.k, rt.observed) + HORIZON + rng.choice([1, 10**6, 2**62]), Y[0])
        elif junk == "y.shape":
            args = (k, np.zeros(m + rng.choice([-1, 1])))
        elif junk == "y.non_finite":
            args = (k, np.full(m, rng.choice([math.nan, math.inf])))
        else:
            args = rng.choice([(-1, Y[0]), (True, Y[0]), (0, [1.0] * m), (1.0, Y[0])])
        assert not feed_y(drv[i], args[0], args[1], m)
        bus.expected[i][junk] += 1
        return
    got = _link_junk(bus, junk)
    if got is None:
        return
    src, dst, raw = got
    assert not deliver(drv[dst], src, raw)
    bus.expected[dst][junk] += 1


def run_bus_with_junk(
    sc: Scenario, method: str, seed: int, junk: list[str], rate: float
) -> tuple[np.ndarray, _Bus]:
    """tests/test_runtime.py's random bus (per-link FIFO, random interleaving), plus junk."""
    rng = random.Random(seed)
    rts = _runtimes(sc, method)
    drv = {i: AgentDriver(rt, sc.K) for i, rt in rts.items()}
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    bus = _Bus(sc, rts, Y, rng, fed=dict.fromkeys(rts, 0))
    bus.expected = {i: Counter() for i in rts}
    xhat = np.full((sc.system.N, sc.K, sc.system.n), np.nan)
    todo = list(junk)

    def post(i: int) -> None:
        for f in drv[i].sends():
            bus.links.setdefault((i, f.dst), deque()).append(encode(f.msg))

    def pop(src: int, dst: int) -> None:
        raw = bus.links[(src, dst)].popleft()
        assert deliver(drv[dst], src, raw), "a real bundle was dropped"
        bus.real.setdefault((src, dst), []).append(raw)
        post(dst)

    while not all(d.done for d in drv.values()):
        if todo and rng.random() < rate:
            _inject(bus, drv, todo.pop())
            continue
        busy = [e for e, q in bus.links.items() if q]
        if busy and rng.random() < 0.6:
            pop(*rng.choice(busy))
        else:
            i = rng.choice(sorted(rts))
            rt = rts[i]
            if bus.fed[i] < sc.K and rt.observed < rt.k + 50:  # the plant's window
                assert feed_y(drv[i], bus.fed[i], Y[i - 1][bus.fed[i]], Y[i - 1].shape[1])
                bus.fed[i] += 1
                post(i)
        for i, d in drv.items():
            for k, x in d.steps():
                xhat[i - 1, k] = x
            post(i)
    while todo:  # junk left over: after the end, on the same links
        _inject(bus, drv, todo.pop())
    while busy := [e for e, q in bus.links.items() if q]:
        pop(*busy[0])
    return xhat, bus


def _check(sc: Scenario, method: str, seed: int, junk: list[str], rate: float) -> None:
    ref = run_scenario(sc, method)
    xhat, bus = run_bus_with_junk(sc, method, seed, junk, rate)
    assert np.array_equal(ref.xhat.view(np.uint64), xhat.view(np.uint64))
    for i, rt in bus.rts.items():
        want = dict(sorted(bus.expected[i].items()))
        assert by_kind(rt) == want, f"agent {i}"
        assert rt.bad == sum(n for k, n in want.items() if k.startswith("link.")) - sum(
            n for k, n in want.items() if k in _DECODER_KINDS
        )
        assert rt.core.stats.bad_messages == 0  # the runtime stopped it all before the core
        assert not rt.ys  # every output sample taken was used
        for inb in rt.inbound.values():  # what it holds is due after the run's last step
            for s in inb.arrived:
                tm = rt.timing(inb.path, s)
                assert tm is not None and tm[0] >= sc.K, f"agent {i} keeps a used block {s}"
    # No real message counted twice, no junk counted as traffic: the in-process engine's counts.
    for (src, dst), e in ref.edges.items():
        c = bus.rts[dst].edges.get(src)
        got = (c.messages, c.floats, c.lost) if c else (0, 0, 0)
        assert got == (e.messages, e.floats, e.lost), (src, dst)


#: Kinds the decoder finds (the node counts them; the runtime never sees the message).
_DECODER_KINDS = {
    f"link.{k}" for k in ("malformed", "oversized", "version", "schema", "non_finite")
}

junk_lists = st.lists(st.sampled_from(JUNK), min_size=1, max_size=40)
CASES = [("paper", "kernel"), ("ring-multihop", "kernel"), ("paper", "luenberger")]


@pytest.mark.parametrize(("name", "method"), CASES, ids=[f"{n}-{m}" for n, m in CASES])
def test_runtime_drops_junk_and_keeps_the_estimates(
    name: str, method: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    sc = _scenario(name, tmp_path_factory.mktemp(name))

    @examples(5, shrink=False)  # a bus run is slow to shrink; the seed reproduces it
    @given(st.integers(0, 2**32), junk_lists, st.floats(0.002, 0.05))
    def prop(seed: int, junk: list[str], rate: float) -> None:
        _check(sc, method, seed, junk, rate)

    prop()


@pytest.mark.parametrize(("name", "method"), CASES, ids=[f"{n}-{m}" for n, m in CASES])
def test_every_kind_of_junk(name: str, method: str, tmp_path: Path) -> None:
    """Each junk kind three times in one run (the property test samples them at random)."""
    sc = _scenario(name, tmp_path)
    _, bus = run_bus_with_junk(sc, method, 7, [*JUNK, *JUNK, *JUNK], 0.02)
    _check(sc, method, 7, [*JUNK, *JUNK, *JUNK], 0.02)
    made = sum(bus.expected.values(), Counter())
    stale_possible = {"link.stale"} if method == "kernel" else set()  # baselines start at 0
    missing = {j for j in JUNK if not made[j]} - ({"link.stale"} - stale_possible)
    assert not missing, f"never made: {missing}"


def test_blocks_out_of_order_or_twice_in_a_bundle(tmp_path: Path) -> None:
    sc = _scenario("ring-multihop", tmp_path)
    rt = _runtimes(sc, "kernel")[1]
    # Agent 1 gets 3's rows (via 4) and 4's own from its one in-link 4 -> 1.
    assert rt.in_links == [4] and {3, 4} <= set(rt.origins)

    def blk(j: int, s: int) -> Block:
        o = rt.origins[j]
        return Block(o.kind, j, s, o.in_rows, np.zeros(len(o.in_rows)))

    k0 = max(o.start for o in rt.origins.values())
    cases = [
        ((blk(3, k0), blk(3, k0)), "link.duplicate"),
        ((blk(4, k0), blk(3, k0)), "link.reordered"),
        ((blk(3, k0 + 1), blk(3, k0)), "link.reordered"),
    ]
    for n, (blocks, kind) in enumerate(cases, 1):
        rt.on_link(4, Bundle(k0 + 2, 0, blocks), 100)
        assert rt.bad == n and rt.bad_kinds[kind] >= 1
    assert not rt.edges  # none of it counted as traffic
    rt.on_link(4, Bundle(k0 + 2, 0, (blk(3, k0), blk(3, k0 + 1), blk(4, k0 + 2))), 100)
    assert rt.bad == 3 and rt.edges[4].messages == 1


def _flood(d: AgentDriver, src: int, x: Block, n: int, outputs: int) -> None:
    """``n`` rounds of junk of every kind the runtime checks, at ever newer samples."""
    rt = d.rt
    rng = np.random.default_rng(0)
    for r in range(n):
        s = int(rng.integers(0, 2**62))
        far = max(rt.k, rt.observed) + HORIZON + 1 + r
        for raw in (
            encode(Bundle(far, r, (x,))),  # a far-future bundle
            encode(Bundle(rt._last.get(src, -1) + 1, r, (replace(x, sample=s),))),  # future
            encode(Bundle(rt._last.get(src, -1) + 1, r, (replace(x, origin=99),))),
            encode(Bundle(rt._last.get(src, -1) + 1, r, (replace(x, values=x.values[:-1]),))),
            b"\x93" + bytes(r % 200),
        ):
            deliver(d, src, raw)
        deliver(d, 50 + r % 7, encode(Bundle(r, r, (x,))))  # no such edge
        feed_y(d, far, np.zeros(outputs), outputs)
        feed_y(d, 1 + r % 3, np.zeros(outputs + 1), outputs)


def test_a_flood_of_junk_leaves_nothing_behind(tmp_path: Path) -> None:
    sc = _scenario("ring-multihop", tmp_path)
    rt = _runtimes(sc, "kernel")[1]
    d = AgentDriver(rt, sc.K)
    o = rt.origins[3]
    x = Block(o.kind, 3, o.start, o.in_rows, np.arange(1.0, len(o.in_rows) + 1))
    _flood(d, 4, x, 200, 2)  # warm up: every counter key and cache exists
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    _flood(d, 4, x, 5000, 2)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    # 40 000 messages; a few bytes apiece would be 100 kB and more.
    assert grown < 20_000, f"{grown} bytes kept for 40 000 dropped messages"
    assert rt.bad == 5200 * 4 and sum(by_kind(rt).values()) == 5200 * 8
    assert not rt.ys and not rt.edges and not rt.netem_rows and not rt._last
    assert all(not e.arrived and not e.got and not e.due for e in [*rt.inbound.values()])
    assert not rt._queued


# --- a real swarm -----------------------------------------------------------------------------


@pytest.mark.slow
def test_swarm_counts_bad_messages_by_kind(tmp_path: Path) -> None:
    """Junk on agent 1's keys through the launcher's own session: counted by kind in
    metrics.json, and the estimates bit-identical to ``fdo simulate``."""
    from fdo.net.launcher import SwarmOptions, swarm_up

    sc = short_file(tmp_path, "paper", 2.0)
    rt = _runtimes(sc, "kernel")[1]
    src = rt.in_links[0]
    o = next(o for o in rt.origins.values() if o.path[-2] == src)
    # Sample 1900 of 2001, as the output junk below: still ahead of the link when the junk
    # lands (at 500, a fast host had already carried newer bundles: "reordered" instead).
    k = 1900
    good = Block(o.kind, o.origin, k, o.in_rows, np.zeros(len(o.in_rows)))
    stranger = next(j for j in range(1, sc.system.N + 1) if j != 1 and j not in rt.in_links)
    link_junk = {
        "link.malformed": b"\xc1",
        "link.version": msgpack.packb({"v": 1, "k": 0}),
        "link.schema": msgpack.packb({"v": 2, "k": -1, "q": 0, "b": []}),
        "link.oversized": b"\x00" * (MAX_BUNDLE_BYTES + 1),
        "link.non_finite": encode(
            Bundle(k, 0, (replace(good, values=np.full(len(o.in_rows), np.nan)),))
        ),
        "link.shape": encode(Bundle(k, 0, (replace(good, values=np.zeros(1), rows=(99,)),))),
        "link.unknown_origin": encode(Bundle(k, 0, (replace(good, origin=1),))),
        "link.future": encode(Bundle(2**62, 0, (good,))),
    }
    y_junk = {
        "y.malformed": b"\x00not msgpack",
        "y.version": msgpack.packb({"v": 3, "m": "y"}),
        "y.schema": pack("y", k=-1, t0=0.0, y=np.zeros(2).tobytes()),
        "y.shape": pack("y", k=1900, t0=0.0, y=np.zeros(3).tobytes()),
        "y.non_finite": pack("y", k=1900, t0=0.0, y=np.full(2, np.inf).tobytes()),
        "y.future": pack("y", k=2**40, t0=0.0, y=np.zeros(2).tobytes()),
    }
    injected = {"done": False}

    def inject(sw: Any) -> None:
        # As soon as agent 1 is up (it subscribes before it declares its token, and its
        # final counters come seconds later).
        if injected["done"] or sw.tr is None or ("agent", 1) not in sw.up:
            return
        link = sw.tr.publisher(sw.keys.link(src, 1))
        for data in link_junk.values():
            link.put(data)
        sw.tr.publisher(sw.keys.link(stranger, 1)).put(encode(Bundle(k, 0, (good,))))
        y = sw.tr.publisher(sw.keys.y(1))
        for data in y_junk.values():
            y.put(data)
        injected["done"] = True

    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False), on_status=inject).to_dict()
    assert injected["done"], "the run was over before the junk could be sent"
    want = dict.fromkeys([*link_junk, *y_junk, "link.unknown_edge"], 1)
    a1 = m["agents"][0]
    assert a1["bad_messages_by_kind"] == dict(sorted(want.items()))
    assert a1["bad_messages"] == len(want)
    for a in m["agents"][1:]:
        assert a["bad_messages_by_kind"] == {} and a["bad_messages"] == 0
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["agents"][0]["bad_messages_by_kind"] == a1["bad_messages_by_kind"]
    ref = run_scenario(sc, "kernel")
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
