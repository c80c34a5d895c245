"""The lossy link model of `ground_station.fleet.link_loss` (seeded drop, duplicate, reorder)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ground_station.fleet.link_loss import LinkLossConfig, LinkLossError, LossyChannel

pytestmark = pytest.mark.unit


def test_no_loss_passes_everything_unchanged() -> None:
    channel: LossyChannel[int] = LossyChannel(LinkLossConfig())
    assert channel.pass_frames([1, 2, 3]) == [1, 2, 3]


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    loss=st.floats(0.0, 0.9),
    dup=st.floats(0.0, 0.5),
    reorder=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**31),
    calls=st.lists(st.integers(0, 30), min_size=1, max_size=30),
)
def test_frames_are_dropped_duplicated_reordered_never_invented_or_held_for_ever(
    loss: float, dup: float, reorder: float, seed: int, calls: list[int]
) -> None:
    channel: LossyChannel[int] = LossyChannel(LinkLossConfig(loss, dup, reorder, seed))
    sent: list[int] = []
    got: list[int] = []
    k = 0
    for n in [*calls, 0, 0]:  # two empty calls at the end release whatever is held
        batch = list(range(k, k + n))
        k += n
        sent += batch
        got += channel.pass_frames(batch)
    c = channel.counts
    assert c.offered == len(sent)
    assert set(got) <= set(sent)  # nothing invented
    assert len(set(got)) == len(sent) - c.dropped  # every frame not dropped arrives
    assert len(got) == c.delivered == len(sent) - c.dropped + c.duplicated
    assert channel._held == []


def test_seeded_and_about_the_configured_rate() -> None:
    a: LossyChannel[int] = LossyChannel(LinkLossConfig(loss=0.3, seed=4))
    b: LossyChannel[int] = LossyChannel(LinkLossConfig(loss=0.3, seed=4))
    frames = list(range(20_000))
    out = a.pass_frames(frames)
    assert out == b.pass_frames(frames)
    assert 0.28 < a.counts.dropped / len(frames) < 0.32
    other: LossyChannel[int] = LossyChannel(LinkLossConfig(loss=0.3, seed=4), stream=1)
    assert other.pass_frames(frames) != out  # each direction its own stream


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_out_of_range_is_refused(bad: float) -> None:
    with pytest.raises(LinkLossError, match="link loss"):
        LinkLossConfig(loss=bad)
