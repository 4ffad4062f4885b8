"""Frames of held bundles (net/lookahead.py): the receiver's pacing of a frame, unit-level.

The frames themselves are checked over real Zenoh in tests/test_realtime.py and the wall-clock
swarm tests; here the pacing rule on its own, ticked the way an agent ticks (one output in,
``take(observed + 1)``, then the steps up to ``observed`` run): every bundle reaches the
runtime in order and before the first step that may need it, its own frame's queue is empty
before the link's next frame, and a frame with time to spare is spread over many ticks.
"""

from __future__ import annotations

import pytest

from fdo.net.lookahead import Pacer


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
