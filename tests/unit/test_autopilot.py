"""The autopilot state machine (vehicle.autopilot) against a kinematic stand-in of the vehicle."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping

import pytest

from tests.fresh import mode_of
from vehicle.autopilot import (
    Autopilot,
    AutopilotConfig,
    AutopilotEvent,
    CommandResult,
    FlightMode,
)
from vehicle.errors import VehicleConfigError
from vehicle.mission import FollowerMission, LeaderMission, TimedWaypoint
from vehicle.setpoint import KinematicState, Setpoint, Vec3

pytestmark = pytest.mark.unit

DT_S = 0.02  # control period (50 Hz)
Z_HT_M = 10.0
LEADER_SYSIDS = (1, 2, 3)
FOLLOWER_SYSID = 7
ALPHAS = (0.2, 0.5, 0.3)

# Leader l starts at START_XY[l]; all three translate by the same moves (a rigid formation).
START_XY = ((0.0, 0.0), (12.0, 0.0), (4.0, 10.0))
MOVES = ((0.0, 0.0, 0.0), (4.0, 6.0, 0.0), (10.0, 8.0, 0.0), (14.0, 2.0, 0.0))  # x, y, t_s


def leader_mission(l: int = 0) -> LeaderMission:
    x0, y0 = START_XY[l]
    return LeaderMission(
        tuple(TimedWaypoint(t, (x0 + dx, y0 + dy, Z_HT_M)) for dx, dy, t in _moves())
    )


def _moves() -> list[tuple[float, float, float]]:
    # (dx, dy, t): 0 s at the start, then segments of 4, 4 and 5 s.
    return [(0.0, 0.0, 0.0), (4.0, 6.0, 4.0), (10.0, 8.0, 8.0), (14.0, 2.0, 13.0)]


FOLLOWER_MISSION = FollowerMission(LEADER_SYSIDS, ALPHAS)


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


class KinematicVehicle:
    """Stand-in for the vehicle: follows the setpoint with a first-order lag (lag_s = 0: exactly),
    stops at the ground z = 0, and reports ground contact there."""

    def __init__(self, position_enu_m: Vec3, lag_s: float = 0.0) -> None:
        self.position_enu_m = position_enu_m
        self.velocity_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
        self.lag_s = lag_s

    def state(self, t_s: float) -> KinematicState:
        on_ground = self.position_enu_m[2] <= 1e-9
        return KinematicState(t_s, self.position_enu_m, self.velocity_enu_m_s, on_ground=on_ground)

    def step(self, setpoint: Setpoint | None, dt_s: float) -> None:
        if setpoint is None:
            self.velocity_enu_m_s = (0.0, 0.0, 0.0)
            return
        if self.lag_s == 0.0:
            p, v = setpoint.position_enu_m, setpoint.velocity_enu_m_s
        else:
            k = min(1.0, dt_s / self.lag_s)
            here, target = self.position_enu_m, setpoint.position_enu_m
            p = _add(here, _scale(k, _sub(target, here)))
            v = _scale(1.0 / dt_s, _sub(p, here))
        if p[2] <= 0.0:
            p = (p[0], p[1], 0.0)
            v = (0.0, 0.0, 0.0)
        self.position_enu_m = (float(p[0]), float(p[1]), float(p[2]))
        self.velocity_enu_m_s = (float(v[0]), float(v[1]), float(v[2]))


class Rig:
    """One autopilot and its stand-in vehicle, stepped at DT_S."""

    def __init__(
        self,
        sysid: int = 1,
        mission: LeaderMission | FollowerMission | None = None,
        config: AutopilotConfig | None = None,
        position_enu_m: Vec3 | None = None,
        lag_s: float = 0.0,
    ) -> None:
        self.ap = Autopilot(sysid, Z_HT_M, config)
        if position_enu_m is None:
            first = leader_mission().waypoints[0].position_enu_m
            position_enu_m = (first[0], first[1], 0.0)
        self.vehicle = KinematicVehicle(position_enu_m, lag_s)
        self.t_s = 0.0
        self.log: list[tuple[float, Setpoint | None, KinematicState]] = []
        if mission is not None:
            assert self.ap.set_mission(mission, self.t_s).accepted

    @property
    def state(self) -> KinematicState:
        return self.vehicle.state(self.t_s)

    def step(self, leader_setpoints: Mapping[int, Setpoint] | None = None) -> Setpoint | None:
        self.t_s = round(self.t_s + DT_S, 9)
        sp = self.ap.update(self.t_s, self.state, leader_setpoints or {})
        self.log.append((self.t_s, sp, self.state))
        self.vehicle.step(sp, DT_S)
        return sp

    def run(
        self,
        duration_s: float,
        leaders: Callable[[float], Mapping[int, Setpoint]] | None = None,
        until: Callable[[Rig], bool] | None = None,
    ) -> None:
        end = self.t_s + duration_s
        while self.t_s < end - 1e-9:
            self.step(leaders(self.t_s + DT_S) if leaders else None)
            if until is not None and until(self):
                return

    def run_until_mode(self, mode: FlightMode, limit_s: float = 120.0) -> None:
        self.run(limit_s, until=lambda r: r.ap.mode is mode)
        assert self.ap.mode is mode, f"still in {self.ap.mode} after {limit_s} s"

    def airborne(self, start_mission: bool = False) -> None:
        assert self.ap.arm(self.t_s, self.state).accepted
        assert self.ap.takeoff(self.t_s, self.state, None).accepted
        self.run_until_mode(FlightMode.HOLD)
        if start_mission:
            assert self.ap.start_mission(self.t_s, self.state).accepted


def kinds(events: list[AutopilotEvent]) -> list[str]:
    return [e.kind for e in events]


# ----------------------------------------------------------------------------------------------
# Transition table


def _setup(name: str) -> Rig:
    rig = Rig(mission=leader_mission())
    if name == "standby_disarmed":
        pass
    elif name == "standby_armed":
        assert rig.ap.arm(rig.t_s, rig.state).accepted
    elif name == "takeoff":
        assert rig.ap.arm(rig.t_s, rig.state).accepted
        assert rig.ap.takeoff(rig.t_s, rig.state, None).accepted
        rig.run(4.0)  # mid-climb
        assert rig.ap.mode is FlightMode.TAKEOFF
        assert rig.state.position_enu_m[2] > 1.0
    elif name == "hold":
        rig.airborne()
    elif name == "mission":
        rig.airborne(start_mission=True)
        rig.run(2.0)
    elif name == "land":
        rig.airborne()
        assert rig.ap.land(rig.t_s, rig.state).accepted
        rig.run(2.0)
        assert rig.state.position_enu_m[2] > 1.0
    elif name == "failsafe":
        rig.airborne()
        rig.ap.gcs_heartbeat(rig.t_s)
        assert rig.ap.config.gcs_link_timeout_s is not None
        rig.run(rig.ap.config.gcs_link_timeout_s + 0.1)
        assert rig.ap.mode is FlightMode.FAILSAFE
    else:  # pragma: no cover
        raise AssertionError(name)
    rig.ap.drain_events()
    return rig


def _command(rig: Rig, name: str) -> CommandResult:
    ap, t, state = rig.ap, rig.t_s, rig.state
    if name == "arm":
        return ap.arm(t, state)
    if name == "disarm":
        return ap.disarm(t, state)
    if name == "disarm_force":
        return ap.disarm(t, state, force=True)
    if name == "takeoff":
        return ap.takeoff(t, state, None)
    if name == "start_mission":
        return ap.start_mission(t, state)
    if name == "hold":
        return ap.hold(t, state)
    if name == "land":
        return ap.land(t, state)
    if name == "set_mission":
        return ap.set_mission(leader_mission(), t)
    raise AssertionError(name)  # pragma: no cover


S, T, H, M, L, F = (
    FlightMode.STANDBY,
    FlightMode.TAKEOFF,
    FlightMode.HOLD,
    FlightMode.MISSION,
    FlightMode.LAND,
    FlightMode.FAILSAFE,
)
# (setup, command, accepted, mode after, armed after)
TRANSITIONS = [
    ("standby_disarmed", "arm", True, S, True),
    ("standby_disarmed", "disarm", True, S, False),
    ("standby_disarmed", "disarm_force", True, S, False),
    ("standby_disarmed", "takeoff", False, S, False),
    ("standby_disarmed", "start_mission", False, S, False),
    ("standby_disarmed", "hold", False, S, False),
    ("standby_disarmed", "land", True, S, False),
    ("standby_disarmed", "set_mission", True, S, False),
    ("standby_armed", "arm", True, S, True),
    ("standby_armed", "disarm", True, S, False),
    ("standby_armed", "disarm_force", True, S, False),
    ("standby_armed", "takeoff", True, T, True),
    ("standby_armed", "start_mission", False, S, True),
    ("standby_armed", "hold", False, S, True),
    ("standby_armed", "land", True, S, False),
    ("standby_armed", "set_mission", True, S, True),
    ("takeoff", "arm", False, T, True),
    ("takeoff", "disarm", False, T, True),
    ("takeoff", "disarm_force", True, S, False),
    ("takeoff", "takeoff", False, T, True),
    ("takeoff", "start_mission", False, T, True),
    ("takeoff", "hold", True, H, True),
    ("takeoff", "land", True, L, True),
    ("takeoff", "set_mission", True, T, True),
    ("hold", "arm", False, H, True),
    ("hold", "disarm", False, H, True),
    ("hold", "disarm_force", True, S, False),
    ("hold", "takeoff", False, H, True),
    ("hold", "start_mission", True, M, True),
    ("hold", "hold", True, H, True),
    ("hold", "land", True, L, True),
    ("hold", "set_mission", True, H, True),
    ("mission", "arm", False, M, True),
    ("mission", "disarm", False, M, True),
    ("mission", "disarm_force", True, S, False),
    ("mission", "takeoff", False, M, True),
    ("mission", "start_mission", False, M, True),
    ("mission", "hold", True, H, True),
    ("mission", "land", True, L, True),
    ("mission", "set_mission", False, M, True),
    ("land", "arm", False, L, True),
    ("land", "disarm", False, L, True),
    ("land", "disarm_force", True, S, False),
    ("land", "takeoff", False, L, True),
    ("land", "start_mission", False, L, True),
    ("land", "hold", True, H, True),
    ("land", "land", True, L, True),
    ("land", "set_mission", True, L, True),
    ("failsafe", "arm", False, F, True),
    ("failsafe", "disarm", False, F, True),
    ("failsafe", "disarm_force", True, S, False),
    ("failsafe", "takeoff", False, F, True),
    ("failsafe", "start_mission", False, F, True),
    ("failsafe", "hold", True, H, True),  # the operator takes over (issue 10, point 6)
    ("failsafe", "land", True, L, True),
    ("failsafe", "set_mission", False, F, True),
]


@pytest.mark.parametrize(("setup", "command", "accepted", "mode", "armed"), TRANSITIONS)
def test_transition_table(
    setup: str, command: str, accepted: bool, mode: FlightMode, armed: bool
) -> None:
    rig = _setup(setup)
    before = rig.ap.mode
    result = _command(rig, command)
    assert result.accepted is accepted, result.reason
    assert rig.ap.mode is mode
    assert rig.ap.armed is armed
    events = rig.ap.drain_events()
    if not accepted:
        # Every refusal is reported, with the same short sentence as the command result.
        assert result.reason
        assert [(e.kind, e.text) for e in events] == [("rejected", result.reason)]
    if mode is not before:
        assert "mode" in kinds(events)
        mode_event = next(e for e in events if e.kind == "mode")
        assert before.value in mode_event.text and mode.value in mode_event.text
    else:
        assert "mode" not in kinds(events)


def test_transition_table_covers_every_mode_and_command() -> None:
    setups = {row[0] for row in TRANSITIONS}
    commands = {row[1] for row in TRANSITIONS}
    assert len(TRANSITIONS) == len(setups) * len(commands)
    assert {row[3] for row in TRANSITIONS} == set(FlightMode)


# ----------------------------------------------------------------------------------------------
# Arming


def test_arming_refusals() -> None:
    rig = Rig()
    r = rig.ap.arm(0.0, rig.state)
    assert not r.accepted and "no mission" in r.reason
    rig.ap.set_mission(leader_mission(), 0.0)
    bad = KinematicState(0.0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = rig.ap.arm(0.0, bad)
    assert not r.accepted and "position" in r.reason
    high = KinematicState(0.0, (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), on_ground=False)
    r = rig.ap.arm(0.0, high)
    assert not r.accepted and "not on the ground" in r.reason
    # on_ground reported but well above the ground tolerance: not on the ground either.
    liar = KinematicState(0.0, (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), on_ground=True)
    assert not rig.ap.arm(0.0, liar).accepted
    far = KinematicState(0.0, (100.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = rig.ap.arm(0.0, far)
    assert not r.accepted and "first waypoint" in r.reason
    assert not rig.ap.armed
    assert kinds(rig.ap.drain_events()) == ["rejected", "info"] + ["rejected"] * 4
    assert rig.ap.arm(0.0, rig.state).accepted
    assert rig.ap.armed


def test_arming_without_mission_allowed_when_configured() -> None:
    rig = Rig(config=AutopilotConfig(require_mission_to_arm=False))
    assert rig.ap.arm(0.0, rig.state).accepted


def test_preflight_auto_disarm() -> None:
    rig = Rig(mission=leader_mission(), config=AutopilotConfig(preflight_disarm_timeout_s=3.0))
    assert rig.ap.arm(0.0, rig.state).accepted
    rig.run(2.9)
    assert rig.ap.armed
    rig.run(0.2)
    assert not rig.ap.armed
    assert "Disarmed" in rig.ap.drain_events()[-1].text


def test_bad_mission_refused() -> None:
    rig = Rig()
    low = LeaderMission((TimedWaypoint(0.0, (0.0, 0.0, 0.2)),))
    r = rig.ap.set_mission(low, 0.0)
    assert not r.accepted and "altitude" in r.reason
    own = FollowerMission((FOLLOWER_SYSID, 2, 3), ALPHAS)
    follower = Autopilot(FOLLOWER_SYSID, Z_HT_M)
    assert not follower.set_mission(own, 0.0).accepted
    assert follower.mission is None
    assert follower.set_mission(FOLLOWER_MISSION, 0.0).accepted
    assert follower.set_mission(None, 0.0).accepted
    assert follower.mission is None


# ----------------------------------------------------------------------------------------------
# Take-off and landing


def test_takeoff_profile_respects_climb_rate_then_holds_at_altitude() -> None:
    rig = Rig(mission=leader_mission())
    rig.ap.arm(0.0, rig.state)
    assert rig.ap.update(0.0, rig.state, {}) is None  # armed but idle on the ground
    assert rig.ap.takeoff(0.0, rig.state, None).accepted
    rig.run_until_mode(FlightMode.HOLD)
    sps = [sp for _, sp, _ in rig.log if sp is not None]
    climb = rig.ap.config.max_climb_mps
    assert max(sp.velocity_enu_m_s[2] for sp in sps) <= climb * (1 + 1e-9)
    assert max(sp.velocity_enu_m_s[2] for sp in sps) > 0.9 * climb
    assert rig.state.position_enu_m == pytest.approx((0.0, 0.0, Z_HT_M))
    hold = rig.ap.update(rig.t_s + DT_S, rig.state, {})
    assert hold is not None
    assert hold.position_enu_m == (0.0, 0.0, Z_HT_M)
    assert hold.velocity_enu_m_s == (0.0, 0.0, 0.0)
    assert rig.ap.current_setpoint == hold


def test_takeoff_waits_for_a_slow_vehicle_to_reach_altitude() -> None:
    rig = Rig(mission=leader_mission(), lag_s=2.0)
    rig.ap.arm(0.0, rig.state)
    rig.ap.takeoff(0.0, rig.state, 6.0)
    end_of_profile_s = 1.875 * 6.0 / rig.ap.config.max_climb_mps
    rig.run_until_mode(FlightMode.HOLD)
    assert rig.t_s > end_of_profile_s + 1.0
    assert abs(rig.state.position_enu_m[2] - 6.0) <= rig.ap.config.acceptance_radius_m


def test_takeoff_altitude_out_of_range_refused() -> None:
    rig = Rig(mission=leader_mission())
    rig.ap.arm(0.0, rig.state)
    for alt in (0.5, 500.0, math.nan):
        r = rig.ap.takeoff(0.0, rig.state, alt)
        assert not r.accepted and "altitude" in r.reason
    assert rig.ap.mode is FlightMode.STANDBY


def test_land_descends_within_climb_rate_touches_down_and_disarms() -> None:
    rig = Rig(mission=leader_mission())
    rig.airborne()
    rig.vehicle.position_enu_m = (1.0, 2.0, Z_HT_M)  # drifted: lands where it is
    rig.ap.drain_events()
    start = len(rig.log)
    assert rig.ap.land(rig.t_s, rig.state).accepted
    rig.run_until_mode(FlightMode.STANDBY, limit_s=60.0)
    assert not rig.ap.armed
    sps = [sp for _, sp, _ in rig.log[start:] if sp is not None]
    assert min(sp.velocity_enu_m_s[2] for sp in sps) >= -rig.ap.config.max_climb_mps * (1 + 1e-9)
    assert all(sp.position_enu_m[:2] == (1.0, 2.0) for sp in sps)
    assert rig.state.position_enu_m == (1.0, 2.0, 0.0)
    assert rig.log[-1][1] is None
    assert rig.ap.current_setpoint is None
    events = rig.ap.drain_events()
    assert kinds(events) == ["mode", "mode", "info"]
    assert "landed" in events[1].text


# ----------------------------------------------------------------------------------------------
# Leader missions


def _speed(v: Vec3) -> float:
    return math.sqrt(sum(x * x for x in v))


def test_leader_mission_timeline() -> None:
    rig = Rig(mission=leader_mission())
    rig.airborne()
    rig.ap.drain_events()
    t_start = rig.t_s
    assert rig.ap.start_mission(t_start, rig.state).accepted
    assert rig.ap.mission_start_s == t_start  # already at the first waypoint: starts now
    start = len(rig.log)
    currents: list[int] = []

    def record(r: Rig) -> bool:
        currents.append(r.ap.mission_current)
        return False

    rig.run(16.0, until=record)
    events = rig.ap.drain_events()
    reached = [e for e in events if e.kind == "item_reached"]
    assert [e.item for e in reached] == [0, 1, 2, 3]
    times = [w.t_s for w in leader_mission().waypoints]
    for e, t_wp in zip(reached, times, strict=True):
        assert t_start + t_wp <= e.t_s < t_start + t_wp + DT_S + 1e-9
    assert kinds(events) == ["mode"] + ["item_reached"] * 4 + ["mission_complete", "mode"]
    assert events[-2].item == 3
    assert rig.ap.mode is FlightMode.HOLD
    last = leader_mission().waypoints[-1].position_enu_m
    assert rig.ap.current_setpoint is not None
    assert rig.ap.current_setpoint.position_enu_m == last
    assert currents == sorted(currents) and currents[0] == 1 and currents[-1] == 3
    # Continuity: position steps bounded by the speed, velocity steps by the acceleration.
    sps = [sp for _, sp, _ in rig.log[start - 1 :] if sp is not None]
    vmax = max(_speed(sp.velocity_enu_m_s) for sp in sps)
    amax = max(_speed(sp.accel_enu_m_s2) for sp in sps)
    assert 0.5 < vmax < 5.0
    for a, b in itertools.pairwise(sps):
        dp = _speed(_sub(b.position_enu_m, a.position_enu_m))
        dv = _speed(_sub(b.velocity_enu_m_s, a.velocity_enu_m_s))
        assert dp <= vmax * DT_S * 1.01 + 1e-12
        assert dv <= amax * DT_S * 1.01 + 1e-12
    # Zero velocity at every interior waypoint.
    for t_wp in times:
        sp = next(sp for t, sp, _ in rig.log[start:] if t >= t_start + t_wp - 1e-9)
        assert sp is not None and _speed(sp.velocity_enu_m_s) < 0.01


def test_leader_common_start_time_holds_until_start() -> None:
    rig = Rig(mission=leader_mission())
    rig.airborne()
    t_cmd = rig.t_s
    start_at = t_cmd + 3.0
    assert rig.ap.start_mission(t_cmd, rig.state, start_at).accepted
    rig.ap.drain_events()
    first = leader_mission().waypoints[0].position_enu_m
    rig.run(3.0 - 1.5 * DT_S)
    assert rig.t_s < start_at
    for _, sp, _ in rig.log[-100:]:
        assert sp is not None and sp.position_enu_m == first
        assert sp.velocity_enu_m_s == (0.0, 0.0, 0.0)
    assert rig.ap.drain_events() == []
    assert rig.ap.mode is FlightMode.MISSION
    rig.run(0.5)
    events = rig.ap.drain_events()
    assert events[0].kind == "item_reached" and events[0].item == 0
    assert events[0].t_s >= start_at
    sp = rig.log[-1][1]
    assert sp is not None and sp.position_enu_m != first


def test_leader_transfers_to_a_distant_first_waypoint_before_the_start() -> None:
    # Take off 4 m beside the first waypoint: the mission clock starts once it is reached.
    rig = Rig(mission=leader_mission(), position_enu_m=(-4.0, 0.0, 0.0))
    rig.airborne()
    t_cmd = rig.t_s
    assert rig.ap.start_mission(t_cmd, rig.state).accepted
    start_s = rig.ap.mission_start_s
    assert start_s is not None and start_s > t_cmd + 1.0
    rig.run(start_s - t_cmd)
    assert rig.state.position_enu_m == pytest.approx((0.0, 0.0, Z_HT_M), abs=1e-6)
    sps = [sp for _, sp, _ in rig.log if sp is not None]
    assert max(_speed(sp.velocity_enu_m_s) for sp in sps) <= rig.ap.config.max_speed_mps


def test_start_mission_refusals() -> None:
    rig = Rig(mission=leader_mission())
    rig.ap.arm(0.0, rig.state)
    r = rig.ap.start_mission(0.0, rig.state)
    assert not r.accepted and "take off first" in r.reason
    rig2 = Rig(mission=leader_mission(), position_enu_m=(-19.0, 0.0, 0.0))
    rig2.airborne()
    rig2.ap.set_mission(
        LeaderMission((TimedWaypoint(0.0, (0.0, 0.0, 40.0)), TimedWaypoint(5.0, (1.0, 0.0, 40.0)))),
        rig2.t_s,
    )
    r = rig2.ap.start_mission(rig2.t_s, rig2.state)
    assert not r.accepted and "first waypoint" in r.reason
    r = rig2.ap.start_mission(rig2.t_s, rig2.state, rig2.t_s - 2.0)
    assert not r.accepted and "in the past" in r.reason
    r = rig2.ap.start_mission(rig2.t_s, rig2.state, math.inf)
    assert not r.accepted and "not finite" in r.reason
    assert rig2.ap.mission_start_s is None
    rig3 = Rig(config=AutopilotConfig(require_mission_to_arm=False))
    rig3.airborne()
    r = rig3.ap.start_mission(rig3.t_s, rig3.state)
    assert not r.accepted and "no mission" in r.reason


def test_hold_during_mission_brakes_on_the_trajectory_then_holds() -> None:
    # (tests/unit/test_autopilot_hold.py: the properties, and a formation held together)
    rig = Rig(mission=leader_mission())
    rig.airborne(start_mission=True)
    rig.run(2.0)
    desired = rig.ap.current_setpoint
    assert desired is not None and _speed(desired.velocity_enu_m_s) > 1.0
    assert rig.ap.hold(rig.t_s, rig.state).accepted
    assert rig.ap.mode is FlightMode.HOLD
    sp = rig.step()  # no step: the mission's state carried on, slowing down
    assert sp is not None
    assert math.dist(sp.velocity_enu_m_s, desired.velocity_enu_m_s) < 0.1
    brake_s = rig.ap.config.failsafe_brake_s
    rig.run(brake_s)
    held = rig.ap.current_setpoint
    assert held is not None and held.velocity_enu_m_s == (0.0, 0.0, 0.0)
    rig.run(1.0)
    sp = rig.ap.current_setpoint
    assert sp is not None and sp.position_enu_m == held.position_enu_m
    assert rig.ap.mode is FlightMode.HOLD


# ----------------------------------------------------------------------------------------------
# Followers


class Fleet:
    """Three leader rigs and one follower rig, stepped together; the follower hears the
    leaders' current setpoints (optionally delayed or muted)."""

    def __init__(self, config: AutopilotConfig | None = None) -> None:
        self.leaders = {
            sysid: Rig(sysid, leader_mission(l), position_enu_m=(*START_XY[l], 0.0))
            for l, sysid in enumerate(LEADER_SYSIDS)
        }
        pos = tuple(sum(a * START_XY[l][i] for l, a in enumerate(ALPHAS)) for i in range(2))
        self.follower = Rig(
            FOLLOWER_SYSID, FOLLOWER_MISSION, config, position_enu_m=(pos[0], pos[1], 0.0)
        )
        self.heard: dict[int, Setpoint] = {}
        self.muted: set[int] = set()

    def rigs(self) -> list[Rig]:
        return [*self.leaders.values(), self.follower]

    def airborne(self, start_at_s: float | None) -> None:
        for rig in self.rigs():
            rig.airborne()
        t = max(rig.t_s for rig in self.rigs())
        for rig in self.rigs():
            rig.run(t - rig.t_s)
            assert rig.ap.start_mission(rig.t_s, rig.state, start_at_s).accepted

    def step(self) -> Setpoint | None:
        for sysid, rig in self.leaders.items():
            rig.step()
            sp = rig.ap.current_setpoint
            if sp is not None and sysid not in self.muted:
                self.heard[sysid] = sp
        return self.follower.step(self.heard)

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s / DT_S)):
            self.step()


