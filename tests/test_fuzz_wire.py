"""Bad messages never crash an agent: the wire decoder, the node protocol and the runtime, fuzzed.

Three levels, each with independently derived expectations:

- the decoders (``engine.wire.decode``, ``net.protocol.unpack``) on arbitrary bytes, arbitrary
  msgpack values and single-field mutations of real messages: only their own error, with the
  kind the mutation stands for;
- the runtime on an in-memory bus (tests/test_runtime.py's, with the plant's window), with
  junk injected among the real traffic: duplicates, reordering, stale and far-future samples,
  unknown origins and edges, wrong sizes, NaN, forged delays, oversized payloads. The
  estimates stay bit-identical to ``fdo simulate``, every junk message is counted once under
  the kind it was made as, no real message is counted twice, and memory stays bounded;
- a real swarm (Zenoh, one process per agent) fed junk on its keys: the per-kind counts end
  up in metrics.json as ``bad_messages_by_kind``.

``FDO_FUZZ_EXAMPLES`` scales the hypothesis example counts (CI keeps the defaults).
"""

from __future__ import annotations

import json
import math
import os
import random
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from fdo.agent.core import KIND_X, KIND_Z, Message
from fdo.agent.methods import make_method
from fdo.cli.simulate import run_in_process
from fdo.config.design import design
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.badmsg import KINDS, MAX_MESSAGE_BYTES, BadMessages, kind_of
from fdo.engine.runtime import PRUNE_EVERY, AgentRuntime
from fdo.engine.wire import LinkMessage, WireError, decode, encode
from fdo.net.protocol import ProtocolError, finite, pack, uint, unpack
from tests.conftest import example

SCALE = float(os.environ.get("FDO_FUZZ_EXAMPLES", "1"))


def examples(n: int, shrink: bool = True) -> Callable[[Callable[..., None]], Callable[..., None]]:
    phases = [Phase.explicit, Phase.reuse, Phase.generate, *([Phase.shrink] if shrink else [])]
    return settings(
        max_examples=max(1, int(n * SCALE)),
        deadline=None,
        phases=phases,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# --- the decoders -------------------------------------------------------------------------

REAL = LinkMessage(Message(KIND_Z, 3, 1, 1234, (0, 2), np.array([0.5, -2.0])), 0.27, 7)


def _raw(**changes: Any) -> dict[str, Any]:
    d: dict[str, Any] = msgpack.unpackb(encode(REAL), raw=False)
    for k, v in changes.items():
        if v is _DROP:
            del d[k]
        else:
            d[k] = v
    return d


_DROP = object()
NAN_X = np.array([0.5, math.nan]).tobytes()
INF_X = np.array([math.inf, 1.0]).tobytes()

# (field changes, the kind of fault they make)
MUTATIONS: list[tuple[dict[str, Any], str]] = [
    ({"v": 2}, "version"),
    ({"v": True}, "version"),
    ({"v": 1.0}, "version"),
    ({"v": _DROP}, "version"),
    ({"t": "y"}, "schema"),
    ({"t": 1}, "schema"),
    ({"o": -1}, "schema"),
    ({"o": 1.0}, "schema"),
    ({"o": True}, "schema"),
    ({"d": "1"}, "schema"),
    ({"k": -5}, "schema"),
    ({"k": None}, "schema"),
    ({"k": _DROP}, "schema"),
    ({"q": [1]}, "schema"),
    ({"r": (0, -1)}, "schema"),
    ({"r": [0, True]}, "schema"),
    ({"r": "01"}, "schema"),
    ({"x": [0.5, 1.0]}, "schema"),
    ({"x": b"\x00" * 15}, "schema"),
    ({"x": NAN_X}, "non_finite"),
    ({"x": INF_X}, "non_finite"),
    ({"dl": math.nan}, "non_finite"),
    ({"dl": math.inf}, "non_finite"),
    ({"dl": -0.1}, "schema"),
    ({"dl": 1}, "schema"),
    ({"extra": 1}, "schema"),
    ({"r": [0]}, "shape"),
    ({"x": np.zeros(3).tobytes()}, "shape"),
]


@pytest.mark.parametrize(("changes", "kind"), MUTATIONS, ids=[f"{m[0]}" for m in MUTATIONS])
def test_each_field_mutation_is_its_kind(changes: dict[str, Any], kind: str) -> None:
    data = msgpack.packb(_raw(**changes), use_bin_type=True)
    with pytest.raises(WireError) as e:
        decode(data)
    assert e.value.kind == kind


def test_real_message_round_trips_and_huge_finite_values_are_not_nan() -> None:
    lm = decode(encode(REAL))
    assert lm.msg.rows == REAL.msg.rows and lm.delay == 0.27 and lm.seq == 7
    assert np.array_equal(lm.msg.values, REAL.msg.values)
    big = replace(REAL, msg=replace(REAL.msg, values=np.array([1.7e308, 1.7e308])))
    assert np.array_equal(decode(encode(big)).msg.values, big.msg.values)  # the sum overflows


def test_malformed_and_oversized() -> None:
    data = encode(REAL)
    for cut in range(len(data)):
        with pytest.raises(WireError) as e:
            decode(data[:cut])
        assert e.value.kind == "malformed", cut
    with pytest.raises(WireError, match="not msgpack") as e:
        decode(data + b"\x00")  # trailing bytes
    assert e.value.kind == "malformed"
    for other in ([1, 2], 5, "z", None, {1: 2}):
        with pytest.raises(WireError) as e:
            decode(msgpack.packb(other))
        assert e.value.kind == "malformed"
    with pytest.raises(WireError) as e:
        decode(b"\x00" * (MAX_MESSAGE_BYTES + 1))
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
        | st.dictionaries(st.sampled_from([*"vtodkrxq", "dl", "m", "y", "t0"]), inner, max_size=9)
    ),
    max_leaves=8,
)


