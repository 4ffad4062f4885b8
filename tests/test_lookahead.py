"""Frames of held bundles (net/lookahead.py), unit-level: the sender's holding and the
receiver's pacing of a frame.

The frames themselves are checked over real Zenoh in tests/test_realtime.py and the wall-clock
swarm tests; here the pacing rule on its own, ticked the way an agent ticks (one output in,
``take(observed + 1)``, then the steps up to ``observed`` run): every bundle reaches the
runtime in order and before the first step that may need it, its own frame's queue is empty
before the link's next frame, and a frame with time to spare is spread over many ticks.
The holder is driven as an agent drives it (one sample made, its bundle added, then ``due``);
its schedule is checked against the rule's own statement: a bundle of delay ``h`` samples
leaves by the time sample ``a + min(h - M, h // 2) - 1`` is made, and a frame leaves only
when one of its bundles must.
"""

from __future__ import annotations

import math
import random

import pytest

from fdo.net.lookahead import WALL_MARGIN, Holder, Pacer, decode_frame, wall_cap, wall_margin


def _bundle(src: int, sample: int) -> bytes:
    return f"{src}:{sample}".encode()


def _sample(b: bytes) -> int:
    return int(b.split(b":")[1])


@pytest.mark.parametrize("period", [1, 2])  # own rows every sample, or every other one
@pytest.mark.parametrize(("H", "D"), [(2, 4), (7, 27), (135, 270), (135, 155)])
@pytest.mark.parametrize("sender_lag", [0, 10, 150])  # how far behind the sender's frame is
def test_every_bundle_is_handed_over_in_order_before_a_step_may_need_it(
    period: int, H: int, D: int, sender_lag: int
) -> None:
    src, first = 3, 1000
    samples = list(range(first, first + H, period))  # a frame spans H samples (Holder)
    p = Pacer({src: (H, D)})
    arrive = first + H - 1 + sender_lag  # it leaves once sample first + H - 1 is made
    got: list[tuple[int, int]] = []  # (observed when handed over, sample)
    at_arrival = 0
    for o in range(arrive, arrive + 3 * H):
        if o == arrive:  # the caller hands the first bundle over itself
            got.append((o, samples[0]))
            assert p.add(src, samples[0], [_bundle(src, s) for s in samples]) is True
        out = [_sample(b) for _, b in p.take(o + 1)]
        if o == arrive:
            at_arrival = len(out)
        got += [(o, s) for s in out]
        if not p:
            assert o < arrive + H, "a frame still waits when the link's next one may come"
            break
    assert [s for _, s in got] == samples  # all of them, first in, first out
    for o, s in got:
        # Step s + D (the earliest that may use it) runs at observed >= s + D, after this.
        assert o <= max(s + D, arrive), (o, s)
    if sender_lag == 0 and H >= 20:
        assert at_arrival < H // 4  # spread over the ticks, not a burst


def test_everything_takes_all_and_an_unknown_link_is_refused() -> None:
    p = Pacer({3: (40, 80)})
    assert p.add(3, 10, [_bundle(3, s) for s in range(10, 50)]) is True  # 10 goes now
    assert p.add(9, 0, [_bundle(9, 1)]) is None  # no such in-link: the caller hands it over
    assert len(p) == 39
    assert [_sample(b) for _, b in p.take(0, everything=True)] == list(range(11, 50))
    assert len(p) == 0 and not p
    assert list(p.take(10**6)) == []


def test_a_frame_behind_a_waiting_one_waits_too_so_a_link_stays_in_order() -> None:
    # A receiver behind real time gets the next frame while the last one still waits: the
    # new frame's first bundle must not overtake them (the runtime takes a link's bundles
    # in the order they were sent: a lagging agent's estimates went stale without this).
    p = Pacer({3: (4, 8)})
    assert p.add(3, 0, [_bundle(3, s) for s in range(4)]) is True
    assert p.add(3, 4, [_bundle(3, s) for s in range(4, 8)]) is False
    got = []
    for k in range(20):
        got += [_sample(b) for _, b in p.take(k)]
    assert got == list(range(1, 8))


def _drive(h: Holder, lags: list[int | None], first: int = 0) -> list[tuple[int, list[int]]]:
    """``(made, samples)`` of every frame ``h`` sends on link 7 as samples are made in turn."""
    out = []
    for a, lag in enumerate(lags, first):
        h.add(7, a, _bundle(1, a), lag)
        for dst, frame in h.due(a):
            assert dst == 7
            out.append((a, [_sample(b) for b in decode_frame(frame) or []]))
    return out


@pytest.mark.parametrize("cap", [1, 3, 270])
def test_virtual_clock_frames_hold_cap_samples_each(cap: int) -> None:
    K = 1000
    frames = _drive(Holder({7: cap}, K - 1), [None] * K)
    # Bundle a leaves once a + cap - 1 is made, and the last sample takes whatever is left.
    want = [list(range(j, min(j + cap, K))) for j in range(0, K, cap)]
    assert [f for _, f in frames] == want
    assert [m for m, _ in frames] == [f[-1] for f in want]


def test_wall_clock_holds_each_bundle_within_its_own_delay() -> None:
    dt, K, first = 1e-3, 3000, 1000
    M = math.ceil(WALL_MARGIN / dt - 1e-9)
    assert wall_margin(dt) == M == 20
    rng = random.Random(5)
    # The ring example's hops: uniform in [10, 50] ms, every bundle its own; some lost.
    lags: list[int | None] = [
        None if rng.random() < 0.05 else rng.randint(10, 50) for _ in range(K - first)
    ]
    cap = wall_cap(10, dt)  # the link's minimum delay: what a lost bundle is held at most
    assert cap == 1
    h = Holder({7: cap}, K - 1, first_alone=True, margin=M)
    frames = _drive(h, lags, first)
    assert [s for _, f in frames for s in f] == list(range(first, K))  # all, once, in order
    assert frames[0] == (first, [first])  # the first bundle alone, at once

    def latest(a: int) -> int:  # made by then, the bundle of sample a must have left
        lag = lags[a - first]
        hold = cap if lag is None else max(1, min(lag - M, lag // 2))
        return a + hold - 1

    for made, f in frames[1:]:
        assert made == f[-1]  # a frame leaves as the sample of its newest bundle is made
        assert all(made <= latest(a) for a in f)  # no bundle held past its time
        if made < K - 1:  # and none of them leaves earlier than one of them must
            assert min(latest(a) for a in f) == made
    for a in range(first, K):  # at least M samples (and half its delay) to spare, or at once
        lag = lags[a - first]
        if lag is not None and lag - M > 1:
            sent = next(m for m, f in frames if a in f)
            assert a + lag - sent >= max(M, lag - lag // 2)
    # On these delays that is one wire message for about three samples (one per sample unheld).
    assert len(frames) < 0.4 * (K - first)


def test_a_constant_delay_holds_as_the_links_cap() -> None:
    # The paper's 0.27 s: h = D = 270 for every bundle, the same frames as the link's cap.
    dt, K = 1e-3, 3000
    H = wall_cap(270, dt)
    assert H == 135
    per_bundle = _drive(Holder({7: H}, K - 1, margin=wall_margin(dt)), [270] * K)
    per_link = _drive(Holder({7: H}, K - 1), [None] * K)
    assert per_bundle == per_link
    assert [len(f) for _, f in per_bundle][:-1] == [H] * (K // H)