def test_follower_combination_equals_alpha_weighted_leader_setpoints() -> None:
    fleet = Fleet()
    fleet.airborne(start_at_s=25.0)
    for rig in fleet.rigs():  # alone until just before the start (the follower holds)
        rig.run(25.0 - rig.t_s - 1.5 * DT_S)
    assert fleet.follower.ap.mode is FlightMode.MISSION
    fleet.follower.ap.drain_events()
    checked = 0
    while fleet.follower.t_s < 25.0 + 14.0:
        sp = fleet.step()
        assert sp is not None
        leaders = [fleet.heard[s] for s in LEADER_SYSIDS]
        assert all(lsp.t_s == sp.t_s for lsp in leaders)
        for i in range(3):
            want_p = sum(a * lsp.position_enu_m[i] for a, lsp in zip(ALPHAS, leaders, strict=True))
            want_v = sum(
                a * lsp.velocity_enu_m_s[i] for a, lsp in zip(ALPHAS, leaders, strict=True)
            )
            want_a = sum(a * lsp.accel_enu_m_s2[i] for a, lsp in zip(ALPHAS, leaders, strict=True))
            assert sp.position_enu_m[i] == pytest.approx(want_p, abs=1e-12)
            assert sp.velocity_enu_m_s[i] == pytest.approx(want_v, abs=1e-12)
            assert sp.accel_enu_m_s2[i] == pytest.approx(want_a, abs=1e-12)
        assert sp.yaw_rad == 0.0
        checked += 1
    assert checked > 600
    assert fleet.follower.ap.mode is FlightMode.MISSION
    assert fleet.follower.ap.mission_current == 0
    # Completes once all three leaders are reported complete, then holds where it is.
    for sysid in LEADER_SYSIDS:
        assert all(e.kind != "mission_complete" for e in fleet.follower.ap.drain_events()), (
            "completed too early"
        )
        fleet.follower.ap.leader_mission_complete(fleet.follower.t_s, sysid)
    fleet.follower.ap.leader_mission_complete(fleet.follower.t_s, 99)  # not a leader: ignored
    desired = fleet.follower.ap.current_setpoint
    assert desired is not None
    sp = fleet.step()
    assert mode_of(fleet.follower.ap) is FlightMode.HOLD
    assert sp is not None and sp.position_enu_m == desired.position_enu_m
    assert kinds(fleet.follower.ap.drain_events()) == ["mission_complete", "mode"]


