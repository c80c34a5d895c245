"""The plan -> per-vehicle mission items, MAVSDK item conversion, and comparison (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet_wire.mavlink import f32, mav
from fleet_wire.mission_items import (
    FORMATION_COMMAND,
    LEADER_WAYPOINT_COMMAND,
    FormationSpec,
    MissionItemInt,
    decode_mission,
)
from ground_station.fleet.missions import (
    LEADER_SYSIDS,
    fleet_missions,
    flight_plan,
    from_mavsdk_items,
    mission_differences,
    to_mavsdk_items,
)
from ground_station.plan_io import plan_alphas
from ground_station.trajectory import LeaderTrajectory
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.unit


def _trajectory(t0: float = 5.0) -> LeaderTrajectory:
    sc = small_scenario()
    start = sc.leaders_initial
    target = sc.leaders_target
    mid = 0.5 * (start + target)
    return LeaderTrajectory(
        waypoints_xy_m=np.stack([start, mid, target]),
        times_s=np.array([t0, t0 + 4.0, t0 + 10.0]),
        merged=True,
    )


def test_leaders_fly_timed_waypoints_relative_to_the_first() -> None:
    sc = small_scenario()
    traj = _trajectory(t0=5.0)
    missions = fleet_missions(traj, plan_alphas(sc), sc.z_m)
    assert sorted(missions) == list(range(1, sc.n_uavs + 1))
    for k, sysid in enumerate(LEADER_SYSIDS):
        items = missions[sysid]
        assert [it.command for it in items] == [LEADER_WAYPOINT_COMMAND] * 3
        spec = decode_mission(items)
        assert isinstance(spec, tuple)
        assert [wp.t_s for wp in spec] == [0.0, 4.0, 10.0]
        for wp, tri in zip(spec, traj.waypoints_xy_m, strict=True):
            x, y, z = wp.position_enu_m
            assert x == pytest.approx(tri[k, 0], abs=1e-4)
            assert y == pytest.approx(tri[k, 1], abs=1e-4)
            assert z == pytest.approx(sc.z_m, abs=1e-5)


def test_followers_get_their_alpha_row_and_leaders_1_2_3() -> None:
    sc = small_scenario()
    alphas = plan_alphas(sc)
    missions = fleet_missions(_trajectory(), alphas, sc.z_m)
    for i in range(3, sc.n_uavs):
        items = missions[i + 1]
        assert len(items) == 1 and items[0].command == FORMATION_COMMAND
        spec = decode_mission(items)
        assert isinstance(spec, FormationSpec)
        assert spec.leader_sysids == (1, 2, 3)
        assert spec.alphas == pytest.approx(tuple(alphas[i]), abs=1e-6)


def test_flight_plan_collects_ids_duration_and_targets() -> None:
    sc = small_scenario()
    plan = flight_plan(sc, _trajectory(), plan_alphas(sc))
    assert plan.sysids == tuple(range(1, sc.n_uavs + 1))
    assert plan.leader_sysids == (1, 2, 3)
    assert plan.duration_s == pytest.approx(10.0)
    assert plan.z_m == sc.z_m
    for k in range(3):
        tx, ty, tz = plan.targets_enu_m[k + 1]
        assert (tx, ty) == pytest.approx(tuple(sc.leaders_target[k]))
        assert tz == sc.z_m
    assert 0.0 < plan.monitor.lambda_min < 1.0


def test_flight_plan_rejects_alphas_of_the_wrong_shape() -> None:
    from ground_station.errors import PlanFileError

    sc = small_scenario()
    with pytest.raises(PlanFileError, match="alphas"):
        flight_plan(sc, _trajectory(), plan_alphas(sc)[:4])


def test_mavsdk_items_round_trip_field_by_field() -> None:
    from mavsdk.plugins.mission_raw import MissionItem

    sc = small_scenario()
    missions = fleet_missions(_trajectory(), plan_alphas(sc), sc.z_m)
    for items in missions.values():
        converted = to_mavsdk_items(items)
        assert all(isinstance(m, MissionItem) for m in converted)
        assert converted[0].command == items[0].command
        assert converted[0].mission_type == mav.MAV_MISSION_TYPE_MISSION
        back = from_mavsdk_items(converted)
        assert back == list(items)
        assert mission_differences(list(items), back) == []


def test_comparison_treats_nan_as_equal_and_names_differences() -> None:
    item = MissionItemInt(0, 1, 16, 1, 1, 0.0, 0.0, 0.0, math.nan, 10, 20, f32(-10.0))
    same = MissionItemInt(0, 1, 16, 1, 1, 0.0, 0.0, 0.0, math.nan, 10, 20, f32(-10.0))
    assert mission_differences([item], [same]) == []
    moved = MissionItemInt(0, 1, 16, 1, 1, 0.0, 0.0, 0.0, math.nan, 11, 20, f32(-10.0))
    assert mission_differences([item], [moved]) == ["item 0 x 10 != 11"]
    assert mission_differences([item, item], [item]) == ["1 items downloaded, 2 uploaded"]
