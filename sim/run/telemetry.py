"""What the launcher learns from the bus alone: positions, modes, mission events (pure core).

The launcher's summary of a multi-process run is computed from the frames that crossed the
bus, never from inside the vehicles: `FleetTelemetry.feed(key, data)` takes every sample of
`cdf/mav/*/out` (vehicles' frames) and `cdf/mav/*/in` (what the ground station sent them),
cuts it into validated frames with one `fleet_wire.decoder.WireDecoder` (a stream per key;
garbage, bad checksums and unknown ids are skipped and counted in `wire`), and keeps

- the positions of LOCAL_POSITION_NED, converted to the paper frame and grouped by their
  time stamp (time_boot_ms: the vehicles share the simulated clock, so in lockstep all report
  at the same instants) into fleet samples by `ground_station.fleet_sampling.FleetSampler`
  (its eviction rule, with a wider window: `MAX_PENDING_GROUPS`);
- each vehicle's last HEARTBEAT (armed flag, PX4 custom mode, system status) and whether it
  ever reported MAV_STATE_CRITICAL (the failsafe);
- which leaders reported their mission complete (MISSION_CURRENT.mission_state);
- the common mission start time, read from the CMD_START_MISSION_AT commands the ground
  station sent.

Only those message ids are decoded; a position that is not finite or lies far off is dropped
and counted (`invalid_values`). With the fleet's signing key (`sim run --key-file`) every frame
must also verify on its key (`fleet_wire.signing.SignatureVerifier.verify_on_key`): a forged,
unsigned, replayed or misplaced frame reaches neither the figures nor the digest, and is
counted by verdict (`signing_dropped`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet_wire.bus import BusKeyError, parse_vehicle_key
from fleet_wire.decoder import LAYOUTS, WireDecoder, fields_dict
from fleet_wire.frames import ned_to_enu, plausible_position_m
from fleet_wire.mavlink import CMD_START_MISSION_AT, decode_start_at, mav
from fleet_wire.signing import OK, SignatureVerifier, SigningKey
from ground_station.fleet_sampling import FleetSampler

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


MAX_PENDING_GROUPS = 4096
"""Time stamps kept while waiting for every vehicle's position (`FleetSampler`'s
max_pending_stamps: 400 s of 10 Hz telemetry, so a vehicle whose frames reach the launcher
late still counts in the summary); beyond that the oldest incomplete group is dropped
(counted in `incomplete_groups`), so that positions stamped with ever new times (a fault, a
forgery) cannot grow memory without end."""


class FleetTelemetry:
    """Bus frames in; positions, modes and mission events of the fleet out (see module doc)."""

    def __init__(self, sysids: tuple[int, ...], key: SigningKey | None = None) -> None:
        self.sysids = sysids
        self._verifier = None if key is None else SignatureVerifier(key)
        self._index = {s: i for i, s in enumerate(sysids)}
        self.links = {s: VehicleLink() for s in sysids}
        self._decoder = WireDecoder()  # validated frames per key
        self.wire = self._decoder.counts
        self.invalid_values = 0
        """Valid frames with values that are not (a non-finite or far-off position)."""
        self._keys: dict[str, tuple[int, bool, frozenset[int], VehicleLink | None] | None] = {}
        self._sampler = FleetSampler(sysids, MAX_PENDING_GROUPS)
        self._t_s: list[float] = []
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
        sysid, out, wanted, link = route
        buf, frames = self._decoder.frames(key, data, wanted)
        digested = link.digested if link is not None else None
        verifier = self._verifier
        direction = "out" if out else "in"
        for f in frames:
            if verifier is not None:
                verdict = verifier.verify_on_key(buf[f.start : f.end], sysid, direction)
                if verdict != OK:  # a forgery or a replay: not the vehicle's (nor the GCS's)
                    continue
            msgid = f.message_id
            if digested is not None and msgid in _DIGESTED and f.version == 2:
                # message id and payload, not the header: sequence numbers count every
                # frame, answers to a ground station's requests included
                body = bytes(buf[f.start + 7 : f.start + 10 + buf[f.start + 1]])
                t_ms = int.from_bytes(body[3:7].ljust(4, b"\0"), "little")  # time_boot_ms
                digested.append((t_ms, body))
            if f.fields is None:
                continue
            m = fields_dict(LAYOUTS[msgid], f.fields)
            self.frames_seen += 1
            if out:
                self._on_vehicle_message(sysid, msgid, m)
            else:
                self._on_command(m)

    @property
    def signing_dropped(self) -> dict[str, int]:
        """With a key: frames refused, by verdict (`fleet_wire.signing.VERDICTS`, those
        met only); they reach neither the digest nor the figures. Empty without a key."""
        if self._verifier is None:
            return {}
        counts = self._verifier.counts.by_verdict
        return {v: n for v, n in counts.items() if v != OK and n}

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
            x, y, z = m["x"], m["y"], m["z"]
            if not plausible_position_m(x, y, z):
                self.invalid_values += 1
                return
            t_s = int(m["time_boot_ms"]) / 1000.0
            link.last_t_s = t_s
            sample = self._sampler.add(sysid, t_s, ned_to_enu(x, y, z))
            if sample is not None:
                self._t_s.append(sample.t_s)
                self._positions.append(sample.positions_enu_m)

    def _on_command(self, m: dict[str, Any]) -> None:
        if int(m["command"]) != CMD_START_MISSION_AT:
            return
        try:
            start = decode_start_at(m["param1"], m["param2"], m["param3"])
        except ValueError:
            return
        if math.isnan(self.mission_start_s):
            self.mission_start_s = start

    def telemetry_digest(self, until_ms: int | None = None) -> dict[str, Any]:
        """SHA-256 per vehicle of its periodic state messages (ids and payloads, in order).

        Only messages stamped up to the moment the last vehicle disarmed count: after that
        the world keeps ticking until the launcher stops it, for as long as wall time
        decides. Equal digests mean the same telemetry content (lockstep's determinism).
        until_ms: cut there instead (time_boot_ms), e.g. at the mission's end: the landing
        starts at the k2 gate, which a late pause request can miss by a few steps.
        """
        ends = [link.disarmed_at_ms for link in self.links.values()]
        cut = max(e for e in ends if e is not None) if any(e is not None for e in ends) else None
        if until_ms is not None:
            cut = until_ms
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
        """Time stamps at which some vehicle's position never arrived (pending or dropped)."""
        return self._sampler.pending_stamps + self._sampler.dropped_stamps

    def fleet_samples(self) -> tuple[FloatArray, FloatArray]:
        """(t_s (T,), positions_enu_m (T, N, 3)) of every complete fleet sample, in time order."""
        if not self._t_s:
            return np.zeros(0), np.zeros((0, len(self.sysids), 3))
        order = np.argsort(np.array(self._t_s), kind="stable")
        return np.array(self._t_s, dtype=np.float64)[order], np.stack(self._positions)[order]
