"""MAVLink 2 on the wire: the dialect, a connection-less codec, PX4 custom modes, fleet commands.

- Dialect: pymavlink's generated `common` dialect, MAVLink 2 (`pymavlink.dialects.v20.common`,
  re-exported here as `mav`). Both sides import it from here, so they agree on the message set.
- `MavlinkCodec`: packs decoded messages into MAVLink 2 frames for one (system, component) and
  parses frames back, with no socket; the bytes travel on zenoh or a UDP bridge.
- PX4 custom modes: a vehicle that declares MAV_AUTOPILOT_PX4 puts its flight mode into
  HEARTBEAT.custom_mode as PX4 does: main mode in bits 16..23, sub mode in bits 24..31. MAVSDK
  decodes it into its FlightMode, and DO_SET_MODE carries the same main/sub modes in param2/3.
- The fleet's one custom command, `CMD_START_MISSION_AT` (MAV_CMD_USER_1): start the uploaded
  mission at a common time of the shared clock (see `encode_start_at` for the layout).
- Framing: `split_frames` cuts a byte stream into whole MAVLink 1/2 frames by their headers
  (no decoding, no checksum), `FrameStream` keeps one such stream per key (bus key, socket),
  and the `frame_*` accessors read a frame's header fields and payload. Every reader of the
  bus (ground station link, launcher telemetry, recorder, rerun view) frames with these.
- Home and geodetic positions: `enu_to_geodetic` / `geodetic_to_enu` convert the paper frame
  (x east, y north, z up, metres from home) to latitude, longitude and altitude (WGS-84)
  exactly (through ECEF, no flat-earth approximation), for GLOBAL_POSITION_INT and
  HOME_POSITION. (They belong next to `fleet_wire.frames`; kept here to leave that file alone.)
"""

from __future__ import annotations

import math
import operator
import re
import struct
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any

import fastcrc
from pymavlink.dialects.v20 import common as mav

from fleet_wire.decoder import WireDecoder

__all__ = [
    "CMD_START_MISSION_AT",
    "MAVLINK1_HEADER",
    "MAVLINK1_MAGIC",
    "MAVLINK2_HEADER",
    "MAVLINK2_MAGIC",
    "PX4_AUTO_LAND",
    "PX4_AUTO_LOITER",
    "PX4_AUTO_MISSION",
    "PX4_AUTO_READY",
    "PX4_AUTO_RTL",
    "PX4_AUTO_TAKEOFF",
    "PX4_MAIN_MODE_AUTO",
    "TARGET_SYSTEM_OFFSETS",
    "FrameStream",
    "GeodeticHome",
    "MavlinkCodec",
    "MavlinkMessage",
    "StatustextSource",
    "decode_px4_custom_mode",
    "decode_start_at",
    "encode_px4_custom_mode",
    "encode_start_at",
    "enu_error_bound_m",
    "enu_to_geodetic",
    "f32",
    "frame_component_id",
    "frame_message_id",
    "frame_payload",
    "frame_sequence",
    "frame_system_id",
    "frame_target_system",
    "geodetic_step_m",
    "geodetic_to_enu",
    "mav",
    "split_frames",
    "statustext_messages",
]

MavlinkMessage = Any
"""A decoded pymavlink message (`mav.MAVLink_message` subclass); pymavlink has no type stubs."""

# PX4 custom main modes (px4_custom_mode.h) and AUTO sub modes used by the fleet.
PX4_MAIN_MODE_MANUAL = 1
PX4_MAIN_MODE_ALTCTL = 2
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_ACRO = 5
PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_STABILIZED = 7
PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

CMD_START_MISSION_AT: int = mav.MAV_CMD_USER_1
"""COMMAND_LONG/COMMAND_INT 31010: start the mission when the shared clock reads start_at_s."""

_START_AT_HIGH_S = 65536.0


