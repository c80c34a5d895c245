"""The ground station's link to the fleet: one zenoh session and ONE MAVSDK instance.

MAVSDK sees the whole fleet through a single `raw://` connection: the bytes it receives are
passed in with `Mavsdk.pass_received_raw_bytes`, the bytes it sends come out of
`subscribe_raw_bytes_to_be_sent`. zenoh carries them (`fleet_wire.bus`):

- **uplink**: MAVSDK's outgoing bytes are cut into MAVLink frames (`fleet_wire.mavlink`'s
  `FrameStream`, MAVLink 1 and 2; a call may carry part of a frame or several) and routed by
  `OutgoingRouter`: a frame whose message has a `target_system` in 1..255 goes to
  `cdf/mav/<target>/in`; a frame with target 0 or without a target (HEARTBEAT, ...) goes to
  every vehicle of the plan. Frames travel unchanged (the exact bytes of each frame).
- **downlink**: the session subscribes `cdf/mav/*/out`, the clock `cdf/sim/clock` and the
  lockstep participants' liveliness tokens (a simulation is on the bus). zenoh's
  callbacks only put `(key, payload)` on a queue. One feeder thread, owned by the link, is
  the only caller of `pass_received_raw_bytes`: per key it cuts the stream into whole frames
  (so that two vehicles' partial frames never interleave inside MAVSDK's one parser), passes
  them to MAVSDK, and decodes the few messages the ground station watches itself, chosen by
  the message id in the frame header before any decoding: HEARTBEAT (link age, PX4 mode,
  armed), LOCAL_POSITION_NED (with its time_boot_ms, into the `FleetMonitor`),
  MISSION_CURRENT (item, mission state), EXTENDED_SYS_STATE (landed), STATUSTEXT (events).
  **Signing** (`ground_station.fleet.link_signing`, with the fleet key: `fly --key-file`):
MAVSDK does not sign, so the link layer does: every routed uplink frame is signed for the key
it is published on (link id = that vehicle's system id), and every frame read on
`cdf/mav/<s>/out` is verified (`verify_on_key(frame, s, "out")`) and stripped before MAVSDK,
the monitor, the supervision or the status see it; the others are dropped and counted
(`downlink_verifier`). Without a key nothing of this runs: frames travel as they are.
Clock ticks update the simulated time the link knows (`TelemetryState`): only the tick
  that follows the one it has (`fleet_wire.clock.ClockFollower`); a malformed, repeated,
  backward or far-future tick, or a stop tick for another step, is dropped and counted
  (`TelemetryState.ticks_rejected`), so that no stray tick fails the flight.

**Liveness** (`TelemetryState.link_age_s`): with a simulation on the bus (a clock ticked, or
lockstep participants hold their tokens) a vehicle's link age is simulated time since it
was last heard: it does not grow while the clock is held (the gate at t = 0 included), nor
while a loaded machine slows the whole run down, so CPU load alone never makes a vehicle
"lost". Wall time (`wall_age_s`) then serves only as a long stall guard (the procedure's
`stall_guard_wall_s`). Without a simulation (real vehicles) the age is wall time.

**Supervision** (`TelemetryState.supervisor`): every watched message and tick is also fed to
the live supervision; a confirmed fault closes the clock's gate from the feeder at once, and
while the mission is supervised the link paces the world (`FleetLink._pace`: a PaceLimit,
flow control beside the gate) so that what it reads is never more than `max_lag_steps`
behind the clock. The setpoint stream
(POSITION_TARGET_LOCAL_NED) is only timed from its frame headers, decoded only for a vehicle
whose status is in question.

Teardown (`close`), in an order that is clean at exit with MAVSDK 4.1: zenoh subscribers
undeclared, the feeder thread stopped and joined (no more `pass_received_raw_bytes`),
plugins destroyed in reverse order of creation, systems destroyed, the raw-bytes
subscription released, `Mavsdk.destroy()`, `Configuration.destroy()`, MAVSDK's log hook
released, then the zenoh publishers and the session. (The link holds no other MAVSDK
subscription: it decodes the telemetry it watches itself.)
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from fleet_wire.bus import (
    CLOCK_ENCODING,
    CLOCK_KEY,
    GROUND_STATION_ROLE,
    GROUND_STATION_TOKEN_KEY,
    MAVLINK_ENCODING,
    PACE_KEY,
    PARTICIPANT_ALL,
    PAUSE_KEY,
    START_KEY,
    VEHICLE_OUT_ALL,
    BusKeyError,
    parse_vehicle_key,
    participant_of,
    session_config,
    vehicle_in_key,
)
from fleet_wire.clock import (
    DEFAULT_PERIOD_S,
    NO_PACE_LIMIT,
    ClockFollower,
    ClockMessageError,
    ClockTick,
    PaceLimit,
    PauseRequest,
    StartRequest,
)
from fleet_wire.decoder import DecodedFrame, WireDecoder
from fleet_wire.frames import ned_to_enu
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    FrameStream,
    StatustextAssembler,
    encode_start_at,
    fleet_mode_name,
    frame_message_id,
    frame_target_system,
    mav,
)
from fleet_wire.mission_items import MissionItemInt
from ground_station.fleet.errors import LinkError
from ground_station.fleet.link_loss import LinkLossConfig, LossyChannel
from ground_station.fleet.link_signing import DownlinkVerifier, UplinkSigner
from ground_station.fleet.missions import from_mavsdk_items, mission_differences, to_mavsdk_items
from ground_station.fleet.retry import MAVSDK_DEFAULT_TIMEOUT_S, RetryPolicy, is_timeout
from ground_station.fleet.supervision import Fault, Supervisor
from ground_station.monitor import FleetMonitor

if TYPE_CHECKING:
    import zenoh

    from fleet_wire.bus_access import BusCredentials
    from fleet_wire.signing import SigningKey

# ---- MAVLink framing: fleet_wire.mavlink (split_frames, FrameStream, frame_* accessors) ----

_UPLINK = "uplink"
"""FrameStream key of MAVSDK's outgoing byte stream (one stream)."""


