"""A vehicle refuses timed waypoints its airframe cannot fly (issue 10: "a vehicle accepts a
waypoint 214 km away to be reached in 8 s").

The vehicle flies each leader segment with the minimum-jerk law (`vehicle.guidance`), whose
peaks are 1.875 L_xy / T (horizontal speed), 1.875 |L_z| / T (vertical speed) and
5.7735 L / T^2 (acceleration); `vehicle.mission_protocol.check_waypoint_motion` holds them to
the airframe's limits, and the mission upload answers a refusal with MAV_MISSION_INVALID_PARAM1
(the arrival time is too early) or the position field's result, and a STATUSTEXT naming the
item. The paper's case plans still upload.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fleet_wire.mission_items import (
    R_ACCEPTED,
    R_INVALID_PARAM1,
    R_INVALID_PARAM5_X,
    R_INVALID_PARAM6_Y,
    R_INVALID_PARAM7,
    FormationSpec,
    MissionItemError,
    TimedWaypointSpec,
    encode_follower_mission,
    encode_leader_mission,
)
from ground_station.deformation import alpha_weights
from ground_station.fleet.missions import fleet_missions
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import load_scenario
from ground_station.trajectory import build_leader_trajectory
from tests.contract.test_vehicle_robustness import Gcs
from vehicle.airframe import AirframeParams
from vehicle.guidance import (
    MIN_JERK_PEAK_ACCEL,
    MIN_JERK_PEAK_SPEED,
    MotionLimits,
    min_jerk_peaks,
)
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.mission_protocol import (
    MISSION_LIMIT_TOLERANCE,
    check_waypoint_motion,
    mission_from_items,
)

pytestmark = pytest.mark.unit

SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"
LIMITS = MotionLimits.from_airframe(AirframeParams())  # 5 m/s, 2 m/s climb, 3 m/s^2
Z_M = 10.0


def waypoints(*points: tuple[float, float, float, float]) -> list[TimedWaypointSpec]:
    """(t_s, east_m, north_m, up_m) tuples as timed waypoints."""
    return [TimedWaypointSpec(t, (x, y, z)) for t, x, y, z in points]


def refusal(wps: list[TimedWaypointSpec], limits: MotionLimits = LIMITS) -> MissionItemError:
    with pytest.raises(MissionItemError) as info:
        mission_from_items(encode_leader_mission(wps), 1, None, limits)
    return info.value


def test_min_jerk_peaks_are_those_of_the_quintic() -> None:
    speed, climb, accel = min_jerk_peaks((0.0, 0.0, 0.0), (3.0, 4.0, 12.0), 2.0)
    assert speed == pytest.approx(MIN_JERK_PEAK_SPEED * 5.0 / 2.0)
    assert climb == pytest.approx(MIN_JERK_PEAK_SPEED * 12.0 / 2.0)
    assert accel == pytest.approx(MIN_JERK_PEAK_ACCEL * 13.0 / 4.0)
    assert min_jerk_peaks((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), 0.0) == (0.0, 0.0, 0.0)
    assert min_jerk_peaks((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0) == (math.inf,) * 3


def test_the_issue_waypoint_214_km_away_in_8_s_is_refused() -> None:
    error = refusal(waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 0.0, 99_000.0, Z_M)))
    assert error.result == R_INVALID_PARAM1
    assert error.seq == 1
    assert "horizontal speed" in error.reason and "5 m/s" in error.reason
    # 214 km (the int32 limit of MISSION_ITEM_INT x) is also beyond any motion space
    error = refusal(waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 0.0, 214_000.0, Z_M)))
    assert error.result == R_INVALID_PARAM5_X
    assert error.seq == 1


def _duration_at_limit_s(length_m: float, limit: float, kind: str) -> float:
    if kind == "accel":
        return math.sqrt(MIN_JERK_PEAK_ACCEL * length_m / limit)
    return MIN_JERK_PEAK_SPEED * length_m / limit


@pytest.mark.parametrize(
    ("kind", "delta_m", "limit", "what"),
    [
        ("speed", (40.0, 30.0, 0.0), LIMITS.max_speed_mps, "horizontal speed"),
        ("climb", (0.0, 0.0, 30.0), LIMITS.max_climb_mps, "vertical speed"),
        ("accel", (3.0, 4.0, 0.0), LIMITS.max_accel_mps2, "acceleration"),
    ],
)
def test_each_limit_is_held_to_the_tolerance(
    kind: str, delta_m: tuple[float, float, float], limit: float, what: str
) -> None:
    dx, dy, dz = delta_m
    length_m = math.hypot(dx, dy) if kind == "speed" else math.sqrt(dx * dx + dy * dy + dz * dz)
    if kind == "climb":
        length_m = abs(dz)
    t_s = _duration_at_limit_s(length_m, limit, kind)
    start = (0.0, 5.0, 5.0, Z_M)
    at_limit = waypoints(start, (t_s, 5.0 + dx, 5.0 + dy, Z_M + dz))
    check_waypoint_motion(at_limit, LIMITS)  # exactly at the limit: accepted
    mission_from_items(encode_leader_mission(at_limit), 1, None, LIMITS)  # after float32
    # 1 % too fast: refused (the tolerance is 0.1 %, float32 and 0.1 mm rounding only)
    assert MISSION_LIMIT_TOLERANCE < 0.01
    too_fast = 1.0 / (1.01 if kind != "accel" else math.sqrt(1.01))
    error = refusal(
        waypoints(start, (t_s, 5.0, 5.0, Z_M), (2 * t_s, 5.0, 5.0, Z_M))
        + waypoints((2 * t_s + t_s * too_fast, 5.0 + dx, 5.0 + dy, Z_M + dz))
    )
    assert error.result == R_INVALID_PARAM1
    assert error.seq == 3
    assert what in error.reason
    assert "from waypoint 2" in error.reason


@pytest.mark.parametrize(
    ("position", "result"),
    [
        ((0.0, 1.5e5, Z_M), R_INVALID_PARAM5_X),  # north
        ((-1.5e5, 0.0, Z_M), R_INVALID_PARAM6_Y),  # east
        ((0.0, 0.0, 2e5), R_INVALID_PARAM7),  # up
    ],
)
def test_positions_beyond_the_plausible_space_are_refused(
    position: tuple[float, float, float], result: int
) -> None:
    error = refusal(
        waypoints((0.0, 0.0, 0.0, Z_M), (1e6, *position)),
        MotionLimits(1e9, 1e9, 1e9),  # only the distance from home can fail here
    )
    assert error.result == result
    assert error.seq == 1
    assert "from home" in error.reason


def test_limits_do_not_apply_to_formation_items() -> None:
    items = encode_follower_mission(FormationSpec((1, 2, 3), (0.5, 0.25, 0.25)))
    mission_from_items(items, 4, frozenset({1, 2, 3}), MotionLimits(1e-3, 1e-3, 1e-3))


def test_the_upload_answers_with_the_result_and_a_statustext_naming_the_item() -> None:
    host = VehicleHost([VehicleConfig(1)])
    gcs = Gcs(host)
    good = waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 6.0, 0.0, Z_M), (14.0, 6.0, 4.0, Z_M))
    assert gcs.upload(1, encode_leader_mission(good)) == (R_ACCEPTED, [])
    accepted = host.endpoint(1).mission_items
    fast = waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 6.0, 0.0, Z_M), (9.0, 60.0, 0.0, Z_M))
    result, texts = gcs.upload(1, encode_leader_mission(fast))
    assert result == R_INVALID_PARAM1
    assert len(texts) >= 1
    text = "".join(texts)
    assert "Mission rejected: item 2:" in text
    assert host.endpoint(1).mission_items == accepted  # the previous mission is kept
    assert host.rejected_inputs["mission_rejected"] == 1


def test_a_host_checks_against_its_own_airframe() -> None:
    slow = AirframeParams(max_speed_mps=1.0)
    host = VehicleHost([VehicleConfig(1)], airframe=slow)
    gcs = Gcs(host)
    wps = waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 6.0, 0.0, Z_M))  # 1.4 m/s peak
    assert gcs.upload(1, encode_leader_mission(wps))[0] == R_INVALID_PARAM1
    assert gcs.upload(1, encode_leader_mission(wps))[0] == R_INVALID_PARAM1
    fast_enough = VehicleHost([VehicleConfig(1)])
    assert Gcs(fast_enough).upload(1, encode_leader_mission(wps))[0] == R_ACCEPTED


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_the_case_plans_still_upload_to_every_vehicle(case: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{case}.toml")
    trajectory = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    alphas = alpha_weights(scenario.leaders_initial, scenario.everyone_initial)
    missions = fleet_missions(trajectory, alphas, scenario.z_m)
    af = scenario.airframe
    airframe = AirframeParams(
        mass_kg=af.mass_kg,
        max_thrust_n=af.max_thrust_n,
        max_tilt_rad=af.max_tilt_rad,
        max_speed_mps=af.max_speed_mps,
        max_accel_mps2=af.max_accel_mps2,
        max_climb_mps=af.max_climb_mps,
    )
    leaders = frozenset({1, 2, 3})
    host = VehicleHost(
        [VehicleConfig(s, leader_sysids=leaders) for s in sorted(missions)], airframe=airframe
    )
    gcs = Gcs(host)
    for sysid, items in missions.items():
        assert gcs.upload(sysid, list(items)) == (R_ACCEPTED, []), sysid