@examples(300)
@given(st.binary(max_size=200))
def test_decode_arbitrary_bytes_raises_only_wire_errors(data: bytes) -> None:
    for f in (decode, lambda b: unpack(b, "y")):
        try:
            f(data)
        except (WireError, ProtocolError) as e:
            assert e.kind in KINDS
            assert kind_of(e) == e.kind


@examples(100)
@given(msgpack_values, st.dictionaries(st.sampled_from(sorted(_raw())), msgpack_values))
def test_decode_arbitrary_msgpack_raises_only_wire_errors(value: Any, changes: Any) -> None:
    for obj in (value, _raw(**changes)):
        data = msgpack.packb(obj, use_bin_type=True)
        try:
            lm = decode(data)
        except WireError as e:
            assert e.kind in KINDS
            continue
        # What decodes is exactly a well-formed message.
        assert lm.msg.kind in (KIND_Z, KIND_X) and np.isfinite(lm.msg.values).all()
        assert lm.delay >= 0 and math.isfinite(lm.delay)
        assert all(type(v) is int and v >= 0 for v in (lm.msg.origin, lm.msg.sample, lm.seq))


@examples(100)
@given(msgpack_values)
def test_node_messages_raise_only_protocol_errors(value: Any) -> None:
    d = {"v": 1, "m": "y", "k": value, "t0": value, "y": value}
    for data in (msgpack.packb(value, use_bin_type=True), pack("y", k=value, t0=value, y=value)):
        try:
            got = unpack(data, "y")
        except ProtocolError as e:
            assert e.kind in ("malformed", "version", "schema")
            continue
        assert msgpack.packb(got) == msgpack.packb(d)  # bytes: NaN != NaN as a value
        for f, key in ((uint, "k"), (finite, "t0")):
            try:
                f(got, key)
            except ProtocolError as e:
                assert e.kind in ("schema", "non_finite")


def test_node_message_kinds() -> None:
    assert unpack(pack("y", k=3), "y")["k"] == 3
    cases = [
        (b"\xc1", "malformed"),
        (msgpack.packb([1]), "malformed"),
        (msgpack.packb({"v": 2, "m": "y"}), "version"),
        (msgpack.packb({"v": True, "m": "y"}), "version"),
        (pack("ctl", cmd="stop"), "schema"),
    ]
    for data, kind in cases:
        with pytest.raises(ProtocolError) as e:
            unpack(data, "y")
        assert e.value.kind == kind
    with pytest.raises(ProtocolError) as e:
        finite({"t0": math.nan}, "t0")
    assert e.value.kind == "non_finite"
    with pytest.raises(ProtocolError) as e:
        uint({"k": True}, "k")
    assert e.value.kind == "schema"