def test_follower_holds_until_common_start_and_extrapolates_delayed_setpoints() -> None:
    fleet = Fleet()
    fleet.airborne(start_at_s=30.0)
    hold_xyz = fleet.follower.state.position_enu_m
    # Before the start: holds its own position whatever the leaders do.
    fleet.run(30.0 - fleet.follower.t_s - 1.5 * DT_S)
    assert fleet.follower.ap.mode is FlightMode.MISSION
    assert fleet.follower.log[-1][1] is not None
    assert fleet.follower.log[-1][1].position_enu_m == hold_xyz
    fleet.run(5.0)
    # Setpoints 0.3 s old are extrapolated to now with their velocity and acceleration.
    t = fleet.follower.t_s + DT_S
    stale: dict[int, Setpoint] = {}
    fresh: list[Setpoint] = []
    for s in LEADER_SYSIDS:
        leader = fleet.leaders[s].ap
        old_sp = leader.update(t - 0.3, fleet.leaders[s].state, {})  # the leaders are pure
        new_sp = leader.update(t, fleet.leaders[s].state, {})
        assert old_sp is not None and new_sp is not None
        stale[s] = old_sp
        fresh.append(new_sp)
    sp = fleet.follower.ap.update(t, fleet.follower.state, stale)
    assert sp is not None
    want = [
        sum(a * f.position_enu_m[i] for a, f in zip(ALPHAS, fresh, strict=True)) for i in range(3)
    ]
    naive = [
        sum(a * stale[s].position_enu_m[i] for a, s in zip(ALPHAS, LEADER_SYSIDS, strict=True))
        for i in range(3)
    ]
    # Second-order extrapolation over 0.3 s: error of order jerk * dt^3 / 6, far below the
    # 0.3 s of travel that using the stale positions as they are would cost.
    assert math.dist(sp.position_enu_m, want) < 0.02
    assert math.dist(naive, want) > 0.2