def f32(value: float) -> float:
    """`value` rounded to the nearest float32, as it comes out of a MAVLink float field."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def encode_px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode: main in bits 16..23, sub in 24..31."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 main/sub modes are bytes, got {main_mode}/{sub_mode}")
    return (main_mode << 16) | (sub_mode << 24)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


FLEET_MODE_NAMES: dict[tuple[int, int], str] = {
    (PX4_MAIN_MODE_AUTO, PX4_AUTO_READY): "STANDBY",
    (PX4_MAIN_MODE_AUTO, PX4_AUTO_TAKEOFF): "TAKEOFF",
    (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER): "HOLD",
    (PX4_MAIN_MODE_AUTO, PX4_AUTO_MISSION): "MISSION",
    (PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND): "LAND",
}
"""The fleet's autopilot modes by their PX4 (main, sub) custom modes (fleet_wire/README.md);
AUTO.LOITER is STANDBY with MAV_STATE_STANDBY (`fleet_mode_name`)."""


def fleet_mode_name(custom_mode: int, system_status: int) -> str:
    """The autopilot mode a HEARTBEAT reports: STANDBY is AUTO.LOITER with MAV_STATE_STANDBY
    (on the ground, as PX4 shows it; AUTO.READY, which vehicles before this sent, still names
    STANDBY); FAILSAFE is HOLD (braking, holding) or LAND (landing) with MAV_STATE_CRITICAL."""
    main, sub = decode_px4_custom_mode(custom_mode)
    name = FLEET_MODE_NAMES.get((main, sub), f"PX4 {main}/{sub}")
    if name == "HOLD" and system_status == mav.MAV_STATE_STANDBY:
        return "STANDBY"
    if system_status == mav.MAV_STATE_CRITICAL and name in ("HOLD", "LAND"):
        return "FAILSAFE"
    return name


def encode_start_at(start_at_s: float) -> tuple[float, float, float]:
    """COMMAND params 1..3 of CMD_START_MISSION_AT for a start time on the shared clock.

    A float32 param cannot hold a clock reading exactly (epoch seconds need 31 bits), so the
    time is split: param1 = floor(t / 65536), param2 = floor(t) mod 65536 (whole seconds),
    param3 = t - floor(t) (fraction). Each part is exact in float32 for 0 <= t < 2^40 s, the
    fraction to 6e-8 s. Params 4..7 are unused (0 or NaN).
    """
    if not (math.isfinite(start_at_s) and 0.0 <= start_at_s < 2.0**40):
        raise ValueError(f"start time must be finite, 0 <= t < 2^40 s, got {start_at_s!r}")
    whole_s = math.floor(start_at_s)
    high = math.floor(whole_s / _START_AT_HIGH_S)
    return float(high), float(whole_s - high * _START_AT_HIGH_S), start_at_s - whole_s


def decode_start_at(param1: float, param2: float, param3: float) -> float:
    """The start time on the shared clock from CMD_START_MISSION_AT params 1..3 (seconds).

    Raises ValueError if the params are not a valid split (see `encode_start_at`).
    """
    values = (param1, param2, param3)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"start time params must be finite, got {values}")
    if param1 < 0 or param1 != math.floor(param1):
        raise ValueError(f"param1 must be a whole number >= 0, got {param1!r}")
    if not (0 <= param2 < _START_AT_HIGH_S) or param2 != math.floor(param2):
        raise ValueError(f"param2 must be a whole number 0..65535, got {param2!r}")
    if not 0.0 <= param3 < 1.0:
        raise ValueError(f"param3 must be a fraction 0 <= f < 1, got {param3!r}")
    return param1 * _START_AT_HIGH_S + param2 + param3


class MavlinkCodec:
    """MAVLink 2 framing for one (system id, component id), without a connection.

    `encode` packs a decoded message into a frame (assigning this sender's sequence numbers);
    `decode` parses any number of frames, possibly split across calls, and drops frames with a
    bad checksum, unknown ids and garbage (counted in `bad_frames`).
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.bad_frames = 0
        self._wire = WireDecoder()

    def encode(self, message: MavlinkMessage) -> bytes:
        """One MAVLink 2 frame carrying `message`, from this codec's system and component.

        Each frame takes the next sequence number (0..255, wrapping), as a link's sender does
        (pymavlink's pack() alone does not advance it; its send() would). The frame is
        pymavlink's own, byte for byte (`FrameLayout`: its payload struct, trailing-zero
        truncation, header and CRC, without its per-frame objects), and the message is left
        as pymavlink's pack() leaves it (its header names this sender and sequence number).
        """
        mav_ = self._mav
        seq = mav_.seq
        layout = _LAYOUTS.get(type(message))
        if layout is None:
            layout = _LAYOUTS[type(message)] = FrameLayout(type(message))
        frame = layout.frame(message, seq, self.system_id, self.component_id)
        mav_.seq = (seq + 1) % 256
        return frame

    def encode_all(self, messages: list[MavlinkMessage]) -> list[bytes]:
        """One frame per message, in order."""
        return [self.encode(m) for m in messages]

    def decode(self, data: bytes) -> list[MavlinkMessage]:
        """Decoded messages of the valid frames in `data` (and earlier partial data).

        Framing and validation are `fleet_wire.decoder.WireDecoder`'s (checksum, flags, known
        ids; garbage or a bad frame costs one byte of resynchronisation, never the valid frames
        after it: pymavlink's own stream parser, fed a stray magic byte with a long length,
        swallowed the frames behind it); each valid frame is then decoded by pymavlink.
        Invalid candidates (and frames pymavlink cannot decode) are counted in `bad_frames`.
        """
        wire = self._wire
        before = wire.counts.invalid
        buffer, frames = wire.frames(None, data)
        self.bad_frames += wire.counts.invalid - before
        out: list[MavlinkMessage] = []
        decode = self._mav.decode
        for f in frames:
            try:
                out.append(decode(bytearray(buffer[f.start : f.end])))
            except Exception:  # pymavlink's MAVError on a frame that passed the checks
                self.bad_frames += 1
        return out


# --- encoding: a message class's frame layout ----------------------------------------------


class FrameLayout:
    """How pymavlink packs one message class into an unsigned MAVLink 2 frame, precompiled.

    pymavlink's generated `pack()` builds the payload with the class's `unpacker` struct from
    its fields in wire order (`ordered_fieldnames`: an array field as its elements, a char
    field as its raw bytes `_<name>_raw`), then `_pack` strips the payload's trailing zero
    bytes (keeping at least one), prepends the 10-byte header and appends the CRC-16/MCRF4XX
    of header (without the magic), payload and the class's crc_extra, building a header
    object, a CRC object and two bytearrays per frame. `frame` does the same in one pass and
    gives the same bytes (`tests/contract/test_frame_layout.py` compares every message class
    of the dialect on random values); an out-of-range field raises struct.error as there.
    """

    __slots__ = ("_crc_extra", "_id_high", "_id_low", "_payload", "_values", "msg_id")

    def __init__(self, cls: type[MavlinkMessage]) -> None:
        self.msg_id: int = cls.id
        # (pymavlink lists fieldtypes in declaration order, array_lengths in wire order)
        kinds = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        wire = cls.ordered_fieldnames
        names = [f"_{name}_raw" if kinds[name] == "char" else name for name in wire]
        counts = [
            0 if kinds[name] == "char" else n
            for name, n in zip(wire, cls.array_lengths, strict=True)
        ]
        self._values: Callable[[MavlinkMessage], tuple[Any, ...]]
        if any(counts):
            spec = tuple(zip(names, counts, strict=True))

            def values(message: MavlinkMessage) -> tuple[Any, ...]:
                out: list[Any] = []
                for name, n in spec:
                    value = getattr(message, name)
                    if n:
                        out.extend(value[i] for i in range(n))
                    else:
                        out.append(value)
                return tuple(out)

            self._values = values
        elif len(names) == 1:
            one = operator.attrgetter(names[0])
            self._values = lambda message: (one(message),)
        else:
            self._values = operator.attrgetter(*names)
        self._payload: struct.Struct = cls.unpacker
        self._crc_extra = bytes((cls.crc_extra,))
        self._id_low, self._id_high = cls.id & 0xFFFF, cls.id >> 16

    def frame(self, message: MavlinkMessage, seq: int, system_id: int, component_id: int) -> bytes:
        """The frame of `message` with this header; sets the message's header, payload and
        CRC as pymavlink's pack() does."""
        payload = self._payload.pack(*self._values(message)).rstrip(b"\0") or b"\0"
        header = MAVLINK2_HEADER.pack(
            MAVLINK2_MAGIC, len(payload), 0, 0, seq, system_id, component_id,
            self._id_low, self._id_high,
        )  # fmt: skip
        body = header + payload
        crc = _crc16(body[1:] + self._crc_extra)
        frame = body + _CRC.pack(crc)
        message._header = mav.MAVLink_header(
            self.msg_id, 0, 0, len(payload), seq, system_id, component_id
        )
        message._payload = payload
        message._crc = crc
        message._msgbuf = bytearray(frame)
        return frame


_LAYOUTS: dict[type[MavlinkMessage], FrameLayout] = {}
_crc16 = fastcrc.crc16.mcrf4xx
_CRC = struct.Struct("<H")


# --- framing: whole frames out of a byte stream ---------------------------------------------

MAVLINK2_MAGIC = 0xFD
"""First byte (STX) of a MAVLink 2 frame."""
MAVLINK1_MAGIC = 0xFE
"""First byte (STX) of a MAVLink 1 frame."""
MAVLINK2_HEADER = struct.Struct("<BBBBBBBHB")
"""The 10-byte MAVLink 2 header: magic, payload length (bytes), incompat flags, compat flags,
seq, sysid, compid, msgid bits 0..15, msgid bits 16..23. `MAVLINK2_HEADER.unpack_from(buffer,
start)` reads every field of the frame at `start` in one call, which a hot loop that needs
several of them does faster than indexing the bytes one by one."""
MAVLINK1_HEADER = struct.Struct("<BBBBBB")
"""The 6-byte MAVLink 1 header: magic, payload length (bytes), seq, sysid, compid, msgid."""

_MAGIC_BYTES = re.compile(b"[\xfd\xfe]")


def split_frames(
    buffer: bytes | bytearray, start: int = 0
) -> tuple[list[tuple[int, int]], int, int]:
    """The whole MAVLink 1 and 2 frames in buffer[start:]: (spans, tail, skipped).

    `start` (0 <= start <= len(buffer)) is where the scan begins: a frame boundary, or any
    byte to resynchronise from.

    - spans: (first byte, one past the last byte) of every whole frame, in order; buffer[a:e]
      is the frame exactly as sent, header to checksum (and signature).
    - tail: index of the first byte not consumed. A partial frame at the end starts there:
      keep buffer[tail:] and put it in front of the stream's next bytes (`FrameStream` does).
      len(buffer) if nothing is left over.
    - skipped: how many bytes of buffer[start:tail] belong to no frame.

    Offsets and lengths are in bytes. Frames are delimited by their headers alone:
    - MAVLink 2 (first byte 0xFD): 10-byte header whose byte 1 is the payload length, the
      payload, a 2-byte checksum, and a 13-byte signature if incompat_flags (byte 2) has
      bit 0 (MAVLINK_IFLAG_SIGNED) set. incompat_flags with any other bit set does not start a
      frame (the spec has receivers drop such frames), which rejects most stray 0xFD bytes.
    - MAVLink 1 (first byte 0xFE): 6-byte header whose byte 1 is the payload length, the
      payload, a 2-byte checksum.
    A byte that does not start a frame is skipped, and the scan resumes at the next 0xFD or
    0xFE (resynchronisation). From a frame boundary the scan steps from frame to frame, so a
    magic byte inside a payload never starts a frame there.

    Checksums (CRC and signature) are not verified: the framer only delimits. The bytes go on
    to receivers that check them (pymavlink's parser in the vehicles and in `MavlinkCodec`,
    MAVSDK in the ground station), and the fleet's own readers of the bus (launcher,
    recorder, view) get frames from the fleet's own encoders over a reliable transport,
    cut only at frame boundaries or within frames, never corrupted. The price of not checking:
    after garbage, a stray magic byte with a plausible header is taken for a frame of up to
    280 bytes (and a partial one at the end waits for that many); scanning resumes after it.
    """
    # Hot path (every frame on the bus): literals instead of module constants, one bound
    # append; 12 = header 10 + checksum 2 (MAVLink 2), 8 = 6 + 2 (MAVLink 1), 13 = signature.
    # A header cut short at the end raises IndexError (cheaper than testing every frame's
    # header length): the frame starting at i waits for the rest.
    spans: list[tuple[int, int]] = []
    append = spans.append
    i = start
    n = len(buffer)
    skipped = 0
    try:
        while i < n:
            magic = buffer[i]
            if magic == 0xFD:
                end = i + 12 + buffer[i + 1]
                flags = buffer[i + 2]
                if flags:
                    if flags != 1:  # an incompat flag other than "signed": no frame start
                        i += 1
                        skipped += 1
                        continue
                    end += 13
            elif magic == 0xFE:
                end = i + 8 + buffer[i + 1]
            else:
                found = _MAGIC_BYTES.search(buffer, i)
                j = n if found is None else found.start()
                skipped += j - i
                i = j
                continue
            if end > n:
                break
            append((i, end))
            i = end
    except IndexError:
        pass
    return spans, i, skipped


def frame_message_id(frame: bytes | bytearray, start: int = 0) -> int:
    """Message id of the MAVLink 1 or 2 frame at frame[start] (read from its header)."""
    if frame[start] == MAVLINK2_MAGIC:
        return frame[start + 7] | (frame[start + 8] << 8) | (frame[start + 9] << 16)
    return frame[start + 5]


def frame_sequence(frame: bytes | bytearray, start: int = 0) -> int:
    """Sequence number (0..255) of the MAVLink 1 or 2 frame at frame[start]."""
    return frame[start + 4] if frame[start] == MAVLINK2_MAGIC else frame[start + 2]


def frame_system_id(frame: bytes | bytearray, start: int = 0) -> int:
    """Sender system id of the MAVLink 1 or 2 frame at frame[start]."""
    return frame[start + 5] if frame[start] == MAVLINK2_MAGIC else frame[start + 3]


def frame_component_id(frame: bytes | bytearray, start: int = 0) -> int:
    """Sender component id of the MAVLink 1 or 2 frame at frame[start]."""
    return frame[start + 6] if frame[start] == MAVLINK2_MAGIC else frame[start + 4]


def frame_payload(frame: bytes | bytearray, start: int = 0) -> bytes:
    """Payload of the MAVLink 1 or 2 frame at frame[start], as sent.

    MAVLink 2 trims trailing zero bytes off the payload: it may be shorter than the message's
    wire size (pad it with zeros before unpacking: `payload.ljust(size, b"\\0")`).
    """
    a = start + (10 if frame[start] == MAVLINK2_MAGIC else 6)
    return bytes(frame[a : a + frame[start + 1]])


def _target_offsets() -> dict[int, int]:
    """Byte offset of `target_system` in the payload, for every message id that has one.

    Computed from pymavlink's wire-order struct format (fields sorted by size), so it is the
    dialect's own layout.
    """
    out: dict[int, int] = {}
    for msgid, cls in mav.mavlink_map.items():
        names = list(cls.ordered_fieldnames)
        if "target_system" not in names:
            continue
        tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
        if len(tokens) != len(names):
            continue
        index = names.index("target_system")
        out[int(msgid)] = struct.calcsize("<" + "".join(n + t for n, t in tokens[:index]))
    return out


TARGET_SYSTEM_OFFSETS: Mapping[int, int] = _target_offsets()
"""Message id -> offset (bytes) of target_system in the payload, for the messages that
address a system."""


def frame_target_system(frame: bytes | bytearray, start: int = 0) -> int | None:
    """target_system of the frame at frame[start], or None if its message has none.

    MAVLink 2 trims trailing zero bytes of the payload: a target beyond the payload is 0.
    """
    offset = TARGET_SYSTEM_OFFSETS.get(frame_message_id(frame, start))
    if offset is None:
        return None
    header = 10 if frame[start] == MAVLINK2_MAGIC else 6
    return frame[start + header + offset] if offset < frame[start + 1] else 0


class FrameStream:
    """Whole frames out of byte streams that arrive in pieces, one stream per key.

    A key names one stream (a bus key such as `cdf/mav/3/out`, a socket, ...); its pieces may
    cut frames anywhere or carry several. `split(key, data)` puts the key's unconsumed tail
    in front of `data`, frames the result with `split_frames` and keeps the new tail (a
    partial frame) for the key's next piece; streams of different keys never mix.
    Bytes that start no frame are skipped and counted per key in `skipped_by_key`.
    """

    def __init__(self) -> None:
        self._tails: dict[Hashable, bytes] = {}
        self.skipped_by_key: dict[Hashable, int] = {}

    @property
    def skipped_bytes(self) -> int:
        """Bytes skipped so far (in no frame), every key together."""
        return sum(self.skipped_by_key.values())

    def pending_bytes(self, key: Hashable) -> int:
        """Bytes of `key`'s partial frame, held for its next piece."""
        return len(self._tails.get(key, b""))

    def split(self, key: Hashable, data: bytes) -> tuple[bytes, list[tuple[int, int]]]:
        """(buffer, spans): the key's tail and `data` joined, and its whole frames' spans.

        buffer[a:e] for (a, e) in spans are the frames completed by `data`, in order (the
        buffer is `data` itself when no tail was waiting: no copy on the common path).
        """
        tails = self._tails
        if tails:
            tail = tails.pop(key, None)
            if tail:
                data = tail + data
        spans, rest, skipped = split_frames(data)
        if rest < len(data):
            tails[key] = data[rest:]
        if skipped:
            self.skipped_by_key[key] = self.skipped_by_key.get(key, 0) + skipped
        return data, spans

    def feed(self, key: Hashable, data: bytes) -> list[bytes]:
        """The frames completed by `data` (and the key's earlier partial data), in order."""
        buffer, spans = self.split(key, data)
        return [buffer[a:e] for a, e in spans]


# --- geodetic positions (WGS-84) -------------------------------------------------------------

_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_B_M = _WGS84_A_M * (1.0 - _WGS84_F)
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)
_WGS84_EP2 = _WGS84_E2 / (1.0 - _WGS84_E2)


