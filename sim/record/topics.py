"""The flight record's topics: MCAP channel names, encodings and schemas (one table).

Topic names are the same strings as the zenoh keys they come from (raw channels) and as the
rerun entity paths of the same data (decoded channels), so that one name finds the data in
every tool. Every message's **log_time** is the run's epoch (UTC ns at its start, `epoch_ns`
in the `run` metadata record, the same for every file and segment of the run) plus simulated
time in nanoseconds since the run's start (t = 0 is the lockstep clock's first tick, the
ground station's gate; `RecoveredRecord.sim_time_ns` takes the epoch off): for a vehicle's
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
| `cdf/uav/<sysid>/pose` | `protobuf` | `foxglove.PoseInFrame` | LOCAL_POSITION_NED + ATTITUDE |
| `cdf/uav/<sysid>/attitude` | `json` | `cdf.Attitude` | roll, pitch, yaw (rad, ENU) |
| `cdf/uav/<sysid>/setpoint` | `protobuf` | `foxglove.PoseInFrame` | POSITION_TARGET_LOCAL_NED |
| `cdf/uav/<sysid>/setpoint_full` | `json` | `cdf.Setpoint` | position, velocity, accel |
| `cdf/uav/<sysid>/deviation` | `json` | `cdf.Deviation` | abs(r_i - r_i,HT) vs delta |
| `cdf/fleet/scene` | `protobuf` | `foxglove.SceneUpdate` | triangle, no-fly zones, people |
| `cdf/world/presence` | `protobuf` | `foxglove.Grid` | Pr(Human) on the scenario's bounds |
| `cdf/fleet/safety` | `json` | `cdf.Safety` | separation, lambdas, NFZ clearance |
| `cdf/events` | `protobuf` | `foxglove.Log` | STATUSTEXT, name = sysid |

**protobuf**: the Foxglove well-known types, encoded by foxglove-sdk (`foxglove.messages`);
the schema (encoding `protobuf`) is the type's FileDescriptorSet as the SDK gives it. Foxglove
and rerun's MCAP importer read them as data: `rerun mcap convert` turns the poses into
InstancePoses3D (translations, quaternions) and the events into TextLog. **json** (schema
encoding `jsonschema`): the project's own types `cdf.*`, for which no Foxglove type fits:
Foxglove opens them (plots of any field); rerun's importer keeps them as raw message blobs.
`decoded(message)` reads a message of either kind back as a dict.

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

import functools
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

RAW_ENCODING = "mavlink2"
CLOCK_ENCODING = "cdf.clock"
JSON_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROTOBUF_ENCODING = "protobuf"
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
    """One MCAP channel: topic, message encoding and (optional) schema name and schema: a
    JSON schema (a dict, schema encoding `jsonschema`) or a protobuf FileDescriptorSet (bytes,
    schema encoding `protobuf`)."""

    topic: str
    message_encoding: str
    schema_name: str = ""
    schema: dict[str, Any] | bytes | None = None

    @property
    def schema_encoding(self) -> str:
        if self.schema is None:
            return ""
        return PROTOBUF_ENCODING if isinstance(self.schema, bytes) else SCHEMA_ENCODING

    @property
    def schema_data(self) -> bytes:
        if self.schema is None:
            return b""
        return self.schema if isinstance(self.schema, bytes) else json.dumps(self.schema).encode()


@functools.cache
def foxglove_schema(name: str) -> bytes:
    """The FileDescriptorSet of the Foxglove well-known type `name` (e.g. "foxglove.Log"), as
    foxglove-sdk encodes it (the messages the recorder writes are encoded by the same SDK)."""
    import foxglove.messages as fm

    package, _, type_name = name.partition(".")
    cls = getattr(fm, type_name, None) if package == "foxglove" else None
    if cls is None:
        raise ValueError(f"not a Foxglove well-known type: {name!r}")
    schema = cls.get_schema()
    assert schema.encoding == PROTOBUF_ENCODING and schema.name == name
    return bytes(schema.data)


def _foxglove(topic: str, name: str) -> ChannelSpec:
    return ChannelSpec(topic, PROTOBUF_ENCODING, name, foxglove_schema(name))


# ---- JSON schemas of the project's own types (cdf.*) ----------------------------------------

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


def _custom(title: str, description: str, fields: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIME, **fields},
    }


ATTITUDE_SCHEMA = _custom(
    "cdf.Attitude",
    "ZYX Euler angles of one UAV (rad), body FLU in ENU (the paper's): roll as in ATTITUDE, "
    "pitch = -ATTITUDE.pitch (positive nose down), yaw from east to north",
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
        return _foxglove(topic, "foxglove.SceneUpdate")
    if topic == PRESENCE_TOPIC:
        return _foxglove(topic, "foxglove.Grid")
    if topic == SAFETY_TOPIC:
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Safety", SAFETY_SCHEMA)
    if topic == EVENTS_TOPIC:
        return _foxglove(topic, "foxglove.Log")
    leaf = topic.rsplit("/", 1)[-1]
    if leaf in ("pose", "setpoint"):
        return _foxglove(topic, "foxglove.PoseInFrame")
    if leaf == "attitude":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Attitude", ATTITUDE_SCHEMA)
    if leaf == "setpoint_full":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Setpoint", SETPOINT_SCHEMA)
    if leaf == "deviation":
        return ChannelSpec(topic, JSON_ENCODING, "cdf.Deviation", DEVIATION_SCHEMA)
    raise ValueError(f"not a decoded topic: {topic!r}")


# ---- reading the decoded channels back ------------------------------------------------------


class DecodedMessage(Protocol):
    """What `decoded` needs of a message (e.g. `sim.record.mcap_io.RecordedMessage`)."""

    @property
    def message_encoding(self) -> str: ...
    @property
    def schema_name(self) -> str: ...
    @property
    def data(self) -> bytes: ...


def decoded(message: DecodedMessage) -> dict[str, Any]:
    """A decoded channel's message as a dict (`decode_message`, the Foxglove types' schemas)."""
    return decode_message(message.message_encoding, message.schema_name, message.data)


def decode_message(
    message_encoding: str, schema_name: str, data: bytes, schema_data: bytes | None = None
) -> dict[str, Any]:
    """A decoded channel's message as a dict, whatever its encoding.

    `json`: the document. `protobuf`: decoded against its schema (schema_data: the channel's
    FileDescriptorSet as the file holds it; None: the Foxglove type's own, `foxglove_schema`),
    every field of the type by name (proto3 defaults for the absent ones, None for an absent
    message), google.protobuf.Timestamp and Duration as {"sec", "nsec"} (as Foxglove shows
    them, and as the JSON channels write them), enums as ints, bytes as bytes. Strict: a field
    the type does not have, a wrong wire type, bad UTF-8 or a truncated message raise
    ValueError (so that it doubles as the check that a message matches its schema)."""
    if message_encoding == JSON_ENCODING:
        doc = json.loads(data)
        if not isinstance(doc, dict):
            raise ValueError(f"{schema_name or 'json'}: not a JSON object")
        return doc
    if message_encoding != PROTOBUF_ENCODING:
        raise ValueError(f"not a decoded channel's encoding: {message_encoding!r}")
    types = _descriptor_types(foxglove_schema(schema_name) if schema_data is None else schema_data)
    if "." + schema_name not in types:
        raise ValueError(f"{schema_name}: not in its schema's FileDescriptorSet")
    return _decode(types, "." + schema_name, bytes(data))


@dataclass(frozen=True)
class _Field:
    name: str
    type: int  # FieldDescriptorProto.Type
    type_name: str  # fully qualified (".foxglove.Pose") for messages and enums
    repeated: bool


_WIRE_TYPE = {1: 1, 2: 5, 3: 0, 4: 0, 5: 0, 6: 1, 7: 5, 8: 0, 9: 2, 11: 2, 12: 2, 13: 0, 14: 0,
              15: 5, 16: 1, 17: 0, 18: 0}  # fmt: skip
"""Field type -> wire type (0 varint, 1 64-bit, 2 length-delimited, 5 32-bit; no groups)."""
_FIXED = {1: "<d", 2: "<f", 6: "<Q", 7: "<I", 15: "<i", 16: "<q"}
_TIME_TYPES = (".google.protobuf.Timestamp", ".google.protobuf.Duration")


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if i >= len(buf) or shift > 63:
            raise ValueError("truncated or overlong varint")
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, i
        shift += 7


def _wire(buf: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, value: int for varints, bytes otherwise) of a message."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value, i = buf[i : i + size], i + size
        elif wire == 2:
            size, i = _varint(buf, i)
            value, i = buf[i : i + size], i + size
        else:
            raise ValueError(f"unsupported wire type {wire}")
        if i > n or number == 0:
            raise ValueError("truncated message" if i > n else "field number 0")
        yield number, wire, value


@functools.lru_cache(maxsize=32)
def _descriptor_types(fds: bytes) -> dict[str, dict[int, _Field]]:
    """{".package.Message": {field number: field}} of a FileDescriptorSet (nested types too)."""
    types: dict[str, dict[int, _Field]] = {}

    def message(prefix: str, buf: bytes) -> None:
        name, fields, nested = "", [], []
        for number, wire, value in _wire(buf):  # DescriptorProto: 1 name, 2 field, 3 nested
            if wire == 2 and number == 1:
                name = value.decode()
            elif wire == 2 and number == 2:
                fields.append(value)
            elif wire == 2 and number == 3:
                nested.append(value)
        full = f"{prefix}.{name}"
        out = types[full] = {}
        for fb in fields:  # FieldDescriptorProto: 1 name, 3 number, 4 label, 5 type, 6 type_name
            f: dict[int, Any] = {n: v for n, _, v in _wire(fb)}
            type_name = f[6].decode() if 6 in f else ""
            if type_name and not type_name.startswith("."):
                raise ValueError(f"{full}: relative type name {type_name!r}")
            out[f[3]] = _Field(f[1].decode(), f[5], type_name, f.get(4) == 3)
        for nb in nested:
            message(full, nb)

    for number, wire, file in _wire(fds):  # FileDescriptorSet: 1 file
        if number != 1 or wire != 2:
            continue
        package, messages = "", []
        for n, w, value in _wire(file):  # FileDescriptorProto: 2 package, 4 message_type
            if w == 2 and n == 2:
                package = value.decode()
            elif w == 2 and n == 4:
                messages.append(value)
        for m in messages:
            message(f".{package}" if package else "", m)
    return types


def _signed(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def _value(types: dict[str, dict[int, _Field]], f: _Field, v: Any) -> Any:
    t = f.type
    if t in _FIXED:
        return struct.unpack(_FIXED[t], v)[0]
    if t in (3, 5, 14):  # int64, int32, enum: two's complement on 64 bits
        return _signed(v)
    if t in (4, 13):
        return v
    if t in (17, 18):  # zigzag
        return (v >> 1) ^ -(v & 1)
    if t == 8:
        return bool(v)
    if t == 9:
        return v.decode("utf-8")
    if t == 12:
        return bytes(v)
    if t == 11:
        return _decode(types, f.type_name, v)
    raise ValueError(f"{f.name}: unsupported field type {t}")


def _packed(f: _Field, buf: bytes) -> list[Any]:
    if f.type in _FIXED:
        return [x for (x,) in struct.iter_unpack(_FIXED[f.type], buf)]
    out, i = [], 0
    while i < len(buf):
        v, i = _varint(buf, i)
        out.append(_value({}, f, v))
    return out


def _default(f: _Field) -> Any:
    if f.repeated:
        return []
    if f.type == 11:
        return None
    return {8: False, 9: "", 12: b""}.get(f.type, 0.0 if f.type in (1, 2) else 0)


def _decode(types: dict[str, dict[int, _Field]], type_name: str, buf: bytes) -> dict[str, Any]:
    fields = types.get(type_name)
    if fields is None:
        raise ValueError(f"type {type_name} is not in the schema")
    out = {f.name: _default(f) for f in fields.values()}
    for number, wire, v in _wire(buf):
        f = fields.get(number)
        if f is None:
            raise ValueError(f"{type_name}: no field number {number} in the schema")
        expected = _WIRE_TYPE.get(f.type)
        if f.repeated and wire == 2 and expected != 2:
            out[f.name].extend(_packed(f, v))
            continue
        if wire != expected:
            raise ValueError(f"{type_name}.{f.name}: wire type {wire}, expected {expected}")
        value = _value(types, f, v)
        if f.repeated:
            out[f.name].append(value)
        else:
            out[f.name] = value
    if type_name in _TIME_TYPES:
        return {"sec": out["seconds"], "nsec": out["nanos"]}
    return out