def test_follower_leader_timeout_holds_then_lands_after_the_failsafe_timeout() -> None:
    config = AutopilotConfig(failsafe_land_timeout_s=10.0, failsafe_brake_s=2.0)
    fleet = Fleet(config)
    fleet.airborne(start_at_s=None)
    fleet.run(3.0)
    fleet.follower.ap.drain_events()
    fleet.muted.add(2)
    fleet.run(0.98)
    assert fleet.follower.ap.mode is FlightMode.MISSION
    last = fleet.follower.ap.current_setpoint
    fleet.run(0.1)
    assert mode_of(fleet.follower.ap) is FlightMode.FAILSAFE
    events = fleet.follower.ap.drain_events()
    assert kinds(events) == ["failsafe", "mode"]
    t_failsafe = events[0].t_s
    assert "leader 2" in events[0].text and "landing at" in events[0].text
    # It brakes smoothly from its last desired state (no step), then holds; no landing yet.
    assert last is not None
    steps = [sp for _, sp, _ in fleet.follower.log[-10:] if sp is not None]
    for a, b in itertools.pairwise(steps):
        dv = math.dist(a.velocity_enu_m_s, b.velocity_enu_m_s)
        assert dv < 0.1, f"setpoint velocity step {dv:.3f} m/s"
    fleet.run(5.0)
    held = fleet.follower.ap.current_setpoint
    assert held is not None and held.velocity_enu_m_s == (0.0, 0.0, 0.0)
    assert mode_of(fleet.follower.ap) is FlightMode.FAILSAFE
    assert fleet.follower.state.position_enu_m[2] == pytest.approx(Z_HT_M)
    xy = fleet.follower.state.position_enu_m[:2]
    fleet.run(10.0 - 5.0 - 0.1)
    assert fleet.follower.state.position_enu_m[:2] == pytest.approx(xy, abs=1e-9)
    fleet.follower.run_until_mode(FlightMode.STANDBY, limit_s=60.0)
    landing = [e for e in fleet.follower.ap.drain_events() if e.kind == "failsafe"]
    assert landing and landing[0].t_s == pytest.approx(t_failsafe + 10.0, abs=DT_S)
    assert not fleet.follower.ap.armed
    assert fleet.follower.state.position_enu_m[:2] == pytest.approx(xy, abs=0.1)
    assert fleet.follower.state.position_enu_m[2] == 0.0


