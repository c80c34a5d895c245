"""The fence wire contract (mission_type FENCE): field mapping, round trips, rejection codes."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.mission_items import (
    FENCE_EXCLUSION_COMMAND,
    FENCE_FRAME,
    FENCE_INCLUSION_COMMAND,
    FENCE_MISSION_TYPE,
    LOCAL_XY_SCALE,
    R_INVALID,
    R_INVALID_PARAM1,
    R_INVALID_PARAM2,
    R_INVALID_PARAM3,
    R_INVALID_PARAM4,
    R_INVALID_PARAM7,
    R_INVALID_SEQUENCE,
    R_UNSUPPORTED,
    R_UNSUPPORTED_FRAME,
    FencePolygon,
    FenceSpec,
    MissionItemError,
    MissionItemInt,
    decode_fence,
    encode_fence,
)

pytestmark = pytest.mark.contract

WIRE_RESOLUTION_M = 0.5 / LOCAL_XY_SCALE
"""Rounding to the 0.1 mm grid moves a coordinate by at most half a step."""

coordinate_m = st.floats(-20000.0, 20000.0, allow_nan=False)


@st.composite
def polygons(draw: st.DrawFn) -> FencePolygon:
    n = draw(st.integers(3, 12))
    vertices = tuple((draw(coordinate_m), draw(coordinate_m)) for _ in range(n))
    return FencePolygon(vertices_enu_m=vertices, inclusion=draw(st.booleans()))


fences = st.builds(FenceSpec, st.lists(polygons(), max_size=6).map(tuple))


def _wire(items: list[MissionItemInt]) -> list[MissionItemInt]:
    """The items after a trip through real MAVLink 2 frames."""
    gcs, vehicle = MavlinkCodec(245, 190), MavlinkCodec(1, 1)
    frames = b"".join(gcs.encode(item.to_message(1, 1)) for item in items)
    return [MissionItemInt.from_message(m) for m in vehicle.decode(frames)]


SQUARE = FencePolygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), inclusion=True)
TRIANGLE = FencePolygon(((2.0, 2.0), (4.0, 2.0), (3.0, 4.0)), inclusion=False)
FENCE = FenceSpec((TRIANGLE, SQUARE))


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(fences)
def test_round_trip_within_wire_resolution(spec: FenceSpec) -> None:
    decoded = decode_fence(_wire(encode_fence(spec)))
    assert len(decoded.polygons) == len(spec.polygons)
    for got, sent in zip(decoded.polygons, spec.polygons, strict=True):
        assert got.inclusion == sent.inclusion
        assert len(got.vertices_enu_m) == len(sent.vertices_enu_m)
        for (ge, gn), (se, sn) in zip(got.vertices_enu_m, sent.vertices_enu_m, strict=True):
            assert abs(ge - se) <= WIRE_RESOLUTION_M + 1e-9
            assert abs(gn - sn) <= WIRE_RESOLUTION_M + 1e-9
    # Decoding is idempotent on the grid: a decoded fence re-encodes to the same items.
    assert encode_fence(decoded) == encode_fence(spec)


def test_field_mapping() -> None:
    items = encode_fence(FENCE)
    assert [i.seq for i in items] == list(range(7))
    assert all(i.mission_type == FENCE_MISSION_TYPE == mav.MAV_MISSION_TYPE_FENCE for i in items)
    assert all(i.frame == FENCE_FRAME == mav.MAV_FRAME_LOCAL_NED for i in items)
    assert [i.command for i in items] == [5002] * 3 + [5001] * 4
    assert [i.param1 for i in items] == [3.0] * 3 + [4.0] * 4
    assert all(i.param2 == 0.0 and i.z == 0.0 for i in items)
    # Vertex (x east 3, y north 4) -> x = north * 1e4, y = east * 1e4.
    assert (items[2].x, items[2].y) == (40000, 30000)
    assert FENCE.inclusions == (SQUARE,) and FENCE.exclusions == (TRIANGLE,)


def test_empty_fence() -> None:
    assert encode_fence(FenceSpec(())) == []
    assert decode_fence([]) == FenceSpec(())


def test_encode_refuses_bad_polygons() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        encode_fence(FenceSpec((FencePolygon(((0.0, 0.0), (1.0, 1.0)), True),)))
    with pytest.raises(ValueError, match="does not fit"):
        encode_fence(FenceSpec((FencePolygon(((0.0, 0.0), (1.0, 1.0), (math.nan, 0)), True),)))


def _edit(index: int, **changes: object) -> list[MissionItemInt]:
    items = encode_fence(FENCE)
    items[index] = dataclasses.replace(items[index], **changes)  # type: ignore[arg-type]
    return items


@pytest.mark.parametrize(
    ("items", "result", "seq", "text"),
    [
        (_edit(1, frame=mav.MAV_FRAME_GLOBAL_INT), R_UNSUPPORTED_FRAME, 1, "frame"),
        (_edit(4, command=mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION), R_UNSUPPORTED, 4, "command"),
        (_edit(0, command=mav.MAV_CMD_NAV_WAYPOINT), R_UNSUPPORTED, 0, "command"),
        (_edit(2, seq=5), R_INVALID_SEQUENCE, 5, "seq"),
        (_edit(3, mission_type=mav.MAV_MISSION_TYPE_MISSION), R_INVALID, 3, "mission_type"),
        (_edit(5, param1=5.0), R_INVALID_PARAM1, 5, "differs"),
        (_edit(0, param1=2.0), R_INVALID_PARAM1, 0, ">= 3"),
        (_edit(0, param1=3.5), R_INVALID_PARAM1, 0, ">= 3"),
        (_edit(0, param1=math.nan), R_INVALID_PARAM1, 0, ">= 3"),
        (_edit(6, param2=math.inf), R_INVALID_PARAM2, 6, "not finite"),
        (_edit(6, param2=1.0), R_INVALID_PARAM2, 6, "inclusion group"),
        (_edit(1, param3=math.nan), R_INVALID_PARAM3, 1, "not finite"),
        (_edit(1, param4=-math.inf), R_INVALID_PARAM4, 1, "not finite"),
        (_edit(1, z=math.nan), R_INVALID_PARAM7, 1, "not finite"),
        (_edit(2, command=FENCE_INCLUSION_COMMAND), R_INVALID_PARAM1, 2, "changes command"),
        (encode_fence(FENCE)[:5], R_INVALID_PARAM1, 3, "has only 2"),
    ],
)
def test_rejections(items: list[MissionItemInt], result: int, seq: int, text: str) -> None:
    with pytest.raises(MissionItemError) as caught:
        decode_fence(items)
    assert caught.value.result == result
    assert caught.value.seq == seq
    assert text in caught.value.reason


def test_exclusion_param2_is_reserved() -> None:
    items = _edit(0, param2=7.0)
    assert decode_fence(items).polygons[0].inclusion is False
    assert FENCE_EXCLUSION_COMMAND == mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
