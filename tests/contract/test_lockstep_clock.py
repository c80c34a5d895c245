"""The lockstep clock (sim.world.clock) against fleet_wire.clock's protocol, without sockets."""

from __future__ import annotations

import pytest

from fleet_wire.clock import ClockTick, step_time_s
from sim.world.clock import (
    REJECT_FUTURE,
    REJECT_UNKNOWN,
    ClockConfig,
    LockstepClock,
    stop_step_for,
)

pytestmark = pytest.mark.contract


def _cfg(**kwargs: object) -> ClockConfig:
    """A clock configuration at the 0.02 s period these tests count in."""
    kwargs.setdefault("period_s", 0.02)
    return ClockConfig(**kwargs)  # type: ignore[arg-type]


def _running(*names: str, **kwargs: object) -> LockstepClock:
    clock = LockstepClock(_cfg(participants=names, **kwargs))
    for name in names:
        clock.on_joined(name)
    clock.start(0.0)
    return clock


def test_gate_stays_closed_until_start_and_every_participant_joined() -> None:
    clock = LockstepClock(_cfg(participants=("a", "b")))
    assert clock.next_tick() is None
    clock.on_joined("a")
    clock.on_joined("b")
    assert clock.next_tick() is None  # no StartRequest yet
    clock2 = LockstepClock(_cfg(participants=("a", "b")))
    clock2.start(0.0)
    clock2.on_joined("a")
    assert clock2.next_tick() is None  # b has not joined
    assert clock2.missing == ("b",)
    clock2.on_joined("b")
    assert clock2.next_tick() == ClockTick(step=1, t_s=step_time_s(1, 0.02))


def test_duplicate_start_is_ignored() -> None:
    clock = _running("a", realtime=True)
    clock.start(100.0)  # a second StartRequest must not move the schedule
    assert clock.start_wall_s == 0.0


def test_lockstep_ordering_waits_for_every_participant() -> None:
    clock = _running("a", "b", "c")
    for k in range(1, 51):
        tick = clock.next_tick()
        assert tick == ClockTick(step=k, t_s=step_time_s(k, 0.02))
        assert clock.next_tick() is None  # nobody reported yet
        clock.on_done("a", k)
        clock.on_done("c", k)
        assert clock.next_tick() is None  # b still stepping
        assert clock.waiting_for == ("b",)
        clock.on_done("b", k)
    assert clock.step == 50
    assert clock.t_s == pytest.approx(1.0)


def test_t_s_is_k_times_period() -> None:
    clock = _running("a", period_s=0.05)
    for k in range(1, 301):
        tick = clock.next_tick()
        assert tick is not None
        assert tick.t_s == round(k * 0.05, 9)
        clock.on_done("a", k)


def test_duplicate_and_stale_reports_are_ignored() -> None:
    clock = _running("a", "b")
    clock.next_tick()
    assert clock.on_done("a", 1) is True
    assert clock.on_done("a", 1) is False  # duplicate
    assert clock.next_tick() is None  # a's duplicate does not stand in for b
    clock.on_done("b", 1)
    clock.next_tick()  # step 2
    assert clock.on_done("a", 1) is False  # stale
    assert clock.on_done("b", 0) is False
    assert clock.next_tick() is None
    assert clock.last_done("a") == 1


def test_a_report_from_the_future_is_ignored_and_counted() -> None:
    clock = _running("a")
    clock.next_tick()
    assert clock.on_done("a", 2) is False
    assert clock.rejected == {REJECT_FUTURE: 1}
    fresh = LockstepClock(_cfg(participants=("a",)))
    assert fresh.on_done("a", 1) is False
    assert fresh.rejected == {REJECT_FUTURE: 1}


def test_unknown_participant() -> None:
    clock = _running("a")
    clock.next_tick()
    assert clock.on_done("x", 1) is False
    assert clock.rejected == {REJECT_UNKNOWN: 1}
    clock.on_joined("x")  # a stray token does not count towards the gate, nor block it
    clock.on_lost("x")
    assert clock.failure is None
    clock.on_done("a", 1)
    assert clock.next_tick() is not None


def test_stop_at_a_given_step_after_everyone_finished_it() -> None:
    clock = _running("a", stop_step=3)
    for k in (1, 2, 3):
        assert clock.next_tick() == ClockTick(step=k, t_s=step_time_s(k, 0.02))
        assert clock.next_tick() is None
        clock.on_done("a", k)
    assert clock.next_tick() == ClockTick(step=3, t_s=step_time_s(3, 0.02), stop=True)
    assert clock.stopped
    assert clock.next_tick() is None  # never ticks again


def test_stop_request_waits_for_the_current_step() -> None:
    clock = _running("a", "b")
    clock.next_tick()
    clock.request_stop()
    clock.on_done("a", 1)
    assert clock.next_tick() is None
    clock.on_done("b", 1)
    assert clock.next_tick() == ClockTick(step=1, t_s=step_time_s(1, 0.02), stop=True)