def test_follower_missing_leader_fails_safe() -> None:
    rig = Rig(FOLLOWER_SYSID, FOLLOWER_MISSION, position_enu_m=(5.0, 3.0, 0.0))
    rig.airborne(start_mission=True)
    sps = {1: Setpoint(rig.t_s, (0.0, 0.0, Z_HT_M)), 3: Setpoint(rig.t_s, (9.0, 0.0, Z_HT_M))}
    rig.ap.drain_events()
    rig.step(sps)
    assert rig.ap.mode is FlightMode.FAILSAFE
    assert "no setpoint from leader 2" in rig.ap.drain_events()[0].text


# ----------------------------------------------------------------------------------------------
# Ground-station link


def test_link_loss_fails_safe_only_after_a_first_heartbeat() -> None:
    rig = Rig(mission=leader_mission(), config=AutopilotConfig(gcs_link_timeout_s=2.0))
    rig.airborne()  # no heartbeat ever: no link-loss failsafe
    rig.run(10.0)
    assert rig.ap.mode is FlightMode.HOLD
    rig.ap.gcs_heartbeat(rig.t_s)
    rig.ap.start_mission(rig.t_s, rig.state)
    for _ in range(3):  # heartbeats keep the link up
        rig.run(1.5)
        rig.ap.gcs_heartbeat(rig.t_s)
    assert mode_of(rig.ap) is FlightMode.MISSION
    rig.ap.drain_events()
    rig.run(2.1)
    assert mode_of(rig.ap) is FlightMode.FAILSAFE
    assert "link lost" in rig.ap.drain_events()[0].text
    rig.run(5.0)
    rig.ap.gcs_heartbeat(rig.t_s)  # the link returns: reported, still failsafe (holding)
    events = rig.ap.drain_events()
    assert kinds(events) == ["warning"] and "regained" in events[0].text
    rig.run(5.0)
    assert mode_of(rig.ap) is FlightMode.FAILSAFE  # no resumption without a command
    assert rig.ap.land(rig.t_s, rig.state).accepted
    rig.run_until_mode(FlightMode.STANDBY)
    assert not rig.ap.armed


