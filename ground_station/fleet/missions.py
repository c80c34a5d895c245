"""From a plan to what each vehicle is sent: mission items, MAVSDK items, comparison (pure).

Vehicle i of the plan (0-based, leaders first) is MAVLink system i + 1 (`fleet_wire.ids`).
A leader's mission is its timed waypoints: one MISSION_ITEM_INT per waypoint of the plan's
`leader_waypoints`, at the formation altitude z, with the arrival times taken relative to the
first waypoint (item 0 is the initial position, at t = 0). A follower's mission is the one
formation item carrying its alpha row and the leaders' system ids 1, 2, 3. The field mapping
is `fleet_wire.mission_items` (table in fleet_wire/README.md).

Mission frame (`MissionFrame`, `--mission-frame` of `fly` and `sim run`): by default
("global") a leader's waypoints go as MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lat/lon deg * 1e7 and
the altitude above home, converted exactly from the paper frame with the scenario's home (the
home every vehicle is given, `sim.run.files.fleet_config`). PX4 flies only global-frame
missions, and every GCS map and log tool (QGroundControl, MAVProxy `wp list`) shows them where
they are; a local mission shows as degrees near (0, 0). The cost is MAVLink's 1e-7 deg
resolution: a step is 1.11 cm north and 0.83 cm east at 42 deg N, so a waypoint moves by at
most 5.6 mm north and 4.1 mm east (`global_rounding_bound_m`), against the local frame's
0.05 mm, far below the formation's tracking error and the planner's epsilon margins. "local"
(MAV_FRAME_LOCAL_NED, metres * 1e4) keeps the plan bit-exact. The follower items
(MAV_FRAME_MISSION) and the fence (LOCAL_NED: its vertices are the planner's exact bounds)
are the same in both.

MAVSDK's `mission_raw.MissionItem` has the same thirteen fields as `MissionItemInt`; the
conversions below copy them field by field. A downloaded mission equals the uploaded one when
every field is equal, NaN params counting as equal (`MissionItemInt.__eq__`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from fleet_wire.ids import network_indices, vehicle_address
from fleet_wire.mavlink import GeodeticHome
from fleet_wire.mission_items import (
    FencePolygon,
    FenceSpec,
    FormationSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_fence,
    encode_follower_mission,
    encode_leader_mission,
)
from ground_station.errors import PlanFileError
from ground_station.monitor import MonitorConfig, targets_enu_m
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

LEADER_SYSIDS: tuple[int, int, int] = (1, 2, 3)
"""System ids of the three leaders (vehicles 0, 1, 2 of every plan)."""

MissionFrame = Literal["global", "local"]
"""The frame of the leaders' waypoints: GLOBAL_RELATIVE_ALT_INT or LOCAL_NED (module doc)."""
MISSION_FRAMES: tuple[MissionFrame, ...] = get_args(MissionFrame)
DEFAULT_MISSION_FRAME: MissionFrame = "global"


def scenario_home(scenario: Scenario) -> GeodeticHome:
    """The scenario's home as the vehicles get it (`sim.run.files.fleet_config`)."""
    h = scenario.home
    return GeodeticHome(h.lat_deg, h.lon_deg, h.alt_m)


_ITEM_FIELDS = tuple(f.name for f in fields(MissionItemInt))


@dataclass(frozen=True)
class FlightPlan:
    """Everything the flight procedure needs from a plan.

    sysids: every vehicle's system id, leaders first; missions: each vehicle's item list;
    duration_s: the leaders' mission duration (last waypoint time); z_m: formation altitude;
    monitor: the safety monitor's configuration; targets_enu_m: every vehicle's final
    position (the alpha-weights applied to the leaders' targets, at z); fence: the fence
    items every vehicle is sent (mission_type FENCE, `fleet_fence`).
    """

    scenario: Scenario
    trajectory: LeaderTrajectory
    alphas: FloatArray
    sysids: tuple[int, ...]
    missions: Mapping[int, tuple[MissionItemInt, ...]]
    duration_s: float
    z_m: float
    monitor: MonitorConfig
    targets_enu_m: Mapping[int, Vec3]
    fence: tuple[MissionItemInt, ...] = ()
    network: int = 0
    """The MAVLink network (sub-fleet) these vehicles are (`fleet_wire.ids`): 0 holds the
    leaders; a later one only followers, who hear the leaders relayed."""

    @property
    def leader_sysids(self) -> tuple[int, ...]:
        return self.sysids[:3] if self.network == 0 else ()

    @property
    def follower_sysids(self) -> tuple[int, ...]:
        return self.sysids[3:] if self.network == 0 else self.sysids


