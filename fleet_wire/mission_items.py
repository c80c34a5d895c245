"""How a plan travels as MISSION_ITEM_INT: the field mapping and pure encode/decode functions.

A leader's mission is its timed waypoints, one MAV_CMD_NAV_WAYPOINT item each, in
MAV_FRAME_LOCAL_NED (origin = home). A follower's mission is one formation item,
MAV_CMD_WAYPOINT_USER_1 in MAV_FRAME_MISSION, carrying its three leaders' system ids and its
alpha-weights. The full table (which param carries what, units, scaling, and which
MAV_MISSION_RESULT a bad value earns) is in fleet_wire/README.md; in short:

  leader waypoint   frame LOCAL_NED (1) or GLOBAL_RELATIVE_ALT_INT (6), command NAV_WAYPOINT (16)
                    param1 = t_s (arrival time after mission start, s; float32)
                    param2 = 0 (acceptance radius: vehicle default), param3 = 0 (pass radius)
                    param4 = NaN (yaw: not controlled by the mission)
                    local:  x = north_m * 1e4, y = east_m * 1e4 (int32, spec scaling)
                            z = down_m (float32) = -z_up_m
                    global: x = round(lat_deg * 1e7), y = round(lon_deg * 1e7) (int32)
                            z = altitude above home (m, up; float32); decoding also takes
                            frame 3 (the same) and 5 / 0 (z = AMSL altitude, m)
  follower item     frame MISSION (2), command WAYPOINT_USER_1 (31000)
                    param1..3 = alpha_1..3 (float32, >= 0, sum 1 within 1e-5), param4 = 0
                    x, y = leader sysid 1, 2 (int32), z = leader sysid 3 (float32, whole)

Global frames: `encode_leader_mission(waypoints, home)` and `decode_mission(items, home)`
convert with the exact geodesy of `fleet_wire.mavlink` (`enu_to_geodetic`, `geodetic_to_enu`)
from the vehicle's home; without a home a global item is MAV_MISSION_UNSUPPORTED_FRAME. Why
the ground station sends global by default: PX4 flies only global-frame missions, and every
GCS map and log tool shows them where they are (a local mission shows as degrees near
(0, 0)). The cost is MAVLink's 1e-7 deg resolution, about 1.11 cm north and 0.83 cm east at
42 deg N: rounding moves a waypoint by at most 5.6 mm north and 4.1 mm east
(`global_rounding_bound_m`), against the local frame's 0.05 mm, far below the formation's
tracking error and the planner's epsilon margins; the local frame keeps plans bit-exact.
Frames may be mixed within one mission (each item converts on its own).

Decoding checks every field it can check without knowing the fleet (the vehicle also checks
the leader ids against the fleet and the mission as a whole) and raises `MissionItemError`
with the MAV_MISSION_RESULT to send back and a one-line reason for STATUSTEXT.

A fence (mission_type FENCE) is polygon vertex items: `FenceSpec` of `FencePolygon`s,
`encode_fence` / `decode_fence` (bottom of this module, table in fleet_wire/README.md); with a
home the vertices may be in the global frames 0/3/5/6 too (QGroundControl's fences).

Nothing here imports the vehicle: missions are plain `TimedWaypointSpec` / `FormationSpec`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

from fleet_wire.errors import FleetWireError
from fleet_wire.frames import enu_to_ned, ned_to_enu
from fleet_wire.mavlink import (
    GeodeticHome,
    MavlinkMessage,
    enu_error_bound_m,
    enu_to_geodetic,
    f32,
    geodetic_to_enu,
    mav,
)

LEADER_WAYPOINT_COMMAND: int = mav.MAV_CMD_NAV_WAYPOINT
LEADER_WAYPOINT_FRAME: int = mav.MAV_FRAME_LOCAL_NED
"""The local frame of leader waypoints (`encode_leader_mission` without a home)."""
GLOBAL_WAYPOINT_FRAME: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
"""The global frame of leader waypoints (`encode_leader_mission` with a home): what PX4 flies
and every GCS map shows."""
GLOBAL_RELATIVE_ALT_FRAMES: frozenset[int] = frozenset(
    {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT}
)
"""Global frames whose z is the altitude above home (m, up). In MISSION_ITEM_INT the
non-INT variants carry x/y as deg * 1e7 too (the spec; QGroundControl sends frame 3)."""
GLOBAL_AMSL_FRAMES: frozenset[int] = frozenset({mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL})
"""Global frames whose z is the altitude above mean sea level (m)."""
GLOBAL_FRAMES: frozenset[int] = GLOBAL_RELATIVE_ALT_FRAMES | GLOBAL_AMSL_FRAMES
LEADER_WAYPOINT_FRAMES: frozenset[int] = frozenset({LEADER_WAYPOINT_FRAME}) | GLOBAL_FRAMES
"""Every frame a leader waypoint may be in (decoding)."""
FORMATION_COMMAND: int = mav.MAV_CMD_WAYPOINT_USER_1
FORMATION_FRAME: int = mav.MAV_FRAME_MISSION
LOCAL_XY_SCALE = 1e4
"""MISSION_ITEM_INT x/y in local frames are metres * 1e4 (0.1 mm resolution, +-214 km)."""
GLOBAL_LATLON_SCALE = 1e7
"""MISSION_ITEM_INT x/y in global frames are degrees * 1e7 (about 1.1 cm)."""
ALPHA_SUM_TOLERANCE = 1e-5
"""The alpha-weights must sum to 1 within this (they travel as float32)."""

_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1
LOCAL_RANGE_M = _INT32_MAX / LOCAL_XY_SCALE
"""How far north / east of home (m) a position may be in any frame: the local frame's int32
range (214.7 km), so that a mission decodes to the same set of positions in every frame."""

R_ACCEPTED: int = mav.MAV_MISSION_ACCEPTED
R_ERROR: int = mav.MAV_MISSION_ERROR
R_UNSUPPORTED_FRAME: int = mav.MAV_MISSION_UNSUPPORTED_FRAME
R_UNSUPPORTED: int = mav.MAV_MISSION_UNSUPPORTED
R_NO_SPACE: int = mav.MAV_MISSION_NO_SPACE
R_INVALID: int = mav.MAV_MISSION_INVALID
R_INVALID_PARAM1: int = mav.MAV_MISSION_INVALID_PARAM1
R_INVALID_PARAM2: int = mav.MAV_MISSION_INVALID_PARAM2
R_INVALID_PARAM3: int = mav.MAV_MISSION_INVALID_PARAM3
R_INVALID_PARAM4: int = mav.MAV_MISSION_INVALID_PARAM4
R_INVALID_PARAM5_X: int = mav.MAV_MISSION_INVALID_PARAM5_X
R_INVALID_PARAM6_Y: int = mav.MAV_MISSION_INVALID_PARAM6_Y
R_INVALID_PARAM7: int = mav.MAV_MISSION_INVALID_PARAM7
R_INVALID_SEQUENCE: int = mav.MAV_MISSION_INVALID_SEQUENCE
R_DENIED: int = mav.MAV_MISSION_DENIED
R_OPERATION_CANCELLED: int = mav.MAV_MISSION_OPERATION_CANCELLED


class MissionItemError(FleetWireError):
    """A mission item (or the item list) that cannot be accepted.

    `result` is the MAV_MISSION_RESULT for MISSION_ACK, `seq` the offending item (-1 for the
    list as a whole) and `reason` the text for STATUSTEXT.
    """

    def __init__(self, result: int, seq: int, reason: str) -> None:
        self.result = result
        self.seq = seq
        self.reason = reason
        super().__init__(reason if seq < 0 else f"item {seq}: {reason}")


@dataclass(frozen=True)
class TimedWaypointSpec:
    """A leader waypoint: reach position_enu_m (x east, y north, z up, m from home) at t_s."""

    t_s: float
    position_enu_m: tuple[float, float, float]


@dataclass(frozen=True)
class FormationSpec:
    """Formation follow: the follower's alpha-weights of the leaders with these system ids."""

    leader_sysids: tuple[int, int, int]
    alphas: tuple[float, float, float]


