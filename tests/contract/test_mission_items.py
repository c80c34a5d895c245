"""The MISSION_ITEM_INT wire contract: field mapping, round trips and rejection codes."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.mavlink import (
    GeodeticHome,
    MavlinkCodec,
    decode_px4_custom_mode,
    decode_start_at,
    encode_px4_custom_mode,
    encode_start_at,
    enu_to_geodetic,
    f32,
    geodetic_to_enu,
    mav,
    statustext_messages,
)
from fleet_wire.mission_items import (
    FORMATION_COMMAND,
    R_INVALID,
    R_INVALID_PARAM1,
    R_INVALID_PARAM2,
    R_INVALID_PARAM3,
    R_INVALID_PARAM4,
    R_INVALID_PARAM5_X,
    R_INVALID_PARAM6_Y,
    R_INVALID_PARAM7,
    R_INVALID_SEQUENCE,
    R_UNSUPPORTED,
    R_UNSUPPORTED_FRAME,
    FormationSpec,
    MissionItemError,
    MissionItemInt,
    TimedWaypointSpec,
    decode_mission,
    encode_follower_mission,
    encode_leader_mission,
    encode_mission,
)

pytestmark = pytest.mark.contract

coordinate_m = st.floats(-5000.0, 5000.0, allow_nan=False)


@st.composite
def leader_missions(draw: st.DrawFn) -> tuple[TimedWaypointSpec, ...]:
    steps = draw(st.lists(st.floats(0.25, 50.0), min_size=0, max_size=40))
    times = [0.0]
    for dt in steps:
        times.append(f32(times[-1] + dt))
    return tuple(
        TimedWaypointSpec(t, (draw(coordinate_m), draw(coordinate_m), draw(coordinate_m)))
        for t in times
    )


@st.composite
def formations(draw: st.DrawFn) -> FormationSpec:
    ids = draw(st.lists(st.integers(1, 255), min_size=3, max_size=3, unique=True))
    a = draw(st.floats(0.0, 1.0))
    b = draw(st.floats(0.0, 1.0 - a))
    return FormationSpec((ids[0], ids[1], ids[2]), (a, b, 1.0 - a - b))


def _wire(items: list[MissionItemInt]) -> list[MissionItemInt]:
    """The items after a trip through real MAVLink 2 frames."""
    gcs, vehicle = MavlinkCodec(245, 190), MavlinkCodec(1, 1)
    frames = b"".join(gcs.encode(item.to_message(1, 1)) for item in items)
    return [MissionItemInt.from_message(m) for m in vehicle.decode(frames)]


@settings(max_examples=60, deadline=None)
@given(leader_missions())
def test_leader_round_trip(waypoints: tuple[TimedWaypointSpec, ...]) -> None:
    items = encode_leader_mission(waypoints)
    assert _wire(items) == items  # encoded items are exactly what the wire carries
    decoded = decode_mission(_wire(items))
    assert isinstance(decoded, tuple)
    assert len(decoded) == len(waypoints)
    for got, want in zip(decoded, waypoints, strict=True):
        assert got.t_s == want.t_s
        for g, w in zip(got.position_enu_m, want.position_enu_m, strict=True):
            assert g == pytest.approx(w, abs=1e-3)  # x/y: 0.05 mm, z: float32
    assert encode_mission(decoded) == items  # a fixed point after one trip


@settings(max_examples=60, deadline=None)
@given(formations())
def test_follower_round_trip(formation: FormationSpec) -> None:
    items = encode_follower_mission(formation)
    assert len(items) == 1
    decoded = decode_mission(_wire(items))
    assert isinstance(decoded, FormationSpec)
    assert decoded.leader_sysids == formation.leader_sysids
    for got, want in zip(decoded.alphas, formation.alphas, strict=True):
        assert got == pytest.approx(want, abs=1e-7)
    assert encode_mission(decoded) == items


def test_field_mapping_table() -> None:
    """The table in fleet_wire/README.md, checked field by field."""
    (item,) = encode_leader_mission([TimedWaypointSpec(0.0, (3.0, 4.0, 10.0))])
    assert (item.frame, item.command) == (mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT)
    assert (item.x, item.y, item.z) == (40000, 30000, -10.0)  # north, east (m*1e4), down
    assert (item.param1, item.param2, item.param3) == (0.0, 0.0, 0.0)
    assert math.isnan(item.param4)
    assert (item.current, item.autocontinue, item.mission_type) == (1, 1, 0)
    (f,) = encode_follower_mission(FormationSpec((1, 2, 3), (0.5, 0.25, 0.25)))
    assert (f.frame, f.command) == (mav.MAV_FRAME_MISSION, mav.MAV_CMD_WAYPOINT_USER_1)
    assert (f.param1, f.param2, f.param3, f.param4) == (0.5, 0.25, 0.25, 0.0)
    assert (f.x, f.y, f.z) == (1, 2, 3.0)


def _leader_items() -> list[MissionItemInt]:
    return encode_leader_mission(
        [TimedWaypointSpec(float(4 * k), (float(k), 2.0 * k, 10.0)) for k in range(4)]
    )


def _follower_item() -> MissionItemInt:
    return encode_follower_mission(FormationSpec((1, 2, 3), (0.5, 0.25, 0.25)))[0]


def _rejects(items: list[MissionItemInt], result: int, seq: int | None = None) -> str:
    with pytest.raises(MissionItemError) as info:
        decode_mission(items)
    assert info.value.result == result, info.value.reason
    if seq is not None:
        assert info.value.seq == seq
    return info.value.reason


def _replace(items: list[MissionItemInt], k: int, **changes: object) -> list[MissionItemInt]:
    out = list(items)
    out[k] = dataclasses.replace(out[k], **changes)  # type: ignore[arg-type]
    return out


def test_leader_rejections() -> None:
    items = _leader_items()
    assert "does not increase" in _rejects(_replace(items, 2, param1=4.0), R_INVALID_PARAM1, 2)
    _rejects(_replace(items, 0, param1=1.0), R_INVALID_PARAM1, 0)
    _rejects(_replace(items, 1, param1=math.nan), R_INVALID_PARAM1, 1)
    _rejects(_replace(items, 1, param1=math.inf), R_INVALID_PARAM1, 1)
    _rejects(_replace(items, 1, param2=2.0), R_INVALID_PARAM2, 1)
    _rejects(_replace(items, 1, param3=1.0), R_INVALID_PARAM3, 1)
    _rejects(_replace(items, 1, param4=90.0), R_INVALID_PARAM4, 1)
    _rejects(_replace(items, 3, z=math.nan), R_INVALID_PARAM7, 3)
    _rejects(_replace(items, 2, command=mav.MAV_CMD_NAV_LOITER_UNLIM), R_UNSUPPORTED, 2)
    _rejects(_replace(items, 1, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), R_UNSUPPORTED_FRAME)
    _rejects(_replace(items, 2, seq=5), R_INVALID_SEQUENCE)
    _rejects([], R_INVALID)


def test_follower_rejections() -> None:
    item = _follower_item()
    assert "negative" in _rejects([dataclasses.replace(item, param2=-0.1)], R_INVALID_PARAM2)
    _rejects([dataclasses.replace(item, param1=math.nan)], R_INVALID_PARAM1)
    _rejects([dataclasses.replace(item, param3=-0.0001, param1=0.5001)], R_INVALID_PARAM3)
    assert "sum to" in _rejects([dataclasses.replace(item, param1=0.6)], R_INVALID_PARAM1)
    _rejects([dataclasses.replace(item, param4=1.0)], R_INVALID_PARAM4)
    _rejects([dataclasses.replace(item, x=0)], R_INVALID_PARAM5_X)
    _rejects([dataclasses.replace(item, y=300)], R_INVALID_PARAM6_Y)
    _rejects([dataclasses.replace(item, z=2.5)], R_INVALID_PARAM7)
    assert "repeated" in _rejects([dataclasses.replace(item, y=1)], R_INVALID_PARAM6_Y)
    _rejects([dataclasses.replace(item, frame=mav.MAV_FRAME_LOCAL_NED)], R_UNSUPPORTED_FRAME)
    two = [item, dataclasses.replace(item, seq=1, current=0)]
    _rejects(two, R_INVALID)
    mixed = [*_leader_items(), dataclasses.replace(item, seq=4, current=0)]
    assert "mixed" in _rejects(mixed, R_INVALID)
    assert item.command == FORMATION_COMMAND


def test_encoder_refuses_unrepresentable_values() -> None:
    with pytest.raises(ValueError, match="214 km"):
        encode_leader_mission([TimedWaypointSpec(0.0, (0.0, 3e5, 0.0))])
    with pytest.raises(ValueError, match="non-finite"):
        encode_leader_mission([TimedWaypointSpec(math.nan, (0.0, 0.0, 0.0))])


@given(st.floats(0.0, 2.0**40, exclude_max=True))
def test_start_at_split_is_exact(t_s: float) -> None:
    p1, p2, p3 = encode_start_at(t_s)
    assert (f32(p1), f32(p2)) == (p1, p2)  # the whole-second parts are exact in float32
    assert decode_start_at(p1, p2, f32(p3)) == pytest.approx(t_s, abs=1e-6)


def test_start_at_rejects_bad_params() -> None:
    for params in [(math.nan, 0.0, 0.0), (0.0, 70000.0, 0.0), (0.0, 1.5, 0.0), (0.0, 1.0, 1.0)]:
        with pytest.raises(ValueError):
            decode_start_at(*params)


def test_px4_custom_mode_layout() -> None:
    assert encode_px4_custom_mode(4, 4) == (4 << 16) | (4 << 24)
    assert decode_px4_custom_mode(encode_px4_custom_mode(4, 3)) == (4, 3)


@settings(max_examples=40, deadline=None)
@given(coordinate_m, coordinate_m, st.floats(-100.0, 500.0))
def test_geodetic_round_trip(east_m: float, north_m: float, up_m: float) -> None:
    home = GeodeticHome(47.397742, 8.545594, 488.0)
    lat, lon, alt = enu_to_geodetic(home, (east_m, north_m, up_m))
    back = geodetic_to_enu(home, lat, lon, alt)
    for got, want in zip(back, (east_m, north_m, up_m), strict=True):
        assert got == pytest.approx(want, abs=1e-6)


def test_geodetic_against_known_distances() -> None:
    """1 km north subtends 1 km / (M + h) of latitude; the plane leaves the ellipsoid."""
    home = GeodeticHome(47.397742, 8.545594, 488.0)
    lat, lon, alt = enu_to_geodetic(home, (0.0, 1000.0, 0.0))
    a_m, e2 = 6378137.0, 6.69437999014e-3
    sin2 = math.sin(math.radians(home.latitude_deg)) ** 2
    meridional_m = a_m * (1 - e2) / (1 - e2 * sin2) ** 1.5 + home.altitude_m
    assert lat - home.latitude_deg == pytest.approx(math.degrees(1000.0 / meridional_m), rel=1e-5)
    assert lon == pytest.approx(home.longitude_deg, abs=1e-12)
    # the tangent plane rises above the ellipsoid: +7.8 cm at 1 km (what flat earth misses)
    assert alt - home.altitude_m == pytest.approx(1000.0**2 / (2 * meridional_m), rel=1e-2)


def test_statustext_chunking() -> None:
    (short,) = statustext_messages(mav.MAV_SEVERITY_INFO, "hello", 7)
    assert short.id == 0
    long_text = "x" * 120
    chunks = statustext_messages(mav.MAV_SEVERITY_INFO, long_text, 7)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert {c.id for c in chunks} == {7}
    exact = statustext_messages(mav.MAV_SEVERITY_INFO, "y" * 100, 8)
    assert len(exact) == 3 and exact[-1].text in (b"", "")


def test_codec_numbers_its_frames_in_sequence() -> None:
    """A sender's frames carry consecutive sequence numbers, wrapping at 256, so a recorder
    can prove that no frame was lost."""
    from fleet_wire.mavlink import MavlinkCodec, mav

    codec = MavlinkCodec(7, 1)
    reader = MavlinkCodec(0, 0)
    frames = [codec.encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)) for _ in range(300)]
    seqs = [m.get_seq() for m in reader.decode(b"".join(frames))]
    assert seqs == [k % 256 for k in range(300)]
