"""Frames of held bundles (net/lookahead.py): the receiver's pacing of a frame, unit-level.

The frames themselves are checked over real Zenoh in tests/test_realtime.py and the wall-clock
swarm tests; here the pacing rule on its own: every bundle of a frame reaches the runtime in
order, at least one per tick, so bundle ``j`` is handed over by tick ``j + 1``, and the queue
is empty before the next frame of the same link can arrive (``H`` ticks later).
"""

from __future__ import annotations

import pytest

from fdo.net.lookahead import Pacer


def _frame(src: int, first: int, n: int) -> list[bytes]:
    return [f"{src}:{first + j}".encode() for j in range(n)]


@pytest.mark.parametrize("H", [2, 3, 7, 20, 135])
def test_a_frame_is_handed_over_in_order_by_tick_j_plus_1_and_before_the_next(H: int) -> None:
    p = Pacer({1: H, 2: H})
    p.add(1, _frame(1, 0, H))
    p.add(2, _frame(2, 0, H))
    out_tick: dict[bytes, int] = {}
    order: list[bytes] = []
    for tick in range(1, H + 1):
        for _src, b in p.take():
            out_tick[b] = tick
            order.append(b)
        if not p:
            break
    assert len(p) == 0, "a frame still waits when the link's next one can come"
    for src in (1, 2):
        mine = [b for b in order if b.startswith(f"{src}:".encode())]
        assert mine == _frame(src, 0, H)  # first in, first out
        assert all(out_tick[b] <= j + 1 for j, b in enumerate(mine))
    # Spread, not a burst: the first tick takes ceil(H / (H // 2)) of each link's H.
    first = sum(1 for t in out_tick.values() if t == 1)
    assert first == 2 * -(-H // max(1, H // 2))
    if H >= 20:
        assert first < H // 4


def test_everything_takes_all_and_an_unknown_link_is_refused() -> None:
    p = Pacer({3: 40})
    assert p.add(3, _frame(3, 10, 40))
    assert not p.add(9, _frame(9, 0, 5))  # no such in-link: the caller hands it over itself
    assert len(p) == 40
    got = [b for _, b in p.take(everything=True)]
    assert got == _frame(3, 10, 40) and len(p) == 0
    assert list(p.take()) == []
