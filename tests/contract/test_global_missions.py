"""Leader missions (and fences) in MAVLink's global frames: the rounding bound, the decoder's
refusals, the vehicle's upload/download, and the ground station's builder (case1).

The quantization bound (`global_rounding_bound_m`): x/y are lat/lon * 1e7 rounded to an
integer, an error of at most 0.5e-7 deg each, which is half a latitude step north
((M + h) * 0.5e-7 deg) and half a longitude step east ((N + h) cos(lat) * 0.5e-7 deg) at the
position (M, N the WGS-84 radii of curvature); z (altitude above home) rounds to float32, at
most |z| * 2^-24. Away from home the two tangent frames are turned against each other
(meridian convergence, curvature), so each home axis gets the absolute projections of the
three; near home that is exactly half a step at home's latitude (checked below).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.mavlink import (
    GeodeticHome,
    MavlinkCodec,
    enu_to_geodetic,
    f32,
    geodetic_step_m,
    geodetic_to_enu,
    mav,
)
from fleet_wire.mission_items import (
    FENCE_MISSION_TYPE,
    GLOBAL_WAYPOINT_FRAME,
    LEADER_WAYPOINT_FRAME,
    R_ACCEPTED,
    R_INVALID_PARAM5_X,
    R_INVALID_PARAM6_Y,
    R_INVALID_PARAM7,
    R_UNSUPPORTED_FRAME,
    FencePolygon,
    FenceSpec,
    MissionItemError,
    MissionItemInt,
    TimedWaypointSpec,
    decode_fence,
    decode_mission,
    encode_fence,
    encode_leader_mission,
    global_rounding_bound_m,
)
from ground_station.fleet.missions import LEADER_SYSIDS, flight_plan, scenario_home
from ground_station.plan_io import plan_alphas
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import Scenario, load_scenario
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory
from tests.contract.test_mission_protocol import (
    FakeAutopilot,
    GcsMissionClient,
    Rig,
    make_endpoint,
    run,
)
from vehicle.autopilot import CommandResult
from vehicle.guidance import MotionLimits
from vehicle.mission import LeaderMission
from vehicle.mission_protocol import mission_from_items

pytestmark = pytest.mark.contract

ZURICH = GeodeticHome(47.397742, 8.545594, 488.0)
ANN_ARBOR = GeodeticHome(42.2936, -83.7166, 260.0)
CASE1 = "sim/scenarios/case1.toml"
Vec3 = tuple[float, float, float]


def _wire(items: list[MissionItemInt]) -> list[MissionItemInt]:
    """The items after a trip through real MAVLink 2 frames."""
    gcs, vehicle = MavlinkCodec(245, 190), MavlinkCodec(1, 1)
    frames = b"".join(gcs.encode(item.to_message(1, 1)) for item in items)
    return [MissionItemInt.from_message(m) for m in vehicle.decode(frames)]


def _within(got: Vec3, want: Vec3, bound: Vec3) -> bool:
    return all(abs(g - w) <= b for g, w, b in zip(got, want, bound, strict=True))


# --- the bound ---------------------------------------------------------------------------------


@pytest.mark.parametrize("lat_deg", [-75.0, -30.0, 0.0, 42.2936, 60.0, 80.0])
def test_step_is_the_geodesy_s_step(lat_deg: float) -> None:
    """geodetic_step_m (WGS-84 radii of curvature) is what the exact geodesy moves per step."""
    home = GeodeticHome(lat_deg, 10.0, 0.0)
    east_m, north_m = geodetic_step_m(lat_deg, 1e-3)
    e, n, _ = geodetic_to_enu(home, lat_deg + 1e-3, 10.0, 0.0)
    assert n == pytest.approx(north_m, rel=1e-5)
    e, n, _ = geodetic_to_enu(home, lat_deg, 10.0 + 1e-3, 0.0)
    assert e == pytest.approx(east_m, rel=1e-5)


def test_bound_near_home_is_half_a_step_at_home_s_latitude() -> None:
    east_m, north_m = geodetic_step_m(42.0, 1e-7)  # the documented 1.11 cm and 0.83 cm
    assert north_m == pytest.approx(0.011107, abs=1e-6)
    assert east_m == pytest.approx(0.008285, abs=1e-6)
    east_m, north_m = geodetic_step_m(ANN_ARBOR.latitude_deg, 1e-7)
    bound = global_rounding_bound_m(ANN_ARBOR, (30.0, 20.0, 10.0))
    assert bound[0] == pytest.approx(0.5 * east_m, rel=1e-3)
    assert bound[1] == pytest.approx(0.5 * north_m, rel=1e-3)
    assert bound[2] < 1e-5  # float32 of 10 m and the frames' tilt over 36 m
    assert math.hypot(bound[0], bound[1]) < 0.007  # the documented 6.9 mm


homes = st.builds(
    GeodeticHome,
    st.floats(-85.0, 85.0),
    st.floats(-180.0, 180.0),
    st.floats(-400.0, 5000.0),
)
positions = st.tuples(
    st.floats(-20_000.0, 20_000.0), st.floats(-20_000.0, 20_000.0), st.floats(-100.0, 3000.0)
)


@settings(max_examples=300, deadline=None)
@given(homes, st.lists(positions, min_size=1, max_size=4))
def test_round_trip_enu_global_enu_within_the_bound(home: GeodeticHome, ps: list[Vec3]) -> None:
    waypoints = [TimedWaypointSpec(2.0 * k, p) for k, p in enumerate(ps)]
    items = _wire(encode_leader_mission(waypoints, home))
    assert all(it.frame == GLOBAL_WAYPOINT_FRAME for it in items)
    spec = decode_mission(items, home)
    assert isinstance(spec, tuple)
    for wp, back, item in zip(waypoints, spec, items, strict=True):
        assert back.t_s == wp.t_s
        bound = global_rounding_bound_m(home, wp.position_enu_m)
        assert _within(back.position_enu_m, wp.position_enu_m, bound), (
            back.position_enu_m,
            wp.position_enu_m,
            bound,
        )
        lat, lon, alt = enu_to_geodetic(home, wp.position_enu_m)
        assert (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7))
        assert item.z == f32(alt - home.altitude_m)


def test_the_bound_is_tight() -> None:
    """Over many positions the error comes close to the bound (it is not vacuous)."""
    rng = np.random.default_rng(7)
    worst = [0.0, 0.0]
    for home in (ZURICH, ANN_ARBOR, GeodeticHome(-33.9, 151.2, 50.0)):
        for p in rng.uniform(-300.0, 300.0, size=(400, 3)):
            wp = TimedWaypointSpec(0.0, (float(p[0]), float(p[1]), float(abs(p[2]))))
            spec = decode_mission(encode_leader_mission([wp], home), home)
            assert isinstance(spec, tuple)
            bound = global_rounding_bound_m(home, wp.position_enu_m)
            for axis in (0, 1):
                err = abs(spec[0].position_enu_m[axis] - wp.position_enu_m[axis])
                assert err <= bound[axis]
                worst[axis] = max(worst[axis], err / bound[axis])
    assert min(worst) > 0.95


# --- the decoder -------------------------------------------------------------------------------

MISSION = [TimedWaypointSpec(4.0 * k, (1.5 * k, -0.5 * k + 3.0, 10.0 + 0.1 * k)) for k in range(6)]


def test_global_mission_decodes_to_the_local_one_within_the_bound() -> None:
    local = decode_mission(encode_leader_mission(MISSION))
    global_ = decode_mission(encode_leader_mission(MISSION, ZURICH), ZURICH)
    assert isinstance(local, tuple) and isinstance(global_, tuple)
    for a, b in zip(local, global_, strict=True):
        assert a.t_s == b.t_s
        bound = global_rounding_bound_m(ZURICH, a.position_enu_m)
        assert _within(b.position_enu_m, a.position_enu_m, (bound[0], bound[1], bound[2] + 1e-6))
        assert a.position_enu_m != b.position_enu_m  # it did go through the rounding


def test_amsl_and_non_int_global_frames_decode_alike() -> None:
    items = encode_leader_mission(MISSION, ZURICH)
    want = decode_mission(items, ZURICH)
    amsl = [
        dataclasses.replace(it, frame=mav.MAV_FRAME_GLOBAL_INT, z=ZURICH.altitude_m + it.z)
        for it in items
    ]
    rel3 = [dataclasses.replace(it, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT) for it in items]
    for other in (amsl, rel3):
        got = decode_mission(other, ZURICH)
        assert isinstance(got, tuple) and isinstance(want, tuple)
        for a, b in zip(want, got, strict=True):
            assert a.position_enu_m == pytest.approx(b.position_enu_m, abs=1e-4)


def test_mixed_frames_are_allowed() -> None:
    local = encode_leader_mission(MISSION)
    global_ = encode_leader_mission(MISSION, ZURICH)
    mixed = [local[k] if k % 2 else global_[k] for k in range(len(MISSION))]
    spec = decode_mission(mixed, ZURICH)
    assert isinstance(spec, tuple)
    assert [wp.t_s for wp in spec] == [wp.t_s for wp in MISSION]
    assert spec[1].position_enu_m == decode_mission(local)[1].position_enu_m  # type: ignore[index]


def _refused(items: list[MissionItemInt], home: GeodeticHome | None = ZURICH) -> MissionItemError:
    with pytest.raises(MissionItemError) as caught:
        decode_mission(items, home)
    return caught.value


def test_refusals() -> None:
    items = encode_leader_mission(MISSION, ZURICH)

    def edit(k: int, **change: object) -> list[MissionItemInt]:
        out = list(items)
        out[k] = dataclasses.replace(out[k], **change)  # type: ignore[arg-type]
        return out

    no_home = _refused(items, None)
    assert (no_home.result, no_home.seq) == (R_UNSUPPORTED_FRAME, 0)
    assert "home" in no_home.reason
    e = _refused(edit(2, x=900_000_001))
    assert (e.result, e.seq) == (R_INVALID_PARAM5_X, 2) and "latitude 90.0000001" in e.reason
    e = _refused(edit(2, x=-(2**31)))
    assert e.result == R_INVALID_PARAM5_X and "-214.7483648" in e.reason
    e = _refused(edit(3, y=-1_800_000_001))
    assert (e.result, e.seq) == (R_INVALID_PARAM6_Y, 3) and "longitude -180.0000001" in e.reason
    for bad in (math.nan, math.inf):
        e = _refused(edit(1, z=bad))
        assert (e.result, e.seq) == (R_INVALID_PARAM7, 1) and "not finite" in e.reason
    # a valid latitude 3 deg away is 333 km north: beyond what a local item can say
    e = _refused(edit(4, x=items[4].x + 30_000_000))
    assert e.result == R_INVALID_PARAM5_X and "km" in e.reason
    e = _refused(edit(4, y=items[4].y + 40_000_000))
    assert e.result == R_INVALID_PARAM6_Y and "east of home" in e.reason
    # a frame that is neither
    e = _refused(edit(0, frame=mav.MAV_FRAME_BODY_FRD))
    assert e.result == R_UNSUPPORTED_FRAME and "6" in e.reason


def test_global_waypoints_pass_the_same_limits_as_local_ones() -> None:
    limits = MotionLimits(max_speed_mps=12.0, max_climb_mps=3.0, max_accel_mps2=5.0,
                          max_position_m=500.0)  # fmt: skip
    far = [TimedWaypointSpec(0.0, (0.0, 0.0, 10.0)), TimedWaypointSpec(200.0, (0.0, 600.0, 10.0))]
    for home in (None, ZURICH):
        with pytest.raises(MissionItemError) as caught:
            mission_from_items(encode_leader_mission(far, home), 1, None, limits, ZURICH)
        assert caught.value.result == R_INVALID_PARAM5_X and "north" in caught.value.reason
    fast = [TimedWaypointSpec(0.0, (0.0, 0.0, 10.0)), TimedWaypointSpec(1.0, (0.0, 100.0, 10.0))]
    with pytest.raises(MissionItemError) as caught:
        mission_from_items(encode_leader_mission(fast, ZURICH), 1, None, limits, ZURICH)
    assert caught.value.result == mav.MAV_MISSION_INVALID_PARAM1


# --- fences ------------------------------------------------------------------------------------

FENCE = FenceSpec(
    (
        FencePolygon(((0.0, 0.0), (55.0, 0.0), (55.0, 40.0), (0.0, 40.0)), inclusion=True),
        FencePolygon(((20.0, 10.0), (30.0, 10.0), (25.0, 20.0)), inclusion=False),
    )
)


@pytest.mark.parametrize(
    "frame",
    [
        mav.MAV_FRAME_GLOBAL,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_INT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ],
)
def test_global_fence_vertices_decode_within_the_bound(frame: int) -> None:
    items = [dataclasses.replace(it, frame=frame) for it in encode_fence(FENCE, ANN_ARBOR)]
    assert all(it.mission_type == FENCE_MISSION_TYPE for it in items)
    back = decode_fence(_wire(items), ANN_ARBOR)
    for want, got in zip(FENCE.polygons, back.polygons, strict=True):
        assert got.inclusion == want.inclusion
        for (we, wn), (ge, gn) in zip(want.vertices_enu_m, got.vertices_enu_m, strict=True):
            be, bn, _ = global_rounding_bound_m(ANN_ARBOR, (we, wn, 0.0))
            assert abs(ge - we) <= be and abs(gn - wn) <= bn
    with pytest.raises(MissionItemError) as caught:
        decode_fence(items)
    assert caught.value.result == R_UNSUPPORTED_FRAME and "home" in caught.value.reason
    bad = list(items)
    bad[1] = dataclasses.replace(bad[1], y=1_800_000_001)
    with pytest.raises(MissionItemError) as caught:
        decode_fence(bad, ANN_ARBOR)
    assert (caught.value.result, caught.value.seq) == (R_INVALID_PARAM6_Y, 1)


# --- the vehicle: upload, download, the deprecated MISSION_ITEM --------------------------------


def test_a_global_mission_is_flown_from_the_home_and_downloaded_as_uploaded() -> None:
    endpoint, ap = make_endpoint(sysid=2)
    assert endpoint.config.home == ZURICH  # the test rig's home
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 2)
    items = encode_leader_mission(MISSION, ZURICH)
    client.upload(items, 0.0)
    t = run(rig, client)
    assert client.result == R_ACCEPTED
    assert isinstance(ap.mission, LeaderMission)
    for wp, flown in zip(MISSION, ap.mission.waypoints, strict=True):
        bound = global_rounding_bound_m(ZURICH, wp.position_enu_m)
        assert _within(flown.position_enu_m, wp.position_enu_m, bound)
    assert endpoint.mission_items == tuple(items)
    client.download(t)
    run(rig, client, t)
    assert client.items == items  # field by field, frame 6 lat/lon as uploaded
    assert all(it.frame == GLOBAL_WAYPOINT_FRAME for it in client.items)


class _FenceAutopilot(FakeAutopilot):
    def __init__(self) -> None:
        super().__init__()
        self.fence: FenceSpec | None = None

    def set_fence(self, spec: FenceSpec | None, t_s: float) -> CommandResult:
        self.fence = spec
        return CommandResult(True)


def test_a_global_fence_is_accepted_by_the_vehicle_and_downloaded_as_uploaded() -> None:
    ap = _FenceAutopilot()
    endpoint, _ = make_endpoint(sysid=4, autopilot=ap)
    assert endpoint.missions.fences_supported
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 4)
    client.mission_type = FENCE_MISSION_TYPE
    items = encode_fence(FENCE, ZURICH)
    client.upload(items, 0.0)
    t = run(rig, client)
    assert client.result == R_ACCEPTED
    assert ap.fence == decode_fence(items, ZURICH)
    client.download(t)
    run(rig, client, t)
    assert client.items == items


def _upload_float_items(rig: Rig, target: int, items: list[tuple[int, float, float, float]]) -> int:
    """Upload MISSION_ITEM (float, deprecated) waypoints (frame, x, y, z); the MISSION_ACK."""
    rig.send(mav.MAVLink_mission_count_message(target, 1, len(items), 0))
    t = 0.0
    for _ in range(100):
        t = round(t + 0.02, 6)
        for m in rig.step(t):
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                frame, x, y, z = items[m.seq]
                wp = (frame, mav.MAV_CMD_NAV_WAYPOINT, int(m.seq == 0), 1, 40.0 * m.seq)
                params = (0.0, 0.0, math.nan, x, y, z, 0)
                rig.send(mav.MAVLink_mission_item_message(target, 1, m.seq, *wp, *params))
            elif m.get_type() == "MISSION_ACK":
                return int(m.type)
    raise AssertionError("no MISSION_ACK")


@pytest.mark.parametrize(
    ("float_frame", "int_frame", "z_m"),
    [
        (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 10.0),
        (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, ZURICH.altitude_m + 10.0),
    ],
)
def test_mission_item_float_global_frames_become_int_frames(
    float_frame: int, int_frame: int, z_m: float
) -> None:
    endpoint, ap = make_endpoint(sysid=3)
    rig = Rig(endpoint)
    enu = [(0.0, 0.0, 10.0), (20.0, 30.0, 10.0)]
    geo = [enu_to_geodetic(ZURICH, p) for p in enu]
    result = _upload_float_items(rig, 3, [(float_frame, lat, lon, z_m) for lat, lon, _ in geo])
    assert result == R_ACCEPTED
    stored = endpoint.mission_items
    assert [it.frame for it in stored] == [int_frame, int_frame]
    for it, (lat, lon, _alt) in zip(stored, geo, strict=True):
        assert (it.x, it.y) == (round(f32(lat) * 1e7), round(f32(lon) * 1e7))
    assert isinstance(ap.mission, LeaderMission)
    for want, flown in zip(enu, ap.mission.waypoints, strict=True):
        # float32 degrees: about 4e-6 deg, 0.4 m (why MISSION_ITEM is deprecated)
        assert flown.position_enu_m == pytest.approx(want, abs=0.5)


# --- the ground station's builder (case1) ------------------------------------------------------


@pytest.fixture(scope="module")
def case1() -> tuple[Scenario, LeaderTrajectory]:
    scenario = load_scenario(CASE1)
    return scenario, build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)


def test_case1_leaders_get_global_waypoints_by_default_local_on_request(
    case1: tuple[Scenario, LeaderTrajectory],
) -> None:
    scenario, trajectory = case1
    alphas = plan_alphas(scenario)
    home = scenario_home(scenario)
    assert home == ANN_ARBOR
    default = flight_plan(scenario, trajectory, alphas)
    local = flight_plan(scenario, trajectory, alphas, "local")
    b = scenario.bounds
    corners = [
        enu_to_geodetic(home, (x, y, scenario.z_m))
        for x in (b.x_min_m, b.x_max_m)
        for y in (b.y_min_m, b.y_max_m)
    ]
    step = 1e-7
    lat_lo, lat_hi = min(c[0] for c in corners) - step, max(c[0] for c in corners) + step
    lon_lo, lon_hi = min(c[1] for c in corners) - step, max(c[1] for c in corners) + step
    for sysid in LEADER_SYSIDS:
        g, lo = default.missions[sysid], local.missions[sysid]
        assert {it.frame for it in g} == {GLOBAL_WAYPOINT_FRAME}
        assert {it.frame for it in lo} == {LEADER_WAYPOINT_FRAME}
        assert len(g) == len(lo) == len(trajectory.times_s)
        for it in g:
            assert lat_lo <= it.x / 1e7 <= lat_hi and lon_lo <= it.y / 1e7 <= lon_hi
            # the altitude above home's ellipsoid: z plus the Earth's curvature d^2 / 2R
            # (0.3 mm at 60 m) over the tangent plane's up
            assert it.z == pytest.approx(scenario.z_m, abs=1e-3)
        gs, ls = decode_mission(g, home), decode_mission(lo)
        assert isinstance(gs, tuple) and isinstance(ls, tuple)
        for a, c in zip(gs, ls, strict=True):
            assert a.t_s == c.t_s
            bound = global_rounding_bound_m(home, c.position_enu_m)
            assert _within(a.position_enu_m, c.position_enu_m, bound)
    for sysid in default.follower_sysids:  # formation items: the same in both
        assert default.missions[sysid] == local.missions[sysid]
    assert default.fence == local.fence  # the fence stays local
    with pytest.raises(ValueError, match="mission frame"):
        flight_plan(scenario, trajectory, alphas, "ned")  # type: ignore[arg-type]


def test_the_clis_take_mission_frame() -> None:
    from ground_station.cli import build_parser as gs_parser
    from ground_station.fleet.missions import MISSION_FRAMES
    from sim.cli import build_parser as sim_parser

    gs = gs_parser()
    assert gs.parse_args(["fly", "p.json"]).mission_frame == "global"
    assert gs.parse_args(["fly", "p.json", "--mission-frame", "local"]).mission_frame == "local"
    with pytest.raises(SystemExit):
        gs.parse_args(["fly", "p.json", "--mission-frame", "ned"])
    run_args = ["run", CASE1, "--log-dir", "/tmp/x", "--in-process", "--mission-frame", "local"]
    assert sim_parser().parse_args(run_args).mission_frame == "local"
    assert sim_parser().parse_args(run_args[:-2]).mission_frame == "global"
    for frame in MISSION_FRAMES:  # the CLI's literal choices are MissionFrame's values
        assert gs.parse_args(["fly", "p.json", "--mission-frame", frame]).mission_frame == frame
    assert MISSION_FRAMES == ("global", "local")


def test_in_process_fleet_carries_the_frame(case1: tuple[Scenario, LeaderTrajectory]) -> None:
    from sim.run.inprocess import in_process_fleet

    scenario, trajectory = case1
    for frame, want in (("global", GLOBAL_WAYPOINT_FRAME), ("local", LEADER_WAYPOINT_FRAME)):
        fleet = in_process_fleet(scenario, trajectory, plan_alphas(scenario), frame)  # type: ignore[arg-type]
        assert {it.frame for it in fleet.plan.missions[1]} == {want}