def test_link_loss_does_not_interrupt_a_landing_and_can_be_disabled() -> None:
    rig = Rig(mission=leader_mission(), config=AutopilotConfig(gcs_link_timeout_s=1.0))
    rig.airborne()
    rig.ap.gcs_heartbeat(rig.t_s)
    rig.ap.land(rig.t_s, rig.state)
    rig.run(3.0)
    assert rig.ap.mode is FlightMode.LAND
    rig = Rig(mission=leader_mission(), config=AutopilotConfig(gcs_link_timeout_s=None))
    rig.ap.gcs_heartbeat(0.0)
    rig.airborne()
    rig.run(30.0)
    assert rig.ap.mode is FlightMode.HOLD


# ----------------------------------------------------------------------------------------------
# Configuration


def test_config_validation() -> None:
    with pytest.raises(VehicleConfigError, match="max_climb_mps"):
        AutopilotConfig(max_climb_mps=-1.0)
    with pytest.raises(VehicleConfigError, match="touchdown_speed_mps"):
        AutopilotConfig(touchdown_speed_mps=3.0, max_climb_mps=2.0)
    with pytest.raises(VehicleConfigError, match="gcs_link_timeout_s"):
        AutopilotConfig(gcs_link_timeout_s=0.0)
    with pytest.raises(VehicleConfigError, match="takeoff_altitude_m"):
        Autopilot(1, 0.1)
    with pytest.raises(VehicleConfigError, match="sysid"):
        Autopilot(0, 10.0)
    ap = Autopilot(5, 12.0, AutopilotConfig(takeoff_altitude_m=3.0))
    assert ap.config.takeoff_altitude_m == 12.0
    assert ap.sysid == 5


def test_event_queue_is_bounded() -> None:
    ap = Autopilot(1, 10.0, AutopilotConfig(event_queue_length=4))
    state = KinematicState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for k in range(10):
        ap.hold(float(k), state)
    events = ap.drain_events()
    assert [e.t_s for e in events] == [6.0, 7.0, 8.0, 9.0]
    assert ap.drain_events() == []
