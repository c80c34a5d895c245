"""The flight record's topics: MCAP channel names, encodings and schemas (one table).

Topic names are the same strings as the zenoh keys they come from (raw channels) and as the
rerun entity paths of the same data (decoded channels), so that one name finds the data in
every tool. Every message's **log_time** is simulated time in nanoseconds since the run's
start (t = 0 is the lockstep clock's first tick, the ground station's gate): for a vehicle's
samples the send time the vehicle attached (`fleet_wire.bus`: in lockstep a vehicle publishes
the frames of step k after tick k, stamped t_k), for the others (a ground station has no
simulation clock; ticks, world) the `t_s` of the last `cdf/sim/clock` tick the recorder had
seen when the sample arrived; **publish_time** is wall time (ns since the Unix epoch) at
arrival.

| topic | message_encoding | schema | content |
|---|---|---|---|
| `cdf/mav/<sysid>/out` | `mavlink2` | none (id 0) | bus sample bytes, unchanged |
| `cdf/mav/<sysid>/in` | `mavlink2` | none (id 0) | bus sample bytes, unchanged |
| `cdf/sim/clock` | `cdf.clock` | none (id 0) | `fleet_wire.clock.ClockTick` bytes |
| `cdf/sim/world` | `json` | none (id 0) | `{"t_s", "people": [{"x_m", "y_m"}]}` |
| `cdf/uav/<sysid>/pose` | `json` | `foxglove.PoseInFrame` | LOCAL_POSITION_NED + ATTITUDE |
| `cdf/uav/<sysid>/attitude` | `json` | `cdf.Attitude` | roll, pitch, yaw (rad, ENU) |
| `cdf/uav/<sysid>/setpoint` | `json` | `foxglove.PoseInFrame` | POSITION_TARGET_LOCAL_NED |
| `cdf/uav/<sysid>/setpoint_full` | `json` | `cdf.Setpoint` | position, velocity, accel |
| `cdf/uav/<sysid>/deviation` | `json` | `cdf.Deviation` | abs(r_i - r_i,HT) vs delta |
| `cdf/fleet/scene` | `json` | `foxglove.SceneUpdate` | triangle, no-fly zones, people |
| `cdf/world/presence` | `json` | `foxglove.Grid` | Pr(Human) on the scenario's bounds |
| `cdf/fleet/safety` | `json` | `cdf.Safety` | separation, lambdas, NFZ clearance |
| `cdf/events` | `json` | `foxglove.Log` | STATUSTEXT, name = sysid |

**mavlink2**: a message's data is the bus sample's payload unchanged: one or more MAVLink 2
frames, which may be split or merged across messages exactly as on the bus; a reader runs one
stream parser per topic (concatenate the messages of a topic in order). No schema: the
MAVLink common dialect defines the frames.

Decoded channels built from one vehicle message (pose, attitude, setpoints) and the fleet
samples (safety, deviation) take their log_time from the message's own simulated time
(`time_boot_ms`, the report's t_s), not from the last tick: zenoh does not order an express
clock tick before frames another client published in reaction to it on every subscriber (a
recorder saw frames of step k before tick k in about 1 sample in 300), and the message's own
time makes the decoded channels exact and identical in every run. Events (STATUSTEXT carries
no time) take the time of the vehicle's last time-stamped message on the same key (the last
tick's before any), the scene the time stamp of a complete leader triangle (the clock's while
none has been heard), the presence grid the tick's.

Frame: "world" is the paper's frame (x east, y north, z up, m from the fleet's home).
Decoded timestamps (`timestamp` fields) are the vehicles' own `time_boot_ms` (simulated time).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

RAW_ENCODING = "mavlink2"
CLOCK_ENCODING = "cdf.clock"
JSON_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
WORLD_FRAME = "world"

CLOCK_TOPIC = "cdf/sim/clock"
WORLD_TOPIC = "cdf/sim/world"
SCENE_TOPIC = "cdf/fleet/scene"
PRESENCE_TOPIC = "cdf/world/presence"
SAFETY_TOPIC = "cdf/fleet/safety"
EVENTS_TOPIC = "cdf/events"


def pose_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/pose"


def attitude_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/attitude"


def setpoint_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/setpoint"


def setpoint_full_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/setpoint_full"


def deviation_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/deviation"


@dataclass(frozen=True)
class ChannelSpec:
    """One MCAP channel: topic, message encoding and (optional) schema name and JSON schema."""

    topic: str
    message_encoding: str
    schema_name: str = ""
    schema: dict[str, Any] | None = None

    @property
    def schema_data(self) -> bytes:
        return b"" if self.schema is None else json.dumps(self.schema).encode()


# ---- JSON schemas (Foxglove well-known types: same names and fields; custom: cdf.*) -----

_NUM: dict[str, Any] = {"type": "number"}
_TIME: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_VEC3: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {"x": _NUM, "y": _NUM, "z": _NUM},
}
_POINT3 = {**_VEC3, "title": "foxglove.Point3"}
_QUAT: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
}
_POSE: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Pose",
    "properties": {"position": _VEC3, "orientation": _QUAT},
}
_COLOR: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Color",
    "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM},
}

POSE_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
}
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {
            "type": "integer",
            "description": "0 UNKNOWN 1 DEBUG 2 INFO 3 WARNING 4 ERROR 5 FATAL",
            "oneOf": [{"const": v} for v in range(6)],
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
GRID_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Grid",
    "description": "A 2D grid of data",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": _POSE,
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": {
            "type": "object",
            "title": "foxglove.Vector2",
            "properties": {"x": _NUM, "y": _NUM},
        },
        "row_stride": {"type": "integer", "minimum": 0},
        "cell_stride": {"type": "integer", "minimum": 0},
        "fields": {
            "type": "array",
            "items": {
                "type": "object",
                "title": "foxglove.PackedElementField",
                "properties": {
                    "name": {"type": "string"},
                    "offset": {"type": "integer", "minimum": 0},
                    "type": {"type": "integer", "description": "7 FLOAT32, 8 FLOAT64"},
                },
            },
        },
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}
_POINTS = {"type": "array", "items": _POINT3}
_LINE: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.LinePrimitive",
    "properties": {
        "type": {"type": "integer", "description": "0 LINE_STRIP 1 LINE_LOOP 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": {"type": "boolean"},
        "points": _POINTS,
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
}
_TRIANGLES: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.TriangleListPrimitive",
    "properties": {
        "pose": _POSE,
        "points": _POINTS,
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
}
_SPHERE: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.SpherePrimitive",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
}
_ANY_ARRAY: dict[str, Any] = {"type": "array", "items": {"type": "object"}}
SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": _ANY_ARRAY,
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "title": "foxglove.SceneEntity",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": {**_TIME, "title": "duration"},
                    "frame_locked": {"type": "boolean"},
                    "metadata": _ANY_ARRAY,
                    "arrows": _ANY_ARRAY,
                    "cubes": _ANY_ARRAY,
                    "spheres": {"type": "array", "items": _SPHERE},
                    "cylinders": _ANY_ARRAY,
                    "lines": {"type": "array", "items": _LINE},
                    "triangles": {"type": "array", "items": _TRIANGLES},
                    "texts": _ANY_ARRAY,
                    "models": _ANY_ARRAY,
                },
            },
        },
    },
}


def _custom(title: str, description: str, fields: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIME, **fields},
    }


ATTITUDE_SCHEMA = _custom(
    "cdf.Attitude",
    "Euler angles of one UAV (rad): roll, pitch as sent in ATTITUDE, yaw from east to north",
    {"roll_rad": _NUM, "pitch_rad": _NUM, "yaw_rad": _NUM},
)
SETPOINT_SCHEMA = _custom(
    "cdf.Setpoint",
    "POSITION_TARGET_LOCAL_NED in the paper frame (ENU): m, m/s, m/s^2, rad",
    {"position_m": _VEC3, "velocity_m_s": _VEC3, "accel_m_s2": _VEC3, "yaw_rad": _NUM},
)
DEVIATION_SCHEMA = _custom(
    "cdf.Deviation",
    "Distance of one UAV from its plan position r_HT (m) during the mission, against delta",
    {"deviation_m": _NUM, "delta_m": _NUM},
)
SAFETY_SCHEMA = _custom(
    "cdf.Safety",
    "Fleet safety figures of one fleet sample (Theorem 1 quantities, m and dimensionless)",
    {
        "min_separation_m": _NUM,
        "required_separation_m": _NUM,
        "lambda1": _NUM,
        "lambda2": _NUM,
        "lambda_min": _NUM,
        "nfz_clearance_m": {"type": ["number", "null"]},
    },
)


def raw_channel(key: str) -> ChannelSpec:
    """The channel of a raw bus key (`cdf/mav/...` MAVLink, clock, world JSON)."""
    if key == CLOCK_TOPIC:
        return ChannelSpec(key, CLOCK_ENCODING)
    if key == WORLD_TOPIC:
        return ChannelSpec(key, JSON_ENCODING)
    return ChannelSpec(key, RAW_ENCODING)


def decoded_channel(topic: str) -> ChannelSpec:
    """The channel of a decoded topic (by its last path element)."""
    if topic == SCENE_TOPIC:
        return ChannelSpec(topic, JSON_ENCODING, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)
    if topic == PRESENCE_TOPIC:
        return ChannelSpec(topic, JSON_ENCODING, "foxglove.Grid", GRID_SCHEMA)
    if topic == SAFETY_TOPIC:
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Safety", SAFETY_SCHEMA)
    if topic == EVENTS_TOPIC:
        return ChannelSpec(topic, JSON_ENCODING, "foxglove.Log", LOG_SCHEMA)
    leaf = topic.rsplit("/", 1)[-1]
    if leaf in ("pose", "setpoint"):
        return ChannelSpec(topic, JSON_ENCODING, "foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA)
    if leaf == "attitude":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Attitude", ATTITUDE_SCHEMA)
    if leaf == "setpoint_full":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Setpoint", SETPOINT_SCHEMA)
    if leaf == "deviation":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Deviation", DEVIATION_SCHEMA)
    raise ValueError(f"not a decoded topic: {topic!r}")
