"""What keeps a recording whole through faults, piece by piece: held estimate batches, the
journal, streamed percentiles, the recorder's checks and the agent loop's batches."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from fdo.config.design import design, method_for
from fdo.engine.clock import Clock
from fdo.engine.record import AgentRecord
from fdo.net.launcher import _waiting
from fdo.net.nodes.held import (
    RESEND_AFTER,
    Held,
    Histogram,
    Journal,
    Outage,
    add_range,
    ranges_of,
)
from fdo.net.nodes.recorder import Collector
from fdo.net.protocol import ProtocolError, arr, pack
from tests.helpers import (
    short_file,
)

# --- the pieces: held batches, the journal, streamed percentiles --------------------------


def test_the_recorder_does_not_wait_for_an_agent_lost_before_its_report(tmp_path: Path) -> None:
    """Wall clock: a token gone before the agent's final counters is a lost process (agents
    leave only after the recorder's stop); one gone after them is a normal exit."""
    col = Collector(short_file(tmp_path, "paper", 2.0))
    assert not col.token(2, False, 0.0)  # virtual time: every agent hands over everything
    col.wall = True
    assert col.needed.tolist() == [1, 2, 3, 4]
    assert col.token(2, False, 1.0) and not col.token(2, False, 1.1)
    assert col.needed.tolist() == [1, 3, 4] and col.gone == {2: 1.0}
    assert col.token(2, True, 1.5) and col.needed.tolist() == [1, 2, 3, 4]
    rec, rows = asdict(AgentRecord(3)), arr(np.zeros((0, 5)))
    col.on("stats", "k", pack("stats", role="agent", id=3, stats=rec, edges_in={}, netem=rows))
    assert col.reports.tolist() == [0, 0, 1, 0]
    assert not col.token(3, False, 2.0) and col.needed.tolist() == [1, 2, 3, 4]
    assert not col.token(9, False, 2.0)  # not an agent of this run


def test_an_incomplete_recording_says_what_it_waits_for(tmp_path: Path) -> None:
    # What recorder.log says every so often of a run that does not complete (and the
    # launcher's "no progress" error repeats), from the recorder's own masks.
    sc = short_file(tmp_path, "paper", 2.0)
    col = Collector(sc)
    assert sc.K == 2001
    col.on("truth", "k", pack("truth", k0=0, x=arr(np.zeros((1000, sc.system.n))), n=sc.system.n))
    none = arr(np.zeros((0, 5)))
    for i, (k0, k1) in ((1, (0, 500)), (2, (0, 2001)), (3, (0, 1990)), (4, (10, 2001))):
        x = arr(np.zeros((k1 - k0, sc.system.n)))
        col.on("est", "k", pack("est", i=i, k0=k0, x=x, n=sc.system.n, life=0.0, netem=none))
    rec = asdict(AgentRecord(2))
    col.on("stats", "k", pack("stats", role="agent", id=2, stats=rec, edges_in={}, netem=none))
    assert col.waiting() == (
        "true states samples 1000..2000; agent 1's estimates samples 500..2000; "
        "agent 3's estimates samples 1990..2000; agent 4's estimates samples 0..9; "
        "the final counters of agents [1, 3, 4]; the plant's final counters"
    )
    col.wall = True
    assert col.token(3, False, 1.0)  # lost before its report: no longer waited for
    assert "agent 3" not in col.waiting() and "agents [1, 4];" in col.waiting()
    logs = tmp_path / "run" / "logs"
    assert _waiting(tmp_path / "run") == ""  # no log yet
    logs.mkdir(parents=True)
    (logs / "recorder.log").write_text(
        f"t [recorder] still waiting for a\nt [recorder] still waiting for {col.waiting()}\n"
    )
    assert _waiting(tmp_path / "run") == f"; the recorder still waits for {col.waiting()}"


def test_held_batches_are_bounded_and_say_what_they_gave_up() -> None:
    h = Held(250)
    for k0 in range(0, 500, 100):  # five batches of 100 samples, none acknowledged yet
        h.add(k0, 100, f"b{k0}".encode())
        if k0 == 100:
            h.ack(0)  # journaled: no longer held
    # 250 samples at most: the oldest unacknowledged ones go, as one merged range.
    assert h.pending() == [b"b300", b"b400"] and h.samples == 200
    assert h.given_up == [[100, 300]]
    h.ack(300)
    h.ack(12345)  # an unknown batch: nothing happens
    assert h.pending() == [b"b400"] and h.samples == 100
    add_range(h.given_up, 300, 310)
    add_range(h.given_up, 0, 50)
    assert h.given_up == [[0, 50], [100, 310]]
    assert ranges_of(np.array([1, 1, 0, 1, 0, 0, 1], dtype=bool)) == [[0, 2], [3, 4], [6, 7]]