INCONSISTENT = "INCONSISTENT"
"""The result name of a download whose items are not seq 0..n-1 (asked again, as a TIMEOUT)."""


class InconsistentTransferError(LinkError):
    """A mission or fence download that came back with its items out of sequence."""


PING_ID: int = mav.MAVLINK_MSG_ID_PING


class OutgoingRouter:
    """Routes MAVSDK's outgoing bytes to the vehicles' `in` keys (pure).

    `sysids` are the plan's vehicles: broadcast frames (target 0 or no target) go to each,
    except PING requests. MAVSDK sends a broadcast PING (target 0: "every system answer")
    on behalf of each system it knows, about one every 6 s per system (measured:
    tests/contract/test_mavsdk_ping_routing.py); copied to all N vehicles, each answered by
    each, that is N^2 / 6 frames a second both ways (issue 15: 98.6% of the bus at 193
    UAVs). Each PING request goes to one vehicle instead, the vehicles in turn, so the PING
    traffic grows as N and every vehicle still answers one now and then (MAVSDK measures its
    latency from any answer; nothing else uses them).
    """

    def __init__(self, sysids: Sequence[int]) -> None:
        self._broadcast = tuple(vehicle_in_key(s) for s in sysids)
        self._next_ping = 0
        self.stream = FrameStream()
        """The framer of the outgoing bytes (`skipped_bytes`: bytes in no frame)."""

    def feed(self, data: bytes) -> list[tuple[str, bytes]]:
        """(key, frame) for every frame completed by `data`, in order."""
        out: list[tuple[str, bytes]] = []
        buf, spans = self.stream.split(_UPLINK, data)
        for a, e in spans:
            frame = buf[a:e]
            target = frame_target_system(buf, a)
            if target is not None and target != 0:
                out.append((vehicle_in_key(target), frame))
            elif frame_message_id(buf, a) == PING_ID and self._broadcast:
                out.append((self._broadcast[self._next_ping % len(self._broadcast)], frame))
                self._next_ping += 1
            else:
                out.extend((key, frame) for key in self._broadcast)
        return out


# ---- what the ground station watches (pure, guarded by one lock in the shell) -------------

WATCHED_IDS = frozenset(
    {
        mav.MAVLINK_MSG_ID_HEARTBEAT,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_MISSION_CURRENT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_STATUSTEXT,
    }
)
SETPOINT_ID = mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
"""The setpoint stream (10 Hz per vehicle): while the mission is supervised its arrival is
noted from the frame header alone (`TelemetryState.on_setpoint_seen`), and it is decoded
only for a vehicle whose status is in question (`Supervisor.wants_setpoint`)."""


@dataclass
class VehicleTelemetry:
    """What the ground station knows of one vehicle (NaN / None until heard)."""

    sysid: int
    heard_wall_s: float = math.nan
    heard_clock_s: float = math.nan
    heartbeat: bool = False
    mode: str = "?"
    armed: bool = False
    landed_state: int | None = None
    mission_seq: int = -1
    mission_total: int = -1
    mission_state: int = 0
    t_boot_s: float = math.nan
    position_enu_m: tuple[float, float, float] | None = None
    system_status: int = 0
    """HEARTBEAT system_status (MAV_STATE_*)."""
    down_speed_mps: float = math.nan
    """LOCAL_POSITION_NED vz (m/s, positive down)."""
    setpoint_enu_m: tuple[float, float, float] | None = None
    """The autopilot's last POSITION_TARGET_LOCAL_NED position (None: none heard)."""

    @property
    def landed(self) -> bool:
        """On the ground: EXTENDED_SYS_STATE says so, or (without it) disarmed."""
        if self.landed_state is not None:
            return bool(self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)
        return not self.armed

    @property
    def mission_complete(self) -> bool:
        return bool(self.mission_state == mav.MISSION_STATE_COMPLETE)


@dataclass(frozen=True)
class ClockState:
    """The simulation clock as last heard: step, t_s, whether a stop tick came, and
    whether the gate is closed after this step (a pause notice: commands sent now take
    effect at t_s)."""

    step: int
    t_s: float
    stop: bool
    wall_s: float
    paused: bool = False