MissionSpec = tuple[TimedWaypointSpec, ...] | FormationSpec


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@dataclass(frozen=True, eq=False)
class MissionItemInt:
    """The fields of one MISSION_ITEM_INT (without the target address).

    Equality treats NaN params as equal to each other, so that an item equals itself after a
    trip over the wire (params and z are float32 on the wire: build items with `f32` values,
    as the encoders here do, for exact equality).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mav.MAV_MISSION_TYPE_MISSION

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItemInt):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    def __hash__(self) -> int:
        return hash((self.seq, self.frame, self.command, self.x, self.y))

    def to_message(self, target_system: int, target_component: int) -> MavlinkMessage:
        """The MISSION_ITEM_INT message for this item, addressed to the given component."""
        return mav.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    @classmethod
    def from_message(cls, message: MavlinkMessage) -> MissionItemInt:
        """The fields of a decoded MISSION_ITEM_INT message."""
        return cls(
            seq=int(message.seq),
            frame=int(message.frame),
            command=int(message.command),
            current=int(message.current),
            autocontinue=int(message.autocontinue),
            param1=float(message.param1),
            param2=float(message.param2),
            param3=float(message.param3),
            param4=float(message.param4),
            x=int(message.x),
            y=int(message.y),
            z=float(message.z),
            mission_type=int(message.mission_type),
        )


def _to_local_int(value_m: float, what: str) -> int:
    scaled = round(value_m * LOCAL_XY_SCALE) if math.isfinite(value_m) else _INT32_MAX + 1
    if not _INT32_MIN <= scaled <= _INT32_MAX:
        raise ValueError(f"{what} {value_m!r} m does not fit MISSION_ITEM_INT (|v| < 214 km)")
    return int(scaled)


def _to_global_ints(
    home: GeodeticHome, east_m: float, north_m: float, up_m: float, what: str
) -> tuple[int, int, float]:
    """(x = lat * 1e7, y = lon * 1e7, altitude above home m) of a paper-frame position."""
    _to_local_int(north_m, f"{what} north")  # the same range as the local frame's
    _to_local_int(east_m, f"{what} east")
    lat_deg, lon_deg, alt_amsl_m = enu_to_geodetic(home, (east_m, north_m, up_m))
    return (
        round(lat_deg * GLOBAL_LATLON_SCALE),
        round(lon_deg * GLOBAL_LATLON_SCALE),
        alt_amsl_m - home.altitude_m,
    )


def encode_leader_mission(
    waypoints: Sequence[TimedWaypointSpec], home: GeodeticHome | None = None
) -> list[MissionItemInt]:
    """MISSION_ITEM_INT fields for a leader's timed waypoints (seq 0 is current).

    Without a home: frame LOCAL_NED (x/y = north/east m * 1e4, z = down m; bit-exact to
    0.1 mm). With the vehicle's home: frame GLOBAL_RELATIVE_ALT_INT (x/y = lat/lon deg * 1e7,
    z = altitude above home m, up), through the exact geodesy of `fleet_wire.mavlink`; the
    positions are then rounded to 1e-7 deg (`global_rounding_bound_m`). Raises ValueError for a
    non-finite value or a position beyond +-214 km of home.
    """
    items: list[MissionItemInt] = []
    for seq, wp in enumerate(waypoints):
        north_m, east_m, down_m = enu_to_ned(*wp.position_enu_m)
        if not (math.isfinite(wp.t_s) and math.isfinite(down_m)):
            raise ValueError(f"waypoint {seq} has a non-finite value {wp}")
        if home is None:
            frame = LEADER_WAYPOINT_FRAME
            x = _to_local_int(north_m, f"waypoint {seq} north")
            y = _to_local_int(east_m, f"waypoint {seq} east")
            z = down_m
        else:
            frame = GLOBAL_WAYPOINT_FRAME
            x, y, z = _to_global_ints(home, east_m, north_m, -down_m, f"waypoint {seq}")
        items.append(
            MissionItemInt(
                seq=seq,
                frame=frame,
                command=LEADER_WAYPOINT_COMMAND,
                current=1 if seq == 0 else 0,
                autocontinue=1,
                param1=f32(wp.t_s),
                param2=0.0,
                param3=0.0,
                param4=math.nan,
                x=x,
                y=y,
                z=f32(z),
            )
        )
    return items


def global_rounding_bound_m(
    home: GeodeticHome, position_enu_m: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The largest (east, north, up) error (m) of a position's trip through a global item.

    x/y round to 1e-7 deg, z (altitude above home) to float32: errors of at most half a step,
    0.5e-7 deg of latitude and of longitude, and half an ulp of z (<= |z| * 2^-24), mapped to
    the paper frame to first order (`fleet_wire.mavlink.enu_error_bound_m`: near home, half
    a latitude step north and half a longitude step east at home's latitude,
    `geodetic_step_m`). A micrometre is added for the float64 geodesy. At 42 deg N: 5.55 mm
    north, 4.14 mm east (6.9 mm horizontally), against the local frame's 0.05 mm.
    """
    geodetic = enu_to_geodetic(home, position_enu_m)
    half_step_deg = 0.5 / GLOBAL_LATLON_SCALE
    z_error_m = abs(geodetic[2] - home.altitude_m) * 2.0**-24
    east_m, north_m, up_m = enu_error_bound_m(
        home, geodetic, (half_step_deg, half_step_deg, z_error_m)
    )
    slack_m = 1e-6
    return east_m + slack_m, north_m + slack_m, up_m + slack_m