def test_bad_message_counter() -> None:
    b = BadMessages()
    b.add("link", "duplicate")
    b.add("link", "duplicate")
    b.add("y", "shape")
    assert b.total == 3 and b.as_dict() == {"link.duplicate": 2, "y.shape": 1}
    with pytest.raises(ValueError, match="kind"):
        b.add("link", "weird")


# --- the runtime on a bus with junk -------------------------------------------------------
# Short scenarios at dt = 0.01 (150 samples): the bus runs in a fraction of a second.

EXTRA = {
    "paper": "",
    "ring-multihop": "\n[[network.edge]]\nsrc = 4\ndst = 1\nloss = 0.2\n",
    "paper-walk": "",
}
WINDOW = 50  # the plant's lead over the slowest agent, in samples


@cache
def _scenario(name: str, root: str) -> Scenario:
    base = "paper" if name == "paper-walk" else name
    text = example(base).read_text()
    text = text.replace("dt = 0.001", "dt = 0.01").replace("duration = 5.0", "duration = 1.5")
    if name == "paper-walk":  # a delay that grows state with time, and reorders in wall time
        text = text.replace(
            'delay = { profile = "constant", value = 0.27 }',
            'delay = { profile = "random_walk", low = 0.05, high = 0.27, step = 0.02 }',
        )
    p = Path(root) / f"{name}.toml"
    p.write_text(text + EXTRA[name])
    return load_scenario(p)


@cache
def _reference(name: str, method: str, root: str) -> Any:
    return run_in_process(_scenario(name, root), method, show_progress=False)


@dataclass
class _Bus:
    sc: Scenario
    rts: dict[int, AgentRuntime]
    links: dict[tuple[int, int], deque[bytes]]
    expected: dict[int, Counter[str]]
    last: dict[tuple[int, int], bytes]  # the newest real message delivered per link


def deliver(rt: AgentRuntime, src: int, raw: bytes) -> list[Any]:
    """What the agent node does with a link payload (net/nodes/agent.py ``handle``)."""
    try:
        return rt.on_link(src, decode(raw), len(raw))
    except WireError as e:
        rt.bad_messages.add("link", kind_of(e))
        return []


JUNK = (
    "duplicate",
    "reorder",
    "malformed",
    "oversized",
    "version",
    "schema",
    "non_finite",
    "shape",
    "unknown_edge",
    "unknown_flow",
    "delay",
    "stale",
    "future",
    "y.duplicate",
    "y.shape",
    "y.non_finite",
    "y.future",
    "y.schema",
)


def _mutate(raw: bytes, **changes: Any) -> bytes:
    d = msgpack.unpackb(raw, raw=False)
    d.update(changes)
    return bytes(msgpack.packb(d, use_bin_type=True))


