"""The clock plane survives any input (issue 10, points 1, 3 and 7), without sockets.

Each finding of the issue's attack on the lockstep clock is a test here: a tick at t = NaN,
t = 1e6, step 10^9, backward or repeated ticks, stray stop ticks and pause notices, a
StepDone for step 10^9 or from an unknown participant, garbage on the stop key. Decoding
rejects every invalid payload with ClockMessageError; a participant's ClockFollower takes
only the tick that follows the one it has; the world's clock ignores and counts reports
for any step but the current one and from names it does not expect, drops a participant
that misses the step deadline or leaves, and ticks on for the others. Liveness in lockstep
is judged in simulated time (the ground station's link ages), wall time being only a long
stall guard.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Unpack

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.clock import (
    MAX_STEP,
    REJECT_AFTER_STOP,
    REJECT_AHEAD,
    REJECT_MALFORMED,
    REJECT_NOTICE,
    REJECT_REPEAT,
    ClockFollower,
    ClockMessageError,
    ClockTick,
    PauseRequest,
    StepDone,
    StopRequest,
    step_time_s,
)
from sim.world.clock import (
    CAUSE_DEADLINE,
    CAUSE_LEFT,
    REJECT_DROPPED,
    REJECT_FUTURE,
    REJECT_PAUSE_BEYOND_END,
    REJECT_STALE,
    REJECT_UNKNOWN,
    ClockConfig,
    LockstepClock,
)

if TYPE_CHECKING:
    from tests.contract.test_fleet_link import ProcedureOverrides

pytestmark = pytest.mark.contract

_TICK = struct.Struct("<QdB")
P = 0.1  # the default lockstep period (s)


def raw_tick(step: int, t_s: float, flags: int = 0) -> bytes:
    """A tick payload as anyone on the bus could write it (no validation)."""
    return _TICK.pack(step, t_s, flags)


# ---- decoding ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (raw_tick(1, math.nan), "finite"),
        (raw_tick(1, math.inf), "finite"),
        (raw_tick(1, -math.inf), "finite"),
        (raw_tick(1, -0.1), ">= 0"),
        (raw_tick(0, 5.0), "step 0"),
        (raw_tick(1, 0.1, 4), "flags"),
        (raw_tick(1, 0.1, 0xFF), "flags"),
        (raw_tick(1, 0.1, 3), "both"),
        (raw_tick(2**63, 0.1), "step"),
        (raw_tick(MAX_STEP + 1, 1.0), "step"),
        (b"", "bytes"),
        (raw_tick(1, 0.1)[:-1], "bytes"),
        (raw_tick(1, 0.1) + b"\x00", "bytes"),
    ],
)
def test_decode_rejects_every_invalid_tick(payload: bytes, needle: str) -> None:
    with pytest.raises(ClockMessageError, match=needle):
        ClockTick.decode(payload)


def test_decode_with_the_period_rejects_times_that_are_not_step_times() -> None:
    assert ClockTick.decode(raw_tick(3, step_time_s(3, P)), P) == ClockTick(3, 0.3)
    for step, t_s in ((1, 1e6), (10**9, 0.1), (2, 0.1), (1, 0.1 + 1e-6)):
        with pytest.raises(ClockMessageError, match="not step x"):
            ClockTick.decode(raw_tick(step, t_s), P)
    # without the period a far-future time is a valid tick: the follower judges it
    assert ClockTick.decode(raw_tick(1, 1e6)).t_s == 1e6


def test_constructing_an_invalid_tick_raises_the_same_error() -> None:
    with pytest.raises(ClockMessageError):
        ClockTick(step=1, t_s=math.nan)
    with pytest.raises(ClockMessageError):
        ClockTick(step=-1, t_s=0.0)
    with pytest.raises(ClockMessageError):
        ClockTick(step=1, t_s=0.1, stop=True, paused=True)


def test_step_messages_reject_steps_beyond_the_limit_and_wrong_sizes() -> None:
    big = struct.pack("<Q", MAX_STEP + 1)
    for cls in (StepDone, PauseRequest):
        with pytest.raises(ClockMessageError):
            cls.decode(big)
        with pytest.raises(ClockMessageError):
            cls.decode(b"\x01")
    assert StepDone.decode(StepDone(10**9).encode()).step == 10**9  # valid: judged at use


def test_stop_request_is_a_marker() -> None:
    assert StopRequest.decode(StopRequest().encode()) == StopRequest()
    assert StopRequest().encode() == b"stop"  # what the launcher and the tests send
    for junk in (b"", b"stop!", b"\x00" * 4, b"STOP"):
        with pytest.raises(ClockMessageError):
            StopRequest.decode(junk)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(st.binary(max_size=24))
def test_decode_of_random_bytes_raises_only_clock_message_error(data: bytes) -> None:
    try:
        tick = ClockTick.decode(data)
    except ClockMessageError:
        return
    assert math.isfinite(tick.t_s) and tick.t_s >= 0.0 and 0 <= tick.step <= MAX_STEP


# ---- the participant's follower ------------------------------------------------------------


def test_follower_takes_only_the_tick_that_follows() -> None:
    f = ClockFollower(period_s=P)
    attacks = [
        (raw_tick(1, math.nan), REJECT_MALFORMED),  # crashed both vehicle processes
        (raw_tick(1, 1e6), REJECT_MALFORMED),  # t far in the future at the next step
        (raw_tick(10**9, step_time_s(10**9, P)), REJECT_AHEAD),  # a consistent far future
        (raw_tick(2, 0.2), REJECT_AHEAD),  # a skipped step
        (raw_tick(0, 0.0), REJECT_REPEAT),  # the step it has
        (raw_tick(5, 0.5, 1), REJECT_NOTICE),  # a stop tick for another step
        (raw_tick(3, 0.3, 2), REJECT_NOTICE),  # a pause notice for another step
        (b"garbage", REJECT_MALFORMED),
    ]
    for payload, reason in attacks:
        assert f.feed(payload) is None, reason
        assert f.step == 0 and not f.stopped
    assert f.rejected == {REJECT_MALFORMED: 3, REJECT_AHEAD: 2, REJECT_REPEAT: 1, REJECT_NOTICE: 2}
    assert f.rejected_total == len(attacks)
    for k in range(1, 6):
        assert f.feed(ClockTick(k, step_time_s(k, P)).encode()) == ClockTick(k, step_time_s(k, P))
        assert f.feed(raw_tick(k - 1, step_time_s(k - 1, P))) is None  # backward
        assert f.feed(raw_tick(k, step_time_s(k, P))) is None  # repeated
    assert f.step == 5 and f.t_s == 0.5
    notice = f.feed(ClockTick(5, 0.5, paused=True).encode())
    assert notice is not None and notice.paused and f.step == 5
    stop = f.feed(ClockTick(5, 0.5, stop=True).encode())
    assert stop is not None and stop.stop and f.stopped
    assert f.feed(ClockTick(6, 0.6).encode()) is None
    assert f.rejected[REJECT_AFTER_STOP] == 1


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(st.lists(st.binary(min_size=17, max_size=17) | st.binary(max_size=20), max_size=20))
def test_follower_never_raises_and_never_leaves_the_step_sequence(payloads: list[bytes]) -> None:
    f = ClockFollower(period_s=P)
    for data in payloads:
        before = f.step
        tick = f.feed(data)
        assert f.step in (before, before + 1)
        if tick is not None and not (tick.stop or tick.paused):
            assert tick.step == before + 1 and tick.t_s == step_time_s(before + 1, P)


# ---- the world's clock ---------------------------------------------------------------------


def _running(*names: str, **kwargs: object) -> LockstepClock:
    clock = LockstepClock(ClockConfig(participants=names, period_s=P, **kwargs))  # type: ignore[arg-type]
    for name in names:
        clock.on_joined(name)
    clock.start(0.0)
    return clock


def test_world_ignores_and_counts_reports_for_other_steps_and_names() -> None:
    clock = _running("a", "b")
    assert clock.on_done("a", 10**9) is False  # ended the run before
    assert clock.on_done("x", 0) is False  # a name not in --participants
    tick = clock.next_tick()
    assert tick is not None and tick.step == 1
    assert clock.on_done("a", 10**9) is False
    assert clock.on_done("a", 0) is False  # stale
    assert clock.on_done("a", 1) is True
    assert clock.on_done("a", 1) is False  # duplicate
    assert clock.on_done("b", 1) is True
    assert clock.rejected == {REJECT_FUTURE: 2, REJECT_UNKNOWN: 1, REJECT_STALE: 2}
    assert clock.rejected_total == 5
    assert clock.next_tick() == ClockTick(2, 0.2)  # the clock went on, unharmed


def test_a_pause_request_beyond_the_end_is_ignored() -> None:
    clock = _running("a", stop_step=100)
    assert clock.request_pause(10**9) is False
    assert clock.rejected == {REJECT_PAUSE_BEYOND_END: 1}
    assert not clock.paused and clock.next_tick() is not None


def test_a_participant_past_the_step_deadline_is_dropped_and_the_others_step_on() -> None:
    clock = _running("a", "b", step_deadline_s=60.0)
    assert clock.next_tick(100.0) == ClockTick(1, 0.1)
    clock.on_done("a", 1)
    assert clock.next_tick(159.9) is None  # b still has 0.1 s of its deadline
    assert clock.deadline_in_s(159.9) == pytest.approx(0.1)
    tick = clock.next_tick(160.0)
    assert tick == ClockTick(2, 0.2)  # b dropped, a goes on
    assert clock.active == ("a",) and clock.waiting_for == ("a",)
    (drop,) = clock.dropped
    assert (drop.participant, drop.step, drop.t_s, drop.waited_wall_s) == ("b", 1, 0.1, 60.0)
    assert drop.cause.startswith(CAUSE_DEADLINE)
    assert "'b' dropped at step 1 (t = 0.100 s simulated, 60.0 s wall)" in str(drop)
    assert clock.failure == drop
    assert clock.on_done("b", 1) is False and clock.rejected == {REJECT_DROPPED: 1}
    clock.on_joined("b")  # back: not in the lockstep any more
    assert clock.joined == ("a",)
    for k in range(2, 10):
        clock.on_done("a", k)
        assert clock.next_tick(160.0 + k) == ClockTick(k + 1, step_time_s(k + 1, P))


def test_the_deadline_does_not_run_while_the_clock_waits_for_no_one() -> None:
    clock = _running("a", step_deadline_s=1.0)
    assert clock.next_tick(0.0) is not None
    clock.on_done("a", 1)
    clock.request_pause(1)
    assert clock.next_tick(0.0) is not None  # the paused notice
    assert clock.next_tick(1e6) is None and clock.dropped == ()
    assert clock.deadline_in_s(1e6) is None


def test_a_participant_that_leaves_is_dropped_and_the_last_one_stops_the_clock() -> None:
    clock = _running("a", "b")
    clock.next_tick(0.0)
    clock.on_lost("b", 2.5)
    assert clock.dropped[0].cause == CAUSE_LEFT and clock.dropped[0].waited_wall_s == 2.5
    clock.on_done("a", 1)
    assert clock.next_tick(3.0) == ClockTick(2, 0.2)
    clock.on_lost("a", 4.0)
    stop = clock.next_tick(4.0)
    assert stop is not None and stop.stop and stop.step == 2
    assert [d.participant for d in clock.dropped] == ["b", "a"]


def test_the_step_deadline_is_validated() -> None:
    with pytest.raises(ValueError, match="step_deadline_s"):
        ClockConfig(participants=(), step_deadline_s=0.0)
    assert ClockConfig(participants=(), step_deadline_s=None).step_deadline_s is None


# ---- liveness in simulated time: the ground station (issue point 7) ------------------------


def _heartbeat() -> object:
    from fleet_wire.mavlink import mav

    v = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.MAVLink(None).decode(bytearray(v.heartbeat_encode(2, 12, 0, 0, 3).pack(v)))


def test_the_ground_station_drops_stray_ticks_and_its_link_ages_do_not_jump() -> None:
    from ground_station.fleet.link import TelemetryState

    state = TelemetryState((1,), period_s=P)
    state.participants.add("vehicles-1-1")  # a simulation is on the bus
    state.on_message(1, _heartbeat(), wall_s=0.0)
    assert state.on_tick_payload(ClockTick(1, 0.1).encode(), wall_s=1.0)
    for payload in (
        raw_tick(2, math.nan),
        raw_tick(2, 1e6),  # made every vehicle 'lost' at once
        raw_tick(10**7, step_time_s(10**7, P)),
        raw_tick(0, 0.0, 1),  # a stray stop tick for a step already passed
        raw_tick(5, 0.5, 1),  # ... or ahead: 'the simulation stopped' ended the flight
        b"\x00" * 3,
    ):
        assert not state.on_tick_payload(payload, wall_s=2.0)
    assert state.clock is not None and (state.clock.step, state.clock.stop) == (1, False)
    assert state.link_age_s(1, 2.0) == pytest.approx(0.1)
    assert sum(state.ticks_rejected.values()) == 6 and state.ticks == 1


def test_before_the_first_tick_a_simulation_holds_the_link_age_at_zero() -> None:
    from ground_station.fleet.link import TelemetryState

    state = TelemetryState((1,))
    state.on_message(1, _heartbeat(), wall_s=0.0)
    assert state.link_age_s(1, 30.0) == 30.0  # no simulation (real vehicles): wall time
    state.participants.add("vehicles-1-1")
    assert state.link_age_s(1, 30.0) == 0.0  # the gate at t = 0: simulated time stands
    assert state.wall_age_s(1, 30.0) == 30.0


class _Clocked:
    """Drives a Procedure through a gated flight, the clock and the wall clock by hand."""

    def __init__(self, **config: Unpack[ProcedureOverrides]) -> None:
        from ground_station.fleet.procedure import Procedure, ProcedureConfig

        config.setdefault("period_s", 0.02)
        self.proc = Procedure(
            ProcedureConfig(sysids=(1, 2), leader_sysids=(1,), z_m=10.0, duration_s=12.0, **config)
        )
        self.wall_s = 0.0
        self.step: int | None = None
        self.moved_wall_s = math.nan  # when the clock last advanced
        self.simulated = True
        self.view = dict(heard=True, link_age_s=0.0, mode="STANDBY", armed=False, landed=True,
                         mission_complete=False, wall_age_s=0.0)  # fmt: skip

    def obs(self) -> object:
        from ground_station.fleet.procedure import Observation, VehicleView

        t_s = None if self.step is None else round(self.step * 0.02, 9)
        views = {s: VehicleView(**self.view) for s in (1, 2)}  # type: ignore[arg-type]
        age = self.wall_s - self.moved_wall_s
        return Observation(self.wall_s, 0.0, self.step, t_s, views, simulated=self.simulated,
                           clock_wall_age_s=age)  # fmt: skip

    def run(self, wall_dt_s: float = 0.1, step: int | None = None, **view: object) -> None:
        self.wall_s += wall_dt_s
        if step is not None and step != self.step:
            self.step, self.moved_wall_s = step, self.wall_s
        self.view.update(view)
        pending = self.proc.update(self.obs())  # type: ignore[arg-type]
        while pending:
            cmd, pending = pending[0], pending[1:]
            if cmd.blocking:
                pending = self.proc.on_result(cmd, {}) + pending


def test_cpu_load_alone_never_fails_a_lockstep_flight() -> None:
    from ground_station.fleet.procedure import Phase
    from tests.fresh import phase_of

    c = _Clocked()
    c.run()  # discover .. take-off, then CLIMB with the gate
    assert c.proc.phase is Phase.CLIMB
    # numba compiling in the first step of a loaded machine: the clock holds at step 1 and
    # no vehicle is heard for 27 s of wall time; simulated time did not pass
    c.run(step=1, armed=True, landed=False, mode="TAKEOFF")
    c.run(27.0, wall_age_s=27.0)
    assert c.proc.failure is None
    # then the run crawls at 1/20 of real time for 400 s of wall time (once over the old
    # 300 s phase limit); the clock moves, and so does every vehicle's telemetry
    for k in range(2, 401):
        c.run(1.0, step=k * 3, wall_age_s=0.5)
    assert c.proc.failure is None and c.proc.phase is Phase.CLIMB
    c.run(step=1250, mode="HOLD")
    assert phase_of(c.proc) is Phase.MISSION
    c.run(step=2050, mission_complete=True)
    assert phase_of(c.proc) is Phase.LANDING
    for k in range(1, 200):  # 200 s of wall time to land, 100 s of simulated time
        c.run(1.0, step=2050 + 25 * k, mode="LAND")
    assert c.proc.failure is None
    c.run(step=8000, mode="STANDBY", armed=False, landed=True)
    assert phase_of(c.proc) is Phase.DONE and c.proc.failure is None


def test_the_wall_clock_still_guards_against_a_stall() -> None:
    c = _Clocked()
    c.run()
    c.run(step=1, armed=True, landed=False, mode="TAKEOFF")
    c.run(300.5)  # the clock stood still at step 1 for gate_timeout_s
    assert c.proc.failure == (
        "the clock did not reach step 1250: it stood still at step 1 for 300 s of wall time"
    )
    c = _Clocked()
    c.run()
    c.run(step=1, armed=True, landed=False, mode="TAKEOFF")
    c.run(10.0, step=2, wall_age_s=121.0)  # a vehicle silent for the stall guard
    assert c.proc.failure == "vehicle 1 lost: no frame for 121.0 s of wall time"


def test_the_landing_is_timed_in_simulated_time_in_lockstep() -> None:
    from ground_station.fleet.procedure import Phase

    c = _Clocked()
    c.run()
    c.run(step=1250, armed=True, landed=False, mode="HOLD")
    c.run(step=2050, mission_complete=True)
    assert c.proc.phase is Phase.LANDING
    c.run(1.0, step=2050 + 6001, mode="LAND")  # 120.02 s of simulated time
    assert c.proc.failure is not None
    assert c.proc.failure.endswith("not landed and disarmed within 120 s of simulated time")


def test_without_a_simulation_the_wall_time_limits_are_unchanged() -> None:
    from ground_station.fleet.procedure import Phase

    c = _Clocked()
    c.simulated = False  # real vehicles: no clock, no participants
    c.run()
    assert c.proc.phase is Phase.CLIMB
    c.run(9.9, armed=True, landed=False, mode="TAKEOFF", wall_age_s=9.9)
    assert c.proc.failure is None
    c.run(0.6, wall_age_s=10.5)
    assert c.proc.failure == "vehicle 1 lost: no frame for 10.5 s of wall time"


def test_release_drops_the_pause_of_a_ground_station_that_is_gone() -> None:
    """A ground station killed while it held the clock: the world releases the pause (in
    force or pending) so that simulated time, and the fleet's failsafes, go on; the gate at
    t = 0 (never started) stays closed."""
    from sim.world.clock import ClockConfig, LockstepClock

    clock = LockstepClock(ClockConfig(participants=()))
    assert clock.release(0.0) is False  # not started: the gate stays
    clock.start(0.0)
    clock.request_pause(3)
    ticks = [clock.next_tick(0.0) for _ in range(6)]
    steps = [t.step for t in ticks if t is not None and not t.paused]
    assert steps == [1, 2, 3] and clock.paused
    assert clock.release(0.0) is True and not clock.paused
    after = [clock.next_tick(0.0) for _ in range(2)]
    assert [t.step for t in after if t is not None] == [4, 5]
    clock.request_pause(10)  # pending, not yet in force
    assert clock.release(0.0) is True
    assert clock.release(0.0) is False