def encode_follower_mission(formation: FormationSpec) -> list[MissionItemInt]:
    """The one MISSION_ITEM_INT of a follower's formation-follow mission."""
    s1, s2, s3 = formation.leader_sysids
    a1, a2, a3 = formation.alphas
    return [
        MissionItemInt(
            seq=0,
            frame=FORMATION_FRAME,
            command=FORMATION_COMMAND,
            current=1,
            autocontinue=1,
            param1=f32(a1),
            param2=f32(a2),
            param3=f32(a3),
            param4=0.0,
            x=int(s1),
            y=int(s2),
            z=float(s3),
        )
    ]


def encode_mission(spec: MissionSpec, home: GeodeticHome | None = None) -> list[MissionItemInt]:
    """MISSION_ITEM_INT fields for either kind of mission (`home`: a leader's waypoints in
    the global frame, see `encode_leader_mission`; a formation item has no position)."""
    if isinstance(spec, FormationSpec):
        return encode_follower_mission(spec)
    return encode_leader_mission(spec, home)


def _check_item_kind(item: MissionItemInt, home: GeodeticHome | None) -> None:
    if item.command not in (LEADER_WAYPOINT_COMMAND, FORMATION_COMMAND):
        raise MissionItemError(R_UNSUPPORTED, item.seq, f"command {item.command} is not supported")
    if item.command == LEADER_WAYPOINT_COMMAND:
        frames = LEADER_WAYPOINT_FRAMES if home is not None else {LEADER_WAYPOINT_FRAME}
        if item.frame in frames:
            return
        if item.frame in GLOBAL_FRAMES:
            raise MissionItemError(
                R_UNSUPPORTED_FRAME,
                item.seq,
                f"global frame {item.frame} needs the vehicle's home, which is not set "
                f"(use frame {LEADER_WAYPOINT_FRAME})",
            )
        use = f"frame {LEADER_WAYPOINT_FRAME}" + (
            f" or {GLOBAL_WAYPOINT_FRAME}" if home is not None else ""
        )
    else:
        if item.frame == FORMATION_FRAME:
            return
        use = f"frame {FORMATION_FRAME}"
    raise MissionItemError(
        R_UNSUPPORTED_FRAME,
        item.seq,
        f"frame {item.frame} is not supported for command {item.command} (use {use})",
    )


