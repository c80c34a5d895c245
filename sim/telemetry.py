"""What the launcher learns from the bus alone: positions, modes, mission events (pure core).

The launcher's summary of a multi-process run is computed from the frames that crossed the
bus, never from inside the vehicles: `FleetTelemetry.feed(key, data)` takes every sample of
`cdf/mav/*/out` (vehicles' frames) and `cdf/mav/*/in` (what the ground station sent them),
cuts it into whole frames with one `fleet_wire.mavlink.FrameStream` (a stream per key), and
keeps

- the positions of LOCAL_POSITION_NED, converted to the paper frame and grouped by their
  time stamp (time_boot_ms: the vehicles share the simulated clock, so in lockstep all report
  at the same instants); a group holding every vehicle is one fleet sample;
- each vehicle's last HEARTBEAT (armed flag, PX4 custom mode, system status) and whether it
  ever reported MAV_STATE_CRITICAL (the failsafe);
- which leaders reported their mission complete (MISSION_CURRENT.mission_state);
- the common mission start time, read from the CMD_START_MISSION_AT commands the ground
  station sent.

Only those message ids are decoded (the id is read from the MAVLink 2 header first).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import common as mav

from fleet_wire.bus import BusKeyError, parse_vehicle_key
from fleet_wire.frames import ned_to_enu
from fleet_wire.mavlink import CMD_START_MISSION_AT, FrameStream, decode_start_at

FloatArray = npt.NDArray[np.float64]

_DIGESTED = frozenset(
    {
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_ATTITUDE,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    }
)
"""The periodic state messages whose payloads make a run's telemetry digest."""
_WANTED_OUT = frozenset(
    {
        mav.MAVLINK_MSG_ID_HEARTBEAT,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_MISSION_CURRENT,
    }
)
_WANTED_IN = frozenset({mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT})
_UNSEEN: Any = object()


@dataclass
class VehicleLink:
    """What the bus told about one vehicle (sysid)."""

    heartbeats: int = 0
    armed: bool = False
    custom_mode: int = 0
    system_status: int = 0
    ever_critical: bool = False
    mission_complete: bool = False
    last_t_s: float = math.nan
    digested: list[tuple[int, bytes]] = field(default_factory=list)
    disarmed_at_ms: int | None = None


_LAYOUTS = {
    cls.id: (cls.unpacker, tuple(cls.ordered_fieldnames))
    for cls in (
        mav.MAVLink_heartbeat_message,
        mav.MAVLink_local_position_ned_message,
        mav.MAVLink_mission_current_message,
        mav.MAVLink_command_long_message,
        mav.MAVLink_command_int_message,
    )
}
"""Wire layout (struct, field names in wire order) of the messages decoded here."""


def _decode_wanted(
    buffer: bytes, spans: list[tuple[int, int]], wanted: frozenset[int], link: VehicleLink | None
) -> list[tuple[int, dict[str, Any]]]:
    """(msgid, fields) of the frames (`fleet_wire.mavlink.split_frames` spans) whose message
    id is wanted, unpacked straight from the payload (zero-padded: MAVLink 2 trims trailing
    zeros); every other frame is skipped undecoded. MAVLink 1 frames are stepped over (the
    fleet speaks MAVLink 2; only an outside ground station on the bridge might send one).

    The frames came over a reliable bus from the fleet's own encoders, so the checksum is not
    recomputed here (the recorder keeps the raw bytes for any tool that wants to). With a
    link, the payloads of the digested messages (message id and payload, not the header:
    sequence numbers count every frame, answers to a ground station's requests included) are
    added to its digest.
    """
    found: list[tuple[int, dict[str, Any]]] = []
    digested = link.digested if link is not None else None
    for a, _ in spans:
        if buffer[a] != 0xFD:  # MAVLINK2_MAGIC (a literal: this loop sees every bus frame)
            continue
        msgid = buffer[a + 7] | (buffer[a + 8] << 8) | (buffer[a + 9] << 16)
        if msgid in wanted:
            unpacker, names = _LAYOUTS[msgid]
            payload_len = buffer[a + 1]
            if payload_len >= unpacker.size:
                values = unpacker.unpack_from(buffer, a + 10)
            else:
                values = unpacker.unpack(
                    buffer[a + 10 : a + 10 + payload_len].ljust(unpacker.size, b"\0")
                )
            found.append((msgid, dict(zip(names, values, strict=True))))
        if digested is not None and msgid in _DIGESTED:
            body = bytes(buffer[a + 7 : a + 10 + buffer[a + 1]])
            t_ms = int.from_bytes(body[3:7].ljust(4, b"\0"), "little")  # time_boot_ms first
            digested.append((t_ms, body))
    return found