def test_stop_before_start_and_forced_stop() -> None:
    clock = LockstepClock(_cfg(participants=("a",)))
    clock.request_stop()
    assert clock.next_tick() == ClockTick(step=0, t_s=0.0, stop=True)
    clock = _running("a")
    clock.next_tick()
    assert clock.force_stop() == ClockTick(step=1, t_s=step_time_s(1, 0.02), stop=True)
    assert clock.next_tick() is None


def test_stop_step_for_max_sim_time() -> None:
    assert stop_step_for(4.0, 0.02) == 200
    assert stop_step_for(0.03, 0.02) == 1
    assert stop_step_for(0.06, 0.02) == 3  # 0.06 / 0.02 = 2.9999999999999996


def test_lost_participant_fails_the_run_and_is_dropped_from_the_lockstep() -> None:
    clock = _running("a", "b")
    clock.next_tick()
    clock.on_done("a", 1)
    clock.on_lost("b")
    assert clock.failure is not None
    assert clock.failure.participant == "b"
    assert clock.failure.step == 1
    assert "'b'" in str(clock.failure)
    assert clock.active == ("a",)
    tick = clock.next_tick()  # the others fly on
    assert tick is not None and tick.step == 2
    assert clock.force_stop().stop


def test_leaving_after_the_stop_is_not_a_failure() -> None:
    clock = _running("a", stop_step=1)
    clock.next_tick()
    clock.on_done("a", 1)
    assert clock.next_tick() is not None
    clock.on_lost("a")
    assert clock.failure is None
    assert clock.joined == ()


def test_realtime_pacing_with_injected_wall_time() -> None:
    clock = LockstepClock(_cfg(participants=("a",), realtime=True, speed=2.0))
    clock.start(10.0)
    assert clock.wait_s(10.0) is None  # waiting for a to join, not for the wall clock
    clock.on_joined("a")
    # The schedule starts when the gate opens with everyone present: wall 11.0 here.
    assert clock.next_tick(11.0) is None  # t_1 = 0.02 s is due at 11.0 + 0.02 / 2
    assert clock.wait_s(11.0) == pytest.approx(0.01)
    assert clock.next_tick(11.009) is None
    assert clock.next_tick(11.010) == ClockTick(step=1, t_s=0.02)
    assert clock.next_tick(12.0) is None  # lockstep still waits for a
    clock.on_done("a", 1)
    # Behind schedule (wall 12.0 is t = 2 s): ticks come at once until caught up.
    for k in range(2, 101):
        assert clock.next_tick(12.0) is not None, k
        clock.on_done("a", k)
    assert clock.next_tick(12.0) is None  # step 101 (t = 2.02 s) is due at 12.01
    assert clock.wait_s(12.0) == pytest.approx(0.01)
    assert clock.next_tick(12.0101) == ClockTick(step=101, t_s=step_time_s(101, 0.02))


def test_lockstep_mode_ignores_the_wall_clock() -> None:
    clock = _running("a")
    assert clock.wait_s(0.0) == 0.0
    assert clock.next_tick(-1e9) is not None


def test_free_running_clock_without_participants() -> None:
    clock = _running(stop_step=5)
    ticks = [clock.next_tick() for _ in range(7)]
    assert [t.step for t in ticks if t is not None] == [1, 2, 3, 4, 5, 5]
    assert ticks[5] is not None and ticks[5].stop
    assert ticks[6] is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"participants": ("a", "a")}, "participants"),
        ({"participants": (), "period_s": 0.0}, "period_s"),
        ({"participants": (), "speed": -1.0}, "speed"),
        ({"participants": (), "stop_step": -1}, "stop_step"),
    ],
)
def test_bad_configuration_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ClockConfig(**kwargs)  # type: ignore[arg-type]


def test_pause_closes_the_gate_after_the_step_and_start_reopens_it() -> None:
    clock = LockstepClock(_cfg(participants=("a",)))
    clock.on_joined("a")
    clock.start(0.0)
    clock.request_pause(2)
    ticks = []
    for _ in range(10):
        tick = clock.next_tick(0.0)
        if tick is None:
            break
        ticks.append(tick)
        if not tick.paused:
            clock.on_done("a", tick.step)
    # steps 1, 2, then one paused notice for step 2, then nothing
    assert [(t.step, t.paused) for t in ticks] == [(1, False), (2, False), (2, True)]
    assert clock.paused and clock.next_tick(0.0) is None
    clock.start(5.0)
    tick = clock.next_tick(5.0)
    assert tick is not None and (tick.step, tick.paused) == (3, False)


def test_pause_waits_for_every_participant_before_the_notice() -> None:
    clock = LockstepClock(_cfg(participants=("a", "b")))
    clock.on_joined("a")
    clock.on_joined("b")
    clock.start(0.0)
    tick = clock.next_tick(0.0)
    assert tick is not None and tick.step == 1
    clock.request_pause(1)
    clock.on_done("a", 1)
    assert clock.next_tick(0.0) is None  # b has not finished step 1
    clock.on_done("b", 1)
    notice = clock.next_tick(0.0)
    assert notice is not None and notice.paused and notice.step == 1