def _global_to_enu(
    item: MissionItemInt, home: GeodeticHome, altitude_m: float | None
) -> tuple[float, float, float]:
    """The paper-frame position of a global item's x/y (lat/lon * 1e7) at this altitude
    (m AMSL; None: home's); raises MissionItemError for an impossible or too far position."""
    seq = item.seq
    lat_deg = item.x / GLOBAL_LATLON_SCALE
    if not -90.0 <= lat_deg <= 90.0:
        raise MissionItemError(
            R_INVALID_PARAM5_X,
            seq,
            f"latitude {lat_deg:.7f} deg (x = {item.x}) is outside -90..90 deg",
        )
    lon_deg = item.y / GLOBAL_LATLON_SCALE
    if not -180.0 <= lon_deg <= 180.0:
        raise MissionItemError(
            R_INVALID_PARAM6_Y,
            seq,
            f"longitude {lon_deg:.7f} deg (y = {item.y}) is outside -180..180 deg",
        )
    alt_m = home.altitude_m if altitude_m is None else altitude_m
    east_m, north_m, up_m = geodetic_to_enu(home, lat_deg, lon_deg, alt_m)
    for value_m, name, result in (
        (north_m, "north", R_INVALID_PARAM5_X),
        (east_m, "east", R_INVALID_PARAM6_Y),
    ):
        if not abs(value_m) <= LOCAL_RANGE_M:
            raise MissionItemError(
                result,
                seq,
                f"lat {lat_deg:.7f} lon {lon_deg:.7f} deg is {value_m:.6g} m {name} of home "
                f"(beyond +-{LOCAL_RANGE_M / 1e3:.1f} km)",
            )
    return east_m, north_m, up_m