def leader_waypoints(
    trajectory: LeaderTrajectory, leader: int, z_m: float
) -> list[TimedWaypointSpec]:
    """Timed waypoints of leader `leader` (0, 1, 2): times relative to the first waypoint."""
    t0 = float(trajectory.times_s[0])
    return [
        TimedWaypointSpec(float(t) - t0, (float(p[leader, 0]), float(p[leader, 1]), float(z_m)))
        for t, p in zip(trajectory.times_s, trajectory.waypoints_xy_m, strict=True)
    ]


def fleet_missions(
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    z_m: float,
    home: GeodeticHome | None = None,
    network: int = 0,
) -> dict[int, tuple[MissionItemInt, ...]]:
    """The MISSION_ITEM_INT list of every vehicle of one MAVLink network by system id
    (network 0: leaders 1..3, then followers; `fleet_wire.ids.vehicle_address`).

    With `home` the leaders' waypoints are in GLOBAL_RELATIVE_ALT_INT, else LOCAL_NED."""
    a = np.asarray(alphas, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 3:
        raise PlanFileError(f"alphas: expected (N >= 3, 3) weights, got shape {a.shape}")
    out: dict[int, tuple[MissionItemInt, ...]] = {}
    for i in network_indices(a.shape[0], network):
        sysid = vehicle_address(i).sysid
        if i < 3:
            items = encode_leader_mission(leader_waypoints(trajectory, i, z_m), home)
        else:
            row = (float(a[i, 0]), float(a[i, 1]), float(a[i, 2]))
            items = encode_follower_mission(FormationSpec(LEADER_SYSIDS, row))
        out[sysid] = tuple(items)
    return out


def fleet_fence(scenario: Scenario) -> FenceSpec:
    """The fence of every vehicle: inside the motion space (the scenario's grid rectangle,
    one inclusion polygon, counter-clockwise) and outside every no-fly zone (one exclusion
    polygon each, its vertices as the scenario gives them), in the paper frame (m)."""
    b = scenario.bounds
    motion_space = FencePolygon(
        (
            (float(b.x_min_m), float(b.y_min_m)),
            (float(b.x_max_m), float(b.y_min_m)),
            (float(b.x_max_m), float(b.y_max_m)),
            (float(b.x_min_m), float(b.y_max_m)),
        ),
        inclusion=True,
    )
    zones = tuple(
        FencePolygon(tuple((float(x), float(y)) for x, y in zone), inclusion=False)
        for zone in scenario.no_fly_zones
    )
    return FenceSpec((motion_space, *zones))


def monitor_config(scenario: Scenario, alphas: FloatArray, network: int = 0) -> MonitorConfig:
    """The safety monitor's configuration for a plan: the vehicles of one MAVLink network,
    leaders first (network 0). A later network has no leaders, whose positions the
    triangle's lambdas need: its monitor is not used (only the in-process flight flies more
    than one network so far)."""
    a = np.asarray(alphas, dtype=np.float64)
    rows = network_indices(a.shape[0], network)
    return MonitorConfig(
        sysids=tuple(vehicle_address(i).sysid for i in rows),
        alphas=a[rows.start : rows.stop],
        initial_leaders_xy_m=scenario.leaders_initial,
        zones_xy_m=scenario.zones,
        epsilon_m=scenario.epsilon_m,
        delta_m=scenario.delta_m,
        lambda_min=_lambda_min(scenario),
        z_m=scenario.z_m,
    )


def _lambda_min(scenario: Scenario) -> float:
    from ground_station.deformation import safety_bounds

    bounds = safety_bounds(
        scenario.leaders_initial, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m
    )
    return float(bounds.lambda_min)


def flight_plan(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME,
    network: int = 0,
) -> FlightPlan:
    """The flight plan of a planned (or loaded) deformation for the vehicles of one MAVLink
    network (`fleet_wire.ids.vehicle_address`: every vehicle of a fleet of up to 244); the
    leaders' waypoints in `mission_frame` (global: with the scenario's home; see the module
    docstring)."""
    a = np.asarray(alphas, dtype=np.float64)
    if a.shape != (scenario.n_uavs, 3):
        raise PlanFileError(
            f"alphas: expected {scenario.n_uavs} rows of 3 weights, got shape {a.shape}"
        )
    if mission_frame not in MISSION_FRAMES:
        raise ValueError(f"mission frame: expected one of {MISSION_FRAMES}, got {mission_frame!r}")
    home = scenario_home(scenario) if mission_frame == "global" else None
    missions = fleet_missions(trajectory, a, scenario.z_m, home, network)
    config = monitor_config(scenario, a, network)
    return FlightPlan(
        scenario=scenario,
        trajectory=trajectory,
        alphas=a,
        sysids=config.sysids,
        missions=missions,
        duration_s=trajectory.duration_s,
        z_m=float(scenario.z_m),
        monitor=config,
        targets_enu_m=targets_enu_m(config, scenario.leaders_target.tolist()),
        fence=tuple(encode_fence(fleet_fence(scenario))),
        network=network,
    )


# ---- MAVSDK mission_raw items ---------------------------------------------------------------


def _mavsdk_item_class() -> Callable[..., Any]:
    from mavsdk.plugins.mission_raw import MissionItem

    cls: Callable[..., Any] = MissionItem
    return cls


def to_mavsdk_items(
    items: Sequence[MissionItemInt], item_class: Callable[..., Any] | None = None
) -> list[Any]:
    """MAVSDK `mission_raw.MissionItem`s (or `item_class` objects) with the same fields."""
    cls = item_class if item_class is not None else _mavsdk_item_class()
    return [cls(*(getattr(it, name) for name in _ITEM_FIELDS)) for it in items]


def from_mavsdk_items(items: Sequence[Any]) -> list[MissionItemInt]:
    """`MissionItemInt`s from objects with MAVSDK's MissionItem attributes."""
    out: list[MissionItemInt] = []
    for m in items:
        out.append(
            MissionItemInt(
                seq=int(m.seq),
                frame=int(m.frame),
                command=int(m.command),
                current=int(m.current),
                autocontinue=int(m.autocontinue),
                param1=float(m.param1),
                param2=float(m.param2),
                param3=float(m.param3),
                param4=float(m.param4),
                x=int(m.x),
                y=int(m.y),
                z=float(m.z),
                mission_type=int(m.mission_type),
            )
        )
    return out


def mission_differences(
    uploaded: Sequence[MissionItemInt], downloaded: Sequence[MissionItemInt]
) -> list[str]:
    """What differs between an uploaded and a downloaded mission (empty when equal).

    Each entry is one short phrase ("2 items downloaded, 3 uploaded", "item 1 param1 0.5 !=
    0.25"); NaN equals NaN.
    """
    problems: list[str] = []
    if len(uploaded) != len(downloaded):
        problems.append(f"{len(downloaded)} items downloaded, {len(uploaded)} uploaded")
    for up, down in zip(uploaded, downloaded, strict=False):
        if up == down:
            continue
        for name in _ITEM_FIELDS:
            a, b = getattr(up, name), getattr(down, name)
            if not _same(a, b):
                problems.append(f"item {up.seq} {name} {a!r} != {b!r}")
    return problems


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b