@dataclass(frozen=True)
class GeodeticHome:
    """The home position: latitude and longitude (degrees, WGS-84) and altitude (m AMSL).

    It is the origin of the paper frame and of LOCAL_POSITION_NED. (The altitude is treated as
    height above the ellipsoid for the conversion; the geoid offset is constant over the
    fleet's area and cancels out of every relative altitude.)
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latitude_deg) and -90.0 < self.latitude_deg < 90.0):
            raise ValueError(f"home latitude must be in (-90, 90) deg, got {self.latitude_deg}")
        if not (math.isfinite(self.longitude_deg) and -180.0 <= self.longitude_deg <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] deg, got {self.longitude_deg}")
        if not math.isfinite(self.altitude_m):
            raise ValueError(f"home altitude must be finite, got {self.altitude_m}")


def _geodetic_to_ecef(lat_rad: float, lon_rad: float, h_m: float) -> tuple[float, float, float]:
    sin_lat = math.sin(lat_rad)
    n_m = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * sin_lat * sin_lat)
    r_m = (n_m + h_m) * math.cos(lat_rad)
    return (
        r_m * math.cos(lon_rad),
        r_m * math.sin(lon_rad),
        (n_m * (1.0 - _WGS84_E2) + h_m) * sin_lat,
    )


def _ecef_to_geodetic(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """Heikkinen's closed form (exact to well below a millimetre near the Earth's surface)."""
    p_m = math.hypot(x_m, y_m)
    f_val = 54.0 * _WGS84_B_M**2 * z_m**2
    g_val = p_m**2 + (1.0 - _WGS84_E2) * z_m**2 - _WGS84_E2 * (_WGS84_A_M**2 - _WGS84_B_M**2)
    c_val = _WGS84_E2**2 * f_val * p_m**2 / g_val**3
    s_val = (1.0 + c_val + math.sqrt(c_val * c_val + 2.0 * c_val)) ** (1.0 / 3.0)
    k_val = s_val + 1.0 + 1.0 / s_val
    p_val = f_val / (3.0 * k_val * k_val * g_val * g_val)
    q_val = math.sqrt(1.0 + 2.0 * _WGS84_E2**2 * p_val)
    r0 = -(p_val * _WGS84_E2 * p_m) / (1.0 + q_val) + math.sqrt(
        0.5 * _WGS84_A_M**2 * (1.0 + 1.0 / q_val)
        - p_val * (1.0 - _WGS84_E2) * z_m**2 / (q_val * (1.0 + q_val))
        - 0.5 * p_val * p_m**2
    )
    u_val = math.hypot(p_m - _WGS84_E2 * r0, z_m)
    v_val = math.sqrt((p_m - _WGS84_E2 * r0) ** 2 + (1.0 - _WGS84_E2) * z_m**2)
    z0 = _WGS84_B_M**2 * z_m / (_WGS84_A_M * v_val)
    h_m = u_val * (1.0 - _WGS84_B_M**2 / (_WGS84_A_M * v_val))
    lat_rad = math.atan2(z_m + _WGS84_EP2 * z0, p_m)
    lon_rad = math.atan2(y_m, x_m)
    return lat_rad, lon_rad, h_m


def enu_to_geodetic(
    home: GeodeticHome, position_enu_m: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m AMSL) of a paper-frame position (m from home).

    The paper frame is the local tangent plane at home (x east, y north, z up); the conversion
    goes through ECEF and is exact (no flat-earth approximation).
    """
    lat0 = math.radians(home.latitude_deg)
    lon0 = math.radians(home.longitude_deg)
    x0, y0, z0 = _geodetic_to_ecef(lat0, lon0, home.altitude_m)
    east_m, north_m, up_m = position_enu_m
    sl, cl = math.sin(lat0), math.cos(lat0)
    so, co = math.sin(lon0), math.cos(lon0)
    dx = -so * east_m - sl * co * north_m + cl * co * up_m
    dy = co * east_m - sl * so * north_m + cl * so * up_m
    dz = cl * north_m + sl * up_m
    lat, lon, h_m = _ecef_to_geodetic(x0 + dx, y0 + dy, z0 + dz)
    return math.degrees(lat), math.degrees(lon), h_m