def _decode_waypoint(item: MissionItemInt, home: GeodeticHome | None) -> TimedWaypointSpec:
    seq = item.seq
    if not math.isfinite(item.param1) or item.param1 < 0.0:
        raise MissionItemError(
            R_INVALID_PARAM1, seq, f"waypoint time {item.param1!r} s must be finite and >= 0"
        )
    if item.param2 != 0.0:
        raise MissionItemError(
            R_INVALID_PARAM2, seq, f"acceptance radius {item.param2!r} unsupported (use 0)"
        )
    if item.param3 != 0.0:
        raise MissionItemError(
            R_INVALID_PARAM3, seq, f"pass radius {item.param3!r} unsupported (use 0)"
        )
    if not math.isnan(item.param4):
        raise MissionItemError(R_INVALID_PARAM4, seq, f"yaw {item.param4!r} unsupported (use NaN)")
    if not math.isfinite(item.z):
        raise MissionItemError(R_INVALID_PARAM7, seq, f"altitude z {item.z!r} is not finite")
    if item.frame == LEADER_WAYPOINT_FRAME:
        position_enu_m = ned_to_enu(item.x / LOCAL_XY_SCALE, item.y / LOCAL_XY_SCALE, item.z)
    else:
        assert home is not None  # _check_item_kind
        relative = item.frame in GLOBAL_RELATIVE_ALT_FRAMES
        altitude_m = home.altitude_m + item.z if relative else item.z
        position_enu_m = _global_to_enu(item, home, altitude_m)
    return TimedWaypointSpec(t_s=item.param1, position_enu_m=position_enu_m)


def _decode_formation(item: MissionItemInt) -> FormationSpec:
    seq = item.seq
    alphas = (item.param1, item.param2, item.param3)
    alpha_results = (R_INVALID_PARAM1, R_INVALID_PARAM2, R_INVALID_PARAM3)
    for k, (alpha, result) in enumerate(zip(alphas, alpha_results, strict=True)):
        if not math.isfinite(alpha):
            raise MissionItemError(result, seq, f"alpha {k + 1} = {alpha!r} is not finite")
        if alpha < 0.0:
            raise MissionItemError(result, seq, f"alpha {k + 1} = {alpha:g} is negative")
    total = math.fsum(alphas)
    if abs(total - 1.0) > ALPHA_SUM_TOLERANCE:
        raise MissionItemError(R_INVALID_PARAM1, seq, f"alpha-weights sum to {total:.9g}, not 1")
    if item.param4 != 0.0:
        raise MissionItemError(R_INVALID_PARAM4, seq, f"param4 {item.param4!r} must be 0")
    raw_ids = (float(item.x), float(item.y), item.z)
    id_results = (R_INVALID_PARAM5_X, R_INVALID_PARAM6_Y, R_INVALID_PARAM7)
    sysids: list[int] = []
    for k, (raw, result) in enumerate(zip(raw_ids, id_results, strict=True)):
        if not (math.isfinite(raw) and raw == math.floor(raw) and 1 <= raw <= 255):
            raise MissionItemError(
                result, seq, f"leader {k + 1} system id {raw!r} is not an integer 1..255"
            )
        if int(raw) in sysids:
            raise MissionItemError(result, seq, f"leader {k + 1} system id {int(raw)} is repeated")
        sysids.append(int(raw))
    return FormationSpec(
        leader_sysids=(sysids[0], sysids[1], sysids[2]),
        alphas=(alphas[0], alphas[1], alphas[2]),
    )


