"""net/protocol.py: key expressions, the versioned msgpack envelope and the array codec."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from fdo.net.protocol import PREFIX, VERSION, Keys, ProtocolError, arr, pack, unarr, unpack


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