def geodetic_to_enu(
    home: GeodeticHome, latitude_deg: float, longitude_deg: float, altitude_m: float
) -> tuple[float, float, float]:
    """The paper-frame position (x east, y north, z up, m from home) of a geodetic position."""
    lat0 = math.radians(home.latitude_deg)
    lon0 = math.radians(home.longitude_deg)
    x0, y0, z0 = _geodetic_to_ecef(lat0, lon0, home.altitude_m)
    x1, y1, z1 = _geodetic_to_ecef(
        math.radians(latitude_deg), math.radians(longitude_deg), altitude_m
    )
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    sl, cl = math.sin(lat0), math.cos(lat0)
    so, co = math.sin(lon0), math.cos(lon0)
    east_m = -so * dx + co * dy
    north_m = -sl * co * dx - sl * so * dy + cl * dz
    up_m = cl * co * dx + cl * so * dy + sl * dz
    return east_m, north_m, up_m


def geodetic_step_m(latitude_deg: float, step_deg: float) -> tuple[float, float]:
    """(east m, north m) spanned by `step_deg` of longitude and of latitude at this latitude.

    The WGS-84 radii of curvature: north = M(lat) * step, east = N(lat) * cos(lat) * step
    (step in radians), with M = a (1 - e^2) / W^3 and N = a / W, W = sqrt(1 - e^2 sin^2 lat).
    At 42 deg N one 1e-7 deg step (MISSION_ITEM_INT's lat/lon unit) is 1.111 cm north and
    0.829 cm east.
    """
    lat_rad = math.radians(latitude_deg)
    sin_lat = math.sin(lat_rad)
    w_val = math.sqrt(1.0 - _WGS84_E2 * sin_lat * sin_lat)
    step_rad = math.radians(step_deg)
    north_m = _WGS84_A_M * (1.0 - _WGS84_E2) / w_val**3 * step_rad
    east_m = _WGS84_A_M / w_val * math.cos(lat_rad) * step_rad
    return east_m, north_m