def decode_mission(
    items: Sequence[MissionItemInt], home: GeodeticHome | None = None
) -> MissionSpec:
    """The mission carried by a complete, ordered item list; raises MissionItemError.

    Checks: seq numbers 0..n-1, one mission type, supported commands and frames, each field
    (see the table), waypoint times starting at 0 and strictly increasing, and that a follower
    mission is exactly one formation item.

    `home` is the vehicle's home: with it, leader waypoints may also be in the global frames
    GLOBAL_RELATIVE_ALT(_INT) (3, 6: z above home) and GLOBAL(_INT) (0, 5: z AMSL), x/y =
    lat/lon deg * 1e7, converted exactly (`geodetic_to_enu`); without it a global item is
    MAV_MISSION_UNSUPPORTED_FRAME. Latitude outside +-90 is INVALID_PARAM5_X, longitude outside
    +-180 INVALID_PARAM6_Y, and the position must be within the local frame's +-214 km of home
    (same results). Frames may be mixed within a mission: each item converts on its own.
    """
    if not items:
        raise MissionItemError(R_INVALID, -1, "mission has no items")
    for k, item in enumerate(items):
        if item.seq != k:
            raise MissionItemError(
                R_INVALID_SEQUENCE, item.seq, f"item at position {k} has seq {item.seq}"
            )
        _check_item_kind(item, home)
    commands = {item.command for item in items}
    if FORMATION_COMMAND in commands:
        if len(items) != 1:
            raise MissionItemError(
                R_INVALID,
                -1,
                f"a formation mission is exactly 1 item, got {len(items)} "
                f"({'mixed with waypoints' if len(commands) > 1 else 'repeated'})",
            )
        return _decode_formation(items[0])
    waypoints = tuple(_decode_waypoint(item, home) for item in items)
    if waypoints[0].t_s != 0.0:
        raise MissionItemError(
            R_INVALID_PARAM1, 0, f"first waypoint time must be 0 s, got {waypoints[0].t_s:g}"
        )
    for k in range(1, len(waypoints)):
        if not waypoints[k].t_s > waypoints[k - 1].t_s:
            raise MissionItemError(
                R_INVALID_PARAM1,
                k,
                f"waypoint time {waypoints[k].t_s:g} s does not increase "
                f"(previous {waypoints[k - 1].t_s:g} s)",
            )
    return waypoints


# --- Fences (mission_type FENCE) ---------------------------------------------------------------

FENCE_MISSION_TYPE: int = mav.MAV_MISSION_TYPE_FENCE
FENCE_FRAME: int = mav.MAV_FRAME_LOCAL_NED
"""The local frame of fence vertices (`encode_fence` without a home)."""
FENCE_FRAMES: frozenset[int] = frozenset({FENCE_FRAME}) | GLOBAL_FRAMES
"""Every frame a fence vertex may be in with a home (global: x/y = lat/lon * 1e7, z ignored)."""
FENCE_INCLUSION_COMMAND: int = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE_EXCLUSION_COMMAND: int = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
FENCE_INCLUSION_GROUP = 0
"""The one inclusion group the fleet uses (param2 of every inclusion vertex)."""
FENCE_MIN_VERTICES = 3