class FleetTelemetry:
    """Bus frames in; positions, modes and mission events of the fleet out (see module doc)."""

    def __init__(self, sysids: tuple[int, ...]) -> None:
        self.sysids = sysids
        self._index = {s: i for i, s in enumerate(sysids)}
        self.links = {s: VehicleLink() for s in sysids}
        self._stream = FrameStream()
        self._keys: dict[str, tuple[int, bool, frozenset[int], VehicleLink | None] | None] = {}
        self._groups: dict[int, dict[int, tuple[float, float, float]]] = {}
        self._t_ms: list[int] = []
        self._positions: list[FloatArray] = []
        self.mission_start_s = math.nan
        self.frames_seen = 0

    def feed(self, key: str, data: bytes) -> None:
        """One bus sample (any split of frames) from key `cdf/mav/<sysid>/<in|out>`."""
        route = self._keys.get(key, _UNSEEN)
        if route is _UNSEEN:
            route = self._keys[key] = self._route(key)
        if route is None:
            return
        buf, spans = self._stream.split(key, data)
        if not spans:
            return
        sysid, out, wanted, link = route
        for msgid, fields in _decode_wanted(buf, spans, wanted, link):
            self.frames_seen += 1
            if out:
                self._on_vehicle_message(sysid, msgid, fields)
            else:
                self._on_command(fields)

    def _route(self, key: str) -> tuple[int, bool, frozenset[int], VehicleLink | None] | None:
        """(sysid, vehicle's own frames?, wanted ids, link to digest into) of a bus key; None
        for a key that is not a vehicle's."""
        try:
            sysid, direction = parse_vehicle_key(key)
        except BusKeyError:
            return None
        if direction == "out":
            return sysid, True, _WANTED_OUT, self.links.get(sysid)
        return sysid, False, _WANTED_IN, None

    def _on_vehicle_message(self, sysid: int, msgid: int, m: dict[str, Any]) -> None:
        link = self.links.get(sysid)
        if link is None:
            return
        if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            link.heartbeats += 1
            armed = bool(m["base_mode"] & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if link.armed and not armed and not math.isnan(link.last_t_s):
                link.disarmed_at_ms = round(link.last_t_s * 1000.0)
            link.armed = armed
            link.custom_mode = int(m["custom_mode"])
            link.system_status = int(m["system_status"])
            link.ever_critical |= link.system_status == mav.MAV_STATE_CRITICAL
        elif msgid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            link.mission_complete = m["mission_state"] == mav.MISSION_STATE_COMPLETE
        elif msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            t_ms = int(m["time_boot_ms"])
            link.last_t_s = t_ms / 1000.0
            group = self._groups.setdefault(t_ms, {})
            group[sysid] = ned_to_enu(m["x"], m["y"], m["z"])
            if len(group) == len(self.sysids):
                del self._groups[t_ms]
                self._t_ms.append(t_ms)
                self._positions.append(np.array([group[s] for s in self.sysids]))

    def _on_command(self, m: dict[str, Any]) -> None:
        if int(m["command"]) != CMD_START_MISSION_AT:
            return
        try:
            start = decode_start_at(m["param1"], m["param2"], m["param3"])
        except ValueError:
            return
        if math.isnan(self.mission_start_s):
            self.mission_start_s = start

    def telemetry_digest(self) -> dict[str, Any]:
        """SHA-256 per vehicle of its periodic state messages (ids and payloads, in order).

        Only messages stamped up to the moment the last vehicle disarmed count: after that
        the world keeps ticking until the launcher stops it, for as long as wall time
        decides. Equal digests mean the same telemetry content (lockstep's determinism).
        """
        ends = [link.disarmed_at_ms for link in self.links.values()]
        cut = max(e for e in ends if e is not None) if any(e is not None for e in ends) else None
        out: dict[str, Any] = {}
        for s, link in self.links.items():
            h = hashlib.sha256()
            n = 0
            for t_ms, body in link.digested:
                if cut is None or t_ms <= cut:
                    h.update(body)
                    n += 1
            out[str(s)] = {"sha256": h.hexdigest(), "messages": n, "until_ms": cut}
        return out

    @property
    def incomplete_groups(self) -> int:
        """Time stamps at which some vehicle's position never arrived."""
        return len(self._groups)

    def fleet_samples(self) -> tuple[FloatArray, FloatArray]:
        """(t_s (T,), positions_enu_m (T, N, 3)) of every complete fleet sample, in time order."""
        if not self._t_ms:
            return np.zeros(0), np.zeros((0, len(self.sysids), 3))
        order = np.argsort(np.array(self._t_ms), kind="stable")
        t = np.array(self._t_ms, dtype=np.float64)[order] / 1000.0
        return t, np.stack(self._positions)[order]
