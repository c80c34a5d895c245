"""Live supervision of the mission (issue 10, point 5) against scripted telemetry.

No sockets: the `Supervisor` is fed reports by hand, the `TelemetryState` real MAVLink frames
(as a vehicle sends them) and clock ticks, and the `Procedure` scripted observations. Each
cause (disarm, mode change, silence, deviation) must be detected within 1 s of clock time;
status messages alone (five CRITICAL heartbeats in a vehicle's name) must not make a fault
unless the vehicle's other telemetry confirms them; after a fault the procedure holds every
vehicle with the clock held, waits the hold on the clock, lands the fleet together and ends
FAILED naming the vehicle and the cause.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from fleet_wire.clock import ClockTick
from fleet_wire.mavlink import encode_px4_custom_mode, mav
from ground_station.fleet.link import TelemetryState
from ground_station.fleet.procedure import Observation, Phase, Procedure
from ground_station.fleet.supervision import (
    CAUSE_DEVIATION,
    CAUSE_DISARMED,
    CAUSE_MODE,
    CAUSE_SILENT,
    Fault,
    SupervisionConfig,
    SupervisionWindow,
    Supervisor,
)
from tests.contract.test_fleet_link import SYSIDS, Script, _config, _view
from tests.fresh import phase_of

pytestmark = pytest.mark.contract

P = 0.1  # the lockstep period (s)
START_S, END_S = 26.0, 50.0
SPEED_MPS = 0.5  # the scripted plan: every vehicle flies east at 0.5 m/s from x = sysid


def _desired(t_s: float) -> Any:
    if not START_S <= t_s <= END_S:
        return None
    pos = {s: (float(s) + SPEED_MPS * (t_s - START_S), 0.0, 10.0) for s in SYSIDS}
    vel = {s: (SPEED_MPS, 0.0, 0.0) for s in SYSIDS}
    return pos, vel


def _supervisor(**kw: Any) -> Supervisor:
    sup = Supervisor(SYSIDS, delta_m=0.3, config=SupervisionConfig(**kw), desired=_desired)
    sup.start(SupervisionWindow(START_S, END_S), 30.0)
    return sup


class Fleet:
    """Scripted reports of a fleet flying the plan, one lockstep step at a time."""

    def __init__(self, sup: Supervisor, t_s: float = 30.0) -> None:
        self.sup = sup
        self.t_s = t_s
        self.silent: set[int] = set()
        self.holding: set[int] = set()
        self.falling: dict[int, float] = {}  # sysid -> down speed (m/s)
        self.no_setpoint: set[int] = set()
        self.faults: list[Fault] = []

    def heartbeat(self, sysid: int, mode: str = "MISSION", armed: bool = True,
                  critical: bool = False) -> None:  # fmt: skip
        self.faults += self.sup.on_heartbeat(sysid, self.t_s, mode, armed, critical)

    def step(self, n: int = 1) -> list[Fault]:
        for _ in range(n):
            self.t_s = round(self.t_s + P, 9)
            self.faults += self.sup.on_clock(self.t_s)
            for s in SYSIDS:
                if s in self.silent:
                    continue
                self.faults += self.sup.on_position(s, self.t_s, self.falling.get(s, 0.0))
                if s in self.no_setpoint:
                    continue
                pos, vel = _desired(self.t_s)
                p, v = pos[s], vel[s]
                if s in self.holding:
                    p, v = (float(s) + SPEED_MPS * 4.0, 0.0, 10.0), (0.0, 0.0, 0.0)
                self.faults += self.sup.on_setpoint(s, self.t_s, self.t_s, p, v)
        return self.faults


def test_a_disarm_confirmed_by_the_fall_is_a_fault_within_one_step() -> None:
    fleet = Fleet(_supervisor())
    fleet.step(3)
    fleet.heartbeat(4, mode="STANDBY", armed=False)
    assert fleet.faults == []  # a claim, not yet a fault
    fleet.falling[4] = 0.8
    fleet.no_setpoint.add(4)
    (fault,) = fleet.step()
    assert (fault.sysid, fault.cause) == (4, CAUSE_DISARMED)
    assert fault.latency_s == pytest.approx(P) and fault.latency_s <= 1.0
    assert "descending at 0.80 m/s" in fault.detail
    assert fault.reason.startswith("vehicle 4 disarmed in flight")


def test_a_disarm_confirmed_by_the_setpoint_stream_stopping() -> None:
    fleet = Fleet(_supervisor())
    fleet.step()
    fleet.heartbeat(2, mode="STANDBY", armed=False)
    fleet.no_setpoint.add(2)  # motors idle: no setpoint, but (here) no descent either
    faults = fleet.step(10)
    assert [(f.sysid, f.cause) for f in faults] == [(2, CAUSE_DISARMED)]
    assert faults[0].latency_s <= 0.4 + 1e-9
    assert "no setpoint" in faults[0].detail


def test_five_critical_heartbeats_alone_are_no_fault() -> None:
    """Status messages in vehicle 2's name while its telemetry says it flies the plan."""
    fleet = Fleet(_supervisor())
    fleet.step()
    for _ in range(5):
        fleet.heartbeat(2, mode="FAILSAFE", critical=True)
        fleet.heartbeat(3, mode="MISSION", critical=True)
    assert fleet.step(20) == []  # 2 s: level, setpoint on the plan, positions on time
    fleet.heartbeat(2)  # the vehicle's own heartbeat: the claim is gone
    fleet.heartbeat(3)
    fleet.falling[2] = 0.9
    assert fleet.step(5) == []  # a descent without a claim is not a mode fault (yet)