def _inject(bus: _Bus, junk: str, rng: random.Random, Y: list[np.ndarray], fed: dict[int, int]):
    """Put one junk message on the bus (or hand it to an agent); record its expected kind."""
    if junk.startswith("y."):
        i = rng.choice(list(bus.rts))
        rt = bus.rts[i]
        k = fed[i]
        y: Any = None
        if junk == "y.duplicate":
            if rt.observed < 0:
                return
            k = rng.randint(0, rt.observed)
            y = Y[i - 1][k]
        elif junk == "y.future":
            k = max(rt.k, rt.observed) + rt.horizon + rng.choice([1, 10**6, 2**62])
            y = Y[i - 1][0]
        elif junk == "y.shape":
            y = np.zeros(Y[i - 1].shape[1] + rng.choice([-1, 1]))
        elif junk == "y.non_finite":
            y = np.full(Y[i - 1].shape[1], rng.choice([math.nan, math.inf]))
        elif junk == "y.schema":
            k, y = rng.choice([(-1, Y[i - 1][0]), (True, Y[i - 1][0]), (0, [1.0])])
        if k >= len(Y[i - 1]) and junk != "y.future":
            return
        assert rt.on_y(k, y) == []
        bus.expected[i][junk] += 1
        return
    if not bus.last:
        return
    (src, dst), raw = rng.choice(sorted(bus.last.items()))
    rt = bus.rts[dst]
    lm = decode(raw)
    m = lm.msg
    f = rt._flow[(m.origin, m.dest)]
    q = bus.links.setdefault((src, dst), deque())
    bad = raw
    kind = "link." + junk
    if junk == "duplicate":
        pass  # the same bytes again, after the original (links are FIFO)
    elif junk == "reorder":  # real traffic out of order: nothing is bad
        if len(q) > 1:
            i, j = rng.sample(range(len(q)), 2)
            q[i], q[j] = q[j], q[i]
        return
    elif junk == "malformed":
        bad = raw[: rng.randrange(len(raw))] if rng.random() < 0.5 else raw + b"\x01"
    elif junk == "oversized":
        bad = raw + b"\x00" * MAX_MESSAGE_BYTES
    elif junk == "version":
        bad = _mutate(raw, v=rng.choice([0, 2, "1", None]))
    elif junk == "schema":
        field = rng.choice(["t", "o", "k", "r", "x", "q"])
        bad = _mutate(raw, **{field: rng.choice([-1, "s", None, 1.5, [None]])})
    elif junk == "non_finite":
        if rng.random() < 0.5:
            x = np.array(m.values, copy=True)
            x[rng.randrange(x.size)] = rng.choice([math.nan, -math.inf])
            bad = _mutate(raw, x=x.tobytes())
        else:
            bad = _mutate(raw, dl=rng.choice([math.nan, math.inf]))
    elif junk == "shape":
        if m.kind == KIND_Z and len(m.rows) > 1:
            bad = _mutate(raw, r=list(m.rows[:-1]), x=m.values[:-1].tobytes())
        elif m.kind == KIND_Z:
            bad = _mutate(raw, r=[m.rows[0] + 1])
        else:
            bad = _mutate(raw, x=np.zeros(m.values.size + 1).tobytes())
    elif junk == "unknown_edge":
        src = len(bus.rts) + rng.randint(1, 50)
    elif junk == "unknown_flow":
        bad = _mutate(raw, o=rng.choice([m.dest, len(bus.rts) + 1, 2**40]))
    elif junk == "delay":
        bad = _mutate(raw, dl=lm.delay + rng.choice([1e-9, bus.sc.dt, 1e6]))
    elif junk == "stale":
        if f.start > 0:
            bad = _mutate(raw, k=rng.randrange(f.start))
        elif rt.k > rt.horizon:
            bad = _mutate(raw, k=rt.k - rt.horizon - 1)
        else:
            return
    elif junk == "future":  # beyond the window even if it is delivered at the very end
        far = max(rt.k, rt.observed) + rt.horizon + rng.choice([bus.sc.K, 10**6, 2**62])
        bad = _mutate(raw, k=far)
    if junk in ("duplicate", "unknown_edge") or rng.random() < 0.5:
        assert deliver(rt, src, bad) == []  # at once
        bus.expected[dst][kind] += 1
    elif junk != "unknown_edge":
        q.append(bad)  # or later, behind the real traffic
        bus.expected[dst][kind] += 1