def test_an_unacknowledged_batch_is_sent_again_with_a_doubling_wait() -> None:
    # A resend on the recorder's token can be lost (through a router, the recorder's
    # subscription may not be back yet): the node sends it again unasked, ever more rarely.
    h = Held(1000)
    h.add(0, 100, b"b0", now=0.0)
    h.add(100, 100, b"b100", now=1.0)
    assert h.overdue(RESEND_AFTER - 0.1) == []
    assert h.overdue(RESEND_AFTER) == [b"b0"]
    assert h.overdue(RESEND_AFTER + 1.0) == [b"b100"]
    h.ack(100)
    # Then after twice the wait, and twice that: b0 at 2 + 4 = 6, then at 6 + 8 = 14.
    sent = [t for t in range(0, 40) if h.overdue(float(t))]
    assert sent == [6, 14, 30]  # the wait doubles: 4, 8, 16 (RESEND_MAX)
    h.ack(0)
    assert h.overdue(1e9) == [] and h.pending() == []


def test_the_journal_replays_whole_records_of_its_own_run(tmp_path: Path) -> None:
    p = tmp_path / "j"
    j = Journal(p, "run1")
    j.append("est", "k/1", b"\x00\x01")
    j.append("truth", "k/t", b"xyz")
    j.close()
    with p.open("ab") as fh:  # a record cut short by a SIGKILL
        fh.write(b"\x40\x00\x00\x00abc")
    j = Journal(p, "run1")
    assert j.replayed == [("est", "k/1", b"\x00\x01"), ("truth", "k/t", b"xyz")]
    j.append("stats", "k/s", b"")
    j.close()
    j = Journal(p, "run1")
    assert j.replayed[-1] == ("stats", "k/s", b"")  # the torn tail is gone
    j.close()
    j = Journal(p, "run2")
    assert j.replayed == []  # another run's journal is discarded
    j.close()


@pytest.mark.parametrize("scale", [0.003, 0.05, 3.0, 50.0])
def test_streamed_percentiles_are_within_half_a_bin(scale: float) -> None:
    lags = np.random.default_rng(1).exponential(scale, 5000)
    h = Histogram()
    h.add(list(lags[:1234]))
    h.add(list(lags[1234:]))
    for q in (50, 99):
        exact = float(np.percentile(lags, q, method="inverted_cdf"))  # nearest rank
        half = 5e-6 if exact < 0.1 else 5e-4 if exact < 10 else 0.05  # the bin's half width
        assert abs(h.percentile(q) - exact) <= half + 1e-9, (q, exact)
    assert h.max == lags.max() and h.n == lags.size
    assert h.latency().max == pytest.approx(lags.max() * 1e3)


def test_the_recorder_drops_a_batch_outside_the_run_and_goes_on(tmp_path: Path) -> None:
    """A batch whose samples are not the run's is a bad message, counted and dropped: sliced
    in as it came, a one-row block past the end broadcast into nothing and set the newest
    sample beyond the arrays, and the next status crashed the recorder (IndexError)."""
    sc = short_file(tmp_path, "paper", 2.0)
    col = Collector(sc)
    K, n = sc.K, sc.system.n
    row = arr(np.ones((1, n)))
    for k0, x, nn in [(K, row, n), (K - 1, arr(np.ones((2, n))), n), (-1, row, n), (0, row, n + 1)]:
        with pytest.raises(ProtocolError):
            col.on("est", "k", pack("est", i=2, k0=k0, x=x, n=nn, life=0.0))
        with pytest.raises(ProtocolError):
            col.on("truth", "k", pack("truth", k0=k0, x=x, n=nn))
    assert col.newest.tolist() == [-1] * (sc.system.N + 1) and not col.xhat_mask.any()
    col.status()  # nothing out of bounds
    # The last sample itself is the run's.
    col.on("est", "k", pack("est", i=2, k0=K - 1, x=row, n=n, life=0.0))
    assert col.newest[2] == K - 1 and col.status()["agents"]["2"]["k"] == K - 1


