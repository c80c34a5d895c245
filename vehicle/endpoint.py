"""The vehicle's MAVLink endpoint: a pure message-in / message-out core (no sockets, no clock
but one: an upload's item re-request is also timed in wall time, `MissionProtocol.poll`).

`VehicleEndpoint.handle(message, t_s)` answers one decoded incoming message (commands, mission
protocol, parameters, pings, heartbeats of the ground station and of other vehicles) with the
messages to send; `tick(t_s, state, setpoint)` produces the periodic telemetry and the
autopilot's events. The I/O shell packs the returned messages with a
`fleet_wire.mavlink.MavlinkCodec` for this vehicle and sends the frames.

What a ground station sees (chosen so that MAVSDK 4.x, which reads a PX4 vehicle, works):
- HEARTBEAT (1 Hz): MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode with CUSTOM_MODE_ENABLED, the
  AUTO/GUIDED/STABILIZE flags and SAFETY_ARMED when armed; custom_mode is PX4's encoding of the
  flight mode (`MODE_TO_PX4`; STANDBY, on the ground, is AUTO.LOITER as PX4 shows it; a FAILSAFE
  shows the mode of what it does now: AUTO.LOITER while it brakes, holds or keeps formation,
  AUTO.LAND once it lands, `px4_mode`); system_status STANDBY in STANDBY (armed or not: what tells
  it from HOLD), ACTIVE when flying, CRITICAL in a failsafe. An extra HEARTBEAT goes out right after
  a mode, failsafe action or arming change, and is repeated `change_heartbeat_repeats` times
  `change_heartbeat_interval_s` apart (3 at 0.1 s: the 10 Hz telemetry instants), so that a lossy
  radio loses the change only if it loses every copy (0.3**4 < 1% at 30% loss; the 1 Hz schedule
  would otherwise bring it up to 1 s later, or 2 s).
- streams with configurable rates (`StreamRates`, changed at run time by
  MAV_CMD_SET_MESSAGE_INTERVAL): SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE, LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT (exact geodetic conversion from the configured home),
  POSITION_TARGET_LOCAL_NED (the autopilot's setpoint: position, velocity and acceleration;
  followers read it from their leaders), MISSION_CURRENT, HOME_POSITION, SYSTEM_TIME
  (time_boot_ms; time_unix_usec 0 unless `EndpointConfig.unix_epoch_us`), GPS_RAW_INT
  (a 3-D fix of 12 satellites at the true position), VFR_HUD (airspeed = ground speed: no
  wind), BATTERY_STATUS (with a battery: `vehicle.battery`; SYS_STATUS then carries its
  voltage, current and remaining charge). Rates against PX4 SITL's: README "The MAVLink
  surface".
- answered: TIMESYNC requests (tc1 = 0: tc1 = ns since boot, ts1 echoed), PING,
  MAV_CMD_REQUEST_PROTOCOL_VERSION (PROTOCOL_VERSION 200, min 100, max 200;
  `fleet_wire.protocol_version`), and REQUEST_MESSAGE for every message above, for
  AUTOPILOT_VERSION and PROTOCOL_VERSION (DENIED for anything the vehicle never sends, and
  for POSITION_TARGET_LOCAL_NED or BATTERY_STATUS when it has no setpoint or no battery).
- events: STATUSTEXT for every mode change, rejection and notice of the autopilot (severity
  CRITICAL for a failsafe, WARNING for a rejection or a link notice, INFO otherwise), and
  MISSION_ITEM_REACHED for reached items.
- fences: when the autopilot has `set_fence` (`vehicle.autopilot.Autopilot`), the mission
  protocol also carries mission_type FENCE (upload, download, clear;
  `fleet_wire.mission_items.decode_fence`); a fence the autopilot refuses (the stored
  mission would violate it) is MAV_MISSION_DENIED with a STATUSTEXT, the previous fence
  kept.
- commands (COMMAND_LONG and COMMAND_INT, answered by COMMAND_ACK addressed to the sender):
  COMPONENT_ARM_DISARM (param2 21196 forces), NAV_TAKEOFF, NAV_LAND, MISSION_START, DO_SET_MODE (PX4
  main/sub modes), the fleet's CMD_START_MISSION_AT (MAV_CMD_USER_1: start at a common time of the
  shared clock), REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, REQUEST_PROTOCOL_VERSION,
  SET_/GET_MESSAGE_INTERVAL; anything else is MAV_RESULT_UNSUPPORTED. A command the autopilot
  refuses is MAV_RESULT_TEMPORARILY_REJECTED, one with invalid params MAV_RESULT_DENIED, both with a
  STATUSTEXT saying why.
- AUTOPILOT_VERSION declares MISSION_INT, COMMAND_INT, MAVLINK2 and PARAM_ENCODE_BYTEWISE,
  and MISSION_FENCE with an autopilot that stores fences (MAVSDK refuses mission uploads if
  MISSION_INT is missing); vendor/product id 0x1209/0x0001 (`VENDOR_ID`, `PRODUCT_ID`).
- parameters (`vehicle.parameters`): PX4's names and types for what the vehicle uses
  (MIS_TAKEOFF_ALT, the MPC_* guidance limits, COM_DL_LOSS_T / NAV_DLL_ACT, MPC_LAND_SPEED,
  NAV_ACC_RAD, COM_DISARM_PRFLT, COM_LOW_BAT_ACT, the BAT_*_THR thresholds, CDF_LDR_LOSS_T;
  MAV_SYS_ID and MAV_TYPE read only) for PARAM_REQUEST_LIST / PARAM_REQUEST_READ /
  PARAM_SET, initialised from the vehicle's configuration. An accepted set is applied at
  once: the autopilot's configuration (`Autopilot.reconfigure`, with an autopilot that has
  one), this vehicle's battery thresholds (`BatterySource.set_thresholds`), the limits
  uploaded waypoints are checked against (the MPC_* limits, never above config.limits);
  PARAM_VALUE answers with the new value. A refused set answers the unchanged value and a
  STATUSTEXT saying why.
- link loss: every HEARTBEAT from a ground station (MAV_TYPE_GCS) updates
  `last_gcs_heartbeat_t_s` and calls `on_gcs_heartbeat(t_s)` (pass `Autopilot.gcs_heartbeat`).
- other vehicles: their POSITION_TARGET_LOCAL_NED is kept in `leader_setpoints` (for the
  autopilot's update()); their MISSION_CURRENT with mission_state COMPLETED calls
  `on_leader_mission_complete(t_s, sysid)` once (pass `Autopilot.leader_mission_complete`).
  This vehicle's MISSION_CURRENT says COMPLETED after its autopilot reports the mission
  complete, until the mission runs again or is replaced.

Invalid input is dropped and counted, never raised (`rejected_inputs`, by cause): a leader
setpoint that is non-finite or beyond `EndpointConfig.limits` (a position farther than
max_position_m from home, a speed or acceleration the airframe cannot fly, with
PEER_SETPOINT_TOLERANCE of slack) is not stored, so the follower keeps the last valid one and
its leader-loss failsafe takes over if no valid one follows; a command with invalid params is
MAV_RESULT_DENIED, an unknown one UNSUPPORTED, one whose handling failed FAILED; a mission
whose waypoints the airframe cannot fly (`vehicle.mission_protocol.check_waypoint_motion`) is
refused with its MAV_MISSION_RESULT and a STATUSTEXT naming the item; a PARAM_SET with an
invalid value (`vehicle.parameters.ParameterStore.check`) answers the unchanged value.
`handle` never raises: an unexpected error in a handler is logged and counted
("handler_error") and the message dropped.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Protocol

from fleet_wire.frames import enu_to_ned, ned_to_enu
from fleet_wire.ids import VEHICLE_COMPONENT_ID, VEHICLE_MAV_AUTOPILOT, VEHICLE_MAV_TYPE
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_MODE_AUTO,
    GeodeticHome,
    MavlinkMessage,
    StatustextSource,
    decode_start_at,
    encode_px4_custom_mode,
    enu_to_geodetic,
    mav,
)
from fleet_wire.mission_items import (
    R_ACCEPTED,
    R_DENIED,
    FenceSpec,
    MissionItemError,
    MissionItemInt,
    decode_fence,
)
from fleet_wire.protocol_version import (
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
    MAVLink_protocol_version_message,
)
from vehicle.autopilot import (
    AutopilotConfig,
    AutopilotEvent,
    CommandResult,
    FailsafeAction,
    FlightMode,
)
from vehicle.battery import CHARGE_CRITICAL, CHARGE_OK, BatteryReading
from vehicle.errors import VehicleConfigError
from vehicle.ftp import ftp_reply
from vehicle.guidance import MotionLimits
from vehicle.mission import Mission
from vehicle.mission_protocol import (
    MissionProtocol,
    MissionProtocolConfig,
    MissionVerdict,
    mission_from_items,
)
from vehicle.parameters import (
    GROUP_AUTOPILOT,
    GROUP_BATTERY,
    GROUP_ENDPOINT,
    GROUP_IDENTITY,
    PARAM_TYPE_INT32,
    ParameterStore,
    airframe_ceilings,
    autopilot_config,
    autopilot_values,
    battery_thresholds,
    battery_values,
    int32_from_wire,
    int32_to_wire,
    mission_limits,
    offered,
)
from vehicle.setpoint import KinematicState, Setpoint, Vec3

FORCE_MAGIC = 21196.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4, ArduPilot)."""