def run_bus_with_junk(
    sc: Scenario, method: str, seed: int, junk: list[str], rate: float
) -> tuple[np.ndarray, _Bus]:
    """tests/test_runtime.py's random bus, the plant at most WINDOW samples ahead, plus junk."""
    rng = random.Random(seed)
    plan = design(sc)
    m = make_method(method, sc.spec(), plan)
    flows = m.flows()
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    rts = {
        i: AgentRuntime(m.core(i), flows, sc.netem, sc.dt, outputs=sc.C[i - 1].shape[0])
        for i in range(1, sc.N + 1)
    }
    bus = _Bus(sc, rts, {}, {i: Counter() for i in rts}, {})
    fed = dict.fromkeys(rts, 0)
    xhat = np.full((sc.N, sc.K, sc.n), np.nan)
    todo = list(junk)
    done = 0
    while done < sc.N:
        if todo and rng.random() < rate:
            _inject(bus, todo.pop(), rng, Y, fed)
            continue
        busy = [e for e, q in bus.links.items() if q]
        if busy and rng.random() < 0.6:
            src, dst = rng.choice(busy)
            raw = bus.links[(src, dst)].popleft()
            before = rts[dst].bad
            for f in deliver(rts[dst], src, raw):
                bus.links.setdefault((dst, f.dst), deque()).append(encode(f.msg))
            if rts[dst].bad == before:
                bus.last[(src, dst)] = raw
            continue
        i = rng.choice(list(rts))
        rt = rts[i]
        if fed[i] < sc.K and fed[i] <= min(r.k for r in rts.values()) + WINDOW:
            for f in rt.on_y(fed[i], Y[i - 1][fed[i]]):
                bus.links.setdefault((i, f.dst), deque()).append(encode(f.msg))
            fed[i] += 1
        while rt.k < sc.K and rt.ready():
            k, x = rt.step()
            for f in rt.observe_ready():
                bus.links.setdefault((i, f.dst), deque()).append(encode(f.msg))
            xhat[i - 1, k] = x
            if k == sc.K - 1:
                done += 1
    # What is still queued (junk, messages due after the end) crosses its links too.
    while busy := [e for e, q in bus.links.items() if q]:
        src, dst = busy[0]
        for f in deliver(rts[dst], src, bus.links[(src, dst)].popleft()):
            bus.links.setdefault((dst, f.dst), deque()).append(encode(f.msg))
    return xhat, bus


def _check(name: str, method: str, root: str, seed: int, junk: list[str], rate: float) -> None:
    sc = _scenario(name, root)
    ref = _reference(name, method, root)
    xhat, bus = run_bus_with_junk(sc, method, seed, junk, rate)
    assert np.array_equal(ref.xhat.view(np.uint64), xhat.view(np.uint64))
    for i, rt in bus.rts.items():
        assert rt.bad_messages.as_dict() == dict(sorted(bus.expected[i].items())), f"agent {i}"
        assert rt.core.stats.bad_messages == 0  # the runtime stopped it all before the core
        # Memory: per flow, a window around the agent's progress; no stored output left.
        for seen in rt._seen.values():
            assert len(seen) <= 2 * rt.horizon + PRUNE_EVERY
        assert not rt.ys
        for inb in rt.inbound.values():
            assert len(inb.arrived) <= rt.horizon + PRUNE_EVERY
    # No message is counted twice: per edge, exactly the in-process engine's traffic.
    for (src, dst), e in ref.edges.items():
        c = bus.rts[dst].edges.get(src)
        got = (c.messages, c.floats, c.lost) if c else (0, 0, 0)
        assert got == (e.messages, e.floats, e.lost), (src, dst)
    # A far-future sample never made netem grow a random walk beyond the run's own times.
    prof = sc.netem.default.profile
    for walk in getattr(prof, "_walks", {}).values():
        assert len(walk) <= (sc.duration + 2 * sc.tau_bar) / getattr(prof, "interval", 1) + 2


junk_lists = st.lists(st.sampled_from(JUNK), min_size=1, max_size=40)