class _Put:
    """A publisher that keeps what is put."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)

    def matched(self) -> bool:
        return False


def test_outputs_held_through_a_router_loss_wait_until_their_agent_is_reachable() -> None:
    # Held outputs leave, in order, only once their agent is reachable again (``ready``: the
    # plant asks for its publisher matched and its token back), not as soon as the router is.
    up = {"router": True, "agent": False}
    losses: list[int] = []
    out = Outage(lambda: up["router"], 100, lambda pub: up["agent"], lambda: losses.append(1))
    pub = _Put()
    assert out.offer(0, 0.0, [(pub, b"0")]) == [(pub, b"0")]  # no loss: straight through
    out.suspect, up["router"] = True, False  # a token went, and the router is gone
    assert out.offer(1, 0.001, [(pub, b"1")]) == [] and losses == [1]
    up["router"] = True
    assert out.offer(2, 0.002, [(pub, b"2")]) == []  # back, but the agent not reachable yet
    up["agent"] = True
    sent = out.offer(3, 0.003, [(pub, b"3")])
    assert [m for _, m in sent] == [b"0", b"1", b"2", b"3"]  # 0 again: it may have been lost
    assert out.offer(4, 0.004, [(pub, b"4")]) == [(pub, b"4")] and losses == [1]
    # A token's loss told before the session drops the router from its peers: still asked
    # on the next ticks (asked once, the loss would go unseen, its outputs into the void).
    out.suspect = True
    assert out.offer(5, 0.005, [(pub, b"5")]) == [(pub, b"5")]  # the router still listed
    up["router"] = False
    assert out.offer(6, 0.006, [(pub, b"6")]) == [] and losses == [1, 1]


def test_outputs_resuming_after_a_gap_label_each_batch_and_give_up_the_gap(
    tmp_path: Path,
) -> None:
    """Wall clock, agent 1's loop: its outputs stop after sample 149 and resume at 400 (a
    freeze, or a router's return whose held outputs were lost on the way). The estimates it
    had not sent go in a batch of their own (not with the rows after the gap appended,
    labelled as the samples that followed 149), and the samples it never estimated are given
    up, so the recorder does not wait for them to the end."""
    from fdo.net.nodes.agent import EST_BATCH, Publishers, _Loop, driver_of
    from fdo.net.protocol import unarr, unpack

    sc = short_file(tmp_path, "paper", 1.5)
    method = method_for(sc, design(sc), "kernel")
    drv, views = driver_of(sc, method, 1, Clock.wall())
    est = _Put()
    pubs = {j: _Put() for j in (3, 4)}
    outs = Publishers(pubs, est, _Put(), _Put())  # type: ignore[arg-type]
    loop = _Loop(1, drv, outs, 0.0, outputs=sc.system.C[0].shape[0], views=views)
    t0 = 1000.0
    for k in [*range(150), *range(400, 520)]:
        loop.handle("y", "y/1", pack("y", k=k, y=arr(np.full(2, float(k))), t0=t0))
        loop.tick(t0 + k * sc.system.dt + 5e-4)
    batches = [unpack(b, "est") for b in est.sent]
    spans = [(int(d["k0"]), unarr(d["x"], (-1, sc.system.n)).shape[0]) for d in batches]
    # A batch ends at the agent's own phase (every EST_BATCH samples) or before the gap.
    ends = [k for k in range(520) if (k + loop.est_phase) % EST_BATCH == EST_BATCH - 1]

    def cut(a: int, last: list[int]) -> list[tuple[int, int]]:  # batches from a, ending at last
        out = []
        for k in last:
            out.append((a, k + 1 - a))
            a = k + 1
        return out

    want = cut(0, [k for k in ends if k < 149] + [149])
    want += cut(400, [k for k in ends if 400 <= k < 519])
    assert spans == want and len(want) >= 4
    assert batches[-1]["given_up"] == [[150, 400]]
    col = Collector(sc)
    for b in est.sent:
        col.on("est", "est/1", b)
    sent_to = spans[-1][0] + spans[-1][1]
    assert f"agent 1's estimates samples {sent_to}..1500; agent 2's" in col.waiting()