@dataclass(frozen=True)
class FencePolygon:
    """One fence polygon: its vertices in order, (x east, y north) metres from home.

    `inclusion` True: the vehicle must stay inside (the motion-space bounds); False: an
    exclusion zone (a no-fly zone) the vehicle must stay out of. Fences are horizontal only
    (the polygon is a prism over every altitude).
    """

    vertices_enu_m: tuple[tuple[float, float], ...]
    inclusion: bool


@dataclass(frozen=True)
class FenceSpec:
    """A vehicle's whole fence: inside every inclusion polygon, outside every exclusion one.

    No polygons (the empty fence) is no restriction.
    """

    polygons: tuple[FencePolygon, ...]

    @property
    def inclusions(self) -> tuple[FencePolygon, ...]:
        """The inclusion polygons (the vehicle must be inside all of them)."""
        return tuple(p for p in self.polygons if p.inclusion)

    @property
    def exclusions(self) -> tuple[FencePolygon, ...]:
        """The exclusion polygons (the vehicle must be outside every one)."""
        return tuple(p for p in self.polygons if not p.inclusion)


def encode_fence(spec: FenceSpec, home: GeodeticHome | None = None) -> list[MissionItemInt]:
    """MISSION_ITEM_INT fields (mission_type FENCE) for a fence, seq 0..N-1 across polygons.

    Each polygon is consecutive vertex items (inclusion 5001 or exclusion 5002), frame
    LOCAL_NED, param1 = the polygon's vertex count, param2 = inclusion group 0 (0 for
    exclusion vertices too), param3 = param4 = 0, x = north_m * 1e4, y = east_m * 1e4, z = 0;
    current = 0, autocontinue = 0. With a home: frame GLOBAL_RELATIVE_ALT_INT, x/y = the
    vertex's lat/lon (at home's altitude) * 1e7. Raises ValueError for a polygon of fewer than
    3 vertices or a vertex that is not finite or beyond +-214 km.
    """
    items: list[MissionItemInt] = []
    for k, polygon in enumerate(spec.polygons):
        count = len(polygon.vertices_enu_m)
        if count < FENCE_MIN_VERTICES:
            raise ValueError(f"fence polygon {k} has {count} vertices (at least 3)")
        command = FENCE_INCLUSION_COMMAND if polygon.inclusion else FENCE_EXCLUSION_COMMAND
        for v, (east_m, north_m) in enumerate(polygon.vertices_enu_m):
            what = f"fence polygon {k} vertex {v}"
            if home is None:
                frame = FENCE_FRAME
                x = _to_local_int(north_m, f"{what} north")
                y = _to_local_int(east_m, f"{what} east")
            else:
                frame = GLOBAL_WAYPOINT_FRAME
                x, y, _up = _to_global_ints(home, east_m, north_m, 0.0, what)
            items.append(
                MissionItemInt(
                    seq=len(items),
                    frame=frame,
                    command=command,
                    current=0,
                    autocontinue=0,
                    param1=float(count),
                    param2=float(FENCE_INCLUSION_GROUP),
                    param3=0.0,
                    param4=0.0,
                    x=x,
                    y=y,
                    z=0.0,
                    mission_type=FENCE_MISSION_TYPE,
                )
            )
    return items


