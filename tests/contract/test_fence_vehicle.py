"""The vehicle accepts and enforces fences (issue 10, point 4), over the mission protocol.

Fences travel as MISSION_ITEM_INT with mission_type FENCE (fleet_wire/README.md, "Fence
items"): upload, download and MISSION_CLEAR_ALL with mission_type 1, as PX4 and MAVSDK's
MissionRaw.upload_geofence do. The vehicle refuses a leader mission whose straight segments
cross the fence (and a fence the stored mission crosses), MISSION_ACK DENIED plus a
STATUSTEXT naming the item, the polygon and the point, the previous one kept; in flight a
predicted breach holds the vehicle at its desired position (FAILSAFE, STATUSTEXT CRITICAL
naming the polygon and the position) before it enters the zone.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from shapely.geometry import Point, Polygon

from fleet_wire.mavlink import PX4_AUTO_LOITER, mav
from fleet_wire.mission_items import (
    R_ACCEPTED,
    R_DENIED,
    R_UNSUPPORTED_FRAME,
    FencePolygon,
    FenceSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_fence,
    encode_leader_mission,
)
from tests.contract.hosts import LEADERS
from tests.contract.test_failsafes import (
    ALTITUDE_M,
    EPSILON_M,
    FOLLOWERS,
    Ground,
    fly_into_formation,
    make_fleet,
    missions,
)
from vehicle.autopilot import FailsafeAction, FlightMode

pytestmark = pytest.mark.contract

FENCE_TYPE = mav.MAV_MISSION_TYPE_FENCE
# A no-fly zone on followers 4 and 5's path (y = 1.5 m) that no leader's path crosses, and the
# motion space around the whole flight.
ZONE = FencePolygon(((9.5, 1.0), (10.5, 1.0), (10.5, 2.0), (9.5, 2.0)), inclusion=False)
MOTION_SPACE = FencePolygon(((-5.0, -5.0), (30.0, -5.0), (30.0, 20.0), (-5.0, 20.0)), True)
FENCE = FenceSpec((ZONE, MOTION_SPACE))


def download(ground: Ground, sysid: int, mission_type: int) -> list[MissionItemInt]:
    ground.inbox[sysid].clear()
    ground.send(sysid, mav.MAVLink_mission_request_list_message(sysid, 1, mission_type))
    counts = [m for m in ground.inbox[sysid] if m.get_type() == "MISSION_COUNT"]
    assert counts and int(counts[0].mission_type) == mission_type
    items: list[MissionItemInt] = []
    for seq in range(int(counts[0].count)):
        ground.inbox[sysid].clear()
        ground.send(sysid, mav.MAVLink_mission_request_int_message(sysid, 1, seq, mission_type))
        got = [m for m in ground.inbox[sysid] if m.get_type() == "MISSION_ITEM_INT"]
        items.append(MissionItemInt.from_message(got[0]))
    ground.send(sysid, mav.MAVLink_mission_ack_message(sysid, 1, R_ACCEPTED, mission_type))
    return items


def clear_all(ground: Ground, sysid: int, mission_type: int) -> int:
    ground.inbox[sysid].clear()
    ground.send(sysid, mav.MAVLink_mission_clear_all_message(sysid, 1, mission_type))
    acks = [m for m in ground.inbox[sysid] if m.get_type() == "MISSION_ACK"]
    assert acks and int(acks[-1].mission_type) == mission_type
    return int(acks[-1].type)


def test_fence_upload_download_and_clear_over_the_mission_protocol() -> None:
    host, ground = make_fleet()
    ground.step()
    items = encode_fence(FENCE)
    for s in host.sysids:
        assert ground.upload(s, missions()[s]) == R_ACCEPTED
        assert ground.upload(s, items, FENCE_TYPE) == R_ACCEPTED
        assert download(ground, s, FENCE_TYPE) == items
        assert download(ground, s, 0) == missions()[s]  # the mission is stored apart
        fence = host.autopilot(s).fence
        assert fence is not None and fence.spec == FENCE
        assert host.endpoint(s).fence_items == tuple(items)
    # MISSION_CLEAR_ALL(FENCE) clears the fence only; MISSION_COUNT 0 (FENCE) too.
    assert clear_all(ground, 1, FENCE_TYPE) == R_ACCEPTED
    assert download(ground, 1, FENCE_TYPE) == []
    assert host.autopilot(1).fence is None
    assert download(ground, 1, 0) == missions()[1]
    assert ground.upload(2, [], FENCE_TYPE) == R_ACCEPTED
    assert host.autopilot(2).fence is None and download(ground, 2, FENCE_TYPE) == []
    # MISSION_CLEAR_ALL(ALL) clears both.
    assert clear_all(ground, 3, mav.MAV_MISSION_TYPE_ALL) == R_ACCEPTED
    assert host.autopilot(3).fence is None and host.autopilot(3).mission is None
    assert download(ground, 3, FENCE_TYPE) == [] and download(ground, 3, 0) == []
    assert host.rejected_inputs == {}


def test_a_bad_fence_item_is_refused_and_the_previous_fence_kept() -> None:
    host, ground = make_fleet()
    ground.step()
    good = encode_fence(FENCE)
    assert ground.upload(4, good, FENCE_TYPE) == R_ACCEPTED
    bad = list(good)
    bad[2] = dataclasses.replace(bad[2], frame=mav.MAV_FRAME_BODY_FRD)
    assert ground.upload(4, bad, FENCE_TYPE) == R_UNSUPPORTED_FRAME
    warnings = ground.texts(4, mav.MAV_SEVERITY_WARNING)
    assert any("Fence rejected: item 2" in t and "previous fence kept" in t for t in warnings)
    assert download(ground, 4, FENCE_TYPE) == good
    assert host.rejected_inputs == {"mission_rejected": 1}


def test_a_leader_mission_crossing_the_fence_is_refused_naming_the_item() -> None:
    _host, ground = make_fleet()
    ground.step()
    assert ground.upload(1, missions()[1], 0) == R_ACCEPTED
    assert ground.upload(1, encode_fence(FENCE), FENCE_TYPE) == R_ACCEPTED
    crossing = encode_leader_mission(
        [
            TimedWaypointSpec(0.0, (0.0, 0.0, ALTITUDE_M)),
            TimedWaypointSpec(12.0, (12.0, 1.5, ALTITUDE_M)),  # through the zone
        ]
    )
    assert ground.upload(1, crossing, 0) == R_DENIED
    warnings = ground.texts(1, mav.MAV_SEVERITY_WARNING)
    reason = next(t for t in warnings if t.startswith("Mission rejected"))
    assert "item 1" in reason and "enters fence exclusion polygon 0" in reason
    assert "(9.50, 1.19)" in reason and "previous mission kept" in reason
    assert download(ground, 1, 0) == missions()[1]
    leaving = encode_leader_mission(
        [
            TimedWaypointSpec(0.0, (0.0, 0.0, ALTITUDE_M)),
            TimedWaypointSpec(12.0, (0.0, -8.0, ALTITUDE_M)),  # out of the motion space
        ]
    )
    assert ground.upload(1, leaving, 0) == R_DENIED
    assert any("leaves fence inclusion polygon 1" in t for t in ground.texts(1))
    # A fence the stored mission crosses is refused in turn; the previous fence stays.
    across = FenceSpec((FencePolygon(((5.0, -1.0), (7.0, -1.0), (7.0, 1.0), (5.0, 1.0)), False),))
    assert ground.upload(1, encode_fence(across), FENCE_TYPE) == R_DENIED
    assert any(
        t.startswith("Fence rejected") and "item 1" in t and "previous fence kept" in t
        for t in ground.texts(1)
    )
    assert download(ground, 1, FENCE_TYPE) == encode_fence(FENCE)
    # A follower's mission carries no path: only its flight is checked.
    assert ground.upload(4, encode_fence(across), FENCE_TYPE) == R_ACCEPTED
    assert ground.upload(4, missions()[4], 0) == R_ACCEPTED


@pytest.mark.slow
def test_a_predicted_breach_holds_before_the_zone_and_reports_it() -> None:
    host, ground = make_fleet()
    sysids = host.sysids
    ground.step()
    for s in sysids:
        assert ground.upload(s, encode_fence(FENCE), FENCE_TYPE) == R_ACCEPTED
    held: list[int] = []
    zone = Polygon(ZONE.vertices_enu_m)
    worst_inside_m = -math.inf

    def supervise() -> None:
        nonlocal worst_inside_m
        for f in FOLLOWERS:  # never inside the zone (signed: > 0 would be inside)
            p = Point(ground.position(f)[:2])
            inside_m = -p.distance(zone) if not zone.contains(p) else 0.0
            worst_inside_m = max(worst_inside_m, inside_m)
        # The ground station's answer to a CRITICAL: hold the rest of the fleet.
        if held or not any(t.severity == mav.MAV_SEVERITY_CRITICAL for t in ground.statustexts):
            return
        for s in sysids:
            if ground.mode(s) is FlightMode.MISSION:
                result = ground.command(
                    s, mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, float(PX4_AUTO_LOITER)
                )
                assert result == mav.MAV_RESULT_ACCEPTED
                held.append(s)

    ground.on_step = supervise
    start_at_s = fly_into_formation(ground, sysids)
    ground.run_until(
        "a fence failsafe",
        lambda: any(ground.mode(s) is FlightMode.FAILSAFE for s in sysids),
        timeout_s=20.0,
    )
    t_fs = ground.t_s
    breached = [s for s in sysids if ground.mode(s) is FlightMode.FAILSAFE]
    assert breached == [5]  # follower 5 (x 5 -> 17 at y = 1.5) reaches the zone first
    autopilot = host.autopilot(5)
    assert autopilot.failsafe_action is FailsafeAction.STOP
    ground.run(0.1)
    critical = ground.texts(5, mav.MAV_SEVERITY_CRITICAL)
    assert any(
        "fence exclusion polygon 0 breach predicted" in t and "in 1 s" in t for t in critical
    ), critical
    assert sorted(held) == [s for s in sysids if s != 5]
    # SYS_STATUS, as PX4's: the geofence present and enabled on every vehicle with a fence,
    # unhealthy on the one that breached it (MAVProxy says "fence breach" then, not before)
    for s in (4, 5):
        ground.inbox[s].clear()
    ground.run(1.1)
    for s, healthy in ((4, True), (5, False)):
        status = [m for m in ground.inbox[s] if m.get_type() == "SYS_STATUS"][-1]
        bit = mav.MAV_SYS_STATUS_GEOFENCE
        assert status.onboard_control_sensors_present & bit
        assert status.onboard_control_sensors_enabled & bit
        assert bool(status.onboard_control_sensors_health & bit) is healthy, s
    ground.run(5.0)
    assert ground.mode(5) is FlightMode.FAILSAFE
    desired = autopilot.current_setpoint
    assert desired is not None and desired.velocity_enu_m_s == (0.0, 0.0, 0.0)
    # Braked to rest within half the horizon's travel, before the zone.
    x_hold = desired.position_enu_m[0]
    assert 9.5 - 1.875 * 1.0 < x_hold < 9.5 - 0.3  # peak speed 1.875 m/s, horizon 1 s
    assert math.dist(ground.position(5), desired.position_enu_m) < 0.1
    assert worst_inside_m < -0.3  # never closer than 0.3 m to the zone
    assert ground.min_separation_m >= 2.0 * EPSILON_M
    assert t_fs > start_at_s
    for s in LEADERS:
        assert ground.mode(s) is FlightMode.HOLD
