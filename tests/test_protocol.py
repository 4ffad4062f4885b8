"""net/protocol.py: key expressions, the versioned msgpack envelope and the array codec."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from fdo.net.protocol import (
    PREFIX,
    VERSION,
    Keys,
    ProtocolError,
    arr,
    pack,
    unarr,
    unpack,
    y_message,
    y_message_checked,
)


def test_keys_follow_the_documented_layout() -> None:
    k = Keys("run-1")
    assert PREFIX == "fdo/@v1" and VERSION == 1
    assert k.y(3) == "fdo/@v1/run-1/y/3"
    assert k.link(2, 4) == "fdo/@v1/run-1/link/2/4"
    assert k.link("*", 4) == "fdo/@v1/run-1/link/*/4"
    assert k.est(1) == "fdo/@v1/run-1/est/1"
    assert k.truth == "fdo/@v1/run-1/truth"
    assert k.progress(2) == "fdo/@v1/run-1/progress/2"
    assert k.stats("agent", 2) == "fdo/@v1/run-1/stats/agent/2"
    assert k.status == "fdo/@v1/run-1/status"
    assert k.ctl == "fdo/@v1/run-1/ctl"
    assert k.alive("plant", 0) == "fdo/@v1/run-1/alive/plant/0"
    assert Keys.tail(k.link(2, 4), 2) == ["2", "4"]


@pytest.mark.parametrize("run", ["", "a/b", "a*", "x$y", "#", "q?", "v@2"])
def test_run_ids_that_would_change_the_key_space_are_refused(run: str) -> None:
    with pytest.raises(ValueError, match="run id: expected a plain name"):
        Keys(run)


def test_pack_unpack_round_trip_and_envelope() -> None:
    data = pack("stats", id=3, counts={"a": 1}, raw=b"\x00\x01")
    assert msgpack.unpackb(data) == {
        "v": 1,
        "m": "stats",
        "id": 3,
        "counts": {"a": 1},
        "raw": b"\x00\x01",
    }
    d = unpack(data, "stats")
    assert d["id"] == 3 and d["counts"] == {"a": 1} and d["raw"] == b"\x00\x01"


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\xc1", "not msgpack"),  # 0xc1 is never used by msgpack
        (msgpack.packb([1, 2]), "expected a map, found list"),
        (msgpack.packb({"v": 2, "m": "stats"}), "expected a v1 message, found v = 2"),
        (msgpack.packb({"v": 1, "m": "ctl"}), "expected a 'stats' message, found 'ctl'"),
        (msgpack.packb({"m": "stats"}), "found v = None"),
    ],
)
def test_unpack_refuses_what_is_not_the_expected_message(data: bytes, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        unpack(data, "stats")


def test_arrays_travel_as_little_endian_float64() -> None:
    a = np.arange(6, dtype=np.float32).reshape(2, 3)  # any dtype goes out as <f8
    b = arr(a)  # type: ignore[arg-type]
    assert b == np.arange(6, dtype="<f8").tobytes() and len(b) == 48
    back = unarr(b, (2, 3))
    assert back.dtype == np.float64 and np.array_equal(back, a)
    assert back.flags.writeable  # a copy, not a view of the message buffer
    big = np.array([1.5], dtype=">f8")  # big-endian in, little-endian on the wire
    assert arr(big) == np.array([1.5], dtype="<f8").tobytes()


def test_unarr_errors_are_protocol_errors() -> None:
    with pytest.raises(ProtocolError, match="expected float64 bytes"):
        unarr("not bytes", (1,))
    with pytest.raises(ProtocolError, match=r"expected \(2, 3\) values, found 5"):
        unarr(np.zeros(5).tobytes(), (2, 3))
    with pytest.raises(ProtocolError, match="found 7 bytes"):
        unarr(b"\x00" * 7, (1,))  # not a whole number of float64s (was a bare ValueError)


def test_an_output_message_reads_as_the_plant_packed_it() -> None:
    y = np.array([0.25, -3.5e-7])
    t0, k, ys = y_message(pack("y", k=17, y=arr(y), t0=1234.5), wall=True)
    assert (t0, k) == (1234.5, 17) and len(ys) == 1 and np.array_equal(ys[0], y)
    assert ys[0].dtype == np.float64 and ys[0].shape == (2,)
    # Virtual time: batched rows, no t0 needed (and none read).
    block = np.arange(6.0).reshape(3, 2)
    t0, k, ys = y_message(pack("y", k=40, rows=3, y=arr(block)), wall=False)
    assert t0 is None and k == 40 and [list(r) for r in ys] == block.tolist()


@pytest.mark.parametrize(
    ("fields", "wall", "match", "kind"),
    [
        ({"k": 1, "y": arr(np.ones(2))}, True, "field 't0': expected a number", "schema"),
        ({"k": 1, "y": arr(np.ones(2)), "t0": float("nan")}, True, "finite", "non_finite"),
        ({"k": 1, "y": arr(np.ones(2)), "t0": True}, True, "expected a number", "schema"),
        ({"k": -1, "y": arr(np.ones(2)), "t0": 1.0}, True, "field 'k'", "schema"),
        ({"k": 1.0, "y": arr(np.ones(2))}, False, "field 'k'", "schema"),
        ({"k": 1, "rows": 0, "y": arr(np.ones(2))}, False, "field 'rows'", "schema"),
        ({"k": 1, "rows": True, "y": arr(np.ones(2))}, False, "field 'rows'", "schema"),
        ({"k": 1, "rows": 3, "y": arr(np.ones(2))}, False, r"\(3, -1\)", "shape"),
        ({"k": 1, "y": b"\x00" * 12}, False, "found 12 bytes", "schema"),
        ({"k": 1, "y": [1.0, 2.0]}, False, "expected float64 bytes", "schema"),
    ],
)
def test_a_malformed_output_message_is_named_as_field_by_field(
    fields: dict[str, object], wall: bool, match: str, kind: str
) -> None:
    data = pack("y", **fields)
    for read in (y_message, y_message_checked):
        with pytest.raises(ProtocolError, match=match) as e:
            read(data, wall)
        assert e.value.kind == kind


@pytest.mark.parametrize(
    "data",
    [
        b"\xc1",  # not msgpack
        msgpack.packb([1, 2]),
        msgpack.packb({"v": 2, "m": "y", "k": 1, "y": b""}),
        msgpack.packb({"v": True, "m": "y", "k": 1, "y": b""}),
        pack("ctl", k=1, y=arr(np.ones(1)), t0=1.0),
    ],
)
def test_output_messages_of_another_shape_or_version_are_refused_as_before(data: bytes) -> None:
    with pytest.raises(ProtocolError) as fast:
        y_message(data, True)
    with pytest.raises(ProtocolError) as strict:
        y_message_checked(data, True)
    assert (str(fast.value), fast.value.kind) == (str(strict.value), strict.value.kind)


def test_well_formed_output_messages_read_the_same_both_ways() -> None:
    rng = np.random.default_rng(5)
    for rows in (1, 2, 7):
        block = rng.standard_normal((rows, 3))
        data = pack("y", k=rows * 11, rows=rows, y=arr(block), t0=99.0)
        for wall in (True, False):
            a, b = y_message(data, wall), y_message_checked(data, wall)
            assert a[:2] == b[:2] and len(a[2]) == len(b[2]) == rows
            assert all(np.array_equal(x, y) for x, y in zip(a[2], b[2], strict=True))