def _check_fence_item(item: MissionItemInt, home: GeodeticHome | None) -> None:
    seq = item.seq
    if item.mission_type != FENCE_MISSION_TYPE:
        raise MissionItemError(
            R_INVALID,
            seq,
            f"mission_type {item.mission_type} in a fence (use {FENCE_MISSION_TYPE})",
        )
    if item.command not in (FENCE_INCLUSION_COMMAND, FENCE_EXCLUSION_COMMAND):
        raise MissionItemError(
            R_UNSUPPORTED,
            seq,
            f"fence command {item.command} is not supported (polygon vertices 5001/5002 only)",
        )
    if item.frame != FENCE_FRAME and not (home is not None and item.frame in FENCE_FRAMES):
        why = " without the vehicle's home" if item.frame in GLOBAL_FRAMES else ""
        use = f"{FENCE_FRAME}" + ("" if home is None else f" or {sorted(GLOBAL_FRAMES)}")
        raise MissionItemError(
            R_UNSUPPORTED_FRAME,
            seq,
            f"fence frame {item.frame} is not supported{why} (use frame {use})",
        )
    count = item.param1
    if not (math.isfinite(count) and count == math.floor(count) and count >= FENCE_MIN_VERTICES):
        raise MissionItemError(
            R_INVALID_PARAM1, seq, f"fence vertex count {count!r} is not an integer >= 3"
        )
    for value, result, name in (
        (item.param2, R_INVALID_PARAM2, "param2"),
        (item.param3, R_INVALID_PARAM3, "param3"),
        (item.param4, R_INVALID_PARAM4, "param4"),
        (item.z, R_INVALID_PARAM7, "z"),
    ):
        if not math.isfinite(value):
            raise MissionItemError(result, seq, f"fence {name} {value!r} is not finite")
    if item.command == FENCE_INCLUSION_COMMAND and item.param2 != FENCE_INCLUSION_GROUP:
        raise MissionItemError(
            R_INVALID_PARAM2,
            seq,
            f"inclusion group {item.param2:g} unsupported (use {FENCE_INCLUSION_GROUP})",
        )


def decode_fence(items: Sequence[MissionItemInt], home: GeodeticHome | None = None) -> FenceSpec:
    """The fence carried by a complete, ordered FENCE item list; raises MissionItemError.

    Checks: seq numbers 0..n-1 (INVALID_SEQUENCE), every item of mission_type FENCE (INVALID),
    polygon vertex commands only (UNSUPPORTED), frame LOCAL_NED or, with the vehicle's `home`,
    a global frame 0/3/5/6 (QGroundControl's fences; x/y = lat/lon * 1e7, z not used; lat/lon
    range and +-214 km as for waypoints: INVALID_PARAM5_X / PARAM6_Y) (UNSUPPORTED_FRAME), vertex
    count an integer >= 3 and equal on every item of a polygon, with exactly that many
    consecutive items of one command (INVALID_PARAM1), finite params and z (INVALID_PARAM2/3/4,
    PARAM7), inclusion group 0 (INVALID_PARAM2). The empty list is the empty fence.
    """
    for k, item in enumerate(items):
        if item.seq != k:
            raise MissionItemError(
                R_INVALID_SEQUENCE, item.seq, f"fence item at position {k} has seq {item.seq}"
            )
        _check_fence_item(item, home)
    polygons: list[FencePolygon] = []
    k = 0
    while k < len(items):
        first = items[k]
        count = int(first.param1)
        if k + count > len(items):
            raise MissionItemError(
                R_INVALID_PARAM1,
                first.seq,
                f"fence polygon of {count} vertices starting at item {first.seq} "
                f"has only {len(items) - k}",
            )
        vertices: list[tuple[float, float]] = []
        for item in items[k : k + count]:
            if item.command != first.command:
                raise MissionItemError(
                    R_INVALID_PARAM1,
                    item.seq,
                    f"fence polygon of {count} vertices starting at item {first.seq} "
                    f"changes command at item {item.seq} ({first.command} -> {item.command})",
                )
            if item.param1 != first.param1:
                raise MissionItemError(
                    R_INVALID_PARAM1,
                    item.seq,
                    f"fence vertex count {item.param1:g} differs from its polygon's "
                    f"{first.param1:g} (item {first.seq})",
                )
            if item.frame == FENCE_FRAME:
                vertices.append((item.y / LOCAL_XY_SCALE, item.x / LOCAL_XY_SCALE))
            else:
                assert home is not None  # _check_fence_item
                east_m, north_m, _up_m = _global_to_enu(item, home, None)
                vertices.append((east_m, north_m))
        polygons.append(
            FencePolygon(
                vertices_enu_m=tuple(vertices),
                inclusion=first.command == FENCE_INCLUSION_COMMAND,
            )
        )
        k += count
    return FenceSpec(polygons=tuple(polygons))
