"""Over the network: lookahead frames in virtual time, estimates per sample in wall time.

The tests run the real processes and count what really crossed Zenoh: the lookahead tests
subscribe (through the launcher's own session) to every link and output key of the run and
decode every wire message; the consumer test runs examples/consumer.py as its own process.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from collections import defaultdict
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fdo.engine.hops import HopTable
from fdo.engine.inprocess import run_scenario
from fdo.engine.wire import decode
from fdo.net.launcher import Swarm, SwarmOptions, swarm_up
from fdo.net.lookahead import WALL_MARGIN, decode_frame, lookahead
from tests.helpers import ROOT, short_file

pytestmark = pytest.mark.slow


class _Tap:
    """Every wire message on the run's link and output keys, as the launcher's session saw it."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.msgs: dict[str, list[bytes]] = defaultdict(list)
        self.armed = False

    def __call__(self, sw: Swarm) -> None:
        if self.armed or sw.tr is None:
            return
        # Before the launcher's token lets the plant start (swarm_up's on_session): armed at
        # the first status poll instead, it once missed the plant's first 1000 samples.
        self.armed = True
        for key in (sw.keys.link("*", "*"), f"{sw.keys.base}/y/*"):
            sw.tr.subscribe(key, self.on)

    def on(self, key: str, data: bytes) -> None:  # a Zenoh thread: no Zenoh calls
        with self.lock:
            self.msgs[key].append(data)


def test_virtual_lookahead_sends_frames_and_stays_bit_identical(tmp_path: Path) -> None:
    # The paper example: every edge has the constant delay 0.27 s, so D = 270 samples.
    sc = short_file(tmp_path, "paper", 3.0)
    tap = _Tap()
    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False), on_session=tap).to_dict()
    ref = run_scenario(sc, "kernel")
    xhat = np.load(tmp_path / "run" / "trace.npz")["xhat"]
    assert np.array_equal(xhat.view(np.uint64), ref.xhat.view(np.uint64))
    sim = ref.edges
    used = 0
    for e in m["edges"]:
        s, d = e["src"], e["dst"]
        c = sim[(s, d)]
        # Logical counts: exactly the in-process engine's (bundles, floats, payload bytes).
        assert (e["messages"], e["floats"], e["payload_bytes"]) == (
            c.messages,
            c.floats,
            c.payload_bytes,
        )
        wire = tap.msgs.get(f"fdo/@v1/{m['run']}/link/{s}/{d}", [])
        if not c.messages:
            assert wire == []
            continue
        used += 1
        # Every bundle of the edge came inside the frames we saw, byte for byte ...
        inner = [b for f in wire for b in (decode_frame(f) or [f])]
        assert len(inner) == c.messages
        assert sum(len(b) for b in inner) == c.payload_bytes
        assert [decode(b).sample for b in inner] == sorted(decode(b).sample for b in inner)
        # ... in far fewer wire messages: every frame but the last holds D samples' bundles.
        D = lookahead(sc.netem, s, d, sc.system.dt)
        assert D == 270
        assert len(wire) <= math.ceil(c.messages / D), (s, d, len(wire), c.messages)
        assert len(wire) * 50 < sc.K
    assert used >= 3
    # The plant's outputs: batches, every sample exactly once per agent.
    for i in range(1, sc.system.N + 1):
        ys = tap.msgs[f"fdo/@v1/{m['run']}/y/{i}"]
        ks: list[int] = []
        for data in ys:
            d = msgpack.unpackb(data, raw=False)
            ks += range(d["k"], d["k"] + d.get("rows", 1))
        assert ks == list(range(sc.K))
        assert len(ys) * 20 <= sc.K