def enu_error_bound_m(
    home: GeodeticHome,
    geodetic: tuple[float, float, float],
    errors: tuple[float, float, float],
) -> tuple[float, float, float]:
    """First-order bound of the paper-frame (east, north, up) error, m, at a geodetic position.

    `geodetic` is (latitude deg, longitude deg, altitude m), `errors` the largest absolute
    errors of the three (deg, deg, m). A latitude error moves the position along its own
    local north by (M + h) dlat, a longitude error along its local east by (N + h) cos(lat)
    dlon, an altitude error along its local up; each home axis gets the sum of their absolute
    projections onto it (the waypoint's tangent frame is turned against home's by the
    meridian convergence and the Earth's curvature, a few 1e-4 rad per km). The second-order
    terms are below 1e-12 m for errors of 1e-7 deg.
    """
    lat_deg, lon_deg, h_m = geodetic
    dlat_deg, dlon_deg, dh_m = errors
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sin_lat = math.sin(lat)
    w_val = math.sqrt(1.0 - _WGS84_E2 * sin_lat * sin_lat)
    m_m = _WGS84_A_M * (1.0 - _WGS84_E2) / w_val**3 + h_m
    n_m = (_WGS84_A_M / w_val + h_m) * math.cos(lat)

    def frame(phi: float, lam: float) -> tuple[tuple[float, float, float], ...]:
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        return ((-sl, cl, 0.0), (-sp * cl, -sp * sl, cp), (cp * cl, cp * sl, sp))

    east_p, north_p, up_p = frame(lat, lon)
    home_axes = frame(math.radians(home.latitude_deg), math.radians(home.longitude_deg))
    moves = (
        (north_p, m_m * math.radians(dlat_deg)),
        (east_p, n_m * math.radians(dlon_deg)),
        (up_p, dh_m),
    )
    bound = [
        math.fsum(abs(length * math.fsum(a * b for a, b in zip(axis, d, strict=True)))
                  for d, length in moves)
        for axis in home_axes
    ]  # fmt: skip
    return bound[0], bound[1], bound[2]