def test_a_failsafe_confirmed_by_its_descent_is_a_mode_fault() -> None:
    fleet = Fleet(_supervisor())
    fleet.step()
    fleet.heartbeat(6 if 6 in SYSIDS else 3, mode="FAILSAFE", critical=True)
    fleet.falling[3] = 0.6
    (fault,) = fleet.step()
    assert (fault.sysid, fault.cause) == (3, CAUSE_MODE)
    assert "mode FAILSAFE" in fault.detail and fault.latency_s <= 1.0


def test_a_hold_while_the_plan_moves_is_confirmed_by_the_setpoint() -> None:
    fleet = Fleet(_supervisor())
    fleet.step()
    fleet.heartbeat(1, mode="HOLD")
    fleet.holding.add(1)
    (fault,) = fleet.step()
    assert (fault.sysid, fault.cause) == (1, CAUSE_MODE)
    assert "left the mission: mode HOLD" in fault.detail and fault.latency_s <= 1.0


def test_hold_is_expected_before_the_start_after_the_end_and_once_complete() -> None:
    sup = _supervisor()
    assert sup.on_heartbeat(1, 25.5, "HOLD", True, False) == []
    assert sup.on_heartbeat(2, 50.0, "HOLD", True, False) == []
    assert sup.on_heartbeat(3, 40.0, "HOLD", True, False, mission_complete=True) == []
    assert sup.on_position(1, 25.6, 2.0) == [] and sup.on_position(2, 50.1, 2.0) == []
    assert sup.on_position(3, 40.1, 2.0) == []


def test_a_silent_vehicle_is_detected_after_half_a_second_of_clock_time() -> None:
    fleet = Fleet(_supervisor())
    fleet.step(2)
    last_heard_s = fleet.t_s
    fleet.silent.add(4)
    faults = fleet.step(10)
    assert [(f.sysid, f.cause) for f in faults] == [(4, CAUSE_SILENT)]
    assert faults[0].onset_t_s == last_heard_s
    assert 0.5 < faults[0].latency_s <= 0.6 + 1e-9
    assert fleet.step(5) == faults  # one fault per vehicle