@dataclass
class TelemetryState:
    """The link's view of the fleet: per-vehicle telemetry, the clock, the events.

    period_s: the world's lockstep period (simulated s per step): ticks at other times are
    dropped (`clock_follower`, `ticks_rejected`).
    """

    sysids: tuple[int, ...]
    monitor: FleetMonitor | None = None
    vehicles: dict[int, VehicleTelemetry] = field(default_factory=dict)
    clock: ClockState | None = None
    ticks: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)
    frames_in: int = 0
    participants: set[str] = field(default_factory=set)
    statustexts: StatustextAssembler = field(default_factory=StatustextAssembler)
    """Joins the 50-character chunks of long STATUSTEXTs into whole texts."""
    period_s: float = DEFAULT_PERIOD_S
    clock_follower: ClockFollower = field(init=False)
    """Which ticks count: only the one that follows (`fleet_wire.clock.ClockFollower`)."""
    supervisor: Supervisor | None = None
    """The live supervision (`ground_station.fleet.supervision`), fed with every watched
    message and tick; None: nothing is supervised."""
    pause_on_fault: bool = False
    """Close the clock's gate as soon as a fault is confirmed (the link's feeder does it:
    `fault_pause_due`), so that the fleet is held within a step or two of the detection."""
    fault_pause_due: bool = False
    gate_pause_step: int | None = None
    """The step of the gate's next pause (the landing gate k2) while supervised."""
    dropped_messages: int = 0
    """Watched messages with non-finite fields (dropped, never raised)."""

    @property
    def simulated(self) -> bool:
        """A simulation is on the bus: a clock ticked, or lockstep participants are present."""
        return self.clock is not None or bool(self.participants)

    def __post_init__(self) -> None:
        for s in self.sysids:
            self.vehicles.setdefault(s, VehicleTelemetry(s))
        self.clock_follower = ClockFollower(period_s=self.period_s)

    @property
    def ticks_rejected(self) -> dict[str, int]:
        """Clock ticks dropped, by reason (`fleet_wire.clock.REJECT_*`)."""
        return dict(self.clock_follower.rejected)

    @property
    def clock_s(self) -> float:
        """Simulated time (s) of the last tick (NaN before the first)."""
        return self.clock.t_s if self.clock is not None else math.nan

    def now_s(self, wall_s: float) -> float:
        """The clock time the supervision uses: the last tick's t_s, 0 while a simulation
        is on the bus but has not ticked yet, else (real vehicles) wall_s."""
        if self.clock is not None:
            return self.clock.t_s
        return 0.0 if self.simulated else wall_s

    def on_tick(self, tick: ClockTick, wall_s: float) -> bool:
        """A tick heard at wall time wall_s: True if it counts (the one that follows)."""
        if self.clock_follower.accept(tick) is None:
            return False
        self._take_tick(tick, wall_s)
        return True

    def on_tick_payload(self, payload: bytes, wall_s: float) -> bool:
        """A `cdf/sim/clock` sample: True if it is the tick that follows (else counted)."""
        tick = self.clock_follower.feed(payload)
        if tick is None:
            return False
        self._take_tick(tick, wall_s)
        return True

    def _take_tick(self, tick: ClockTick, wall_s: float) -> None:
        self.clock = ClockState(tick.step, tick.t_s, tick.stop, wall_s, tick.paused)
        self.ticks += 1
        self.supervise(wall_s)

    def supervise(self, wall_s: float) -> None:
        """The supervision's clock check (silence, setpoint gaps) at the current time."""
        if self.supervisor is not None:
            self._faults(self.supervisor.on_clock(self.now_s(wall_s)))

    def on_setpoint_seen(self, sysid: int, wall_s: float) -> None:
        """A setpoint frame of vehicle `sysid` arrived (not decoded): its stream is alive."""
        if self.supervisor is not None:
            self.supervisor.on_setpoint_seen(sysid, self.now_s(wall_s))

    def _faults(self, faults: list[Fault]) -> None:
        for f in faults:
            self.events.append(
                {
                    "t_s": f.detected_t_s,
                    "t_boot_s": None,
                    "wall_s": None,
                    "sysid": f.sysid,
                    "severity": int(mav.MAV_SEVERITY_CRITICAL),
                    "text": f"ground station: fault {f.cause}: {f.detail}",
                    "fault": f.as_dict(),
                }
            )
        if faults and self.pause_on_fault:
            self.fault_pause_due = True

    def on_message(self, sysid: int, message: Any, wall_s: float) -> None:
        """One decoded message from vehicle `sysid` (any message refreshes its link age)."""
        v = self.vehicles.get(sysid)
        if v is None:
            return
        v.heard_wall_s = wall_s
        v.heard_clock_s = self.clock_s if self.clock is not None else 0.0
        kind = message.get_type()
        sup = self.supervisor
        now_s = self.now_s(wall_s)
        if kind == "HEARTBEAT":
            v.heartbeat = True
            v.system_status = int(message.system_status)
            v.mode = fleet_mode_name(int(message.custom_mode), v.system_status)
            v.armed = bool(int(message.base_mode) & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if sup is not None:
                critical = v.system_status == mav.MAV_STATE_CRITICAL
                self._faults(
                    sup.on_heartbeat(sysid, now_s, v.mode, v.armed, critical, v.mission_complete)
                )
        elif kind == "LOCAL_POSITION_NED":
            t_s = int(message.time_boot_ms) / 1000.0
            x, y, z = float(message.x), float(message.y), float(message.z)
            if not all(math.isfinite(c) for c in (x, y, z)):
                self.dropped_messages += 1
                return
            enu = ned_to_enu(x, y, z)
            v.t_boot_s = t_s
            v.position_enu_m = enu
            v.down_speed_mps = float(message.vz)
            if sup is not None:
                self._faults(sup.on_position(sysid, now_s, v.down_speed_mps))
            if self.monitor is not None:
                self.monitor.add_position(sysid, t_s, enu)
                if sup is not None:
                    # per report, not per fleet sample: on a lossy link a complete fleet
                    # sample is rare, a vehicle's own report is enough for its deviation
                    dev = self.monitor.vehicle_deviation_m(sysid, t_s, enu)
                    if not math.isnan(dev):
                        self._faults(sup.on_deviation(now_s, {sysid: dev}))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            sp = ned_to_enu(float(message.x), float(message.y), float(message.z))
            v.setpoint_enu_m = sp
            if sup is not None:
                vel = ned_to_enu(float(message.vx), float(message.vy), float(message.vz))
                stamp_s = int(message.time_boot_ms) / 1000.0
                self._faults(sup.on_setpoint(sysid, now_s, stamp_s, sp, vel))
        elif kind == "MISSION_CURRENT":
            v.mission_seq = int(message.seq)
            v.mission_total = int(getattr(message, "total", -1))
            v.mission_state = int(getattr(message, "mission_state", 0))
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = int(message.landed_state)
            if sup is not None:
                on_ground = v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
                self._faults(sup.on_landed_state(sysid, now_s, on_ground))
        elif kind == "STATUSTEXT":
            texts = self.statustexts.feed(
                sysid, message.text, int(message.id), int(message.chunk_seq)
            )
            for text in texts:
                self.events.append(
                    {
                        "t_s": None if self.clock is None else self.clock.t_s,
                        "t_boot_s": None if math.isnan(v.t_boot_s) else v.t_boot_s,
                        "wall_s": round(wall_s, 3),
                        "sysid": sysid,
                        "severity": int(message.severity),
                        "text": text,
                    }
                )

    def link_age_s(self, sysid: int, wall_s: float) -> float:
        """Time since vehicle `sysid` was last heard; inf if never. With a simulation on
        the bus (`simulated`): simulated seconds, which do not pass while the clock is held
        (before the first tick the clock stands at t = 0, so the age is 0); without one:
        wall seconds."""
        v = self.vehicles[sysid]
        if math.isnan(v.heard_wall_s):
            return math.inf
        if self.simulated:
            now_s = self.clock.t_s if self.clock is not None else 0.0
            return max(0.0, now_s - v.heard_clock_s)
        return max(0.0, wall_s - v.heard_wall_s)

    def wall_age_s(self, sysid: int, wall_s: float) -> float:
        """Wall seconds since vehicle `sysid` was last heard; inf if never (the stall guard)."""
        v = self.vehicles[sysid]
        if math.isnan(v.heard_wall_s):
            return math.inf
        return max(0.0, wall_s - v.heard_wall_s)


# ---- the shell ------------------------------------------------------------------------------

_STOP = object()
_TOKEN = "<participant token>"


@dataclass(frozen=True)
class CommandOutcome:
    """Result of one MAVSDK request to one vehicle: ok, or the reason it failed."""

    sysid: int
    ok: bool
    reason: str = ""


class FleetLink:
    """One zenoh client session and one MAVSDK instance carrying the whole fleet.

    `open()` connects (zenoh endpoint `connect`), starts the feeder thread and MAVSDK;
    `close()` tears everything down (see the module docstring); use it as a context manager.
    `changed` is a condition notified whenever telemetry or the clock changes; hold it (it is
    the telemetry lock) to read `state`.
    """

    def __init__(
        self,
        sysids: Sequence[int],
        connect: str,
        monitor: FleetMonitor | None = None,
        *,
        open_timeout_s: float = 30.0,
        link_loss: LinkLossConfig | None = None,
        retry: RetryPolicy | None = None,
        key: SigningKey | None = None,
        credentials: BusCredentials | None = None,
        namespace: str | None = None,
    ) -> None:
        self.sysids = tuple(sysids)
        self.namespace = namespace
        """The fleet's bus key prefix (`fleet_wire.bus`); None: none."""
        self.credentials = credentials
        """The ground station's own on an authenticated bus (`fleet_wire.bus_access`; the
        session logs in with them); None: the plain bus."""
        self.uplink_signer = UplinkSigner(key) if key is not None else None
        """Signs what MAVSDK sends, per destination key (`link_signing`); None: no key,
        frames travel unsigned as MAVSDK built them."""
        self.downlink_verifier = DownlinkVerifier(key) if key is not None else None
        """Judges and strips what the vehicles send before anything else sees it; None: no
        key, frames are not judged."""
        self.retry = retry if retry is not None else RetryPolicy.for_link(link_loss)
        """How requests that MAVLink's own retries did not deliver are asked again
        (`ground_station.fleet.retry`)."""
        self.retries: dict[str, int] = {}
        """Requests asked again, by name (upload_mission, arm, ...), all vehicles."""
        self.retried_as_done: dict[str, int] = {}
        """Requests that failed but whose effect the vehicle showed (taken as done)."""
        self._retry_lock = threading.Lock()
        self.connect = connect
        self.open_timeout_s = open_timeout_s
        loss = link_loss or LinkLossConfig()
        self.downlink_loss: LossyChannel[tuple[DecodedFrame, bytes, int]] = LossyChannel(
            loss, stream=1
        )
        """Vehicles -> MAVSDK: frames lost below MAVSDK (`link_loss`; nothing by default),
        each with the system id of the vehicle key it was read on."""
        self.uplink_loss: LossyChannel[tuple[str, bytes]] = LossyChannel(loss, stream=2)
        """MAVSDK -> vehicles, per (vehicle key, frame)."""
        self.changed = threading.Condition()
        self.state = TelemetryState(self.sysids, monitor)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._router = OutgoingRouter(self.sysids)
        self._out_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._subscribers: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._feeder: threading.Thread | None = None
        self._mavsdk: Any = None
        self._config: Any = None
        self._raw_handle: Any = None
        self._systems: dict[int, Any] = {}
        self._plugins: list[Any] = []
        self.mission: dict[int, Any] = {}
        self.action: dict[int, Any] = {}
        self.direct: dict[int, Any] = {}
        self.frames_out = 0
        self.feeder_error: str | None = None
        self.max_lag_steps = 4
        """Pacing (see `_pace`): while the mission is supervised with the clock gate, the
        world may run at most this many steps ahead of the telemetry the link has read."""
        self.pace_margin_steps = 1
        """The limit is raised once the world (as heard) is this close to it: a new limit
        every few steps, not at every tick (each one wakes the world and is recorded)."""
        self.pace_limit_updates = 0
        """How many PaceLimits the link published (`_pace`)."""
        self._pace_limit: int | None = None
        self.max_lag_seen_steps = 0
        """The largest lag (steps) of the telemetry read behind the world's clock, while
        supervised."""
        self.fault_world_step: int | None = None
        """The world's step (as last heard by zenoh) when a fault closed the gate."""
        self._world_step = 0
        self.wire_decoder = WireDecoder()
        """The downlink's validating decoder (fed by the feeder thread only); its `counts`
        are the invalid frames and bytes the vehicles' keys carried."""
        self._logging = False
        self._quiet = False

    # -- lifecycle ------------------------------------------------------------------------

    def __enter__(self) -> FleetLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Connect to the bus, start MAVSDK and the feeder thread."""
        import zenoh
        from mavsdk import ComponentType, Configuration, Mavsdk

        config = session_config(
            mode="client",
            connect=(self.connect,),
            role=GROUND_STATION_ROLE,
            namespace=self.namespace,
        )
        config.insert_json5("connect/timeout_ms", json.dumps(int(self.open_timeout_s * 1000)))
        if self.credentials is not None:
            from fleet_wire.bus_access import client_auth_config, insert_config

            insert_config(config, client_auth_config(self.credentials))
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise LinkError(
                f"--connect {self.connect}: cannot reach the zenoh router within "
                f"{self.open_timeout_s:g} s (or another ground station is on that bus"
                + (")" if self.credentials is None else ", or it refused the credentials)")
            ) from exc
        from mavsdk.logging import LogLevel, log_subscribe

        # MAVSDK's debug and info lines (one per STATUSTEXT) are dropped; warnings stay,
        # except while it is set up and torn down (`_quiet`: a heartbeat it cannot send
        # then is not news).
        log_subscribe(lambda level, _msg, _file, _line: bool(level < LogLevel.WARN or self._quiet))
        self._logging = True
        self._config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._quiet = True  # its warning about subscribing before the connection exists
        self._mavsdk = Mavsdk(self._config)
        # Subscribe before adding the connection: a heartbeat sent in between would fail.
        self._raw_handle = self._mavsdk.subscribe_raw_bytes_to_be_sent(self._on_mavsdk_bytes)
        self._mavsdk.add_any_connection("raw://")
        self._quiet = False
        self._feeder = threading.Thread(target=self._feed_loop, name="mavlink-feeder")
        self._feeder.start()
        session = self._session
        for key in (VEHICLE_OUT_ALL, CLOCK_KEY):
            handler = zenoh.handlers.Callback(self._on_sample, indirect=False)
            self._subscribers.append(session.declare_subscriber(key, handler))
        # Lockstep participants (their liveliness tokens) say a simulation is on the bus.
        put = zenoh.SampleKind.PUT

        def on_token(sample: zenoh.Sample) -> None:
            self._queue.put((_TOKEN, (participant_of(str(sample.key_expr)), sample.kind == put)))

        token_handler = zenoh.handlers.Callback(on_token, indirect=False)
        self._subscribers.append(
            session.liveliness().declare_subscriber(PARTICIPANT_ALL, token_handler, history=True)
        )
        for key in (START_KEY, PAUSE_KEY, PACE_KEY):
            self._publishers[key] = session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                encoding=zenoh.Encoding(CLOCK_ENCODING),
            )
        # held while the link is open: the vehicles see the ground station go at once
        self._subscribers.append(session.liveliness().declare_token(GROUND_STATION_TOKEN_KEY))

    def close(self) -> None:
        """Tear down in the clean order; idempotent."""
        import zenoh

        for sub in reversed(self._subscribers):
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._subscribers.clear()
        if self._feeder is not None:
            self._queue.put(_STOP)
            self._feeder.join()
            self._feeder = None
        self._quiet = True
        if self._mavsdk is not None:
            for plugin in reversed(self._plugins):
                plugin.destroy()
            self._plugins.clear()
            for system in self._systems.values():
                system.destroy()
            self._systems.clear()
            # The uplink last, just before the instance: MAVSDK logs an error for every
            # message it cannot hand to a raw subscriber (its heartbeat, between the two).
            if self._raw_handle is not None:
                self._mavsdk.unsubscribe_raw_bytes_to_be_sent(self._raw_handle)
                self._raw_handle = None
            self._mavsdk.destroy()
            self._mavsdk = None
        if self._config is not None:
            self._config.destroy()
            self._config = None
        if self._logging:
            from mavsdk.logging import log_unsubscribe

            log_unsubscribe()
            self._logging = False
        for pub in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()
        self._publishers.clear()
        if self._session is not None:
            if not self._session.is_closed():
                self._session.close()  # type: ignore[no-untyped-call]
            self._session = None

    # -- threads: zenoh callbacks, the feeder, MAVSDK's sender ----------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        if key == CLOCK_KEY:  # the world's step now, ahead of what the feeder has read
            with contextlib.suppress(ClockMessageError):
                tick = ClockTick.decode(payload, self.state.period_s)
                if not tick.stop:
                    self._world_step = max(self._world_step, tick.step)
        self._queue.put((key, payload))

    def _feed_loop(self) -> None:
        wire = self.wire_decoder  # one stream per vehicle key: partial frames never interleave
        vehicle_keys: dict[str, int] = {}  # key -> the system id it names
        verifier = self.downlink_verifier
        decoder = mav.MAVLink(None)
        mavsdk = self._mavsdk
        state = self.state
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            key, payload = item
            now = time.monotonic()
            try:
                if key is _TOKEN:
                    name, present = payload
                    with self.changed:
                        if present:
                            state.participants.add(name)
                        else:
                            state.participants.discard(name)
                        self.changed.notify_all()
                    continue
                if key == CLOCK_KEY:
                    with self.changed:
                        if state.on_tick_payload(payload, now):
                            self._pause_if_due()
                            self._pace()
                            self.changed.notify_all()
                    continue
                source = vehicle_keys.get(key)
                if source is None:
                    source = vehicle_keys[key] = parse_vehicle_key(key)[0]
                buf, frames = wire.frames(key, payload)
                if self.downlink_loss.config.active:  # a lossy radio
                    buf, frames, sources = self._lossy_downlink(buf, frames, source)
                    if verifier is not None and frames:  # judged after the radio
                        buf, frames = verifier.filter(buf, frames, sources)
                elif verifier is not None and frames:  # before anything else sees them
                    buf, frames = verifier.filter(buf, frames, source)
                if not frames:
                    continue
                senders: set[int] = set()
                watched: list[tuple[int, int, int]] = []
                seen_setpoints: list[int] = []
                sup = state.supervisor if state.supervisor is not None else None
                supervising = sup is not None and sup.active
                first = end = frames[0].start
                contiguous = True
                for f in frames:
                    contiguous = contiguous and f.start == end
                    end = f.end
                    senders.add(f.system_id)
                    if f.message_id in WATCHED_IDS:
                        watched.append((f.system_id, f.start, f.end))
                    elif f.message_id == SETPOINT_ID and supervising:
                        assert sup is not None
                        if sup.wants_setpoint(f.system_id):
                            watched.append((f.system_id, f.start, f.end))
                        else:
                            seen_setpoints.append(f.system_id)
                # valid whole frames only: no garbage, bad checksum or unknown id reaches
                # MAVSDK's parser (it logs every one it meets)
                raw = (
                    buf[first:end]
                    if contiguous
                    else b"".join([buf[f.start : f.end] for f in frames])
                )
                mavsdk.pass_received_raw_bytes(raw)
                decoded: list[tuple[int, Any]] = []
                for sysid, a, e in watched:
                    try:
                        msg = decoder.decode(bytearray(buf[a:e]))
                    except Exception:
                        continue
                    decoded.append((sysid, msg))
                with self.changed:
                    state.frames_in += len(frames)
                    for sysid in senders:
                        self._touch(sysid, now)
                    for sysid in seen_setpoints:
                        state.on_setpoint_seen(sysid, now)
                    for sysid, msg in decoded:
                        state.on_message(sysid, msg, now)
                    if decoded:
                        self._pause_if_due()
                        self.changed.notify_all()
            except (ClockMessageError, BusKeyError) as exc:
                self.feeder_error = str(exc)  # a stray sample: ignored
            except Exception as exc:  # the feeder must outlive any one bad sample
                self.feeder_error = f"{type(exc).__name__}: {exc}"

    def _lossy_downlink(
        self, buf: bytes | bytearray | memoryview, frames: list[DecodedFrame], source: int = 0
    ) -> tuple[bytes, list[DecodedFrame], list[int]]:
        """The frames of one sample (read on the key of vehicle `source`) through the
        downlink's `LossyChannel`: one new buffer, its frames, and the source of each
        (feeder thread). Each frame travels with its own bytes and source: a frame held back
        for reordering comes out with another sample (another vehicle's key), whose buffer
        does not hold it, and is judged (signing) on the key it was read on."""
        passed = self.downlink_loss.pass_frames(
            [(f, bytes(buf[f.start : f.end]), source) for f in frames]
        )
        out: list[DecodedFrame] = []
        at = 0
        for f, data, _ in passed:
            out.append(f._replace(start=at, end=at + len(data)))
            at += len(data)
        return b"".join(data for _, data, _ in passed), out, [s for _, _, s in passed]

    def _pause_if_due(self) -> None:
        """A fault was just confirmed (`TelemetryState.fault_pause_due`): close the gate
        after the step the clock is at, at once (the feeder thread; holding `changed`)."""
        state = self.state
        if not state.fault_pause_due:
            return
        state.fault_pause_due = False
        if state.clock is not None and PAUSE_KEY in self._publishers:
            self.fault_world_step = self._world_step
            self.publish_pause(state.clock.step)

    def _pace(self) -> None:
        """Keep the world at most `max_lag_steps` ahead of the telemetry read, while the
        mission is supervised with the gate (feeder thread, holding `changed`; at every tick).

        The world does not wait for the ground station (it is not a lockstep participant):
        ticking as fast as it can, it may run seconds of simulated time ahead of what the
        feeder has read, and a fault read late is acted on late. So while supervised the link
        keeps a PaceLimit (`fleet_wire.clock`) of the step it has read + `max_lag_steps` on
        the world (raised once the world nears it: `pace_margin_steps`), and lifts it
        (NO_PACE_LIMIT) once the procedure has the gate (a fault, the landing). A pace limit
        is flow control only: it never closes, releases or replaces the procedure's pauses
        (its gate at k2), so no interleaving of the two can cost a gate, and it changes no
        simulated telemetry."""
        state = self.state
        sup = state.supervisor
        clock = state.clock
        if sup is None or not sup.active or not state.pause_on_fault or clock is None:
            if self._pace_limit is not None:  # the procedure has the gate now
                self._publish_pace(NO_PACE_LIMIT)
                self._pace_limit = None
            return
        self.max_lag_seen_steps = max(self.max_lag_seen_steps, self._world_step - clock.step)
        limit = clock.step + self.max_lag_steps
        current = self._pace_limit
        if current is None or (
            limit > current and self._world_step >= current - self.pace_margin_steps
        ):
            self._pace_limit = limit
            self._publish_pace(limit)

    def _publish_pace(self, step: int) -> None:
        self.pace_limit_updates += 1
        self._publishers[PACE_KEY].put(PaceLimit(step).encode())

    def _touch(self, sysid: int, now: float) -> None:
        """A valid frame from vehicle `sysid` (feeder thread, holding `changed`): its link
        age, and the supervision's evidence that it is not silent."""
        state = self.state
        v = state.vehicles.get(sysid)
        if v is not None:
            v.heard_wall_s = now
            v.heard_clock_s = state.clock_s if state.clock is not None else 0.0
            if state.supervisor is not None:
                state.supervisor.on_heard(sysid, state.now_s(now))

    def _on_mavsdk_bytes(self, data: bytes) -> None:
        """MAVSDK's outgoing bytes (MAVSDK's threads): route each frame to its key."""
        with self._out_lock:
            session = self._session
            if session is None:
                return
            routed = self._router.feed(data)
            if self.uplink_signer is not None:  # signed before the radio: a duplicate is a replay
                routed = self.uplink_signer.sign_routed(routed)
            for key, frame in self.uplink_loss.pass_frames(routed):
                pub = self._publishers.get(key)
                if pub is None:
                    import zenoh

                    pub = session.declare_publisher(
                        key,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        encoding=zenoh.Encoding(MAVLINK_ENCODING),
                    )
                    self._publishers[key] = pub
                pub.put(frame)
                self.frames_out += 1

    # -- the clock gate ---------------------------------------------------------------------

    def publish_pause(self, step: int) -> None:
        """PauseRequest(step): the world stops after step `step` until the next start."""
        self._publishers[PAUSE_KEY].put(PauseRequest(step).encode())

    def publish_start(self) -> None:
        """StartRequest: the world (re)starts advancing simulated time."""
        self._publishers[START_KEY].put(StartRequest().encode())

    # -- waiting ------------------------------------------------------------------------------

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (holding `changed` while testing) until predicate() or the timeout."""
        end = time.monotonic() + timeout_s
        with self.changed:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(left)
        return True

    # -- MAVSDK: discovery and plugins --------------------------------------------------------

    def discover(self, timeout_s: float) -> float:
        """Wait until MAVSDK knows every vehicle of the plan; returns the wall time it took.

        Raises LinkError naming the missing system ids.
        """
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mission_raw import MissionRaw

        mavsdk = self._mavsdk
        found = threading.Event()
        handle = mavsdk.subscribe_on_new_system(lambda _ud: found.set())
        t0 = time.monotonic()
        try:
            while True:
                by_id: dict[int, Any] = {}
                for system in mavsdk.get_systems():
                    sid = system.get_system_id()
                    if sid in self.sysids and sid not in by_id and system.has_autopilot():
                        by_id[sid] = system
                    else:
                        system.destroy()
                if len(by_id) == len(self.sysids):
                    self._systems = by_id
                    break
                for system in by_id.values():
                    system.destroy()
                if time.monotonic() - t0 > timeout_s:
                    missing = sorted(set(self.sysids) - set(by_id))
                    raise LinkError(
                        f"vehicles {_ids(missing)} not discovered within {timeout_s:g} s "
                        f"(heard {_ids(sorted(by_id))})"
                    )
                found.wait(0.25)
                found.clear()
        finally:
            mavsdk.unsubscribe_on_new_system(handle)
        for sid in self.sysids:
            system = self._systems[sid]
            self.mission[sid] = MissionRaw(system)
            self.action[sid] = Action(system)
            self.direct[sid] = MavlinkDirect(system)
            self._plugins += [self.mission[sid], self.action[sid], self.direct[sid]]
        return time.monotonic() - t0

    def for_each(
        self, work: Callable[[int], None], sysids: Iterable[int] | None = None
    ) -> list[CommandOutcome]:
        """Run work(sysid) for every vehicle in parallel threads; one outcome each."""
        ids = tuple(self.sysids if sysids is None else sysids)

        def one(sid: int) -> CommandOutcome:
            try:
                work(sid)
            except Exception as exc:
                return CommandOutcome(sid, False, _reason(exc))
            return CommandOutcome(sid, True)

        with ThreadPoolExecutor(max_workers=max(1, len(ids))) as pool:
            return list(pool.map(one, ids))

    # -- requests, asked again when MAVLink's own retries ran out (`fleet.retry`) ------------

    def _count(self, table: dict[str, int], what: str) -> None:
        with self._retry_lock:
            table[what] = table.get(what, 0) + 1

    def _retried(
        self,
        what: str,
        attempt: Callable[[], None],
        done: Callable[[], bool] | None = None,
        *,
        done_if_refused: bool = False,
        also: frozenset[str] = frozenset(),
    ) -> None:
        """attempt() until it succeeds, asking again after a TIMEOUT (`RetryPolicy`).

        done(): whether the vehicle already shows the request's effect; after a TIMEOUT it
        is asked at once, and (done_if_refused) after a refusal too, waiting up to
        effect_wait_s for the telemetry. also: MAVSDK results asked again besides TIMEOUT.
        Raises the last failure."""
        policy = self.retry
        t0 = time.monotonic()
        for k in range(1, policy.attempts + 1):
            try:
                attempt()
                return
            except Exception as exc:
                timeout = is_timeout(exc, also)
                if done is not None and (timeout or done_if_refused):
                    wait_s = 0.0 if timeout else policy.effect_wait_s
                    if self.wait(done, wait_s) if wait_s > 0.0 else done():
                        self._count(self.retried_as_done, what)
                        return
                if (
                    not timeout
                    or k == policy.attempts
                    or time.monotonic() - t0 > policy.budget_wall_s
                ):
                    raise
                self._count(self.retries, what)

    def _vehicle_shows(self, sid: int, test: Callable[[VehicleTelemetry], bool]) -> bool:
        with self.changed:
            return bool(test(self.state.vehicles[sid]))

    def _holds(self, download: Callable[[], Any], sent: Sequence[MissionItemInt]) -> bool:
        """Whether the vehicle holds exactly `sent` (one download; any failure: False)."""
        try:
            return not mission_differences(list(sent), from_mavsdk_items(download()))
        except Exception:
            return False

    def _download(self, what: str, download: Callable[[], Any]) -> list[MissionItemInt]:
        """One whole download, asked again after a TIMEOUT and after a transfer that came
        back inconsistent: items whose seq are not 0..n-1 in order are the lossy link's
        doing, not what the vehicle holds (seen at 30% loss with 5% duplication: MAVSDK
        4.1 took a duplicated MISSION_ITEM_INT for the next item, 13 items for 12)."""
        got: list[list[MissionItemInt]] = []

        def attempt() -> None:
            items = from_mavsdk_items(download())
            seqs = [item.seq for item in items]
            if seqs != list(range(len(items))):
                raise InconsistentTransferError(
                    f"{INCONSISTENT}; {len(items)} items with seq {seqs[:8]}"
                )
            got.append(items)

        self._retried(what, attempt, also=frozenset({INCONSISTENT}))
        return got[-1]

    @contextlib.contextmanager
    def _upload_timeout(self) -> Any:
        """MAVSDK's timeout set to the policy's `upload_timeout_s` while uploads run (all of
        them in parallel: the phases never overlap), MAVSDK's default again after."""
        timeout_s = self.retry.upload_timeout_s
        if timeout_s is None or self._mavsdk is None:
            yield
            return
        _set_mavsdk_timeout_s(self._mavsdk, timeout_s)
        try:
            yield
        finally:
            _set_mavsdk_timeout_s(self._mavsdk, MAVSDK_DEFAULT_TIMEOUT_S)

    def upload_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]:
        """mission_raw upload of every vehicle's items, in parallel (again after a TIMEOUT,
        unless the vehicle turns out to hold them: its MISSION_ACK was lost)."""

        def work(sid: int) -> None:
            items = to_mavsdk_items(missions[sid])
            plugin = self.mission[sid]
            self._retried(
                "upload_mission",
                lambda: plugin.upload_mission(items),
                lambda: self._holds(plugin.download_mission, missions[sid]),
            )

        with self._upload_timeout():
            return self.for_each(work)

    def verify_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]:
        """mission_raw download of every vehicle's mission, compared with what was sent."""

        def work(sid: int) -> None:
            got = self._download("download_mission", self.mission[sid].download_mission)
            diff = mission_differences(list(missions[sid]), got)
            if diff:
                raise LinkError(f"downloaded mission differs: {'; '.join(diff[:3])}")

        return self.for_each(work)

    def upload_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]:
        """mission_raw upload_geofence (mission_type FENCE) of the same fence to every
        vehicle, in parallel. A vehicle that refuses fails with MAVSDK's result and the
        reason the vehicle gave (its STATUSTEXT warning, e.g. the item and polygon)."""

        def work(sid: int) -> None:
            with self.changed:
                heard = len(self.state.events)
            plugin = self.mission[sid]
            items = to_mavsdk_items(fence)
            try:
                self._retried(
                    "upload_geofence",
                    lambda: plugin.upload_geofence(items),
                    lambda: self._holds(plugin.download_geofence, fence),
                )
            except Exception as exc:
                raise LinkError(
                    f"fence refused ({_reason(exc)}){self._vehicle_says(sid, heard)}"
                ) from exc

        with self._upload_timeout():
            return self.for_each(work)

    def verify_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]:
        """mission_raw download_geofence of every vehicle, compared item by item with the
        fence sent (as the missions are)."""

        def work(sid: int) -> None:
            got = self._download("download_geofence", self.mission[sid].download_geofence)
            diff = mission_differences(list(fence), got)
            if diff:
                raise LinkError(f"downloaded fence differs: {'; '.join(diff[:3])}")

        return self.for_each(work)

    def _vehicle_says(self, sid: int, since: int, wait_s: float = 0.5) -> str:
        """': <text>' of the first warning (or worse) STATUSTEXT vehicle `sid` sent after
        event `since` (waiting up to wait_s wall seconds for it to arrive), else ''."""

        def warning() -> str | None:
            for e in self.state.events[since:]:
                if e.get("sysid") == sid and int(e.get("severity", 7)) <= mav.MAV_SEVERITY_WARNING:
                    return str(e["text"])
            return None

        found: list[str] = []

        def heard() -> bool:
            text = warning()
            if text is not None:
                found.append(text)
            return text is not None

        self.wait(heard, wait_s)
        return f": {found[0]}" if found else ""

    def arm(self) -> list[CommandOutcome]:
        """Action.arm (a repeated arm is accepted: "already armed")."""

        def work(sid: int) -> None:
            self._retried(
                "arm",
                self.action[sid].arm,
                lambda: self._vehicle_shows(sid, lambda v: v.armed),
            )

        return self.for_each(work)

    def takeoff(self, altitude_m: float) -> list[CommandOutcome]:
        """Action.set_takeoff_altitude (MIS_TAKEOFF_ALT) then Action.takeoff, per vehicle; a
        take-off refused because the vehicle is already taking off (its HEARTBEAT says
        TAKEOFF or HOLD, armed) is done."""

        def work(sid: int) -> None:
            action = self.action[sid]
            self._retried(
                "set_takeoff_altitude",
                lambda: action.set_takeoff_altitude(altitude),
                also=frozenset({"PARAMETER_ERROR"}),
            )
            self._retried(
                "takeoff",
                action.takeoff,
                lambda: self._vehicle_shows(
                    sid, lambda v: v.armed and v.mode in ("TAKEOFF", "HOLD")
                ),
                done_if_refused=True,
            )

        altitude = float(altitude_m)
        return self.for_each(work)

    def land(self) -> list[CommandOutcome]:
        """Action.land (a repeated land is accepted: "already landing")."""

        def work(sid: int) -> None:
            self._retried(
                "land",
                self.action[sid].land,
                lambda: self._vehicle_shows(sid, lambda v: v.mode == "LAND"),
            )

        return self.for_each(work)

    def hold(self) -> list[CommandOutcome]:
        """Action.hold (DO_SET_MODE AUTO.LOITER) for every vehicle at once: each holds its
        current desired position, so the formation keeps its validated geometry."""

        def work(sid: int) -> None:
            self._retried(
                "hold",
                self.action[sid].hold,
                lambda: self._vehicle_shows(sid, lambda v: v.mode == "HOLD"),
            )

        return self.for_each(work)

    def start_mission_at(self, start_at_s: float) -> list[CommandOutcome]:
        """CMD_START_MISSION_AT through MavlinkDirect.send_command; accepted acks only. The
        same start time is sent again after a TIMEOUT; a refusal while the vehicle's
        HEARTBEAT already says MISSION (it got an earlier try) is done."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        p1, p2, p3 = encode_start_at(start_at_s)

        def work(sid: int) -> None:
            fields = {
                "target_system": sid,
                "target_component": 1,
                "command": CMD_START_MISSION_AT,
                "confirmation": 0,
                "param1": p1,
                "param2": p2,
                "param3": p3,
                "param4": 0.0,
                "param5": 0.0,
                "param6": 0.0,
                "param7": 0.0,
            }

            def attempt() -> None:
                ack = self.direct[sid].send_command(
                    MavlinkMessage("COMMAND_LONG", 0, 0, sid, 1, json.dumps(fields))
                )
                result = int(json.loads(ack.fields_json)["result"])
                if result != mav.MAV_RESULT_ACCEPTED:
                    raise LinkError(f"start-at command refused (MAV_RESULT {_result_name(result)})")

            self._retried(
                "start_at",
                attempt,
                lambda: self._vehicle_shows(sid, lambda v: v.mode == "MISSION"),
                done_if_refused=True,
            )

        return self.for_each(work)


def _set_mavsdk_timeout_s(mavsdk: Any, timeout_s: float) -> None:
    """Mavsdk::set_timeout_s: the time MAVSDK waits for an answer before it sends a command
    or a mission-protocol message again (and, after its last try, reports TIMEOUT). The C
    library has it (`mavsdk_set_timeout_s`); the Python binding does not wrap it."""
    fn = mavsdk._lib.mavsdk_set_timeout_s
    fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
    fn.restype = None
    fn(mavsdk._handle, float(timeout_s))


def _ids(ids: Sequence[int]) -> str:
    return ",".join(str(i) for i in ids) if ids else "none"


def _reason(exc: BaseException) -> str:
    """One line: MAVSDK's result and origin, without the request's parameters (object
    reprs of every mission item)."""
    text = " ".join(str(exc).split("; params: ", 1)[0].split())
    return text or type(exc).__name__


def _result_name(result: int) -> str:
    entry = mav.enums["MAV_RESULT"].get(result)
    return f"{result} {entry.name}" if entry is not None else str(result)
