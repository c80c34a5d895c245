"""The world's pace limit against its pause gate (sim.world.clock, fleet_wire.clock), no sockets.

The supervising ground station keeps the world a few steps ahead of the telemetry it has
read. It used to do so with PauseRequests of its own, and the clock has one pause: a second
PauseRequest replaces the first, and one StartRequest releases it. A pacing pause that
crossed the procedure's own gate (pause at k2, then START) cost the gate: the world ran on
past k2 while the landing commands were being sent, and the landing (so the telemetry
digest) came 0.2 to 3.1 s later in some loaded runs. The first test shows that hazard of
the pause protocol; the others show that a PaceLimit, flow control beside the gate, cannot
cost a gate in any interleaving.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.clock import NO_PACE_LIMIT, ClockMessageError, ClockTick, PaceLimit
from sim.world.clock import ClockConfig, LockstepClock

pytestmark = pytest.mark.contract

K2 = 40
"""The procedure's landing gate in these tests (step)."""


def _running() -> LockstepClock:
    clock = LockstepClock(ClockConfig(participants=("v",), period_s=0.1))
    clock.on_joined("v")
    clock.start(0.0)
    return clock


def _step(clock: LockstepClock) -> ClockTick | None:
    """Ask for the next tick; a new step is reported done by the participant at once."""
    tick = clock.next_tick(0.0)
    if tick is not None and not (tick.paused or tick.stop):
        clock.on_done("v", tick.step)
    return tick


def test_a_pacing_pause_crossing_the_gate_costs_the_gate() -> None:
    """The hazard: the procedure's pause(k2) + START with a pacing pause in between."""
    clock = _running()
    clock.request_pause(K2)  # the procedure's gate ...
    for _ in range(8):
        _step(clock)
    clock.request_pause(clock.step)  # ... a pacing pause replaces it ...
    assert _step(clock) == ClockTick(step=8, t_s=0.8, paused=True)
    clock.start(0.0)  # ... and the procedure's START releases it
    ticks = [_step(clock) for _ in range(K2)]
    assert not any(t is not None and t.paused for t in ticks)
    assert clock.step > K2  # the world ran past the gate


def test_a_pace_limit_holds_without_notice_and_a_higher_limit_resumes() -> None:
    clock = _running()
    clock.limit_pace(3)
    ticks = [_step(clock) for _ in range(6)]
    assert [t.step for t in ticks if t is not None] == [1, 2, 3]
    assert clock.step == 3 and not clock.paused
    assert clock.wait_s(0.0) is None  # waits for an event (a higher limit), not for time
    assert clock.pace_waits == 1  # one wait, however often it was asked
    clock.limit_pace(5)
    assert [t.step for t in (_step(clock) for _ in range(4)) if t is not None] == [4, 5]
    assert clock.pace_waits == 2
    clock.limit_pace(NO_PACE_LIMIT)
    assert _step(clock) == ClockTick(step=6, t_s=0.6)


def test_a_pace_limit_neither_closes_nor_releases_a_pause() -> None:
    clock = _running()
    clock.request_pause(2)
    clock.limit_pace(10)
    assert [_step(clock) for _ in range(3)][-1] == ClockTick(step=2, t_s=0.2, paused=True)
    clock.limit_pace(NO_PACE_LIMIT)  # lifting the limit does not reopen the gate
    assert _step(clock) is None and clock.paused
    clock.start(0.0)
    clock.limit_pace(2)  # a limit at the paused step: held, and no pause notice
    assert _step(clock) is None and not clock.paused


def test_stop_and_release_are_not_held_by_a_pace_limit() -> None:
    clock = _running()
    clock.limit_pace(1)
    _step(clock)
    assert _step(clock) is None
    assert clock.release(0.0) is False  # no pause held; the limit goes with its sender
    assert clock.pace_limit == NO_PACE_LIMIT and _step(clock) is not None
    clock.limit_pace(0)
    clock.request_stop()
    tick = _step(clock)
    assert tick is not None and tick.stop


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    lag_steps=st.integers(min_value=1, max_value=6),
    read_lag=st.lists(st.integers(min_value=0, max_value=8), min_size=20, max_size=20),
    start_after=st.integers(min_value=0, max_value=5),
)
def test_no_interleaving_of_pace_limits_costs_the_gate(
    lag_steps: int, read_lag: list[int], start_after: int
) -> None:
    """The ground station's pacing as it runs (a limit of the step it has read + a lag,
    raised only; the read step trailing the world by a varying amount, and catching up
    every third tick) against the procedure's gate (pause(k2), then START `start_after`
    calls later): the world stops exactly at k2 with one notice, and ticks nothing past it
    before the next START."""
    clock = LockstepClock(ClockConfig(participants=("v",), period_s=0.1))
    clock.on_joined("v")
    clock.request_pause(0)  # the gate at k1 = 0, as after the climb
    clock.start(0.0)
    assert _step(clock) == ClockTick(step=0, t_s=0.0, paused=True)
    clock.request_pause(K2)
    notices: list[int] = []
    read_step = limit = 0
    for call in range(20 * K2):
        if call == start_after:
            clock.start(0.0)
        lag = 0 if call % 3 == 0 else read_lag[call % len(read_lag)]
        read_step = max(read_step, clock.step - lag)
        if read_step + lag_steps > limit:
            limit = read_step + lag_steps
            clock.limit_pace(limit)
        tick = _step(clock)
        if tick is not None and tick.paused:
            notices.append(tick.step)
        assert clock.step <= K2
        if notices:
            break
    assert notices == [K2] and clock.paused
    for _ in range(5):
        clock.limit_pace(clock.step + lag_steps)
        assert _step(clock) is None and clock.step == K2


def test_pace_limit_round_trip_and_bad_payloads() -> None:
    for step in (0, 1, 12345, NO_PACE_LIMIT):
        assert PaceLimit.decode(PaceLimit(step).encode()) == PaceLimit(step)
    for bad in (b"", b"\x01\x02\x03", b"\xff" * 8, b"\x00" * 9):
        with pytest.raises(ClockMessageError):
            PaceLimit.decode(bad)
