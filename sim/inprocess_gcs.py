"""The in-process ground station: a pure MAVLink sequencer for a `VehicleHost` in memory.

`sim run --in-process` has no bus and no MAVSDK; this is the ground side that talks to the
vehicles instead, in MAVLink bytes only (GCS system/component `fleet_wire.ids`, one
`MavlinkCodec`, so its frames carry one sequence as MAVSDK's do). It follows the gated
sequence of the bus run's ground station (`ground_station.fleet.procedure`, with the same
`gate_schedule`), so that both runs send the vehicles the same things at the same simulated
times:

1. at t = 0, the clock held (the bus run's gate): every mission uploaded with the mission
   protocol (MISSION_COUNT, then a MISSION_ITEM_INT for every MISSION_REQUEST_INT, until the
   vehicle's MISSION_ACK), downloaded back (MISSION_REQUEST_LIST, MISSION_COUNT,
   MISSION_REQUEST_INT / MISSION_ITEM_INT per item, MISSION_ACK) and compared item by item;
   with a fence (`GcsConfig.fence`: the bus ground station's own items,
   `ground_station.fleet.missions.flight_plan`), it goes to every vehicle the same way
   after the missions, every message carrying mission_type FENCE (as MAVSDK's
   MissionRaw.upload_geofence / download_geofence do on the bus: missions uploaded, fences
   uploaded, missions checked, fences checked); every vehicle armed
   (MAV_CMD_COMPONENT_ARM_DISARM), its take-off altitude set (PARAM_SET MIS_TAKEOFF_ALT = z,
   as MAVSDK's set_takeoff_altitude) and take-off commanded (MAV_CMD_NAV_TAKEOFF, NaN params:
   the vehicle climbs to MIS_TAKEOFF_ALT). The clock opens.
2. at the first gate step k1 (t_k1 = the take-off allowance): every vehicle must be in HOLD;
   CMD_START_MISSION_AT (start at t_k1 + start margin) to every vehicle.
3. at the second gate step k2 (the end of the plan plus the hold): every leader must report
   its mission complete (MISSION_CURRENT mission_state COMPLETE); MAV_CMD_NAV_LAND to every
   vehicle (`final_t_s` marks the moment, where the bus run records its final positions).
4. done once every vehicle's HEARTBEAT says disarmed and EXTENDED_SYS_STATE on the ground.

A GCS HEARTBEAT goes to every vehicle once per `heartbeat_period_s` of simulated time (the
same frame on every vehicle's link, as the bus routes a broadcast). Any failure (a refused
command or upload (a refused fence included; the reason ends with the vehicle's
STATUSTEXT), a mission or fence that differs when downloaded, a vehicle in FAILSAFE or silent for
`link_timeout_s`, not in HOLD at k1, leaders not done at k2, no answer) ends the sequence in
FAILED with a one-line reason; if the fleet was flying, every vehicle is commanded to land
(the bus run's `abort_flight`) and the sequence finishes once all are down.

The core has no clock and no host: the shell calls `receive(sysid, data, t_s)` with every
byte a vehicle sends, `poll(t_s, step)` for the frames to send now (destination sysid,
bytes; call it again after delivering them and feeding back the answers, until it returns
nothing) and `settle(t_s)` once nothing more will arrive at this time (answers are
immediate in memory: a request still unanswered then is a failure). `clock_open` says
whether the simulated clock may advance (False at the gate before take-off).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, VEHICLE_COMPONENT_ID
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    FrameStream,
    MavlinkCodec,
    MavlinkMessage,
    StatustextAssembler,
    encode_start_at,
    fleet_mode_name,
    frame_message_id,
)
from fleet_wire.mavlink import mav as _mav
from fleet_wire.mission_items import FENCE_MISSION_TYPE, R_ACCEPTED, MissionItemInt
from ground_station.fleet.missions import mission_differences
from ground_station.fleet.procedure import FLYING_PHASES, GateSchedule, Phase
from sim.errors import SimError

_NAN = math.nan
MISSION_MISSION_TYPE: int = _mav.MAV_MISSION_TYPE_MISSION
_WATCHED = frozenset(
    {
        _mav.MAVLINK_MSG_ID_HEARTBEAT,
        _mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        _mav.MAVLINK_MSG_ID_MISSION_CURRENT,
        _mav.MAVLINK_MSG_ID_COMMAND_ACK,
        _mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        _mav.MAVLINK_MSG_ID_MISSION_REQUEST,
        _mav.MAVLINK_MSG_ID_MISSION_ACK,
        _mav.MAVLINK_MSG_ID_MISSION_COUNT,
        _mav.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        _mav.MAVLINK_MSG_ID_PARAM_VALUE,
        _mav.MAVLINK_MSG_ID_STATUSTEXT,
    }
)
"""Message ids the sequencer decodes (chosen from the frame header; the 10 Hz streams of
positions, attitudes and setpoints are never parsed here)."""
TAKEOFF_ALTITUDE_PARAM = "MIS_TAKEOFF_ALT"


class GcsError(SimError):
    """A ground-station configuration that cannot be flown (base error of this module)."""


@dataclass(frozen=True)
class GcsConfig:
    """What the sequencer flies. Times in s of simulated time.

    sysids: every vehicle, leaders first; leader_sysids: the leaders (whose mission completion
    gates the landing); missions: each vehicle's MISSION_ITEM_INT list; z_m: take-off
    altitude above home (m); schedule: the gates (`ground_station.fleet.procedure.
    gate_schedule`); clock_period_s: the lockstep period the steps count (s);
    heartbeat_period_s: GCS HEARTBEAT period; link_timeout_s: a vehicle not heard this long
    after the gate opened is lost; land_timeout_s: from the land command to every vehicle
    down; fence: the fence items (mission_type FENCE) every vehicle is sent and must hold
    before the arming (empty: no fence transfer).
    """

    sysids: tuple[int, ...]
    leader_sysids: tuple[int, ...]
    missions: Mapping[int, tuple[MissionItemInt, ...]]
    z_m: float
    schedule: GateSchedule
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    land_timeout_s: float = 120.0
    fence: tuple[MissionItemInt, ...] = ()

    def __post_init__(self) -> None:
        if not self.sysids or len(set(self.sysids)) != len(self.sysids):
            raise GcsError(f"sysids: expected distinct system ids, got {self.sysids}")
        if not set(self.leader_sysids) <= set(self.sysids):
            raise GcsError(f"leader_sysids {self.leader_sysids} are not all in {self.sysids}")
        missing = [s for s in self.sysids if s not in self.missions]
        if missing:
            raise GcsError(f"missions: none for vehicles {missing}")
        if not (math.isfinite(self.z_m) and self.z_m > 0.0):
            raise GcsError(f"z_m: expected a take-off altitude > 0 m, got {self.z_m!r}")
        if not (math.isfinite(self.heartbeat_period_s) and self.heartbeat_period_s > 0.0):
            raise GcsError(f"heartbeat_period_s: expected > 0 s, got {self.heartbeat_period_s!r}")
        wrong = [i.seq for i in self.fence if i.mission_type != FENCE_MISSION_TYPE]
        if wrong:
            raise GcsError(f"fence: items {wrong} are not of mission_type FENCE")


@dataclass
class VehicleView:
    """What the ground side knows of one vehicle, from its frames only (NaN/None unheard).

    heard_t_s: simulated time of its last frame; mode: `fleet_wire.mavlink.fleet_mode_name`
    of its last HEARTBEAT; landed_state: MAV_LANDED_STATE of its last EXTENDED_SYS_STATE;
    mission_state: MISSION_CURRENT.mission_state; last_text: its last STATUSTEXT.
    """

    heard_t_s: float = _NAN
    mode: str = "?"
    armed: bool = False
    landed_state: int | None = None
    mission_state: int = 0
    last_text: str = ""

    @property
    def landed(self) -> bool:
        if self.landed_state is not None:
            return bool(self.landed_state == _mav.MAV_LANDED_STATE_ON_GROUND)
        return not self.armed

    @property
    def mission_complete(self) -> bool:
        return bool(self.mission_state == _mav.MISSION_STATE_COMPLETE)


@dataclass
class _Transfer:
    """One vehicle's download check of its mission or fence."""

    count: int = -1
    downloaded: list[MissionItemInt] = field(default_factory=list)