def test_a_deviation_beyond_delta_needs_two_fleet_samples() -> None:
    sup = _supervisor()
    assert sup.on_deviation(30.0, {1: 0.1, 2: 0.35, 3: 0.1, 4: 0.0}) == []
    assert sup.on_deviation(30.1, {1: 0.1, 2: 0.2, 3: 0.1, 4: 0.0}) == []  # streak broken
    assert sup.on_deviation(30.2, {1: 0.1, 2: 0.31, 3: 0.1, 4: 0.0}) == []
    (fault,) = sup.on_deviation(30.3, {1: 0.1, 2: 0.4, 3: 0.1, 4: 0.0})
    assert (fault.sysid, fault.cause, fault.onset_t_s, fault.detected_t_s) == (
        2,
        CAUSE_DEVIATION,
        30.2,
        30.3,
    )


def test_nothing_is_supervised_before_start_or_after_stop_and_nan_is_dropped() -> None:
    sup = Supervisor(SYSIDS, delta_m=0.3, desired=_desired)
    assert sup.on_heartbeat(1, 30.0, "STANDBY", False, True) == []
    assert sup.on_clock(99.0) == [] and sup.on_deviation(30.0, {1: 9.0}) == []
    sup.start(SupervisionWindow(START_S, END_S), 30.0)
    sup.stop()
    assert sup.on_clock(99.0) == [] and not sup.active
    sup.start(SupervisionWindow(START_S, END_S), 30.0)
    assert sup.on_position(1, 30.1, math.nan) == []
    assert sup.on_setpoint(1, 30.1, math.inf, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == []
    assert sup.on_deviation(30.1, {1: math.nan}) == []
    assert sup.dropped == 3
    with pytest.raises(ValueError):
        SupervisionConfig(silence_s=0.0)


# ---- the link's telemetry state, from real frames ---------------------------------------


def _frames(sysid: int) -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _msg(m: mav.MAVLink, message: Any) -> Any:
    return mav.MAVLink(None).decode(bytearray(message.pack(m)))


ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MISSION = encode_px4_custom_mode(4, 4)
LAND = encode_px4_custom_mode(4, 6)


class Bus:
    """A TelemetryState with a supervisor, fed the frames each vehicle sends per step."""

    def __init__(self) -> None:
        self.state = TelemetryState(SYSIDS, period_s=P)
        self.state.supervisor = Supervisor(SYSIDS, delta_m=0.3, desired=_desired)
        self.state.pause_on_fault = True
        self.step = 0
        self.links = {s: _frames(s) for s in SYSIDS}
        self.down_mps: dict[int, float] = {}
        for k in range(1, 251):  # the clock to t = 25 s
            self.tick(k)

    def tick(self, k: int) -> None:
        assert self.state.on_tick(ClockTick(k, round(k * P, 9)), wall_s=float(k))
        self.step = k

    def send(self, sysid: int, message: Any) -> None:
        self.state.on_message(sysid, _msg(self.links[sysid], message), wall_s=float(self.step))

    def heartbeat(self, sysid: int, mode: int = MISSION, armed: bool = True,
                  status: int = mav.MAV_STATE_ACTIVE) -> None:  # fmt: skip
        m = self.links[sysid]
        self.send(sysid, m.heartbeat_encode(2, 12, ARMED if armed else 0, mode, status))

    def fly(self, steps: int) -> None:
        for _ in range(steps):
            self.tick(self.step + 1)
            t_s = self.step * P
            t_ms = round(t_s * 1000)
            pos, vel = _desired(min(max(t_s, START_S), END_S))
            for s in SYSIDS:
                m = self.links[s]
                e, n, u = pos[s]
                ve, vn, _ = vel[s]
                vd = self.down_mps.get(s, 0.0)
                self.send(s, m.local_position_ned_encode(t_ms, n, e, -u, vn, ve, vd))
                self.send(s, m.position_target_local_ned_encode(
                    t_ms, 1, 0, n, e, -u, vn, ve, 0.0, 0, 0, 0, 0, 0))  # fmt: skip

    @property
    def faults(self) -> list[Fault]:
        sup = self.state.supervisor
        assert sup is not None
        return sup.faults


def test_telemetry_state_drops_spoofed_critical_heartbeats_and_catches_a_real_failsafe() -> None:
    bus = Bus()
    sup = bus.state.supervisor
    assert sup is not None
    sup.start(SupervisionWindow(START_S, END_S), bus.state.clock_s)
    bus.fly(60)  # t = 31 s, mid-mission
    for _ in range(5):  # five CRITICAL heartbeats in vehicle 2's name (LAND + CRITICAL)
        bus.heartbeat(2, mode=LAND, status=mav.MAV_STATE_CRITICAL)
    assert bus.state.vehicles[2].mode == "FAILSAFE"
    bus.fly(20)
    assert bus.faults == [] and not bus.state.fault_pause_due
    bus.heartbeat(2)  # its own heartbeat
    # a real failsafe: the heartbeat and the descent that follows it
    bus.heartbeat(3, mode=LAND, status=mav.MAV_STATE_CRITICAL)
    t_claim_s = bus.state.clock_s
    bus.down_mps[3] = 0.7
    bus.fly(1)
    (fault,) = bus.faults
    assert (fault.sysid, fault.cause) == (3, CAUSE_MODE)
    assert fault.onset_t_s == t_claim_s and fault.latency_s <= 1.0
    assert bus.state.fault_pause_due  # the feeder closes the gate at once
    assert bus.state.events[-1]["fault"]["sysid"] == 3


def test_telemetry_state_detects_silence_on_the_clock_and_counts_non_finite_positions() -> None:
    bus = Bus()
    sup = bus.state.supervisor
    assert sup is not None
    sup.start(SupervisionWindow(START_S, END_S), bus.state.clock_s)
    bus.fly(30)
    m = bus.links[1]
    bus.send(1, m.local_position_ned_encode(0, math.nan, 0.0, -10.0, 0, 0, 0))
    assert bus.state.dropped_messages == 1
    last_s = bus.state.clock_s
    for _ in range(7):  # vehicle 4 (its process hung) says nothing; the clock ticks on
        bus.tick(bus.step + 1)
        for s in (1, 2, 3):
            bus.send(s, bus.links[s].local_position_ned_encode(0, 0.0, float(s), -10.0, 0, 0, 0))
    (fault,) = bus.faults
    assert (fault.sysid, fault.cause, fault.onset_t_s) == (4, CAUSE_SILENT, last_s)
    assert fault.latency_s <= 0.6 + 1e-9


# ---- the procedure after a fault ---------------------------------------------------------


class FaultScript(Script):
    """Script with faults and pause notices in its observations."""

    def __init__(self, proc: Procedure, **kw: Any) -> None:
        super().__init__(proc, **kw)
        self.faults: tuple[Fault, ...] = ()
        self.paused = False

    def obs(self) -> Observation:
        base = super().obs()
        return Observation(
            base.wall_s, base.epoch_s, base.clock_step, base.clock_t_s, base.vehicles,
            clock_paused=self.paused, faults=self.faults,
        )  # fmt: skip


def _into_mission(s: FaultScript) -> None:
    s.run()
    s.step = 1250
    s.set_all(mode="HOLD", armed=True, landed=False)
    s.run()
    s.set_all(mode="MISSION")
    s.step = 1500
    s.run()
    assert s.proc.phase is Phase.MISSION and s.proc.supervised


def test_a_fault_holds_the_fleet_on_a_held_clock_then_lands_it_after_the_hold() -> None:
    proc = Procedure(_config(fault_hold_s=5.0))
    s = FaultScript(proc, refuse={"hold": {4: "COMMAND_DENIED; origin: hold()"}})
    _into_mission(s)
    fault = Fault(4, CAUSE_DISARMED, "disarmed in flight (mode STANDBY), confirmed: x", 30.0, 30.1)
    s.faults = (fault,)
    s.step = 1506
    cmds = s.run()
    assert [c.name for c in cmds] == ["mission_window", "pause"]
    assert (cmds[0].end_s, cmds[1].step) == (30.1, 1506)
    assert proc.phase is Phase.HOLD and not proc.supervised
    assert s.run() == []  # the gate is not closed yet: nothing is sent
    s.step, s.paused = 1507, True
    cmds = s.run()
    assert [c.name for c in cmds] == ["hold", "pause", "start"]
    assert cmds[1].step == 1507 + 250  # 5 s of 0.02 s steps
    assert proc.fault is not None and proc.fault.refused == {
        "hold": {4: "COMMAND_DENIED; origin: hold()"}
    }
    s.paused = False
    s.step = 1600
    assert s.run() == [] and proc.phase is Phase.HOLD
    s.step = 1757
    assert [c.name for c in s.run()] == ["land", "start"]
    assert phase_of(proc) is Phase.LANDING
    s.set_all(mode="LAND")
    s.step = 2000
    assert s.run() == []
    s.set_all(mode="STANDBY", armed=False, landed=True)
    s.run()
    assert phase_of(proc) is Phase.FAILED and not proc.mission_complete
    assert proc.failure is not None
    assert proc.failure.startswith("vehicle 4 disarmed in flight")
    assert proc.failure.endswith("fleet held and landed")
    assert proc.failed_airborne is False  # it is down: nothing left to abort
    assert proc.fault.hold_t_s == pytest.approx(30.14) and proc.fault.land_t_s == 35.14
    assert [e["phase"] for e in proc.timeline][-4:] == ["hold", "land", "landing", "failed"]


def test_a_silent_vehicle_is_not_waited_for_when_the_rest_has_landed() -> None:
    proc = Procedure(_config(fault_hold_s=1.0))
    s = FaultScript(proc)
    _into_mission(s)
    s.faults = (Fault(2, CAUSE_SILENT, "stopped reporting", 30.0, 30.5),)
    s.run()
    s.paused = True
    s.run()
    s.paused = False
    s.step = 1600
    s.run()
    assert proc.phase is Phase.LANDING
    s.set_all(mode="STANDBY", armed=False, landed=True)
    s.views[2] = _view(**{**s.views[2].__dict__, "link_age_s": 9.0, "armed": True})
    s.run()
    assert phase_of(proc) is Phase.FAILED
    assert proc.failure is not None and proc.failure.endswith("vehicles 2 lost")


def test_without_a_clock_the_hold_is_sent_at_once_and_timed_in_wall_seconds() -> None:
    proc = Procedure(_config(clock_detect_s=1.0, fault_hold_s=2.0))
    s = FaultScript(proc)
    s.run()
    s.set_all(mode="TAKEOFF", armed=True, landed=False)
    for _ in range(11):
        s.run()
    s.set_all(mode="HOLD")
    s.run()
    assert proc.gate is False and proc.phase is Phase.MISSION
    s.faults = (Fault(3, CAUSE_MODE, "left the mission: mode HOLD", 1.0, 1.2),)
    assert [c.name for c in s.run()] == ["mission_window", "hold"]
    for _ in range(19):
        assert s.run() == []
    assert [c.name for c in s.run()] == ["land"]
    assert phase_of(proc) is Phase.LANDING


def test_a_failsafe_heartbeat_before_the_mission_needs_its_descent() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.set_all(mode="TAKEOFF", armed=True, landed=False)
    s.step = 100
    s.views[2] = _view(**{**s.views[2].__dict__, "mode": "FAILSAFE", "down_speed_mps": -1.0})
    s.run()
    assert proc.phase is Phase.CLIMB  # climbing: the heartbeat alone is not believed
    s.views[2] = _view(**{**s.views[2].__dict__, "down_speed_mps": 0.8})
    s.run()
    assert phase_of(proc) is Phase.FAILED and proc.failed_airborne
    assert proc.failure == "vehicle 2 in FAILSAFE during climb"