# --- STATUSTEXT -------------------------------------------------------------------------------

STATUSTEXT_CHUNK_CHARS = 50


def statustext_messages(severity: int, text: str, chunk_id: int) -> list[MavlinkMessage]:
    """STATUSTEXT messages carrying `text` (MAVLink 2 chunking for more than 50 characters).

    A text of up to 50 characters is one message with id 0. A longer one is split into
    50-character chunks that share `chunk_id` (1..65535, distinct for each long text) and count
    chunk_seq 0, 1, ...; a text whose length is a multiple of 50 ends with an empty chunk, as
    the spec requires, so the receiver knows it is complete. Non-ASCII characters become '?'.
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_CHUNK_CHARS:
        return [mav.MAVLink_statustext_message(severity, data, 0, 0)]
    if not 1 <= chunk_id <= 65535:
        raise ValueError(f"chunk id must be 1..65535, got {chunk_id}")
    chunks = [
        data[k : k + STATUSTEXT_CHUNK_CHARS] for k in range(0, len(data), STATUSTEXT_CHUNK_CHARS)
    ]
    if len(chunks[-1]) == STATUSTEXT_CHUNK_CHARS:
        chunks.append(b"")
    return [
        mav.MAVLink_statustext_message(severity, chunk, chunk_id, seq)
        for seq, chunk in enumerate(chunks)
    ]


class StatustextSource:
    """Builds STATUSTEXT messages for one sender, numbering its chunked texts 1, 2, ..."""

    def __init__(self) -> None:
        self._next_chunk_id = 1

    def __call__(self, severity: int, text: str) -> list[MavlinkMessage]:
        messages = statustext_messages(severity, text, self._next_chunk_id)
        if len(messages) > 1:
            self._next_chunk_id = self._next_chunk_id % 65535 + 1
        return messages


class StatustextAssembler:
    """The receiving side of STATUSTEXT chunking: whole texts from the chunks of any senders.

    `feed(sender, text, chunk_id, chunk_seq)` takes one STATUSTEXT (its `text` field as sent:
    up to 50 bytes, NUL-padded or trimmed) and returns the texts it completes (usually none
    or one). A message with id 0 is a whole text. The chunks of one text share a non-zero id
    per sender and count chunk_seq 0, 1, ...; the text is complete at the first chunk shorter
    than 50 characters (a text of a multiple of 50 ends with an empty chunk). A chunk that is
    not the next one expected (one was lost) ends the text collected so far with " [...]" and
    starts a new one (beginning "[...] " unless at chunk 0). At most `max_pending` texts wait
    for their next chunk; beyond that the oldest is dropped.
    """

    def __init__(self, max_pending: int = 256) -> None:
        self.max_pending = max_pending
        self._pending: dict[tuple[Hashable, int], tuple[int, list[str]]] = {}

    def feed(self, sender: Hashable, text: bytes | str, chunk_id: int, chunk_seq: int) -> list[str]:
        """The whole texts this message completes (see the class docstring)."""
        raw = text.encode("utf-8", "replace") if isinstance(text, str) else bytes(text)
        raw = raw.split(b"\0", 1)[0]
        part = raw.decode("utf-8", "replace")
        if chunk_id == 0:
            return [part]
        key = (sender, chunk_id)
        done: list[str] = []
        expected, parts = self._pending.pop(key, (0, []))
        if chunk_seq != expected:
            if parts:
                done.append("".join(parts) + " [...]")
            expected, parts = chunk_seq, ([] if chunk_seq == 0 else ["[...] "])
        parts.append(part)
        if len(raw) < STATUSTEXT_CHUNK_CHARS:
            done.append("".join(parts))
            return done
        self._pending[key] = (expected + 1, parts)
        while len(self._pending) > self.max_pending:
            del self._pending[next(iter(self._pending))]
        return done