_REQUESTS = {
    "upload": "mission upload",
    "verify": "mission download",
    "fence_upload": "fence upload",
    "fence_verify": "fence download",
    "arm": "arm",
    "altitude": "take-off altitude (PARAM_SET MIS_TAKEOFF_ALT)",
    "takeoff": "take-off",
    "start_at": "start-at command",
    "land": "land",
}


class InProcessGroundStation:
    """The sequencer (see the module docstring): `receive`, `poll`, `settle`."""

    def __init__(self, config: GcsConfig) -> None:
        self.config = config
        self.phase = Phase.UPLOAD  # the bus ground station's phases; nothing to discover here
        self.failure: str | None = None
        self.views = {s: VehicleView() for s in config.sysids}
        self.start_at_s = _NAN
        """The mission start sent with CMD_START_MISSION_AT (NaN before)."""
        self.final_t_s = _NAN
        """Simulated time at which the land command was decided at k2 (the end of the hold)."""
        self.done_t_s = _NAN
        self._codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self._frames = FrameStream()
        self._parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in config.sysids}
        self._outbox: list[tuple[int, bytes]] = []
        self._awaiting: dict[int, str] = {}
        self._transfers = {s: _Transfer() for s in config.sysids}
        self._refusals: list[tuple[int, str, str, str]] = []
        """(sysid, request, result, the vehicle's STATUSTEXT) refused in the frames being
        received: failed once the whole answer is read, so that the vehicle's STATUSTEXT,
        sent just after its refusal, gives the reason."""
        self._texts = StatustextAssembler()
        self._heartbeats_sent = 0
        self._last_asked = ""
        self._started = False
        self._flying = False
        self._aborting = False
        self._land_t_s = _NAN
        self._t_s = 0.0

    # ---- state ---------------------------------------------------------------------------

    @property
    def finished(self) -> bool:
        """The sequence is over: DONE, or FAILED with the fleet on the ground (or never up)."""
        if self.phase is Phase.DONE:
            return True
        return self.phase is Phase.FAILED and (not self._flying or self._all_down())

    @property
    def clock_open(self) -> bool:
        """Simulated time may advance: the take-off has been commanded (the gate opened)."""
        return self._flying and not self.finished

    @property
    def landing_commanded(self) -> bool:
        return not math.isnan(self._land_t_s)

    def fail(self, reason: str) -> None:
        """End in FAILED with a one-line reason (the first failure wins); land if flying."""
        if self.phase in (Phase.DONE, Phase.FAILED):
            return
        self.failure = " ".join(reason.split())
        self.phase = Phase.FAILED
        self._awaiting.clear()
        if self._flying and not self._aborting:
            self._aborting = True
            self._land_t_s = self._t_s if math.isnan(self._land_t_s) else self._land_t_s
            for s in self.config.sysids:
                self._command(s, _mav.MAV_CMD_NAV_LAND)

    # ---- output --------------------------------------------------------------------------

    def _send(self, sysid: int, message: MavlinkMessage) -> None:
        self._outbox.append((sysid, self._codec.encode(message)))

    def _command(self, sysid: int, command: int, *params: float) -> None:
        p = [*params, *([_NAN] * (7 - len(params)))]
        self._send(
            sysid,
            _mav.MAVLink_command_long_message(sysid, VEHICLE_COMPONENT_ID, command, 0, *p),
        )

    def _broadcast_heartbeat(self) -> None:
        frame = self._codec.encode(
            _mav.MAVLink_heartbeat_message(
                _mav.MAV_TYPE_GCS, _mav.MAV_AUTOPILOT_INVALID, 0, 0, _mav.MAV_STATE_ACTIVE, 3
            )
        )
        self._outbox.extend((s, frame) for s in self.config.sysids)

    def _ask_all(self, what: str) -> None:
        """Send request `what` to every vehicle and wait for each answer."""
        comp = VEHICLE_COMPONENT_ID
        self._last_asked = what
        for s in self.config.sysids:
            self._awaiting[s] = what
            if what in ("upload", "fence_upload"):
                n = len(self._items(s, what))
                kind = _mission_type(what)
                self._send(s, _mav.MAVLink_mission_count_message(s, comp, n, kind))
            elif what in ("verify", "fence_verify"):
                self._transfers[s] = _Transfer()
                kind = _mission_type(what)
                self._send(s, _mav.MAVLink_mission_request_list_message(s, comp, kind))
            elif what == "arm":
                self._command(s, _mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
            elif what == "altitude":
                self._send(
                    s,
                    _mav.MAVLink_param_set_message(
                        s, comp, TAKEOFF_ALTITUDE_PARAM.encode(), float(self.config.z_m),
                        _mav.MAV_PARAM_TYPE_REAL32,
                    ),
                )  # fmt: skip
            elif what == "start_at":
                self._command(
                    s, CMD_START_MISSION_AT, *encode_start_at(self.start_at_s), 0.0, 0.0, 0.0, 0.0
                )
            elif what == "land":
                self._command(s, _mav.MAV_CMD_NAV_LAND)

    def poll(self, t_s: float, step: int) -> list[tuple[int, bytes]]:
        """Frames to send now, (destination sysid, bytes), at simulated time t_s, clock step
        `step` (0 at the gate)."""
        self._t_s = t_s
        cfg = self.config
        due = self._heartbeats_sent * cfg.heartbeat_period_s
        if t_s + 1e-9 >= due:
            self._broadcast_heartbeat()
            self._heartbeats_sent = math.floor(t_s / cfg.heartbeat_period_s + 1e-9) + 1
        if not self._started:
            self._started = True
            self._ask_all("upload")
        if self.phase in FLYING_PHASES:
            self._watch(t_s)
        phase = self.phase
        if phase is Phase.CLIMB and step >= cfg.schedule.k1:
            not_holding = [f"{s} {v.mode}" for s, v in self.views.items() if v.mode != "HOLD"]
            if not_holding:
                self.fail(f"not every vehicle in HOLD at t = {t_s:g} s ({', '.join(not_holding)})")
            else:
                self.start_at_s = cfg.schedule.start_at_s
                if step > cfg.schedule.k1:  # polled late: start soon after now, as the bus run
                    margin_s = cfg.schedule.start_at_s - cfg.schedule.t_k1_s
                    self.start_at_s = round(t_s + 10.0 * margin_s, 9)
                self.phase = Phase.START
                self._ask_all("start_at")
        elif phase is Phase.MISSION and step >= cfg.schedule.k2:
            late = [s for s in cfg.leader_sysids if not self.views[s].mission_complete]
            if late:
                self.fail(
                    f"leaders {','.join(map(str, late))} did not complete the mission by "
                    f"t = {t_s:g} s"
                )
            else:
                self.final_t_s = t_s
                self._land_t_s = t_s
                self.phase = Phase.LAND
                self._ask_all("land")
        elif phase in (Phase.LANDING, Phase.FAILED) and self._flying:
            if self._all_down():
                if phase is Phase.LANDING:
                    self.phase = Phase.DONE
                self.done_t_s = t_s
            elif (
                self.landing_commanded
                and t_s - self._land_t_s > cfg.land_timeout_s
                and phase is Phase.LANDING
            ):
                up = [s for s, v in self.views.items() if v.armed or not v.landed]
                self.fail(
                    f"vehicles {','.join(map(str, up))} not landed and disarmed within "
                    f"{cfg.land_timeout_s:g} s"
                )
        out, self._outbox = self._outbox, []
        return out

    def settle(self, t_s: float) -> None:
        """Nothing more arrives at t_s: a request still unanswered is a failure."""
        if self._awaiting and self.phase is not Phase.FAILED:
            waiting: dict[str, list[int]] = {}
            for s, what in self._awaiting.items():
                waiting.setdefault(what, []).append(s)
            what, ids = next(iter(waiting.items()))
            self.fail(
                f"no answer to the {_REQUESTS.get(what, what)} from vehicles "
                f"{','.join(map(str, ids))} at t = {t_s:g} s"
            )

    def _all_down(self) -> bool:
        return all(not v.armed and v.landed for v in self.views.values())

    def _watch(self, t_s: float) -> None:
        """Lost links and FAILSAFE while flying (before the landing)."""
        if self.phase in (Phase.LANDING, Phase.FAILED):
            return
        for s, v in self.views.items():
            age_s = t_s - v.heard_t_s if not math.isnan(v.heard_t_s) else math.inf
            if age_s > self.config.link_timeout_s:
                self.fail(f"vehicle {s} lost: no frame for {age_s:.1f} s")
                return
            if v.mode == "FAILSAFE":
                self.fail(f"vehicle {s} in FAILSAFE during {self.phase.value}")
                return

    # ---- input ---------------------------------------------------------------------------

    def receive(self, sysid: int, data: bytes, t_s: float) -> None:
        """Bytes vehicle `sysid` sent (telemetry or answers), at simulated time t_s."""
        view = self.views.get(sysid)
        if view is None or not data:
            return
        self._t_s = t_s
        buf, spans = self._frames.split(sysid, data)
        if not spans:
            return
        view.heard_t_s = t_s
        wanted = [buf[a:e] for a, e in spans if frame_message_id(buf, a) in _WATCHED]
        if not wanted:
            return
        for message in self._parsers[sysid].decode(b"".join(wanted)):
            if int(message.get_srcSystem()) == sysid:
                self._on_message(sysid, view, message)
        if self._refusals:
            refusals, self._refusals = self._refusals, []
            for s, what, result, text in refusals:
                why = f" ({text})" if text else ""
                self.fail(f"{_REQUESTS.get(what, what)} refused: vehicle {s}: {result}{why}")

    def _on_message(self, sysid: int, view: VehicleView, m: MavlinkMessage) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            view.mode = fleet_mode_name(int(m.custom_mode), int(m.system_status))
            view.armed = bool(int(m.base_mode) & _mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "EXTENDED_SYS_STATE":
            view.landed_state = int(m.landed_state)
        elif kind == "MISSION_CURRENT":
            view.mission_state = int(getattr(m, "mission_state", 0))
        elif kind == "STATUSTEXT":  # long texts come in chunks: whole ones count
            for text in self._texts.feed(sysid, m.text, int(m.id), int(m.chunk_seq)):
                view.last_text = text
                for k, (s, what, result, why) in enumerate(self._refusals):
                    if s == sysid and not why:  # the vehicle's reason, just after its refusal
                        self._refusals[k] = (s, what, result, text)
        elif _is_for_us(m):
            self._on_answer(sysid, view, kind, m)

    def _on_answer(self, sysid: int, view: VehicleView, kind: str, m: MavlinkMessage) -> None:
        what = self._awaiting.get(sysid)
        if what is None:
            return
        cfg = self.config
        if what in ("upload", "fence_upload"):
            if _type_of(m) != _mission_type(what):
                return  # an answer about the other mission type
            items = self._items(sysid, what)
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(m.seq)
                if 0 <= seq < len(items):
                    self._send(sysid, items[seq].to_message(sysid, VEHICLE_COMPONENT_ID))
            elif kind == "MISSION_ACK":
                if int(m.type) != R_ACCEPTED:
                    self._refused(sysid, what, f"MAV_MISSION_RESULT {int(m.type)}")
                    return
                self._answered(sysid)
        elif what in ("verify", "fence_verify"):
            if _type_of(m) != _mission_type(what):
                return
            tr = self._transfers[sysid]
            if kind == "MISSION_COUNT":
                tr.count = int(m.count)
                self._request_next(sysid, tr, what)
            elif kind == "MISSION_ITEM_INT" and int(m.seq) == len(tr.downloaded):
                tr.downloaded.append(MissionItemInt.from_message(m))
                self._request_next(sysid, tr, what)
        elif kind == "COMMAND_ACK":
            expected = {
                "arm": _mav.MAV_CMD_COMPONENT_ARM_DISARM,
                "takeoff": _mav.MAV_CMD_NAV_TAKEOFF,
                "start_at": CMD_START_MISSION_AT,
                "land": _mav.MAV_CMD_NAV_LAND,
            }.get(what)
            if expected is None or int(m.command) != expected:
                return
            result = int(m.result)
            if result != _mav.MAV_RESULT_ACCEPTED:
                self._refused(sysid, what, f"MAV_RESULT {result}")
                return
            self._answered(sysid)
        elif kind == "PARAM_VALUE" and what == "altitude":
            name = str(m.param_id).rstrip("\x00")
            if name != TAKEOFF_ALTITUDE_PARAM:
                return
            if abs(float(m.param_value) - cfg.z_m) > 1e-3:
                self._refused(sysid, what, f"{name} is {float(m.param_value):g}")
                return
            self._awaiting[sysid] = "takeoff"
            self._command(sysid, _mav.MAV_CMD_NAV_TAKEOFF)

    def _items(self, sysid: int, what: str) -> tuple[MissionItemInt, ...]:
        """The items request `what` transfers to (or checks on) vehicle `sysid`."""
        return self.config.fence if what.startswith("fence") else self.config.missions[sysid]

    def _request_next(self, sysid: int, tr: _Transfer, what: str) -> None:
        comp = VEHICLE_COMPONENT_ID
        kind = _mission_type(what)
        if len(tr.downloaded) < tr.count:
            self._send(
                sysid,
                _mav.MAVLink_mission_request_int_message(sysid, comp, len(tr.downloaded), kind),
            )
            return
        self._send(sysid, _mav.MAVLink_mission_ack_message(sysid, comp, R_ACCEPTED, kind))
        problems = mission_differences(self._items(sysid, what), tr.downloaded)
        if problems:
            name = "fence" if kind == FENCE_MISSION_TYPE else "mission"
            self.fail(f"{name} download check failed: vehicle {sysid}: {'; '.join(problems[:3])}")
            return
        self._answered(sysid)

    def _refused(self, sysid: int, what: str, result: str) -> None:
        """Vehicle `sysid` refused request `what`: the sequence fails once its answer has
        been read (with the STATUSTEXT it sends after the refusal, if any)."""
        self._awaiting.pop(sysid, None)
        self._refusals.append((sysid, what, result, ""))

    def _answered(self, sysid: int) -> None:
        """Vehicle `sysid` answered the phase's request; the next phase once all have."""
        self._awaiting.pop(sysid, None)
        if self._awaiting or self._refusals:
            return
        if self.config.fence and self.phase in (Phase.UPLOAD, Phase.VERIFY):
            fence_step = "fence_upload" if self.phase is Phase.UPLOAD else "fence_verify"
            if self._last_asked != fence_step:  # the missions went: now the fences
                self._ask_all(fence_step)
                return
        nxt = {
            Phase.UPLOAD: (Phase.VERIFY, "verify"),
            Phase.VERIFY: (Phase.ARM, "arm"),
            Phase.ARM: (Phase.TAKEOFF, "altitude"),
        }.get(self.phase)
        if nxt is not None:
            self.phase = nxt[0]
            self._ask_all(nxt[1])
        elif self.phase is Phase.TAKEOFF:
            self.phase = Phase.CLIMB
            self._flying = True
        elif self.phase is Phase.START:
            self.phase = Phase.MISSION
        elif self.phase is Phase.LAND:
            self.phase = Phase.LANDING


def _mission_type(what: str) -> int:
    """The mission_type of a transfer request ("upload", "fence_verify", ...)."""
    return FENCE_MISSION_TYPE if what.startswith("fence") else MISSION_MISSION_TYPE


def _type_of(m: MavlinkMessage) -> int:
    """mission_type of a mission-protocol message (an extension field: 0 when absent)."""
    return int(getattr(m, "mission_type", 0) or 0)


def _is_for_us(m: MavlinkMessage) -> bool:
    target = getattr(m, "target_system", 0)
    return int(target) in (0, GCS_SYSTEM_ID)


def gcs_config(
    sysids: Sequence[int],
    leader_sysids: Sequence[int],
    missions: Mapping[int, Sequence[MissionItemInt]],
    z_m: float,
    schedule: GateSchedule,
    fence: Sequence[MissionItemInt] = (),
) -> GcsConfig:
    """A GcsConfig with the default periods and timeouts."""
    return GcsConfig(
        sysids=tuple(sysids),
        leader_sysids=tuple(leader_sysids),
        missions={s: tuple(items) for s, items in missions.items()},
        z_m=float(z_m),
        schedule=schedule,
        fence=tuple(fence),
    )
