"""The vehicle's geofence (vehicle.geofence), the failsafe stops (vehicle.guidance) and the
autopilot's fence checks (vehicle.autopilot)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from fleet_wire.mission_items import FencePolygon, FenceSpec
from tests.fresh import mode_of
from vehicle.autopilot import Autopilot, AutopilotConfig, FailsafeAction, FlightMode
from vehicle.errors import VehicleConfigError
from vehicle.geofence import Geofence
from vehicle.guidance import BrakeToRest, MinJerkMove, TimeScaledStop
from vehicle.mission import FollowerMission, LeaderMission, TimedWaypoint
from vehicle.setpoint import KinematicState, Setpoint

pytestmark = pytest.mark.unit

SQUARE = FencePolygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), inclusion=True)
ZONE = FencePolygon(((4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0)), inclusion=False)
# A non-convex exclusion zone (an L), not axis-aligned-rectangle: the crossing test.
ELL = FencePolygon(((1.0, 1.0), (3.0, 1.0), (3.0, 2.0), (2.0, 2.0), (2.0, 3.0), (1.0, 3.0)), False)


@st.composite
def star_polygons(draw: st.DrawFn) -> list[tuple[float, float]]:
    """Simple polygons: vertices at sorted angles around a centre (star-shaped)."""
    n = draw(st.integers(3, 10))
    angles = sorted(draw(st.lists(st.floats(0.0, 2 * math.pi), min_size=n, max_size=n)))
    assume(all(b - a > 0.05 for a, b in itertools.pairwise(angles)))
    assume(2 * math.pi - angles[-1] + angles[0] > 0.05)
    radii = draw(st.lists(st.floats(0.5, 20.0), min_size=n, max_size=n))
    cx, cy = draw(st.floats(-50, 50)), draw(st.floats(-50, 50))
    return [
        (cx + r * math.cos(a), cy + r * math.sin(a)) for a, r in zip(angles, radii, strict=True)
    ]


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(star_polygons(), st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80)), max_size=30))
def test_the_hot_test_agrees_with_shapely(
    vertices: list[tuple[float, float]], points: list[tuple[float, float]]
) -> None:
    shape = Polygon(vertices)
    assume(shape.is_valid and shape.area > 1e-3)
    exclusion = Geofence(FenceSpec((FencePolygon(tuple(vertices), False),)))
    inclusion = Geofence(FenceSpec((FencePolygon(tuple(vertices), True),)))
    for x, y in [*points, (float(shape.centroid.x), float(shape.centroid.y))]:
        if shape.exterior.distance(Point(x, y)) < 1e-6:
            continue  # on the boundary either answer is allowed
        inside = shape.contains(Point(x, y))
        assert (exclusion.breach(x, y, 1e9, 1e9) == 0) is inside  # actual far outside it
        assert (exclusion.desired_breach(x, y) == 0) is inside
        assert (inclusion.desired_breach(x, y) == 0) is (not inside)


def test_breach_desired_exact_actual_with_the_inclusion_tolerance() -> None:
    fence = Geofence(FenceSpec((ZONE, SQUARE)), inclusion_tolerance_m=0.5)
    assert fence.breach(2.0, 2.0, 2.0, 2.0) == -1
    assert fence.breach(5.0, 5.0, 2.0, 2.0) == 0  # desired in the zone
    assert fence.breach(2.0, 2.0, 5.0, 5.0) == 0  # actual in the zone: no tolerance
    assert fence.breach(-0.1, 2.0, 2.0, 2.0) == 1  # desired outside the motion space
    assert fence.breach(2.0, 2.0, -0.4, 2.0) == -1  # actual within the tolerance
    assert fence.breach(2.0, 2.0, -0.6, 10.2) == 1
    assert fence.breach(2.0, 2.0, math.nan, 2.0) == 1  # a non-finite position breaches
    ell = Geofence(FenceSpec((ELL,)))
    assert ell.desired_breach(2.5, 2.5) == -1  # the L's notch
    assert ell.desired_breach(1.5, 2.5) == 0 and ell.desired_breach(2.5, 1.5) == 0
    assert fence.describe(0) == "exclusion polygon 0" and fence.describe(1) == "inclusion polygon 1"


def test_path_violations_name_the_segment_polygon_and_point() -> None:
    fence = Geofence(FenceSpec((ZONE, SQUARE)))
    assert fence.path_violation([(1.0, 1.0), (9.0, 1.0), (9.0, 9.0)]) is None
    v = fence.path_violation([(1.0, 1.0), (1.0, 5.0), (9.0, 5.0)])
    assert v is not None and (v.segment, v.polygon) == (2, 0)
    assert v.point_enu_m == pytest.approx((4.0, 5.0))
    assert "waypoint 1 (1.00, 5.00) to 2 (9.00, 5.00) enters fence exclusion polygon 0" in v.reason
    touching = fence.path_violation([(1.0, 4.0), (9.0, 4.0)])  # along the zone's edge
    assert touching is not None and touching.polygon == 0
    leaving = fence.path_violation([(5.0, 8.0), (5.0, 12.0)])
    assert leaving is not None and leaving.polygon == 1
    assert leaving.point_enu_m == pytest.approx((5.0, 10.0))
    assert "leaves fence inclusion polygon 1" in leaving.reason
    first = fence.path_violation([(5.0, 5.0), (9.0, 9.0)])
    assert first is not None and first.segment == 0 and "waypoint 0" in first.reason
    still = fence.path_violation([(1.0, 1.0), (12.0, 1.0), (12.0, 1.0)])
    assert still is not None and still.segment == 1
    with pytest.raises(VehicleConfigError, match="no area"):
        Geofence(FenceSpec((FencePolygon(((0.0, 0.0), (1.0, 1.0), (2.0, 2.0)), False),)))


def test_time_scaled_stop_is_continuous_and_stays_on_the_trajectory() -> None:
    move = MinJerkMove(0.0, (0.0, 0.0, 10.0), (20.0, 10.0, 10.0), 20.0)
    t0, brake_s = 7.0, 2.0
    stop = TimeScaledStop(t0, move.evaluate, brake_s)
    for got, want in zip(stop.evaluate(t0), move.evaluate(t0), strict=True):
        assert got == pytest.approx(want, abs=1e-12)
    assert stop.end_enu_m == move.evaluate(t0 + brake_s / 2.0)[0]
    last_v = stop.evaluate(t0)[1]
    for k in range(1, 120):
        t = t0 + k * 0.02
        p, v, _ = stop.evaluate(t)
        assert p[1] == pytest.approx(0.5 * p[0], abs=1e-9)  # on the straight path
        assert math.dist(v, last_v) < 0.04  # no step: at most ~2 m/s^2 over 0.02 s
        last_v = v
    assert last_v == (0.0, 0.0, 0.0)
    assert stop.evaluate(t0 + brake_s + 1.0) == (stop.end_enu_m, (0.0,) * 3, (0.0,) * 3)


def test_brake_to_rest_boundary_conditions_and_linearity() -> None:
    def sp(p: tuple[float, ...], v: tuple[float, ...], a: tuple[float, ...]) -> Setpoint:
        return Setpoint(3.0, (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]))

    a_sp = sp((0, 0, 10), (1.0, 0.5, 0), (0.2, -0.1, 0))
    b_sp = sp((4, 2, 10), (0.6, 0, 0), (0, 0, 0))
    brake_s = 2.0
    a, b = BrakeToRest(3.0, a_sp, brake_s), BrakeToRest(3.0, b_sp, brake_s)
    p0, v0, a0 = a.evaluate(3.0)
    assert p0 == a_sp.position_enu_m and v0 == a_sp.velocity_enu_m_s
    assert a0 == a_sp.accel_enu_m_s2
    p1, v1, a1 = a.evaluate(3.0 + brake_s - 1e-9)
    assert max(map(abs, v1)) < 1e-6 and max(map(abs, a1)) < 1e-5
    want_end = [
        a_sp.position_enu_m[i]
        + a_sp.velocity_enu_m_s[i] * brake_s / 2
        + a_sp.accel_enu_m_s2[i] * brake_s**2 / 12
        for i in range(3)
    ]
    assert a.end_enu_m == pytest.approx(want_end) and p1 == pytest.approx(want_end, abs=1e-6)
    # Linear in the state: a combination of brakes is the brake of the combination.
    w = 0.3
    mixed = sp(
        *(
            tuple(w * x + (1 - w) * y for x, y in zip(pa, pb, strict=True))
            for pa, pb in (
                (a_sp.position_enu_m, b_sp.position_enu_m),
                (a_sp.velocity_enu_m_s, b_sp.velocity_enu_m_s),
                (a_sp.accel_enu_m_s2, b_sp.accel_enu_m_s2),
            )
        )
    )
    c = BrakeToRest(3.0, mixed, brake_s)
    for t in (3.0, 3.5, 4.2, 6.0):
        pc = c.evaluate(t)[0]
        pa, pb = a.evaluate(t)[0], b.evaluate(t)[0]
        assert pc == pytest.approx([w * x + (1 - w) * y for x, y in zip(pa, pb, strict=True)])


# --- the autopilot's fence checks --------------------------------------------------------------


def _state(t_s: float, xyz: tuple[float, float, float]) -> KinematicState:
    return KinematicState(t_s, xyz, (0.0, 0.0, 0.0), on_ground=xyz[2] <= 0.0)


def _flying(fence: FenceSpec | None, start_xy: tuple[float, float]) -> tuple[Autopilot, float]:
    """A leader holding at 10 m above start_xy, with a one-waypoint mission there."""
    ap = Autopilot(1, 10.0, AutopilotConfig(fence_check_period_s=0.0))
    ap.set_mission(LeaderMission((TimedWaypoint(0.0, (*start_xy, 10.0)),)), 0.0)
    if fence is not None:
        assert ap.set_fence(fence, 0.0).accepted
    ground = (*start_xy, 0.0)
    assert ap.arm(0.0, _state(0.0, ground)).accepted
    assert ap.takeoff(0.0, _state(0.0, ground), 10.0).accepted
    t = 0.0
    while ap.mode is not FlightMode.HOLD:
        t += 0.02
        sp = ap.update(t, _state(t, ground), {})
        assert sp is not None
        ground = sp.position_enu_m
    ap.drain_events()
    return ap, t


def test_an_actual_breach_holds_at_the_desired_position() -> None:
    ap, t = _flying(FenceSpec((ZONE, SQUARE)), (3.0, 5.0))
    # The measured position drifts into the zone (desired 1 m outside).
    sp = ap.update(t + 0.02, _state(t + 0.02, (4.2, 5.0, 10.0)), {})
    assert ap.mode is FlightMode.FAILSAFE and ap.failsafe_action is FailsafeAction.STOP
    assert sp is not None and sp.position_enu_m == (3.0, 5.0, 10.0)
    events = ap.drain_events()
    assert [e.kind for e in events] == ["failsafe", "mode"]
    assert "fence exclusion polygon 0 breached at (4.20, 5.00)" in events[0].text
    # In FAILSAFE the check no longer runs (it holds; no event per step).
    ap.update(t + 0.04, _state(t + 0.04, (4.3, 5.0, 10.0)), {})
    assert ap.drain_events() == []


def _follower_stops_at(horizon_s: float) -> tuple[float, str]:
    """x (m) where a follower flying east at 1 m/s towards the motion space's edge (x = 10 m)
    is held, and the failsafe text."""
    ap = Autopilot(7, 10.0, AutopilotConfig(fence_horizon_s=horizon_s))
    assert ap.set_mission(FollowerMission((1, 2, 3), (1 / 3, 1 / 3, 1 / 3)), 0.0).accepted
    assert ap.set_fence(FenceSpec((SQUARE,)), 0.0).accepted
    here = (5.0, 5.0, 0.0)
    assert ap.arm(0.0, _state(0.0, here)).accepted
    assert ap.takeoff(0.0, _state(0.0, here), 10.0).accepted
    t = 0.0
    while ap.mode is not FlightMode.HOLD:
        t += 0.02
        sp = ap.update(t, _state(t, here), {})
        assert sp is not None
        here = sp.position_enu_m
    assert ap.start_mission(t, _state(t, here), t).accepted
    t0 = t
    ap.drain_events()
    while mode_of(ap) is FlightMode.MISSION:
        t += 0.02
        x = 5.0 + (t - t0)
        leaders = {
            1: Setpoint(t, (x - 1.0, 4.0, 10.0), (1.0, 0.0, 0.0)),
            2: Setpoint(t, (x + 1.0, 4.0, 10.0), (1.0, 0.0, 0.0)),
            3: Setpoint(t, (x, 7.0, 10.0), (1.0, 0.0, 0.0)),
        }
        sp = ap.update(t, _state(t, here), leaders)
        assert sp is not None
        here = sp.position_enu_m
        assert t - t0 < 10.0, "no fence failsafe"
    assert ap.failsafe_action is FailsafeAction.STOP
    text = ap.drain_events()[0].text
    for _ in range(100):  # 2 s: the stop ends, then it holds
        t += 0.02
        sp = ap.update(t, _state(t, here), {})
        assert sp is not None
        here = sp.position_enu_m
    assert sp is not None and sp.velocity_enu_m_s == (0.0, 0.0, 0.0)
    return here[0], text


def test_a_predicted_breach_holds_one_horizon_before_the_motion_space_edge() -> None:
    x_hold, text = _follower_stops_at(1.0)
    # detected at x in [9.0, 9.1] (checked every 0.1 s at 1 m/s), braked to rest over 1 s
    assert 9.48 < x_hold < 9.62
    assert "fence inclusion polygon 0 breach predicted" in text and "in 1 s" in text
    x_hold, text = _follower_stops_at(0.0)  # no horizon: at the edge
    assert 9.98 < x_hold < 10.1
    with pytest.raises(VehicleConfigError, match="fence_horizon_s"):
        AutopilotConfig(fence_horizon_s=-1.0)
    with pytest.raises(VehicleConfigError, match="failsafe_land_timeout_s"):
        AutopilotConfig(failsafe_land_timeout_s=0.0)


def test_missions_and_fences_are_checked_against_each_other() -> None:
    ap = Autopilot(1, 10.0)
    assert ap.set_fence(FenceSpec((SQUARE,)), 0.0).accepted
    far = LeaderMission(
        (TimedWaypoint(0.0, (9.0, 5.0, 10.0)), TimedWaypoint(10.0, (10.9, 5.0, 10.0)))
    )
    refused = ap.set_mission(far, 0.0)
    assert not refused.accepted and "Mission item 1" in refused.reason
    assert "leaves fence inclusion polygon 0 at (10.00, 5.00)" in refused.reason
    assert ap.mission is None
    assert ap.set_fence(None, 0.0).accepted and ap.fence is None
    assert ap.set_mission(far, 0.0).accepted
    refused = ap.set_fence(FenceSpec((SQUARE,)), 0.0)
    assert not refused.accepted and "stored mission's item 1" in refused.reason
    assert ap.fence is None


def test_clearing_and_replacing_a_fence() -> None:
    ap = Autopilot(2, 10.0)
    assert ap.set_fence(FenceSpec((ZONE,)), 0.0).accepted
    assert ap.fence is not None and ap.fence.polygons == (ZONE,)
    assert ap.set_fence(FenceSpec(()), 1.0).accepted and ap.fence is None
    events = ap.drain_events()
    assert [e.text for e in events] == [
        "Fence accepted: 0 inclusion, 1 exclusion polygons",
        "Fence cleared",
    ]
    bad = FenceSpec((FencePolygon(((0.0, 0.0), (1.0, 0.0), (2.0, 0.0)), False),))
    result = ap.set_fence(bad, 2.0)
    assert not result.accepted and "no area" in result.reason