@pytest.mark.parametrize(
    ("name", "method"),
    [
        ("paper", "kernel"),
        ("ring-multihop", "kernel"),
        ("paper-walk", "kernel"),
        ("paper", "luenberger"),
    ],
)
def test_runtime_drops_junk_and_keeps_the_estimates(
    name: str, method: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    root = str(tmp_path_factory.getbasetemp())

    @examples(6, shrink=False)  # a bus run is slow to shrink; the seed reproduces it
    @given(st.integers(0, 2**32), junk_lists, st.floats(0.001, 0.05))
    def prop(seed: int, junk: list[str], rate: float) -> None:
        _check(name, method, root, seed, junk, rate)

    prop()


def test_every_kind_of_junk_on_every_scenario(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Each junk kind at least twice in one run (the property test samples them at random)."""
    root = str(tmp_path_factory.getbasetemp())
    for name, method in (("ring-multihop", "kernel"), ("paper", "luenberger")):
        _check(name, method, root, 7, [*JUNK, *JUNK], 0.01)


def test_far_future_flood_stores_nothing(tmp_path: Path) -> None:
    sc = _scenario("paper-walk", str(tmp_path))
    plan = design(sc)
    m = make_method("kernel", sc.spec(), plan)
    rt = AgentRuntime(m.core(1), m.flows(), sc.netem, sc.dt, outputs=2)
    (o, d), f = next(iter(rt._flow.items()))
    src = rt.prev_hop[(o, d)]
    for k in range(rt.horizon + 1, rt.horizon + 20_001):
        lm = LinkMessage(Message(KIND_Z, o, d, k * 997, f.rows, np.zeros(f.floats)), 0.0)
        assert rt.on_link(src, lm, 100) == []
        assert rt.on_y(k * 997, np.zeros(2)) == []
    assert rt.bad_messages.as_dict() == {"link.future": 20_000, "y.future": 20_000}
    assert not rt.ys and not rt.edges and not rt.netem_rows
    assert all(not s for s in rt._seen.values())
    assert all(not w for w in getattr(sc.netem.default.profile, "_walks", {}).values())


# --- a real swarm --------------------------------------------------------------------------


@pytest.mark.slow
def test_swarm_counts_bad_messages_by_kind_in_metrics(tmp_path: Path) -> None:
    """Junk on agent 1's keys through the launcher's session: metrics.json counts it by kind."""
    from fdo.net.launcher import SwarmOptions, swarm_up

    sc = _scenario("paper", str(tmp_path))
    plan = design(sc)
    (o, d), rows = next(((f.origin, f.dest), f.rows) for f in plan.flows if f.dest == 1)
    src = plan.agent(1).routes[o][-2]
    good = Message(KIND_Z, o, d, 120, rows, np.zeros(len(rows)))
    link_junk = {
        "link.malformed": b"\xc1",
        "link.version": msgpack.packb({"v": 2}),
        "link.non_finite": encode(
            LinkMessage(replace(good, values=np.full(len(rows), np.nan)), 0.27)
        ),
        "link.shape": encode(LinkMessage(replace(good, values=np.zeros(len(rows) + 1)), 0.0)),
        "link.stale": encode(LinkMessage(replace(good, sample=3), 0.0)),
        "link.future": encode(LinkMessage(replace(good, sample=2**62), 0.0)),
        "link.oversized": b"\x00" * (MAX_MESSAGE_BYTES + 1),
        "link.unknown_flow": encode(LinkMessage(replace(good, origin=d, dest=d), 0.0)),
    }
    y_junk = {
        "y.malformed": b"\x00not msgpack",
        "y.version": msgpack.packb({"v": 3, "m": "y"}),
        "y.schema": pack("y", k=-1, t0=0.0, y=np.zeros(2).tobytes()),
        "y.shape": pack("y", k=140, t0=0.0, y=np.zeros(3).tobytes()),
        "y.non_finite": pack("y", k=140, t0=0.0, y=np.full(2, np.inf).tobytes()),
        "y.future": pack("y", k=2**40, t0=0.0, y=np.zeros(2).tobytes()),
    }
    injected = {"done": False}

    def inject(sw: Any) -> None:
        if injected["done"] or sw.tr is None or ("agent", 1) not in sw.up:
            return
        link = sw.tr.publisher(sw.keys.link(src, 1))
        y = sw.tr.publisher(sw.keys.y(1))
        ctl = sw.tr.publisher(sw.keys.ctl)
        for data in link_junk.values():
            link.put(data)
        for data in y_junk.values():
            y.put(data)
        ctl.put(b"\xc1")
        injected["done"] = True

    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False), on_status=inject)
    assert injected["done"], "the run was over before the junk could be sent"
    want = dict.fromkeys([*link_junk, *y_junk], 1)
    # The launcher's ctl junk reaches every agent.
    for a in m["agents"]:
        got = a["bad_messages_by_kind"]
        assert got == (want | {"ctl.malformed": 1} if a["id"] == 1 else {"ctl.malformed": 1})
        assert a["bad_messages"] == sum(got.values())
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["agents"][0]["bad_messages_by_kind"] == m["agents"][0]["bad_messages_by_kind"]
    ref = _reference("paper", "kernel", str(tmp_path))
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