def test_wall_clock_ring_frames_each_bundle_within_its_own_delay(tmp_path: Path) -> None:
    # The ring's hops are uniform in [10, 50] ms, each bundle its own: no link-wide lookahead
    # beyond 10 samples, so a bundle is held by its own delay (net/lookahead.py).
    sc = short_file(tmp_path, "ring-multihop", 3.0)
    tap = _Tap()
    m = swarm_up(
        sc, tmp_path / "run", SwarmOptions(clock="wall", figures=False), on_session=tap
    ).to_dict()
    for a in m["agents"]:
        assert a["max_error_after_fixed_time"] <= 1e-6
    print("\nring, wall clock: late", [a["late_messages"] for a in m["agents"]])
    M = math.ceil(WALL_MARGIN / sc.system.dt - 1e-9)
    hops = HopTable(sc.netem, sc.system.dt)
    for e in m["edges"]:
        s, d = e["src"], e["dst"]
        wire = tap.msgs.get(f"fdo/@v1/{m['run']}/link/{s}/{d}", [])
        inner = [b for f in wire for b in (decode_frame(f) or [f])]
        assert len(inner) == e["messages"] > 0
        assert sum(len(b) for b in inner) == e["payload_bytes"]
        samples = [decode(b).sample for b in inner]
        assert samples == sorted(samples)

        # The schedule as the rule states it, the sender one sample ahead at a time: bundle a,
        # due lag(a) samples later, must leave once a + max(1, min(lag - M, lag // 2)) - 1
        # is made, and the held bundles leave together when the first of them must. A sender
        # behind real time makes several samples at once and can only merge frames.
        lags = {a: hops.lag(s, d, a) for a in samples}
        floor = lookahead(sc.netem, s, d, sc.system.dt)  # a lost bundle: the link's minimum delay
        frames = _frames_by_rule(
            samples, {a: floor if h is None else h for a, h in lags.items()}, M
        )
        print(f"link {s} -> {d}: {len(inner)} bundles, {len(wire)} wire messages (rule: {frames})")
        assert len(wire) <= frames
        assert 2 * len(wire) < len(inner)  # unheld, a message per bundle


def _frames_by_rule(samples: list[int], lags: dict[int, int], M: int) -> int:
    """Wire messages for bundles of ``samples`` due ``lags`` later, the first one alone."""
    frames, due = 1, None
    for a in samples[1:]:
        if due is not None and a > due:  # made at a sample that sends nothing
            frames, due = frames + 1, None
        latest = a + max(1, min(lags[a] - M, lags[a] // 2)) - 1
        due = latest if due is None else min(due, latest)
        if a >= due:
            frames, due = frames + 1, None
    return frames + (due is not None)


def test_consumer_receives_every_agents_estimate_every_sample(tmp_path: Path) -> None:
    # 8 s: the consumer is a fresh interpreter started beside the run, and on a busy CI host
    # its start-up took 3 s of a 4 s run; from then on it must see every sample.
    sc = short_file(tmp_path, "paper", 8.0)
    run = "consumertest"
    proc: list[subprocess.Popen[str]] = []

    def start(sw: Swarm) -> None:
        eps = [e for p in sw.procs if p.role == "agent" for e in p.endpoints]
        if proc or not eps:
            return
        argv = [sys.executable, str(ROOT / "examples" / "consumer.py"), "--run", run]
        argv += ["--agents", str(sc.system.N), "--samples", str(sc.K), "--timeout", "90"]
        for e in eps:
            argv += ["--connect", e]
        proc.append(subprocess.Popen(argv, stdout=subprocess.PIPE, text=True))

    try:
        swarm_up(sc, tmp_path / "run", SwarmOptions(clock="wall", figures=False, run=run), start)
        out, _ = proc[0].communicate(timeout=90)
    finally:
        for p in proc:
            p.kill()
    assert proc[0].returncode == 0, out
    res = json.loads(out)
    xhat = np.load(tmp_path / "run" / "trace.npz")["xhat"]
    print("\nconsumer:", {i: (v["first"], v["latency_ms"]) for i, v in res.items()})
    for i in range(1, sc.system.N + 1):
        v = res[str(i)]
        # From its subscription on (it starts beside the run), every sample, once, in order.
        assert v["last"] == sc.K - 1 and v["missing"] == 0 and v["in_order"]
        # (It joins while the run starts: under load its start-up may take a second or two.)
        assert v["first"] < sc.K - 1000
        assert v["received"] == sc.K - v["first"]
        # The very estimate the recorder wrote, bit for bit.
        assert np.array_equal(np.array(v["newest"]), xhat[i - 1, sc.K - 1])
        assert v["latency_ms"]["p50"] > 0
