"""The in-memory link: the procedure's commands as MAVLink bytes to vehicles in memory.

`sim run --in-process` has no bus and no MAVSDK. Its ground station is the bus run's own
`ground_station.fleet.procedure.Procedure`, which decides every gate (take-off at t = 0 with
the clock held, HOLD check and start-at at k1, leaders complete and land at k2, done once
every vehicle is down, a failure lands the fleet); this link only executes its `Command`s
and reports `Observation`s, as `FleetLink` does on the bus. It speaks MAVLink only (GCS
system/component `fleet_wire.ids`, one `MavlinkCodec`, so its frames carry one sequence as
MAVSDK's do) through `deliver(sysid, frame, t_s) -> answer bytes`: the vehicle (a
`vehicle.host.VehicleHost` in memory) answers at once.

**Requests** go to every vehicle "in parallel", as `FleetLink.for_each` does with threads:
each vehicle's request is a small client (a generator of the frames it sends, fed the
answers) and the clients advance in rounds, one frame per vehicle per round, in system-id
order. The mission protocol, as MAVSDK's mission_raw speaks it:

- upload (mission_type MISSION, or FENCE for the fence): MISSION_COUNT, then a
  MISSION_ITEM_INT for every MISSION_REQUEST_INT, until the vehicle's MISSION_ACK;
- download check: MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_REQUEST_INT / MISSION_ITEM_INT
  per item, MISSION_ACK; the items compared with what was sent (NaN-equal);
- arm: MAV_CMD_COMPONENT_ARM_DISARM; take-off: PARAM_SET MIS_TAKEOFF_ALT = z (as MAVSDK's
  set_takeoff_altitude, checked on the PARAM_VALUE), then MAV_CMD_NAV_TAKEOFF with NaN
  parameters (the vehicle climbs to MIS_TAKEOFF_ALT); start: CMD_START_MISSION_AT; land:
  MAV_CMD_NAV_LAND; hold: MAV_CMD_DO_SET_MODE AUTO.LOITER (as MAVSDK's Action.hold).

A request still unanswered when no vehicle has anything more to answer fails for that
vehicle ("no answer"); a refusal's reason ends with the STATUSTEXT the vehicle sent with it.

**The clock** is the world's gate, in memory: `publish_pause(step)` / `publish_start()` as
on the bus; the shell (`sim.run.inprocess`) steps the vehicles while `clock_running` and reports
each step with `tick`, which holds the clock at the pause step (the tick says so:
`Observation.clock_paused`). Before the first tick the clock stands at t = 0 (no step yet).

**Wall time** does not exist in memory: the observations carry a modelled one
(`wall_s`): it passes with simulated time while the clock runs, and by `idle_wall_s` strides
(`idle`) while the clock is held and the procedure has nothing to do, so that the
procedure's wall-time limits (the HOLD wait at k1, the gate stall guard) end a held run
deterministically instead of spinning.

Link age is simulated time since a vehicle's last frame, as on the bus with a simulation.
A GCS HEARTBEAT goes to every vehicle once per `heartbeat_period_s` of simulated time (the
same frame on every vehicle's link, as the bus routes a broadcast).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, VEHICLE_COMPONENT_ID
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    PX4_AUTO_LOITER,
    PX4_MAIN_MODE_AUTO,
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
from ground_station.fleet.link import CommandOutcome
from ground_station.fleet.missions import mission_differences
from ground_station.fleet.procedure import (
    Command,
    FlightRecord,
    Observation,
    Procedure,
    VehicleView,
    execute_blocking,
)

_NAN = math.nan
MISSION_MISSION_TYPE: int = _mav.MAV_MISSION_TYPE_MISSION
TAKEOFF_ALTITUDE_PARAM = "MIS_TAKEOFF_ALT"
_POSITION_ID = _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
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
"""Message ids the link decodes (chosen from the frame header; the 10 Hz streams of
positions, attitudes and setpoints are not parsed, except a vehicle's last position when
its HEARTBEAT says FAILSAFE: the procedure then wants its down speed)."""

Deliver = Callable[[int, bytes, float], bytes]
"""deliver(sysid, frame, t_s) -> the bytes vehicle `sysid` answers at once (b"": none)."""

Client = Generator[MavlinkMessage | None, list[MavlinkMessage], str | None]
"""One vehicle's request: yields the next message to send (None: nothing, still waiting),
is sent the messages for the ground station in the vehicle's answer, returns None (done)
or the reason it failed."""


class MemoryLinkError(Exception):
    """A link configuration that cannot work (base error of this module)."""


@dataclass(frozen=True)
class MemoryLinkConfig:
    """sysids: every vehicle; heartbeat_period_s: the GCS HEARTBEAT period (simulated s);
    idle_wall_s: the modelled wall time one idle pass of a held clock takes (s);
    max_rounds: request rounds at one simulated time before the exchange counts as stuck;
    max_idle_passes: idle passes of a held clock before the ground station counts as stuck
    (far beyond every wall limit of the procedure, `ProcedureConfig.gate_timeout_s` 300 s,
    which ends a held run first)."""

    sysids: tuple[int, ...]
    heartbeat_period_s: float = 1.0
    idle_wall_s: float = 1.0
    max_rounds: int = 100_000
    max_idle_passes: int = 1_000

    def __post_init__(self) -> None:
        if not self.sysids or len(set(self.sysids)) != len(self.sysids):
            raise MemoryLinkError(f"sysids: expected distinct system ids, got {self.sysids}")
        for name in ("heartbeat_period_s", "idle_wall_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise MemoryLinkError(f"{name}: expected > 0 s, got {value!r}")


@dataclass
class MemoryVehicle:
    """What the link knows of one vehicle, from its frames only (NaN/None unheard).

    heard_t_s / heard_wall_s: simulated / modelled wall time of its last frame; heartbeat: a
    HEARTBEAT was heard; mode: `fleet_wire.mavlink.fleet_mode_name` of its last HEARTBEAT;
    landed_state: MAV_LANDED_STATE of its last EXTENDED_SYS_STATE; mission_state:
    MISSION_CURRENT.mission_state; position_frame: its last LOCAL_POSITION_NED frame (bytes,
    decoded only when wanted).
    """

    heard_t_s: float = _NAN
    heard_wall_s: float = _NAN
    heartbeat: bool = False
    mode: str = "?"
    armed: bool = False
    landed_state: int | None = None
    mission_state: int = 0
    position_frame: bytes | None = None
    texts: list[str] = field(default_factory=list)
    """Its STATUSTEXTs (whole texts), in order."""

    @property
    def landed(self) -> bool:
        if self.landed_state is not None:
            return bool(self.landed_state == _mav.MAV_LANDED_STATE_ON_GROUND)
        return not self.armed

    @property
    def mission_complete(self) -> bool:
        return bool(self.mission_state == _mav.MISSION_STATE_COMPLETE)


class MemoryLink:
    """The procedure's link to vehicles in memory (module docstring): the `CommandLink`
    requests, the clock gate, `receive`, `tick`, `idle`, `heartbeat`, `observe`."""

    def __init__(self, config: MemoryLinkConfig, deliver: Deliver) -> None:
        self.config = config
        self._deliver = deliver
        self.vehicles = {s: MemoryVehicle() for s in config.sysids}
        self._codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self._frames = FrameStream()
        self._parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in config.sysids}
        self._texts = StatustextAssembler()
        self._answers: dict[int, list[MavlinkMessage]] = {}
        self._heartbeats_sent = 0
        self.t_s = 0.0
        """Simulated time now (s)."""
        self.step: int | None = None
        """The clock's last step (None before the first tick)."""
        self.wall_s = 0.0
        """The modelled wall time (s, module docstring)."""
        self._tick_wall_s = _NAN
        self._running = False
        self._paused = False
        self._pause_step: int | None = None
        self.final_t_s = _NAN
        """Simulated time of the procedure's `record_final` (the end of the hold at k2)."""
        self.mission_window_s: tuple[float, float] | None = None
        self.frames_out = 0

    # ---- the clock -----------------------------------------------------------------------

    @property
    def clock_running(self) -> bool:
        """The shell may step the vehicles: started and not held at a pause step."""
        return self._running

    def publish_pause(self, step: int) -> None:
        """PauseRequest: hold the clock once it has ticked `step`."""
        self._pause_step = int(step)

    def publish_start(self) -> None:
        """StartRequest: let the clock run (to the pause step, if one is asked)."""
        self._running = True
        self._paused = False

    def tick(self, step: int, t_s: float) -> None:
        """The shell stepped the vehicles to `step`, simulated time t_s: the clock ticks (and
        holds there if it is the pause step); the modelled wall time passes with it."""
        self.wall_s += max(0.0, t_s - self.t_s)
        self.step = int(step)
        self.t_s = float(t_s)
        self._tick_wall_s = self.wall_s
        if self._pause_step is not None and step >= self._pause_step:
            self._running = False
            self._paused = True
            self._pause_step = None

    def idle(self) -> None:
        """The clock is held and the procedure has nothing to do: `idle_wall_s` of wall time."""
        self.wall_s += self.config.idle_wall_s

    # ---- frames --------------------------------------------------------------------------

    def heartbeat(self) -> None:
        """The GCS HEARTBEAT to every vehicle, if one is due at the current time."""
        period_s = self.config.heartbeat_period_s
        if self.t_s + 1e-9 < self._heartbeats_sent * period_s:
            return
        self._heartbeats_sent = math.floor(self.t_s / period_s + 1e-9) + 1
        frame = self._codec.encode(
            _mav.MAVLink_heartbeat_message(
                _mav.MAV_TYPE_GCS, _mav.MAV_AUTOPILOT_INVALID, 0, 0, _mav.MAV_STATE_ACTIVE, 3
            )
        )
        for s in self.config.sysids:
            self._send_frame(s, frame)

    def _send_frame(self, sysid: int, frame: bytes) -> None:
        self.frames_out += 1
        reply = self._deliver(sysid, frame, self.t_s)
        if reply:
            self.receive(sysid, reply)

    def receive(self, sysid: int, data: bytes) -> None:
        """Bytes vehicle `sysid` sent (telemetry or answers), at the current time."""
        v = self.vehicles.get(sysid)
        if v is None or not data:
            return
        buf, spans = self._frames.split(sysid, data)
        if not spans:
            return
        v.heard_t_s = self.t_s
        v.heard_wall_s = self.wall_s
        wanted: list[bytes] = []
        for a, e in spans:
            msg_id = frame_message_id(buf, a)
            if msg_id in _WATCHED:
                wanted.append(buf[a:e])
            elif msg_id == _POSITION_ID:
                v.position_frame = buf[a:e]
        if not wanted:
            return
        for m in self._parsers[sysid].decode(b"".join(wanted)):
            if int(m.get_srcSystem()) != sysid:
                continue
            kind = m.get_type()
            if kind == "HEARTBEAT":
                v.heartbeat = True
                v.mode = fleet_mode_name(int(m.custom_mode), int(m.system_status))
                v.armed = bool(int(m.base_mode) & _mav.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "EXTENDED_SYS_STATE":
                v.landed_state = int(m.landed_state)
            elif kind == "MISSION_CURRENT":
                v.mission_state = int(getattr(m, "mission_state", 0))
            elif kind == "STATUSTEXT":  # long texts come in chunks: whole ones count
                v.texts += self._texts.feed(sysid, m.text, int(m.id), int(m.chunk_seq))
            elif int(getattr(m, "target_system", 0)) in (0, GCS_SYSTEM_ID):
                self._answers.setdefault(sysid, []).append(m)

    def _down_speed_mps(self, v: MemoryVehicle) -> float:
        if v.position_frame is None:
            return _NAN
        parser = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        for m in parser.decode(v.position_frame):
            return float(m.vz)
        return _NAN

    def observe(self) -> Observation:
        """The procedure's snapshot of the fleet now (module docstring: times)."""
        views = {}
        for s, v in self.vehicles.items():
            heard = not math.isnan(v.heard_t_s)
            views[s] = VehicleView(
                heard=v.heartbeat,
                link_age_s=max(0.0, self.t_s - v.heard_t_s) if heard else math.inf,
                mode=v.mode,
                armed=v.armed,
                landed=v.landed,
                mission_complete=v.mission_complete,
                wall_age_s=max(0.0, self.wall_s - v.heard_wall_s) if v.heartbeat else 0.0,
                down_speed_mps=self._down_speed_mps(v) if v.mode == "FAILSAFE" else _NAN,
            )
        return Observation(
            wall_s=self.wall_s,
            epoch_s=self.wall_s,
            clock_step=self.step,
            clock_t_s=None if self.step is None else self.t_s,
            vehicles=views,
            simulated=True,
            clock_wall_age_s=self.wall_s - self._tick_wall_s,
            clock_paused=self._paused,
        )

    def all_down(self) -> bool:
        """Every vehicle reports disarmed and on the ground."""
        return all(not v.armed and v.landed for v in self.vehicles.values())

    # ---- requests (the `CommandLink` of `ground_station.fleet.procedure`) ---------------

    def _exchange(self, what: str, clients: Mapping[int, Client]) -> list[CommandOutcome]:
        """Advance every vehicle's client in rounds (module docstring) until all are done."""
        outcomes: dict[int, CommandOutcome] = {}
        sending: dict[int, MavlinkMessage | None] = {}
        for s, client in clients.items():
            sending[s] = next(client)
        for _ in range(self.config.max_rounds):
            if all(m is None for m in sending.values()):
                break
            for s, message in list(sending.items()):
                if message is None:
                    continue
                self._answers.pop(s, None)
                self._send_frame(s, self._codec.encode(message))
                answers = self._answers.pop(s, [])
                try:
                    sending[s] = clients[s].send(answers)
                except StopIteration as done:
                    del sending[s]
                    reason = done.value
                    outcomes[s] = CommandOutcome(s, reason is None, reason or "")
        for s in sending:  # waiting, and nobody has anything more to say at this time
            outcomes[s] = CommandOutcome(s, False, f"no answer to the {what} at t = {self.t_s:g} s")
            clients[s].close()
        return [outcomes[s] for s in clients]

    def _for_each(self, what: str, client: Callable[[int], Client]) -> list[CommandOutcome]:
        return self._exchange(what, {s: client(s) for s in self.config.sysids})

    def _said(self, sysid: int, since: int) -> str:
        """': <text>' of the first STATUSTEXT vehicle `sysid` sent after text `since`, else ''."""
        texts = self.vehicles[sysid].texts[since:]
        return f": {texts[0]}" if texts else ""

    def discover(self, timeout_s: float) -> float:
        """Every vehicle is in memory: nothing to find (the procedure saw their HEARTBEATs).
        Returns the wall time it took (0 s)."""
        return 0.0

    def _upload(self, sysid: int, items: Sequence[MissionItemInt], kind: int) -> Client:
        name = "fence" if kind == FENCE_MISSION_TYPE else "mission"
        since = len(self.vehicles[sysid].texts)
        answers = yield _mav.MAVLink_mission_count_message(
            sysid, VEHICLE_COMPONENT_ID, len(items), kind
        )
        while True:
            send: MavlinkMessage | None = None
            for m in answers:
                if _type_of(m) != kind:
                    continue  # an answer about the other mission type
                t = m.get_type()
                if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= int(m.seq) < len(items):
                    send = items[int(m.seq)].to_message(sysid, VEHICLE_COMPONENT_ID)
                elif t == "MISSION_ACK":
                    if int(m.type) != R_ACCEPTED:
                        said = self._said(sysid, since)
                        return f"{name} refused (MAV_MISSION_RESULT {int(m.type)}){said}"
                    return None
            answers = yield send

    def _download(self, sysid: int, sent: Sequence[MissionItemInt], kind: int) -> Client:
        name = "fence" if kind == FENCE_MISSION_TYPE else "mission"
        comp = VEHICLE_COMPONENT_ID
        count = -1
        got: list[MissionItemInt] = []
        answers = yield _mav.MAVLink_mission_request_list_message(sysid, comp, kind)
        while True:
            for m in answers:
                if _type_of(m) != kind:
                    continue
                t = m.get_type()
                if t == "MISSION_COUNT":
                    count = int(m.count)
                elif t == "MISSION_ITEM_INT" and int(m.seq) == len(got):
                    got.append(MissionItemInt.from_message(m))
            if count < 0:
                answers = yield None
            elif len(got) < count:
                answers = yield _mav.MAVLink_mission_request_int_message(
                    sysid, comp, len(got), kind
                )
            else:
                yield _mav.MAVLink_mission_ack_message(sysid, comp, R_ACCEPTED, kind)
                diff = mission_differences(list(sent), got)
                return f"downloaded {name} differs: {'; '.join(diff[:3])}" if diff else None

    def _command(self, sysid: int, command: int, *params: float) -> Client:
        """COMMAND_LONG `command` (missing parameters NaN), until its accepted COMMAND_ACK."""
        p = [*params, *([_NAN] * (7 - len(params)))]
        since = len(self.vehicles[sysid].texts)
        answers = yield _mav.MAVLink_command_long_message(
            sysid, VEHICLE_COMPONENT_ID, command, 0, *p
        )
        while True:
            for m in answers:
                if m.get_type() == "COMMAND_ACK" and int(m.command) == command:
                    result = int(m.result)
                    if result != _mav.MAV_RESULT_ACCEPTED:
                        return f"MAV_RESULT {_result_name(result)}{self._said(sysid, since)}"
                    return None
            answers = yield None

    def _takeoff(self, sysid: int, altitude_m: float) -> Client:
        answers = yield _mav.MAVLink_param_set_message(
            sysid, VEHICLE_COMPONENT_ID, TAKEOFF_ALTITUDE_PARAM.encode(), altitude_m,
            _mav.MAV_PARAM_TYPE_REAL32,
        )  # fmt: skip
        while True:
            values = [
                m for m in answers
                if m.get_type() == "PARAM_VALUE"
                and str(m.param_id).rstrip("\x00") == TAKEOFF_ALTITUDE_PARAM
            ]  # fmt: skip
            if values:
                break
            answers = yield None
        value = float(values[-1].param_value)
        if abs(value - altitude_m) > 1e-3:
            return f"take-off altitude not set: {TAKEOFF_ALTITUDE_PARAM} is {value:g}"
        return (yield from self._command(sysid, _mav.MAV_CMD_NAV_TAKEOFF))

    def upload_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]:
        return self._for_each(
            "mission upload", lambda s: self._upload(s, missions[s], MISSION_MISSION_TYPE)
        )

    def verify_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]:
        return self._for_each(
            "mission download", lambda s: self._download(s, missions[s], MISSION_MISSION_TYPE)
        )

    def upload_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]:
        return self._for_each("fence upload", lambda s: self._upload(s, fence, FENCE_MISSION_TYPE))

    def verify_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]:
        return self._for_each(
            "fence download", lambda s: self._download(s, fence, FENCE_MISSION_TYPE)
        )

    def arm(self) -> list[CommandOutcome]:
        return self._for_each(
            "arm", lambda s: self._command(s, _mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
        )

    def takeoff(self, altitude_m: float) -> list[CommandOutcome]:
        altitude = float(altitude_m)
        return self._for_each("take-off", lambda s: self._takeoff(s, altitude))

    def start_mission_at(self, start_at_s: float) -> list[CommandOutcome]:
        params = (*encode_start_at(start_at_s), 0.0, 0.0, 0.0, 0.0)
        return self._for_each(
            "start-at command", lambda s: self._command(s, CMD_START_MISSION_AT, *params)
        )

    def land(self) -> list[CommandOutcome]:
        return self._for_each("land", lambda s: self._command(s, _mav.MAV_CMD_NAV_LAND))

    def hold(self) -> list[CommandOutcome]:
        base = float(_mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        mode = (float(PX4_MAIN_MODE_AUTO), float(PX4_AUTO_LOITER))
        return self._for_each(
            "hold", lambda s: self._command(s, _mav.MAV_CMD_DO_SET_MODE, base, *mode)
        )


def _type_of(m: MavlinkMessage) -> int:
    """mission_type of a mission-protocol message (an extension field: 0 when absent)."""
    return int(getattr(m, "mission_type", 0) or 0)


def _result_name(result: int) -> str:
    entry = _mav.enums["MAV_RESULT"].get(result)
    return f"{result} {entry.name}" if entry is not None else str(result)


# ---- the shell: the procedure on the in-memory link ----------------------------------------


def procedure_turn(
    link: MemoryLink,
    procedure: Procedure,
    execute: Callable[[Command], Mapping[int, str]],
) -> bool:
    """Let the procedure act on the link's state now until it has nothing more to do:
    `update` on a fresh observation, every command executed in order (`execute` runs a
    blocking one and returns its failures; the non-blocking clock and bookkeeping commands
    are the link's own), each blocking outcome fed back with `on_result`. True if any
    command ran. The GCS HEARTBEAT goes out first when it is due."""
    link.heartbeat()
    acted = False
    while not procedure.finished:
        pending = procedure.update(link.observe())
        if not pending:
            break
        acted = True
        while pending:
            cmd, pending = pending[0], pending[1:]
            if cmd.name == "pause":
                link.publish_pause(cmd.step)
            elif cmd.name == "start":
                link.publish_start()
            elif cmd.name == "mission_window":
                link.mission_window_s = (cmd.start_at_s, cmd.end_s)
            elif cmd.name == "record_final":
                link.final_t_s = link.t_s
            elif cmd.blocking:
                failures = execute(cmd)
                procedure.update(link.observe())  # the latest state before the result
                pending = procedure.on_result(cmd, failures) + pending
    return acted


class MemoryShell:
    """The procedure on the in-memory link: what the ground station does at each moment the
    world (`sim.run.inprocess`, or a test) gives it, `turn()`: the procedure acts on what it has
    heard (`procedure_turn`, blocking requests through `execute_blocking` with these
    missions and fence); while the clock is held and it has nothing to do, modelled wall time
    passes (`MemoryLink.idle`) until it acts or fails. After a failure in the air every
    vehicle is commanded to land and the clock runs (the bus run's `abort_flight`).
    `flying`: the world must go on (the procedure runs, or failed with a vehicle still up)."""

    def __init__(
        self,
        link: MemoryLink,
        procedure: Procedure,
        missions: Mapping[int, Sequence[MissionItemInt]],
        fence: Sequence[MissionItemInt] = (),
    ) -> None:
        self.link = link
        self.procedure = procedure
        self.missions = missions
        self.fence = tuple(fence)
        self.record = FlightRecord()
        self.aborted = False
        """The fleet was commanded to land after a failure in the air."""

    def _execute(self, cmd: Command) -> dict[int, str]:
        p = self.procedure
        return execute_blocking(self.link, cmd, self.missions, self.fence, p.config, self.record)

    def turn(self) -> None:
        link, procedure = self.link, self.procedure
        for _ in range(link.config.max_idle_passes):
            acted = procedure_turn(link, procedure, self._execute)
            if procedure.finished or link.clock_running:
                break
            if not acted:
                link.idle()
        else:
            procedure.fail(f"the ground station did not act at t = {link.t_s:g} s")
        if procedure.failed_airborne and not self.aborted:
            self.aborted = True
            link.land()
            link.publish_start()

    @property
    def flying(self) -> bool:
        if not self.procedure.finished:
            return True
        return self.procedure.failure is not None and not self.link.all_down()