MODE_TO_PX4: dict[FlightMode, tuple[int, int]] = {
    # On the ground PX4 shows Hold (AUTO.LOITER) with MAV_STATE_STANDBY: it no longer sends
    # AUTO.READY, which pymavlink and MAVProxy name "UNKNOWN". STANDBY is told from HOLD by
    # system_status (STANDBY here, armed or not; ACTIVE in HOLD): `fleet_mode_name`.
    FlightMode.STANDBY: (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER),
    FlightMode.TAKEOFF: (PX4_MAIN_MODE_AUTO, PX4_AUTO_TAKEOFF),
    FlightMode.HOLD: (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER),
    FlightMode.MISSION: (PX4_MAIN_MODE_AUTO, PX4_AUTO_MISSION),
    FlightMode.LAND: (PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND),
    # PX4 shows a failsafe as the mode of its action with MAV_STATE_CRITICAL: this is the
    # landing one; while it brakes or holds, `px4_mode` shows AUTO.LOITER.
    FlightMode.FAILSAFE: (PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND),
}
"""PX4 (main mode, sub mode) shown in HEARTBEAT.custom_mode for each flight mode."""


def px4_mode(autopilot: AutopilotLike) -> tuple[int, int]:
    """The PX4 (main, sub) mode a vehicle shows: `MODE_TO_PX4`, except that a FAILSAFE
    that is not landing (braking, holding, keeping formation) shows AUTO.LOITER, as PX4's
    hold failsafe does (with MAV_STATE_CRITICAL); it shows AUTO.LAND once it lands (and
    when the autopilot does not say what its failsafe does: no `failsafe_action`)."""
    mode = autopilot.mode
    action = getattr(autopilot, "failsafe_action", FailsafeAction.LAND)
    if mode is FlightMode.FAILSAFE and action is not FailsafeAction.LAND:
        return (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
    return MODE_TO_PX4[mode]


_LOG = logging.getLogger(__name__)

PEER_SETPOINT_TOLERANCE = 0.1
"""Relative slack (10 %) above the airframe's speed and acceleration limits that a leader's
setpoint may have before it is dropped: every setpoint a leader of this fleet flies is within
the limits by construction (missions are checked at upload, take-off, landing and transfers
are sized by them), so this only absorbs a leader configured slightly differently; anything
faster is no trajectory this airframe could follow."""

MAX_STREAM_INTERVAL_US = 3.6e9
"""Longest SET_MESSAGE_INTERVAL interval accepted (us): one hour. Shorter than 1 us is refused
too (the vehicle sends at most once per guidance step anyway)."""

MAX_HEARTBEAT_INTERVAL_US = 1e6
"""HEARTBEAT can be sped up but neither slowed below 1 Hz nor turned off: it is the link's
liveness, which ground stations time out after a few seconds (and the fleet's supervision
watches)."""

MAX_MESSAGE_ID = 0xFFFFFF
"""Largest MAVLink 2 message id (24 bits)."""

RECENT_COMMANDS_KEPT = 64
"""Commands remembered for retransmission detection (the oldest are forgotten first)."""

_MSG = mav
_ID_HEARTBEAT: int = _MSG.MAVLINK_MSG_ID_HEARTBEAT
_ID_SYS_STATUS: int = _MSG.MAVLINK_MSG_ID_SYS_STATUS
_ID_EXTENDED_SYS_STATE: int = _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
_ID_ATTITUDE: int = _MSG.MAVLINK_MSG_ID_ATTITUDE
_ID_LOCAL_POSITION_NED: int = _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_ID_GLOBAL_POSITION_INT: int = _MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_ID_POSITION_TARGET_LOCAL_NED: int = _MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
_ID_MISSION_CURRENT: int = _MSG.MAVLINK_MSG_ID_MISSION_CURRENT
_ID_HOME_POSITION: int = _MSG.MAVLINK_MSG_ID_HOME_POSITION
_ID_AUTOPILOT_VERSION: int = _MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION
_ID_SYSTEM_TIME: int = _MSG.MAVLINK_MSG_ID_SYSTEM_TIME
_ID_GPS_RAW_INT: int = _MSG.MAVLINK_MSG_ID_GPS_RAW_INT
_ID_VFR_HUD: int = _MSG.MAVLINK_MSG_ID_VFR_HUD
_ID_BATTERY_STATUS: int = _MSG.MAVLINK_MSG_ID_BATTERY_STATUS
_ID_PROTOCOL_VERSION: int = MAVLINK_MSG_ID_PROTOCOL_VERSION

MAVLINK_VERSION = 200
"""PROTOCOL_VERSION.version and max_version: MAVLink 2 (min_version 100: MAVLink 1 frames are
understood, as by PX4; the vehicle itself sends MAVLink 2 only)."""

VENDOR_ID = 0x1209
"""AUTOPILOT_VERSION.vendor_id: pid.codes, the USB vendor id shared by open-source projects
(PX4 SITL sends 0: no board)."""

PRODUCT_ID = 0x0001
"""AUTOPILOT_VERSION.product_id: pid.codes' test product id 0x0001 (not an allocation of
this project's own; replace before anything depends on it)."""

GPS_SATELLITES = 12
GPS_EPH_CM = 80
"""GPS_RAW_INT.eph, HDOP x 100 (0.8: a good open-sky fix)."""
GPS_EPV_CM = 120
"""GPS_RAW_INT.epv, VDOP x 100."""
GPS_H_ACC_MM = 500
GPS_V_ACC_MM = 800
GPS_VEL_ACC_MM_S = 200

_CAPABILITIES: int = (
    _MSG.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _MSG.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _MSG.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _MSG.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
)
"""What the endpoint really does: MISSION_ITEM_INT missions, COMMAND_INT, MAVLink 2, integer
parameters sent byte-wise (as PX4). Not SET_POSITION_TARGET_*: the vehicle takes no offboard
setpoints; not MISSION_FLOAT (MISSION_ITEM), FTP, terrain, rally or flight termination.
MISSION_FENCE is added when the autopilot stores fences (`set_fence`)."""
_GEOFENCE: int = _MSG.MAV_SYS_STATUS_GEOFENCE
_SENSORS: int = (
    _MSG.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _MSG.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _MSG.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _MSG.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _MSG.MAV_SYS_STATUS_SENSOR_GPS
    | _MSG.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _MSG.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _MSG.MAV_SYS_STATUS_PREARM_CHECK
)
"""SYS_STATUS sensors present: the ideal IMU, magnetometer and barometer whose product is the
simulated state (ATTITUDE, LOCAL_POSITION_NED, altitude), the GPS whose fix GPS_RAW_INT
reports, the controllers and the motors; MAV_SYS_STATUS_SENSOR_BATTERY is added with a
battery (BATTERY_STATUS)."""
_CONTROLLERS: int = (
    _MSG.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _MSG.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
"""Enabled only while armed (the motors and the loops run then), as PX4."""
_BATTERY_SENSOR: int = _MSG.MAV_SYS_STATUS_SENSOR_BATTERY
# POSITION_TARGET_LOCAL_NED type_mask: position, velocity, acceleration and yaw are set; the
# acceleration is an acceleration (not a force); yaw rate is not set.
POSITION_TARGET_TYPE_MASK: int = _MSG.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_TYPEMASK_POSITION: int = (
    _MSG.POSITION_TARGET_TYPEMASK_X_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_TYPEMASK_VELOCITY: int = (
    _MSG.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_TYPEMASK_ACCEL: int = (
    _MSG.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | _MSG.POSITION_TARGET_TYPEMASK_FORCE_SET
)


class BatterySource(Protocol):
    """One vehicle's battery as the endpoint reads it (`vehicle.battery.BatteryView`), and
    its charge-state thresholds, which the BAT_*_THR parameters set for this pack only."""

    def reading(self) -> BatteryReading: ...

    def throttle(self) -> float: ...

    def thresholds(self) -> tuple[float, float, float]: ...

    def set_thresholds(self, low: float, critical: float, emergency: float) -> None: ...


class AutopilotLike(Protocol):
    """What the endpoint needs of `vehicle.autopilot.Autopilot` (tests use a fake)."""

    @property
    def mode(self) -> FlightMode: ...

    @property
    def armed(self) -> bool: ...

    @property
    def mission_current(self) -> int: ...

    def set_mission(self, mission: Mission | None, t_s: float) -> CommandResult: ...

    def arm(self, t_s: float, state: KinematicState) -> CommandResult: ...

    def disarm(self, t_s: float, state: KinematicState, force: bool = False) -> CommandResult: ...

    def takeoff(
        self, t_s: float, state: KinematicState, altitude_m: float | None
    ) -> CommandResult: ...

    def start_mission(
        self, t_s: float, state: KinematicState, start_at_s: float | None = None
    ) -> CommandResult: ...

    def hold(self, t_s: float, state: KinematicState) -> CommandResult: ...

    def land(self, t_s: float, state: KinematicState) -> CommandResult: ...

    def drain_events(self) -> list[AutopilotEvent]: ...


@dataclass(frozen=True)
class StreamRates:
    """Default rates of the periodic messages (Hz; 0 = not streamed until requested)."""

    heartbeat_hz: float = 1.0
    sys_status_hz: float = 1.0
    extended_sys_state_hz: float = 1.0
    attitude_hz: float = 10.0
    local_position_ned_hz: float = 10.0
    global_position_int_hz: float = 5.0
    position_target_local_ned_hz: float = 10.0
    mission_current_hz: float = 1.0
    home_position_hz: float = 0.2
    system_time_hz: float = 1.0
    gps_raw_int_hz: float = 1.0
    vfr_hud_hz: float = 4.0
    battery_status_hz: float = 0.5

    def by_message_id(self) -> dict[int, float]:
        """Rate (Hz) for each streamed message id."""
        return {
            _ID_HEARTBEAT: self.heartbeat_hz,
            _ID_SYS_STATUS: self.sys_status_hz,
            _ID_EXTENDED_SYS_STATE: self.extended_sys_state_hz,
            _ID_ATTITUDE: self.attitude_hz,
            _ID_LOCAL_POSITION_NED: self.local_position_ned_hz,
            _ID_GLOBAL_POSITION_INT: self.global_position_int_hz,
            _ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned_hz,
            _ID_MISSION_CURRENT: self.mission_current_hz,
            _ID_HOME_POSITION: self.home_position_hz,
            _ID_SYSTEM_TIME: self.system_time_hz,
            _ID_GPS_RAW_INT: self.gps_raw_int_hz,
            _ID_VFR_HUD: self.vfr_hud_hz,
            _ID_BATTERY_STATUS: self.battery_status_hz,
        }

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{f.name} must be a finite rate >= 0 Hz, got {value!r}")


@dataclass(frozen=True)
class EndpointConfig:
    """One vehicle's MAVLink identity, home, stream rates and protocol limits."""

    system_id: int
    home: GeodeticHome
    component_id: int = VEHICLE_COMPONENT_ID
    rates: StreamRates = field(default_factory=StreamRates)
    leader_sysids: frozenset[int] | None = None
    """System ids a follower may follow (None: any other vehicle)."""
    takeoff_altitude_m: float = 10.0
    """MIS_TAKEOFF_ALT: takeoff height above home when NAV_TAKEOFF gives none (m)."""
    mission: MissionProtocolConfig = field(default_factory=MissionProtocolConfig)
    flight_sw_version: int = 0x01000000
    uid: int = 0
    vendor_id: int = VENDOR_ID
    product_id: int = PRODUCT_ID
    unix_epoch_us: int | None = None
    """SYSTEM_TIME.time_unix_usec = this + round(t_s * 1e6), in integer microseconds, when
    the vehicle's clock has a known UNIX epoch (a `sim run` vehicle: the run's epoch // 1000,
    so a GCS reads the same dates as the run's MCAP; integers, because a float sum with a
    1.7e15 us epoch rounds differently from run to run); None (a host without one): 0,
    "unknown", as the MAVLink spec allows and as PX4 does before it has a GPS time."""
    command_replay_window_s: float = 3.0
    """A retransmitted command (confirmation > 0) within this window is answered, not redone."""
    change_heartbeat_repeats: int = 3
    """How many times the HEARTBEAT of a mode, failsafe action or arming change is sent again
    after the one sent at once (0: once only)."""
    change_heartbeat_interval_s: float = 0.1
    """Seconds (the vehicle's clock) between those repeats: the 10 Hz telemetry period."""
    limits: MotionLimits = field(default_factory=MotionLimits)
    """What received motion is checked against (the airframe's limits:
    `MotionLimits.from_airframe`): leaders' setpoints (with PEER_SETPOINT_TOLERANCE) and
    uploaded waypoints (those within the MPC_* parameters, which may not exceed these)."""

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be 1..255, got {self.system_id}")
        if self.change_heartbeat_repeats < 0:
            raise ValueError(
                f"change_heartbeat_repeats must be >= 0, got {self.change_heartbeat_repeats}"
            )
        interval = self.change_heartbeat_interval_s
        if not (math.isfinite(interval) and interval > 0.0):
            raise ValueError(f"change_heartbeat_interval_s must be > 0, got {interval!r}")


@dataclass(frozen=True)
class _Command:
    """COMMAND_LONG and COMMAND_INT, normalised (COMMAND_INT x/y are kept as integers)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int
    frame: int | None  # None for COMMAND_LONG
    source: tuple[int, int]


@dataclass
class _Stream:
    interval_s: float  # 0: off
    default_interval_s: float
    next_due_t_s: float


def _interval_s(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0.0 else 0.0


def _nan_to_none(value: float) -> float | None:
    return None if math.isnan(value) else value


@dataclass(frozen=True, slots=True)
class PeerSetpoint:
    """A vehicle's POSITION_TARGET_LOCAL_NED as its followers read it, decoded once.

    A leader broadcasts its setpoint; every follower of a host that hears it reads the same
    message, so the host decodes it once (`of`) and hands this to each follower
    (`VehicleEndpoint.hear_leader_setpoint`), which checks it against its own leaders and
    limits. setpoint: in the paper's frame (ENU), stamped with the time it was heard; None
    when a value is not finite. The magnitudes are what the limits are checked on.
    """

    sysid: int
    setpoint: Setpoint | None
    max_abs_position_m: float = 0.0
    speed_xy_mps: float = 0.0
    abs_climb_mps: float = 0.0
    accel_mps2: float = 0.0

    @staticmethod
    def of(message: MavlinkMessage, t_s: float) -> PeerSetpoint | None:
        """The setpoint of a POSITION_TARGET_LOCAL_NED heard at t_s; None for one a follower
        does not use (not in MAV_FRAME_LOCAL_NED, or a position, velocity or acceleration
        masked out: followers need all three, paper Section VI-B)."""
        if int(message.coordinate_frame) != mav.MAV_FRAME_LOCAL_NED:
            return None
        mask = int(message.type_mask)
        if mask & (_TYPEMASK_POSITION | _TYPEMASK_VELOCITY | _TYPEMASK_ACCEL):
            return None
        sysid = int(message.get_srcSystem())
        ignore_yaw = bool(mask & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        x, y, z = float(message.x), float(message.y), float(message.z)
        vx, vy, vz = float(message.vx), float(message.vy), float(message.vz)
        ax, ay, az = float(message.afx), float(message.afy), float(message.afz)
        yaw = 0.0 if ignore_yaw else float(message.yaw)
        # one test for the ten values: a finite sum means finite terms (a sum that overflows
        # is dropped too, which only values far out of range can do)
        if not math.isfinite(x + y + z + vx + vy + vz + ax + ay + az + yaw):
            return PeerSetpoint(sysid, None)
        return PeerSetpoint(
            sysid,
            Setpoint(
                t_s=t_s,
                position_enu_m=ned_to_enu(x, y, z),
                velocity_enu_m_s=ned_to_enu(vx, vy, vz),
                accel_enu_m_s2=ned_to_enu(ax, ay, az),
                yaw_rad=0.0 if ignore_yaw else _ned_yaw(yaw),
            ),
            max(abs(x), abs(y), abs(z)),
            math.hypot(vx, vy),
            abs(vz),
            math.sqrt(ax * ax + ay * ay + az * az),
        )


class VehicleEndpoint:
    """One vehicle's MAVLink endpoint core (see the module docstring for what it speaks)."""

    def __init__(
        self,
        config: EndpointConfig,
        autopilot: AutopilotLike,
        initial_state: KinematicState,
        on_gcs_heartbeat: Callable[[float], None] | None = None,
        on_leader_mission_complete: Callable[[float, int], None] | None = None,
        battery: BatterySource | None = None,
    ) -> None:
        self.config = config
        self._battery = battery
        self._geodetic_cache: tuple[Vec3, tuple[float, float, float]] | None = None
        self.autopilot = autopilot
        self._state = initial_state
        self._setpoint: Setpoint | None = None
        self._boot_t_s = initial_state.t_s
        self._on_gcs_heartbeat = on_gcs_heartbeat
        self._on_leader_mission_complete = on_leader_mission_complete
        self._mission_completed = False
        self._leaders_completed: set[int] = set()
        self._last_gcs_heartbeat_t_s: float | None = None
        self._leader_setpoints: dict[int, Setpoint] = {}
        self._statustext = StatustextSource()
        self._streams: dict[int, _Stream] = {}
        for msg_id, rate_hz in config.rates.by_message_id().items():
            interval = _interval_s(rate_hz)
            self._streams[msg_id] = _Stream(interval, interval, initial_state.t_s)
        self._streams_due_t_s = -math.inf
        """The earliest next_due_t_s of the streams that are on (inf: none): `tick` looks at
        the streams only from then on (most guidance steps have no telemetry due)."""
        # Parameters (`vehicle.parameters`): the autopilot's only with an autopilot whose
        # configuration can change (test fakes may have none), the battery's with a battery.
        config_of = getattr(autopilot, "config", None)
        self._reconfigure: Callable[[AutopilotConfig, float], None] | None = (
            getattr(autopilot, "reconfigure", None)
            if isinstance(config_of, AutopilotConfig)
            else None
        )
        self._params = self._parameter_store(config_of if self._reconfigure else None, battery)
        self._mission_limits = config.limits
        """What uploaded waypoints are checked against: the MPC_* parameters, never above
        the airframe's limits (config.limits, which leaders' setpoints keep being checked
        against)."""
        self._recent_commands: dict[tuple[int, int, int], tuple[float, _Command, int]] = {}
        self._rejected: Counter[str] = Counter()
        limits = config.limits
        slack = 1.0 + PEER_SETPOINT_TOLERANCE
        self._peer_max_position_m = limits.max_position_m
        self._peer_max_speed_mps = limits.max_speed_mps * slack
        self._peer_max_climb_mps = limits.max_climb_mps * slack
        self._peer_max_accel_mps2 = limits.max_accel_mps2 * slack
        self._last_mode: FlightMode = autopilot.mode
        self._last_armed: bool = autopilot.armed
        self._last_px4: tuple[int, int] = px4_mode(autopilot)
        self._change_repeats_due_t_s: list[float] = []
        """When the last change's HEARTBEAT goes out again (vehicle clock s, ascending)."""
        # Fences need an autopilot that stores them (test fakes may not).
        self._set_fence: Callable[[FenceSpec | None, float], CommandResult] | None = getattr(
            autopilot, "set_fence", None
        )
        fences = self._set_fence is not None
        self._capabilities = _CAPABILITIES | (
            _MSG.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE if fences else 0
        )
        self._sensors_present = _SENSORS | (_BATTERY_SENSOR if battery is not None else 0)
        self.missions = MissionProtocol(
            config.system_id,
            config.component_id,
            decide=self._decide_items,
            clear=self._clear_mission,
            config=config.mission,
            notify=self._statustext,
            count=self._reject,
            decide_fence=self._decide_fence if fences else None,
            clear_fence=self._clear_fence if fences else None,
        )

    def _parameter_store(
        self, autopilot_config: AutopilotConfig | None, battery: BatterySource | None
    ) -> ParameterStore:
        """The vehicle's parameters, initialised from its configuration."""
        config = self.config
        values: dict[str, float] = {
            "MIS_TAKEOFF_ALT": config.takeoff_altitude_m,
            "MAV_SYS_ID": float(config.system_id),
            "MAV_TYPE": float(VEHICLE_MAV_TYPE),
            "MPC_XY_VEL_MAX": config.limits.max_speed_mps,
            "MPC_Z_VEL_MAX_UP": config.limits.max_climb_mps,
            "MPC_ACC_HOR": config.limits.max_accel_mps2,
        }
        groups = {GROUP_ENDPOINT, GROUP_IDENTITY}
        altitudes = autopilot_config if autopilot_config is not None else AutopilotConfig()
        if autopilot_config is not None:
            groups.add(GROUP_AUTOPILOT)
            values.update(autopilot_values(autopilot_config))
            values["MIS_TAKEOFF_ALT"] = config.takeoff_altitude_m
        if battery is not None:
            groups.add(GROUP_BATTERY)
            values.update(battery_values(battery.thresholds()))
        bounds = airframe_ceilings(config.limits)
        bounds["MIS_TAKEOFF_ALT"] = (altitudes.min_altitude_m, altitudes.max_altitude_m)
        return ParameterStore(offered(frozenset(groups)), values, bounds)

    # --- state read by the shell -------------------------------------------------------------

    @property
    def last_gcs_heartbeat_t_s(self) -> float | None:
        """t_s of the last HEARTBEAT from a ground station (None: none yet), for failsafe."""
        return self._last_gcs_heartbeat_t_s

    @property
    def leader_setpoints(self) -> Mapping[int, Setpoint]:
        """Latest setpoint broadcast by each other vehicle (POSITION_TARGET_LOCAL_NED), by sysid.

        Setpoint.t_s is the t_s at which it was received (the shared clock).
        """
        return self._leader_setpoints

    @property
    def mission_items(self) -> tuple[MissionItemInt, ...]:
        """The accepted mission's items, as uploaded."""
        return self.missions.items

    @property
    def fence_items(self) -> tuple[MissionItemInt, ...]:
        """The accepted fence's items, as uploaded (mission_type FENCE)."""
        return self.missions.fence_items

    @property
    def rejected_inputs(self) -> dict[str, int]:
        """How many inputs this endpoint refused, by cause (a copy; causes never refused are
        absent). Causes: "bad_time" (a non-finite t_s), "peer_setpoint_non_finite",
        "peer_setpoint_out_of_range", "command_denied", "command_unsupported",
        "command_failed" (the MAV_RESULT sent), "mission_rejected" (an error MISSION_ACK
        sent), "param_invalid", "param_unknown", "handler_error" (a bug: logged)."""
        return dict(self._rejected)

    def statustext(self, severity: int, text: str) -> list[MavlinkMessage]:
        """STATUSTEXT messages of `text` from this vehicle (its own chunk numbering), for a
        notice of the shell's (e.g. frames its signing refused, `vehicle.signed_input`)."""
        return self._statustext(severity, text)

    def _reject(self, cause: str) -> None:
        self._rejected[cause] += 1

    def message_interval_s(self, message_id: int) -> float | None:
        """Current streaming interval of a message (0: off; None: not a streamed message)."""
        stream = self._streams.get(message_id)
        return None if stream is None else stream.interval_s

    # --- incoming ----------------------------------------------------------------------------

    def handle(self, message: MavlinkMessage, t_s: float) -> list[MavlinkMessage]:
        """The messages to send in answer to one decoded incoming message at t_s.

        Never raises: invalid input is answered as the protocol says (or dropped) and counted
        in `rejected_inputs`.
        """
        if not math.isfinite(t_s):
            self._reject("bad_time")
            return []
        try:
            # then an upload's item re-request, if one is due in wall time: while the clock
            # stands still (the lockstep gate) `tick` cannot time a lost item out
            return self._handle(message, t_s) + self.missions.poll()
        except Exception:  # defence in depth: one bad message must not stop the vehicle
            self._reject("handler_error")
            _LOG.exception(
                "vehicle %d: dropped %s after an error", self.config.system_id, _describe(message)
            )
            return []

    def _handle(self, message: MavlinkMessage, t_s: float) -> list[MavlinkMessage]:
        kind = message.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(message, t_s)
            return []
        if kind == "POSITION_TARGET_LOCAL_NED":
            self._on_position_target(message, t_s)
            return []
        if kind == "MISSION_CURRENT":
            self._on_other_mission_current(message, t_s)
            return []
        if not self._addressed_to_me(message):
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._on_command(self._normalise_command(message), t_s)
        if kind.startswith("MISSION_") and kind not in ("MISSION_SET_CURRENT",):
            return self.missions.handle(message, t_s)
        if kind == "MISSION_SET_CURRENT":
            return [self._mission_current_message()]
        if kind == "PING":
            return self._on_ping(message)
        if kind == "TIMESYNC":
            return self._on_timesync(message, t_s)
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value_message(name) for name in self._params.names]
        if kind == "PARAM_REQUEST_READ":
            return self._on_param_read(message)
        if kind == "PARAM_SET":
            return self._on_param_set(message, t_s)
        if kind == "FILE_TRANSFER_PROTOCOL":
            return self._on_ftp(message)
        return []

    def _addressed_to_me(self, message: MavlinkMessage) -> bool:
        target_system = getattr(message, "target_system", 0)
        target_component = getattr(message, "target_component", 0)
        if target_system not in (0, self.config.system_id):
            return False
        return target_component in (0, self.config.component_id)

    def _on_heartbeat(self, message: MavlinkMessage, t_s: float) -> None:
        if int(message.type) != mav.MAV_TYPE_GCS:
            return
        self._last_gcs_heartbeat_t_s = t_s
        if self._on_gcs_heartbeat is not None:
            self._on_gcs_heartbeat(t_s)

    def _on_position_target(self, message: MavlinkMessage, t_s: float) -> None:
        peer = PeerSetpoint.of(message, t_s)
        if peer is not None:
            self.hear_leader_setpoint(peer)

    def hear_leader_setpoint(self, peer: PeerSetpoint) -> None:
        """A vehicle's POSITION_TARGET_LOCAL_NED, decoded once (`PeerSetpoint.of`) for all
        the followers of one host: kept if its sender is one of this vehicle's leaders and
        its values are within this airframe's limits (PEER_SETPOINT_TOLERANCE), counted as
        rejected if not finite or out of range."""
        sysid = peer.sysid
        if sysid == self.config.system_id:
            return
        if self.config.leader_sysids is not None and sysid not in self.config.leader_sysids:
            return
        if peer.setpoint is None:
            self._reject("peer_setpoint_non_finite")
            return
        if (
            peer.max_abs_position_m > self._peer_max_position_m
            or peer.speed_xy_mps > self._peer_max_speed_mps
            or peer.abs_climb_mps > self._peer_max_climb_mps
            or peer.accel_mps2 > self._peer_max_accel_mps2
        ):
            self._reject("peer_setpoint_out_of_range")
            return
        self._leader_setpoints[sysid] = peer.setpoint

    def _on_other_mission_current(self, message: MavlinkMessage, t_s: float) -> None:
        sysid = int(message.get_srcSystem())
        if sysid == self.config.system_id:
            return
        completed = int(message.mission_state) == mav.MISSION_STATE_COMPLETE
        if not completed:
            self._leaders_completed.discard(sysid)
            return
        if sysid in self._leaders_completed:
            return
        self._leaders_completed.add(sysid)
        if self._on_leader_mission_complete is not None:
            self._on_leader_mission_complete(t_s, sysid)

    def _on_ping(self, message: MavlinkMessage) -> list[MavlinkMessage]:
        if int(message.target_system) != 0 or int(message.target_component) != 0:
            return []  # a reply to someone else's ping, or a reply to us
        return [
            mav.MAVLink_ping_message(
                int(message.time_usec),
                int(message.seq),
                int(message.get_srcSystem()),
                int(message.get_srcComponent()),
            )
        ]

    def _on_ftp(self, message: MavlinkMessage) -> list[MavlinkMessage]:
        if int(message.target_network) != 0:
            return []  # for a network behind this system: there is none
        reply = ftp_reply(bytes(message.payload))
        if reply is None:
            return []
        return [
            mav.MAVLink_file_transfer_protocol_message(
                0, int(message.get_srcSystem()), int(message.get_srcComponent()), reply
            )
        ]

    def _on_timesync(self, message: MavlinkMessage, t_s: float) -> list[MavlinkMessage]:
        if int(message.tc1) != 0:
            return []  # a reply (to someone else's request: the vehicle sends none)
        now_ns = max(0, round((t_s - self._boot_t_s) * 1e9))
        return [mav.MAVLink_timesync_message(now_ns, int(message.ts1))]

    # --- parameters --------------------------------------------------------------------------

    @property
    def parameters(self) -> Mapping[str, float]:
        """The current parameter values, by name (a copy; `vehicle.parameters`)."""
        return self._params.values()

    def _param_value_message(self, name: str) -> MavlinkMessage:
        params = self._params
        value = params.value(name)
        param_type = params.spec(name).param_type
        # PX4 sends integers byte-wise: the int32's bytes reinterpreted as a float32.
        integer = param_type == PARAM_TYPE_INT32
        wire_value = int32_to_wire(round(value)) if integer else value
        return mav.MAVLink_param_value_message(
            name.encode("ascii"), wire_value, param_type, len(params), params.index(name)
        )

    def _on_param_read(self, message: MavlinkMessage) -> list[MavlinkMessage]:
        names = self._params.names
        index = int(message.param_index)
        name = str(message.param_id).rstrip("\x00")
        if index >= 0:
            if index >= len(names):
                self._reject("param_unknown")
                return []
            name = names[index]
        if name not in self._params:
            self._reject("param_unknown")
            return []  # unknown parameter: no answer, as PX4
        return [self._param_value_message(name)]

    def _on_param_set(self, message: MavlinkMessage, t_s: float) -> list[MavlinkMessage]:
        name = str(message.param_id).rstrip("\x00")
        params = self._params
        if name not in params:
            self._reject("param_unknown")
            return self._statustext(mav.MAV_SEVERITY_WARNING, f"Unknown parameter {name!r}")
        raw = float(message.param_value)
        if params.spec(name).is_integer and int(message.param_type) == mav.MAV_PARAM_TYPE_INT32:
            value = float(int32_from_wire(raw))  # sent byte-wise, as PX4 expects
        else:
            value = raw  # a REAL32 (or an INT32 sent as a plain float, as some tools do)
        before = params.value(name)
        reason = params.set(name, value)
        if reason is None and value != before:
            reason = self._apply_parameters(name, before, t_s)
        if reason is not None:
            # refused: the unchanged value, as PX4 answers a refused set, and why
            self._reject("param_invalid")
            notice = self._statustext(mav.MAV_SEVERITY_WARNING, reason)
            return [self._param_value_message(name), *notice]
        return [self._param_value_message(name)]

    def _apply_parameters(self, name: str, before: float, t_s: float) -> str | None:
        """Make the vehicle honour the parameters after `name` changed (from `before`);
        a reason (and the old value restored) when the vehicle cannot."""
        params = self._params
        values = params.values()
        group = params.spec(name).group
        try:
            if group == GROUP_BATTERY:
                battery = self._battery
                assert battery is not None  # the group is offered only with a battery
                battery.set_thresholds(*battery_thresholds(values))
            reconfigure = self._reconfigure
            if reconfigure is not None and group in (GROUP_AUTOPILOT, GROUP_ENDPOINT):
                current = getattr(self.autopilot, "config")  # noqa: B009 (checked at init)
                reconfigure(autopilot_config(current, values), t_s)
        except VehicleConfigError as exc:
            params.restore(name, before)
            return f"{name} {values[name]:g} refused: {exc}"
        self._mission_limits = mission_limits(values, self.config.limits)
        return None

    # --- commands ----------------------------------------------------------------------------

    @staticmethod
    def _normalise_command(message: MavlinkMessage) -> _Command:
        source = (int(message.get_srcSystem()), int(message.get_srcComponent()))
        if message.get_type() == "COMMAND_INT":
            params = (
                float(message.param1),
                float(message.param2),
                float(message.param3),
                float(message.param4),
                float(message.x),
                float(message.y),
                float(message.z),
            )
            return _Command(int(message.command), params, 0, int(message.frame), source)
        params = (
            float(message.param1),
            float(message.param2),
            float(message.param3),
            float(message.param4),
            float(message.param5),
            float(message.param6),
            float(message.param7),
        )
        return _Command(int(message.command), params, int(message.confirmation), None, source)

    def _ack(self, command: _Command, result: int) -> MavlinkMessage:
        return mav.MAVLink_command_ack_message(
            command.command, result, 0, 0, command.source[0], command.source[1]
        )

    def _on_command(self, command: _Command, t_s: float) -> list[MavlinkMessage]:
        key = (command.source[0], command.source[1], command.command)
        previous = self._recent_commands.get(key)
        if (
            command.confirmation > 0
            and previous is not None
            and t_s - previous[0] <= self.config.command_replay_window_s
            and _same_params(previous[1], command)
        ):
            return [self._ack(command, previous[2])]  # a retransmission: do not act twice
        try:
            out = self._execute(command, t_s)
        except Exception:  # defence in depth: answer FAILED rather than nothing
            _LOG.exception("vehicle %d: command %d failed", self.config.system_id, command.command)
            out = [self._ack(command, mav.MAV_RESULT_FAILED)]
        result = int(out[0].result) if out and out[0].get_type() == "COMMAND_ACK" else -1
        cause = _COMMAND_REJECTIONS.get(result)
        if cause is not None:
            self._reject(cause)
        self._remember_command(key, (t_s, command, result))
        return out + self._event_messages() + self._change_heartbeat(t_s)

    def _remember_command(
        self, key: tuple[int, int, int], entry: tuple[float, _Command, int]
    ) -> None:
        """Keep `entry` for retransmission detection, forgetting the oldest beyond
        RECENT_COMMANDS_KEPT (a flood of distinct commands must not grow memory)."""
        recent = self._recent_commands
        recent.pop(key, None)
        recent[key] = entry  # dicts keep insertion order: the first key is the oldest
        while len(recent) > RECENT_COMMANDS_KEPT:
            del recent[next(iter(recent))]

    def _execute(self, command: _Command, t_s: float) -> list[MavlinkMessage]:
        c = command.command
        p = command.params
        state = self._state_at(t_s)
        ap = self.autopilot
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_MAGIC
            if p[0] == 1.0:
                return self._result(command, ap.arm(t_s, state))
            if p[0] == 0.0:
                return self._result(command, ap.disarm(t_s, state, force=force))
            return self._denied(command, f"arm/disarm param1 must be 0 or 1, got {p[0]!r}")
        if c == mav.MAV_CMD_NAV_TAKEOFF:
            altitude = self._takeoff_altitude(command)
            if isinstance(altitude, str):
                return self._denied(command, altitude)
            return self._result(command, ap.takeoff(t_s, state, altitude))
        if c == mav.MAV_CMD_NAV_LAND:
            return self._result(command, ap.land(t_s, state))
        if c == mav.MAV_CMD_MISSION_START:
            if not (math.isnan(p[0]) or p[0] == 0.0):
                return self._denied(command, f"mission starts at item 0, not {p[0]:g}")
            return self._result(command, ap.start_mission(t_s, state))
        if c == CMD_START_MISSION_AT:
            try:
                start_at_s = decode_start_at(p[0], p[1], p[2])
            except ValueError as exc:
                return self._denied(command, f"start time: {exc}")
            return self._result(command, ap.start_mission(t_s, state, start_at_s))
        if c == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(command, t_s, state)
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(command, t_s)
        if c == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            return self._get_message_interval(command)
        if c == mav.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(command, _message_id(p[0]))
        if c == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED), self._autopilot_version()]
        if c == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED), _protocol_version()]
        return [self._ack(command, mav.MAV_RESULT_UNSUPPORTED)]

    def _result(self, command: _Command, result: CommandResult) -> list[MavlinkMessage]:
        if result.accepted:
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED)]
        out = [self._ack(command, mav.MAV_RESULT_TEMPORARILY_REJECTED)]
        events = self.autopilot.drain_events()
        out += self._messages_for_events(events)
        if not any(e.kind == "rejected" for e in events):
            out += self._statustext(
                mav.MAV_SEVERITY_WARNING, result.reason or f"command {command.command} refused"
            )
        return out

    def _denied(self, command: _Command, reason: str) -> list[MavlinkMessage]:
        return [
            self._ack(command, mav.MAV_RESULT_DENIED),
            *self._statustext(
                mav.MAV_SEVERITY_WARNING, f"Command {command.command} denied: {reason}"
            ),
        ]

    def _takeoff_altitude(self, command: _Command) -> float | str:
        """Takeoff height above home (m), or a reason to deny."""
        z = command.params[6]
        if math.isnan(z):
            return self._params.value("MIS_TAKEOFF_ALT")
        if not math.isfinite(z):
            return f"takeoff altitude {z!r} is not finite"
        relative_frames = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        absolute_frames = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
        if command.frame is None or command.frame in absolute_frames:
            altitude_m = z - self.config.home.altitude_m  # PX4: param7 is AMSL
        elif command.frame in relative_frames:
            altitude_m = z
        else:
            return f"takeoff frame {command.frame} unsupported (use a global frame)"
        if altitude_m <= 0.0:
            return f"takeoff altitude {altitude_m:g} m above home must be > 0"
        return altitude_m

    def _set_mode(
        self, command: _Command, t_s: float, state: KinematicState
    ) -> list[MavlinkMessage]:
        base_mode, main_mode, sub_mode = command.params[0], command.params[1], command.params[2]
        if not (
            math.isfinite(base_mode) and int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            return self._denied(command, "only custom (PX4) modes can be set")
        main = int(main_mode) if math.isfinite(main_mode) else -1
        sub = int(sub_mode) if math.isfinite(sub_mode) else 0
        ap = self.autopilot
        if (main, sub) == px4_mode(ap) and ap.mode is not FlightMode.FAILSAFE:
            # (in FAILSAFE a hold or a land is the operator taking over: always handled)
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED)]
        if main == PX4_MAIN_MODE_AUTO:
            if sub == PX4_AUTO_LOITER:
                return self._result(command, ap.hold(t_s, state))
            if sub == PX4_AUTO_MISSION:
                return self._result(command, ap.start_mission(t_s, state))
            if sub == PX4_AUTO_LAND:
                return self._result(command, ap.land(t_s, state))
            if sub == PX4_AUTO_TAKEOFF:
                altitude = self._params.value("MIS_TAKEOFF_ALT")
                return self._result(command, ap.takeoff(t_s, state, altitude))
        return self._denied(command, f"PX4 mode {main}/{sub} is not supported")

    def _set_message_interval(self, command: _Command, t_s: float) -> list[MavlinkMessage]:
        message_id = _message_id(command.params[0])
        interval_us = command.params[1]
        stream = self._streams.get(message_id)
        if stream is None:
            return self._denied(command, f"message {command.params[0]!r} cannot be streamed")
        longest_us = (
            MAX_HEARTBEAT_INTERVAL_US if message_id == _ID_HEARTBEAT else MAX_STREAM_INTERVAL_US
        )
        if not (
            interval_us == 0.0
            or (interval_us == -1.0 and message_id != _ID_HEARTBEAT)
            or 1.0 <= interval_us <= longest_us
        ):  # (NaN fails every comparison)
            return self._denied(
                command,
                f"interval {interval_us!r} us is invalid for message {message_id}",
            )
        if interval_us == -1.0:
            interval_s = 0.0
        elif interval_us == 0.0:
            interval_s = stream.default_interval_s
        else:
            interval_s = interval_us * 1e-6
        if interval_s != stream.interval_s or stream.next_due_t_s < t_s:
            # On the grid of the new interval from boot, not from the request: a ground
            # station's request arrives at a wall-time-dependent moment, and the stream's
            # phase must not depend on it (lockstep runs stay identical); the same interval
            # again leaves the schedule alone.
            stream.interval_s = interval_s
            self._streams_due_t_s = -math.inf  # look at every stream at the next tick
            if interval_s > 0.0:
                k = math.ceil((t_s - self._boot_t_s) / interval_s - 1e-9)
                stream.next_due_t_s = self._boot_t_s + k * interval_s
            else:
                stream.next_due_t_s = t_s
        return [self._ack(command, mav.MAV_RESULT_ACCEPTED)]

    def _get_message_interval(self, command: _Command) -> list[MavlinkMessage]:
        message_id = _message_id(command.params[0])
        if not 0 <= message_id <= 0xFFFF:  # MESSAGE_INTERVAL.message_id is a uint16
            return self._denied(command, f"{command.params[0]!r} is not a message id")
        stream = self._streams.get(message_id)
        if stream is None:
            interval_us = 0  # not available
        elif stream.interval_s == 0.0:
            interval_us = -1
        else:
            interval_us = round(stream.interval_s * 1e6)
        return [
            self._ack(command, mav.MAV_RESULT_ACCEPTED),
            mav.MAVLink_message_interval_message(message_id, interval_us),
        ]

    def _request_message(self, command: _Command, message_id: int) -> list[MavlinkMessage]:
        if message_id == _ID_AUTOPILOT_VERSION:
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED), self._autopilot_version()]
        if message_id == _ID_PROTOCOL_VERSION:
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED), _protocol_version()]
        if message_id in self._streams:
            built = self._build(message_id)
            if built is None:
                return self._denied(command, f"message {message_id} is not available now")
            return [self._ack(command, mav.MAV_RESULT_ACCEPTED), built]
        return self._denied(command, f"message {command.params[0]!r} cannot be requested")

    # --- missions ----------------------------------------------------------------------------

    def _decide_items(self, items: tuple[MissionItemInt, ...], t_s: float) -> MissionVerdict:
        try:
            mission = mission_from_items(
                items,
                self.config.system_id,
                self.config.leader_sysids,
                self._mission_limits,
                self.config.home,
            )
        except MissionItemError as exc:
            return MissionVerdict(exc.result, str(exc))
        result = self.autopilot.set_mission(mission, t_s)
        if not result.accepted:
            return MissionVerdict(R_DENIED, result.reason or "the autopilot refused the mission")
        self._mission_completed = False
        return MissionVerdict(R_ACCEPTED)

    def _clear_mission(self, t_s: float) -> MissionVerdict:
        result = self.autopilot.set_mission(None, t_s)
        if not result.accepted:
            return MissionVerdict(R_DENIED, result.reason or "the autopilot refused to clear")
        return MissionVerdict(R_ACCEPTED)

    def _decide_fence(self, items: tuple[MissionItemInt, ...], t_s: float) -> MissionVerdict:
        set_fence = self._set_fence
        assert set_fence is not None  # only given to the protocol with it
        try:
            spec = decode_fence(items, self.config.home)
        except MissionItemError as exc:
            return MissionVerdict(exc.result, str(exc))
        result = set_fence(spec, t_s)
        if not result.accepted:
            return MissionVerdict(R_DENIED, result.reason or "the autopilot refused the fence")
        return MissionVerdict(R_ACCEPTED)

    def _clear_fence(self, t_s: float) -> MissionVerdict:
        set_fence = self._set_fence
        assert set_fence is not None
        result = set_fence(None, t_s)
        if not result.accepted:  # pragma: no cover - clearing a fence is always accepted
            return MissionVerdict(R_DENIED, result.reason or "the autopilot refused to clear")
        return MissionVerdict(R_ACCEPTED)

    # --- periodic ----------------------------------------------------------------------------

    def tick(
        self, t_s: float, state: KinematicState, setpoint: Setpoint | None
    ) -> list[MavlinkMessage]:
        """Telemetry due at t_s, the autopilot's events, and mission-protocol retries.

        Call it once per control period with the current state and the autopilot's setpoint
        (None when there is none: POSITION_TARGET_LOCAL_NED is then not sent).
        """
        self._state = state
        self._setpoint = setpoint
        out = self._event_messages()
        out += self._change_heartbeat(t_s)
        out += self.missions.tick(t_s)
        # (1e-9 s: next_due_t_s is a running sum of intervals, which drifts off the exact
        # step times in floating point, and a due message must not slip to the next step)
        if t_s < self._streams_due_t_s - 1e-9:
            return out
        due = math.inf
        for message_id, stream in self._streams.items():
            if stream.interval_s <= 0.0:
                continue
            if t_s >= stream.next_due_t_s - 1e-9:
                stream.next_due_t_s += stream.interval_s
                if stream.next_due_t_s <= t_s:  # fell behind (a pause): do not burst
                    stream.next_due_t_s = t_s + stream.interval_s
                built = self._build(message_id)
                if built is not None:
                    out.append(built)
            if stream.next_due_t_s < due:
                due = stream.next_due_t_s
        self._streams_due_t_s = due
        return out

    def _state_at(self, t_s: float) -> KinematicState:
        return self._state if self._state.t_s == t_s else replace(self._state, t_s=t_s)

    def _event_messages(self) -> list[MavlinkMessage]:
        return self._messages_for_events(self.autopilot.drain_events())

    def _messages_for_events(self, events: list[AutopilotEvent]) -> list[MavlinkMessage]:
        out: list[MavlinkMessage] = []
        for event in events:
            if event.kind == "item_reached":
                out.append(mav.MAVLink_mission_item_reached_message(max(0, event.item)))
                if event.text:
                    out += self._statustext(mav.MAV_SEVERITY_INFO, event.text)
            elif event.kind in ("rejected", "warning"):
                out += self._statustext(mav.MAV_SEVERITY_WARNING, event.text)
            elif event.kind == "failsafe":
                out += self._statustext(mav.MAV_SEVERITY_CRITICAL, event.text)
            elif event.kind == "mission_complete":
                self._mission_completed = True
                out += self._statustext(mav.MAV_SEVERITY_INFO, event.text or "Mission finished")
                out.append(self._mission_current_message())
            else:  # "mode", "info" and anything new
                out += self._statustext(mav.MAV_SEVERITY_INFO, event.text)
        return out

    def _change_heartbeat(self, t_s: float) -> list[MavlinkMessage]:
        mode, armed = self.autopilot.mode, self.autopilot.armed
        shown = px4_mode(self.autopilot) if mode is FlightMode.FAILSAFE else MODE_TO_PX4[mode]
        if mode == self._last_mode and armed == self._last_armed and shown == self._last_px4:
            due = self._change_repeats_due_t_s
            if not due or t_s < due[0] - 1e-9:
                return []
            while due and t_s >= due[0] - 1e-9:  # one copy per call, however late
                due.pop(0)
            return [self._heartbeat()]
        self._last_px4 = shown
        if mode is FlightMode.MISSION and self._last_mode is not FlightMode.MISSION:
            self._mission_completed = False  # a new run of the mission
        self._last_mode, self._last_armed = mode, armed
        every_s = self.config.change_heartbeat_interval_s
        self._change_repeats_due_t_s = [
            t_s + k * every_s for k in range(1, self.config.change_heartbeat_repeats + 1)
        ]
        return [self._heartbeat()]

    # --- message builders --------------------------------------------------------------------

    def _geodetic(self) -> tuple[float, float, float]:
        """The state's latitude, longitude (deg) and altitude (m AMSL), computed once per
        state (GLOBAL_POSITION_INT and GPS_RAW_INT are due at the same steps)."""
        position = self._state.position_enu_m
        cached = self._geodetic_cache
        if cached is not None and cached[0] is position:
            return cached[1]
        result = enu_to_geodetic(self.config.home, position)
        self._geodetic_cache = (position, result)
        return result

    def _time_boot_ms(self) -> int:
        return max(0, round((self._state.t_s - self._boot_t_s) * 1000.0)) & 0xFFFFFFFF

    def _build(self, message_id: int) -> MavlinkMessage | None:
        if message_id == _ID_HEARTBEAT:
            return self._heartbeat()
        if message_id == _ID_SYS_STATUS:
            return self._sys_status()
        if message_id == _ID_EXTENDED_SYS_STATE:
            return mav.MAVLink_extended_sys_state_message(
                mav.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
            )
        if message_id == _ID_ATTITUDE:
            # The paper's ZYX angles are of body FLU in ENU; MAVLink's of body FRD in NED:
            # roll the same, pitch negated (nose up positive), yaw from north (as the ULog).
            s = self._state
            return mav.MAVLink_attitude_message(
                self._time_boot_ms(), s.roll_rad, -s.pitch_rad, _ned_yaw(s.yaw_rad), 0.0, 0.0, 0.0
            )
        if message_id == _ID_LOCAL_POSITION_NED:
            north, east, down = enu_to_ned(*self._state.position_enu_m)
            vn, ve, vd = enu_to_ned(*self._state.velocity_enu_m_s)
            return mav.MAVLink_local_position_ned_message(
                self._time_boot_ms(), north, east, down, vn, ve, vd
            )
        if message_id == _ID_GLOBAL_POSITION_INT:
            return self._global_position_int()
        if message_id == _ID_POSITION_TARGET_LOCAL_NED:
            return self._position_target()
        if message_id == _ID_MISSION_CURRENT:
            return self._mission_current_message()
        if message_id == _ID_HOME_POSITION:
            return self._home_position()
        if message_id == _ID_SYSTEM_TIME:
            return self._system_time()
        if message_id == _ID_GPS_RAW_INT:
            return self._gps_raw_int()
        if message_id == _ID_VFR_HUD:
            return self._vfr_hud()
        if message_id == _ID_BATTERY_STATUS:
            return self._battery_status()
        return None

    def heartbeat(self) -> MavlinkMessage:
        """A HEARTBEAT with the current mode and arming state, out of the 1 Hz schedule.

        For a shell whose clock is paused (the lockstep gate): the link must stay alive in
        wall time while simulated time stands still.
        """
        return self._heartbeat()

    def _heartbeat(self) -> MavlinkMessage:
        mode = self.autopilot.mode
        main, sub = px4_mode(self.autopilot)
        base_mode = (
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mav.MAV_MODE_FLAG_AUTO_ENABLED
            | mav.MAV_MODE_FLAG_GUIDED_ENABLED
            | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
        if self.autopilot.armed:
            base_mode |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if mode is FlightMode.FAILSAFE:
            system_status = mav.MAV_STATE_CRITICAL
        elif mode is FlightMode.STANDBY:  # on the ground: told from HOLD by this alone
            system_status = mav.MAV_STATE_STANDBY
        elif self.autopilot.armed:
            system_status = mav.MAV_STATE_ACTIVE
        else:
            system_status = mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            VEHICLE_MAV_TYPE,
            VEHICLE_MAV_AUTOPILOT,
            base_mode,
            encode_px4_custom_mode(main, sub),
            system_status,
            3,
        )

    def _landed_state(self) -> int:
        mode = self.autopilot.mode
        if self._state.on_ground:
            return int(mav.MAV_LANDED_STATE_ON_GROUND)
        if mode is FlightMode.TAKEOFF:
            return int(mav.MAV_LANDED_STATE_TAKEOFF)
        if mode in (FlightMode.LAND, FlightMode.FAILSAFE):
            return int(mav.MAV_LANDED_STATE_LANDING)
        return int(mav.MAV_LANDED_STATE_IN_AIR)

    def _global_position_int(self) -> MavlinkMessage:
        s = self._state
        lat_deg, lon_deg, alt_m = self._geodetic()
        vn, ve, vd = enu_to_ned(*s.velocity_enu_m_s)
        heading_cdeg = round(math.degrees(_ned_yaw(s.yaw_rad)) % 360.0 * 100.0) % 36000
        return mav.MAVLink_global_position_int_message(
            self._time_boot_ms(),
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            round(alt_m * 1000.0),
            round(s.position_enu_m[2] * 1000.0),
            _clamp_i16(vn * 100.0),
            _clamp_i16(ve * 100.0),
            _clamp_i16(vd * 100.0),
            heading_cdeg,
        )

    def _position_target(self) -> MavlinkMessage | None:
        sp = self._setpoint
        if sp is None:
            return None
        north, east, down = enu_to_ned(*sp.position_enu_m)
        vn, ve, vd = enu_to_ned(*sp.velocity_enu_m_s)
        an, ae, ad = enu_to_ned(*sp.accel_enu_m_s2)
        return mav.MAVLink_position_target_local_ned_message(
            self._time_boot_ms(),
            mav.MAV_FRAME_LOCAL_NED,
            POSITION_TARGET_TYPE_MASK,
            north,
            east,
            down,
            vn,
            ve,
            vd,
            an,
            ae,
            ad,
            _ned_yaw(sp.yaw_rad),
            0.0,
        )

    def _mission_current_message(self) -> MavlinkMessage:
        total = len(self.missions.items)
        mode = self.autopilot.mode
        if total == 0:
            mission_state = mav.MISSION_STATE_NO_MISSION
        elif self._mission_completed:
            mission_state = mav.MISSION_STATE_COMPLETE
        elif mode is FlightMode.MISSION:
            mission_state = mav.MISSION_STATE_ACTIVE
        else:
            mission_state = mav.MISSION_STATE_NOT_STARTED
        return mav.MAVLink_mission_current_message(
            max(0, self.autopilot.mission_current),
            total,
            mission_state,
            1 if mode is FlightMode.MISSION else 0,
        )

    def _home_position(self) -> MavlinkMessage:
        home = self.config.home
        return mav.MAVLink_home_position_message(
            round(home.latitude_deg * 1e7),
            round(home.longitude_deg * 1e7),
            round(home.altitude_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            0,
        )

    def _autopilot_version(self) -> MavlinkMessage:
        return mav.MAVLink_autopilot_version_message(
            self._capabilities,
            self.config.flight_sw_version,
            self.config.flight_sw_version,  # middleware: the same software, as PX4
            0,
            0,
            b"\x00" * 8,
            b"\x00" * 8,
            b"\x00" * 8,
            self.config.vendor_id,
            self.config.product_id,
            self.config.uid,
            [0] * 18,
        )

    def _sys_status(self) -> MavlinkMessage:
        present = self._sensors_present
        # the geofence, as PX4 reports it: present and enabled while a fence is stored
        # (the vehicle enforces it), unhealthy after a breach until disarmed or replaced
        if getattr(self.autopilot, "fence", None) is not None:
            present |= _GEOFENCE
        enabled = present if self.autopilot.armed else present & ~_CONTROLLERS
        health = present
        if getattr(self.autopilot, "fence_breached", False):
            health &= ~_GEOFENCE
        battery = self._battery.reading() if self._battery is not None else None
        if battery is None:
            voltage_mv, current_ca, remaining = 0xFFFF, -1, -1
        else:
            voltage_mv = min(0xFFFE, round(battery.voltage_v * 1000.0))
            current_ca = min(0x7FFF, round(battery.current_a * 100.0))
            remaining = round(battery.remaining * 100.0)
            if battery.charge_state != CHARGE_OK:
                health &= ~_BATTERY_SENSOR
            if battery.charge_state >= CHARGE_CRITICAL:  # the autopilot refuses to arm
                health &= ~_MSG.MAV_SYS_STATUS_PREARM_CHECK
        return mav.MAVLink_sys_status_message(
            present, enabled, health, 0, voltage_mv, current_ca, remaining, 0, 0, 0, 0, 0, 0
        )

    def _system_time(self) -> MavlinkMessage:
        epoch_us = self.config.unix_epoch_us
        unix_us = 0 if epoch_us is None else max(0, epoch_us + round(self._state.t_s * 1e6))
        return mav.MAVLink_system_time_message(unix_us, self._time_boot_ms())

    def _gps_raw_int(self) -> MavlinkMessage:
        s = self._state
        lat_deg, lon_deg, alt_m = self._geodetic()
        ve, vn = s.velocity_enu_m_s[0], s.velocity_enu_m_s[1]
        speed = math.hypot(ve, vn)
        # course over ground; unknown (UINT16_MAX) at rest, where it has no direction
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000
        alt_mm = round(alt_m * 1000.0)
        return mav.MAVLink_gps_raw_int_message(
            max(0, round((s.t_s - self._boot_t_s) * 1e6)),
            mav.GPS_FIX_TYPE_3D_FIX,
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            alt_mm,
            GPS_EPH_CM,
            GPS_EPV_CM,
            min(0xFFFE, round(speed * 100.0)),
            cog if speed >= 0.1 else 0xFFFF,
            GPS_SATELLITES,
            alt_ellipsoid=alt_mm,  # the home altitude is taken as ellipsoidal (no geoid)
            h_acc=GPS_H_ACC_MM,
            v_acc=GPS_V_ACC_MM,
            vel_acc=GPS_VEL_ACC_MM_S,
            hdg_acc=0,
            yaw=0,  # no GPS heading
        )

    def _vfr_hud(self) -> MavlinkMessage:
        s = self._state
        speed = math.hypot(s.velocity_enu_m_s[0], s.velocity_enu_m_s[1])
        heading = round(math.degrees(_ned_yaw(s.yaw_rad)) % 360.0) % 360
        throttle = 0 if self._battery is None else round(self._battery.throttle() * 100.0)
        alt_m = self.config.home.altitude_m + s.position_enu_m[2]
        # no wind in the model: airspeed is the ground speed
        return mav.MAVLink_vfr_hud_message(
            speed, speed, heading, throttle, alt_m, s.velocity_enu_m_s[2]
        )

    def _battery_status(self) -> MavlinkMessage | None:
        if self._battery is None:
            return None
        b = self._battery.reading()
        cell_mv = min(0xFFFE, round(b.cell_voltage_v * 1000.0))
        voltages = [cell_mv if k < b.cells else 0xFFFF for k in range(10)]
        return mav.MAVLink_battery_status_message(
            0,
            mav.MAV_BATTERY_FUNCTION_ALL,
            mav.MAV_BATTERY_TYPE_LIPO,
            0x7FFF,  # temperature unknown
            voltages,
            min(0x7FFF, round(b.current_a * 100.0)),
            round(b.consumed_mah),
            round(b.energy_j / 100.0),  # hJ
            round(b.remaining * 100.0),
            time_remaining=round(b.time_remaining_s),
            charge_state=b.charge_state,
        )


def _protocol_version() -> MavlinkMessage:
    return MAVLink_protocol_version_message(MAVLINK_VERSION, 100, MAVLINK_VERSION, [0] * 8, [0] * 8)


_COMMAND_REJECTIONS: dict[int, str] = {
    mav.MAV_RESULT_DENIED: "command_denied",
    mav.MAV_RESULT_UNSUPPORTED: "command_unsupported",
    mav.MAV_RESULT_FAILED: "command_failed",
}
"""The `rejected_inputs` cause of each COMMAND_ACK result that refuses a command's input."""


def _message_id(value: float) -> int:
    """A command param as a MAVLink message id (0..MAX_MESSAGE_ID), -1 if it is none."""
    if not (0.0 <= value <= MAX_MESSAGE_ID) or value != math.floor(value):  # NaN fails
        return -1
    return int(value)


def _describe(message: MavlinkMessage) -> str:
    """A message's type and sender for a log line (never raises)."""
    try:
        return f"{message.get_type()} from {message.get_srcSystem()}/{message.get_srcComponent()}"
    except Exception:
        return repr(type(message))


def _ned_yaw(yaw_enu_rad: float) -> float:
    """Heading (NED yaw, from north towards east) of a paper-frame yaw (from east towards north)."""
    heading = math.pi / 2.0 - yaw_enu_rad
    return math.atan2(math.sin(heading), math.cos(heading))


def _clamp_i16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


def _same_params(a: _Command, b: _Command) -> bool:
    return all(
        (math.isnan(x) and math.isnan(y)) or x == y for x, y in zip(a.params, b.params, strict=True)
    )
