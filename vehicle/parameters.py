"""The vehicle's parameters: PX4's names, types, units and bounds for what the vehicle really
uses, and the validation of a set (pure: no I/O; `vehicle.endpoint` speaks the MAVLink
parameter protocol and applies an accepted set).

A parameter (`ParameterSpec`) is a name of at most 16 characters (MAVLink's param_id), a
type (MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32: integers travel byte-wise, the int32's
bytes reinterpreted as the float32 param_value, as PX4 sends them), a unit, bounds or the
allowed values of an enumeration, and what it drives here. The names are PX4's, with PX4's
meaning, wherever this vehicle does what PX4's parameter controls; the one parameter of this
project's own (the formation's leader-loss timeout) has the prefix CDF_ ("cooperative
deformation flight").

`PARAMETERS` is the table, in the stable order of PARAM_REQUEST_LIST. A `ParameterStore`
holds one vehicle's current values (initialised from its configuration, so that nothing
changes until a ground station sets something) and validates a set: finite, within the
bounds (PX4's, narrowed where this vehicle's own limits are tighter: never above the
airframe's speed and acceleration limits), a whole number for an INT32, an allowed value of
an enumeration, and the cross-parameter orderings (`ORDERINGS`: BAT_EMERGEN_THR <=
BAT_CRIT_THR <= BAT_LOW_THR, MPC_LAND_SPEED <= MPC_Z_VEL_MAX_UP). A refusal is a one-line
reason naming the parameter and the value (sent as STATUSTEXT).

The mapping onto the vehicle (`autopilot_values` / `autopilot_config`,
`battery_values`, `mission_limits`):

- MIS_TAKEOFF_ALT (m): the take-off height when NAV_TAKEOFF gives none (MAVSDK's
  set_takeoff_altitude sets it), the autopilot's default take-off altitude.
- COM_DL_LOSS_T (s) and NAV_DLL_ACT (0 disabled, 1 hold): the ground-station link-loss
  failsafe (`gcs_link_timeout_s`; None when disabled). Its hold is this vehicle's failsafe
  stop (a leader stops on its trajectory, a follower keeps formation), and like every
  failsafe of this vehicle it lands failsafe_land_timeout_s (30 s) after it began unless
  the operator takes over; PX4's return, land, terminate and disarm actions are not
  implemented and refused.
- MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP (m/s), MPC_ACC_HOR (m/s^2): the autopilot's guidance
  limits (take-off, landing, transfer moves) and the mission-upload flyability check. This
  vehicle has one vertical speed limit, up and down: MPC_Z_VEL_MAX_UP bounds descents too
  (there is no MPC_Z_VEL_MAX_DN), and one acceleration limit on the magnitude along a
  move, vertical moves included (PX4 has MPC_ACC_UP_MAX and MPC_ACC_DOWN_MAX besides).
- MPC_LAND_SPEED (m/s): the landing's final descent rate below z = 0 (the push into the
  ground, `touchdown_speed_mps`), also the vertical speed under which touchdown counts.
- NAV_ACC_RAD (m): the acceptance radius of the first waypoint at a mission start and of
  the take-off altitude (PX4 has NAV_MC_ALT_RAD for the latter; this vehicle has one).
- COM_DISARM_PRFLT (s; <= 0 disables): disarm when armed without a take-off this long.
- COM_LOW_BAT_ACT (0 warning, 2 land): at the critical battery level, warn only or land in
  place; 3 (return at critical, land at emergency) is refused: return mode is not
  implemented.
- BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR (fractions of the capacity): this vehicle's
  charge-state thresholds (`vehicle.battery.BatteryBank`, per vehicle).
- CDF_LDR_LOSS_T (s): a follower's leader-loss timeout (`leader_timeout_s`).
- MAV_SYS_ID, MAV_TYPE: read only (PX4 applies a new system id only after a reboot).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from vehicle.autopilot import AutopilotConfig
from vehicle.errors import VehicleConfigError
from vehicle.guidance import MotionLimits

PARAM_TYPE_INT32 = 6
"""MAVLink's MAV_PARAM_TYPE_INT32."""
PARAM_TYPE_REAL32 = 9
"""MAVLink's MAV_PARAM_TYPE_REAL32."""

PARAM_ID_LENGTH = 16
"""Longest MAVLink param_id (characters)."""

PX4_DEFAULT_DL_LOSS_T_S = 10.0
"""PX4's COM_DL_LOSS_T default (s): reported when the configuration disables the link-loss
failsafe (NAV_DLL_ACT 0), and used once NAV_DLL_ACT enables it."""

PREFLIGHT_DISARM_DISABLED_S = -1.0
"""COM_DISARM_PRFLT reported when the configuration disables the pre-flight disarm."""

# groups: which part of the vehicle a parameter needs (the endpoint offers a group only
# when it has that part: a test's fake autopilot has no configuration to change)
GROUP_ENDPOINT = "endpoint"
GROUP_AUTOPILOT = "autopilot"
GROUP_BATTERY = "battery"
GROUP_IDENTITY = "identity"


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter.

    name: the MAVLink param_id (<= 16 characters; PX4's name, or CDF_-prefixed).
    param_type: PARAM_TYPE_INT32 or PARAM_TYPE_REAL32.
    unit: the value's unit ("m", "m/s", "s", "norm" for a fraction, "" for an enumeration).
    min_value / max_value: inclusive bounds (None: unbounded on that side).
    allowed: an enumeration's accepted values and their meaning (empty: not an enumeration).
    refused: an enumeration's PX4 values this vehicle does not implement, with the reason.
    description: one line, what it drives on this vehicle.
    px4_meaning: what PX4 documents for it (and where this vehicle differs).
    group: GROUP_* (what the endpoint needs to offer it).
    read_only: why a set is refused ("" for a settable parameter).
    """

    name: str
    param_type: int
    unit: str
    description: str
    px4_meaning: str
    group: str
    min_value: float | None = None
    max_value: float | None = None
    allowed: tuple[tuple[int, str], ...] = ()
    refused: tuple[tuple[int, str], ...] = ()
    read_only: str = ""

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= PARAM_ID_LENGTH or not self.name.isascii():
            raise VehicleConfigError("name", self.name, "must be 1..16 ASCII characters")
        if self.param_type not in (PARAM_TYPE_INT32, PARAM_TYPE_REAL32):
            raise VehicleConfigError("param_type", self.param_type, "must be INT32 or REAL32")
        if self.allowed and self.param_type != PARAM_TYPE_INT32:
            raise VehicleConfigError(self.name, self.allowed, "an enumeration must be INT32")
        lo, hi = self.min_value, self.max_value
        if lo is not None and hi is not None and not lo <= hi:
            raise VehicleConfigError(self.name, (lo, hi), "min_value must be <= max_value")

    @property
    def is_integer(self) -> bool:
        """An INT32 parameter (its value is a whole number)."""
        return self.param_type == PARAM_TYPE_INT32

    def range_text(self) -> str:
        """The accepted values as text: "0 warning, 2 land" or "[5, 300] s"."""
        if self.allowed:
            return ", ".join(f"{v} {meaning}" for v, meaning in self.allowed)
        lo = "-inf" if self.min_value is None else f"{self.min_value:g}"
        hi = "inf" if self.max_value is None else f"{self.max_value:g}"
        return f"[{lo}, {hi}] {self.unit}".rstrip()


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "MIS_TAKEOFF_ALT",
        PARAM_TYPE_REAL32,
        "m",
        "take-off height above home when NAV_TAKEOFF gives none",
        "Take-off altitude (PX4: >= 0 m; here within the autopilot's altitude range)",
        GROUP_ENDPOINT,
        min_value=0.0,
    ),
    ParameterSpec(
        "MAV_SYS_ID",
        PARAM_TYPE_INT32,
        "",
        "the vehicle's MAVLink system id",
        "MAVLink system ID (applied after a reboot)",
        GROUP_IDENTITY,
        min_value=1.0,
        max_value=250.0,
        read_only="PX4 applies a new system id only after a reboot; this vehicle does not reboot",
    ),
    ParameterSpec(
        "MAV_TYPE",
        PARAM_TYPE_INT32,
        "",
        "the vehicle type of HEARTBEAT (2: quadrotor)",
        "MAVLink airframe type",
        GROUP_IDENTITY,
        read_only="the airframe type is fixed (a quadrotor)",
    ),
    ParameterSpec(
        "MPC_XY_VEL_MAX",
        PARAM_TYPE_REAL32,
        "m/s",
        "horizontal speed limit of take-off, landing and transfer moves and of uploaded missions",
        "Maximum horizontal velocity (PX4: 0..20 m/s)",
        GROUP_ENDPOINT,
        min_value=0.1,
        max_value=20.0,
    ),
    ParameterSpec(
        "MPC_Z_VEL_MAX_UP",
        PARAM_TYPE_REAL32,
        "m/s",
        "vertical speed limit, up and down, of moves and of uploaded missions",
        "Maximum ascent velocity (PX4: 0.5..8 m/s; here it bounds descents too)",
        GROUP_ENDPOINT,
        min_value=0.5,
        max_value=8.0,
    ),
    ParameterSpec(
        "MPC_ACC_HOR",
        PARAM_TYPE_REAL32,
        "m/s^2",
        "acceleration limit of moves and of uploaded missions (magnitude along the move)",
        "Acceleration for autonomous modes (PX4: 2..15 m/s^2, horizontal only)",
        GROUP_ENDPOINT,
        min_value=2.0,
        max_value=15.0,
    ),
    ParameterSpec(
        "COM_DL_LOSS_T",
        PARAM_TYPE_INT32,
        "s",
        "ground-station silence after which the link-loss failsafe starts",
        "GCS connection loss time threshold (PX4: 5..300 s)",
        GROUP_AUTOPILOT,
        min_value=5.0,
        max_value=300.0,
    ),
    ParameterSpec(
        "NAV_DLL_ACT",
        PARAM_TYPE_INT32,
        "",
        "the link-loss failsafe: off, or hold (brake, hold, land after the failsafe timeout)",
        "GCS connection loss failsafe mode",
        GROUP_AUTOPILOT,
        allowed=((0, "disabled"), (1, "hold")),
        refused=(
            (2, "return mode is not implemented"),
            (3, "a landing link-loss failsafe is not implemented (hold lands after its timeout)"),
            (5, "flight termination is not implemented"),
            (6, "disarming in flight is not implemented"),
        ),
    ),
    ParameterSpec(
        "MPC_LAND_SPEED",
        PARAM_TYPE_REAL32,
        "m/s",
        "final descent rate of a landing, and the touchdown detection's vertical speed",
        "Landing descend rate (PX4: >= 0.6 m/s; this vehicle's final push defaults to 0.3)",
        GROUP_AUTOPILOT,
        min_value=0.1,
    ),
    ParameterSpec(
        "NAV_ACC_RAD",
        PARAM_TYPE_REAL32,
        "m",
        "acceptance radius of the first waypoint at a mission start and of the take-off altitude",
        "Acceptance radius (PX4: 0.05..200 m)",
        GROUP_AUTOPILOT,
        min_value=0.05,
        max_value=200.0,
    ),
    ParameterSpec(
        "COM_DISARM_PRFLT",
        PARAM_TYPE_REAL32,
        "s",
        "disarm when armed this long without a take-off (<= 0: never)",
        "Time-out for auto disarm if not taking off (PX4: < 0 disables)",
        GROUP_AUTOPILOT,
        max_value=3600.0,
    ),
    ParameterSpec(
        "COM_LOW_BAT_ACT",
        PARAM_TYPE_INT32,
        "",
        "at the critical battery level: warn only, or land in place",
        "Battery failsafe mode",
        GROUP_AUTOPILOT,
        allowed=((0, "warning"), (2, "land")),
        refused=(
            (1, "return mode is not implemented"),
            (3, "return mode is not implemented"),
        ),
    ),
    ParameterSpec(
        "BAT_LOW_THR",
        PARAM_TYPE_REAL32,
        "norm",
        "remaining charge below which the pack is LOW (a warning)",
        "Low threshold (PX4: 0.12..0.5)",
        GROUP_BATTERY,
        min_value=0.12,
        max_value=0.5,
    ),
    ParameterSpec(
        "BAT_CRIT_THR",
        PARAM_TYPE_REAL32,
        "norm",
        "remaining charge below which the pack is CRITICAL (COM_LOW_BAT_ACT, no arming)",
        "Critical threshold (PX4: 0.05..0.5)",
        GROUP_BATTERY,
        min_value=0.05,
        max_value=0.5,
    ),
    ParameterSpec(
        "BAT_EMERGEN_THR",
        PARAM_TYPE_REAL32,
        "norm",
        "remaining charge below which the pack is EMERGENCY (as CRITICAL here)",
        "Emergency threshold (PX4: 0.03..0.5)",
        GROUP_BATTERY,
        min_value=0.03,
        max_value=0.5,
    ),
    ParameterSpec(
        "CDF_LDR_LOSS_T",
        PARAM_TYPE_REAL32,
        "s",
        "a follower's leader-setpoint age that starts its leader-loss failsafe",
        "(this project's own: not a PX4 parameter)",
        GROUP_AUTOPILOT,
        min_value=0.1,
        max_value=60.0,
    ),
)
"""Every parameter, in PARAM_REQUEST_LIST order (a vehicle offers those of its groups)."""

SPECS: Mapping[str, ParameterSpec] = {spec.name: spec for spec in PARAMETERS}
"""The table by name."""

ORDERINGS: tuple[tuple[str, str], ...] = (
    ("BAT_EMERGEN_THR", "BAT_CRIT_THR"),
    ("BAT_CRIT_THR", "BAT_LOW_THR"),
    ("MPC_LAND_SPEED", "MPC_Z_VEL_MAX_UP"),
)
"""(lower, upper): the value of lower must not exceed that of upper (both offered)."""


def _format(value: float) -> str:
    return f"{value:g}" if math.isfinite(value) else repr(value)


class ParameterStore:
    """One vehicle's parameter values and the validation of a set.

    specs: the offered parameters, in list order; initial: a value for each (from the
    vehicle's configuration: not checked against the bounds, which only a set must meet);
    bounds: per-parameter (min, max) that narrow the spec's (None keeps that side), e.g.
    the airframe's limits as the ceiling of MPC_XY_VEL_MAX. An INT32's configured value
    that is not a whole number (a link timeout scaled by a wall-clock speed-up) is kept as
    configured; the wire sends it rounded.
    """

    def __init__(
        self,
        specs: tuple[ParameterSpec, ...],
        initial: Mapping[str, float],
        bounds: Mapping[str, tuple[float | None, float | None]] | None = None,
    ) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise VehicleConfigError("specs", names, "parameter names must be distinct")
        missing = [n for n in names if n not in initial]
        if missing:
            raise VehicleConfigError("initial", missing, "every parameter needs a value")
        self._specs = {s.name: s for s in specs}
        self._order = tuple(names)
        self._index = {n: k for k, n in enumerate(names)}
        self._values = {n: float(initial[n]) for n in names}
        self._bounds: dict[str, tuple[float | None, float | None]] = {}
        for spec in specs:
            lo, hi = spec.min_value, spec.max_value
            narrow_lo, narrow_hi = (bounds or {}).get(spec.name, (None, None))
            if narrow_lo is not None:
                lo = narrow_lo if lo is None else max(lo, narrow_lo)
            if narrow_hi is not None:
                hi = narrow_hi if hi is None else min(hi, narrow_hi)
            self._bounds[spec.name] = (lo, hi)

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters in PARAM_REQUEST_LIST order."""
        return self._order

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def spec(self, name: str) -> ParameterSpec:
        """The spec of an offered parameter (KeyError for another name)."""
        return self._specs[name]

    def index(self, name: str) -> int:
        """The parameter's param_index (its place in `names`)."""
        return self._index[name]

    def value(self, name: str) -> float:
        """The current value."""
        return self._values[name]

    def values(self) -> dict[str, float]:
        """Every current value, by name (a copy)."""
        return dict(self._values)

    def bounds(self, name: str) -> tuple[float | None, float | None]:
        """The effective (min, max) of a set (the spec's, narrowed)."""
        return self._bounds[name]

    def check(self, name: str, value: float) -> str | None:
        """Why setting name to value is refused (one line naming both), None when it is
        valid. The name must be offered (`in`)."""
        spec = self._specs[name]
        shown = f"{name} {_format(value)}"
        if spec.read_only:
            return f"{shown} refused: read-only ({spec.read_only})"
        if not math.isfinite(value):
            return f"{shown} refused: not a finite number"
        if spec.is_integer and value != math.floor(value):
            return f"{shown} refused: must be a whole number"
        if spec.allowed or spec.refused:
            reasons = dict(spec.refused)
            if int(value) in reasons:
                return f"{shown} refused: {reasons[int(value)]}"
            if int(value) not in dict(spec.allowed):
                return f"{shown} refused: must be one of {spec.range_text()}"
        lo, hi = self._bounds[name]
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            lo_text = "-inf" if lo is None else f"{lo:g}"
            hi_text = "inf" if hi is None else f"{hi:g}"
            return f"{shown} refused: must be within [{lo_text}, {hi_text}] {spec.unit}".rstrip()
        for lower, upper in ORDERINGS:
            if lower not in self._values or upper not in self._values:
                continue
            if name == lower and value > self._values[upper]:
                return f"{shown} refused: must not exceed {upper} {self._values[upper]:g}"
            if name == upper and value < self._values[lower]:
                return f"{shown} refused: must not be below {lower} {self._values[lower]:g}"
        return None

    def set(self, name: str, value: float) -> str | None:
        """Set name to value when valid (`check`); returns the refusal, None when set."""
        reason = self.check(name, value)
        if reason is None:
            self._values[name] = float(value)
        return reason

    def restore(self, name: str, value: float) -> None:
        """Put back a previous value (an accepted set that the vehicle could not apply)."""
        self._values[name] = float(value)


def int32_to_wire(value: int) -> float:
    """An INT32 parameter's param_value, byte-wise (PX4, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
    BYTEWISE): the int32's four bytes read as a float32 (a NaN for some values). value must
    fit an int32 (ValueError otherwise). The bit patterns of a float32 signaling NaN
    (magnitudes above 2 139 095 040, no parameter's value) do not survive a Python float,
    which quiets them: pymavlink's param_value is one."""
    if not -(2**31) <= value < 2**31:
        raise ValueError(f"{value} does not fit an int32")
    result: float = struct.unpack("<f", struct.pack("<i", value))[0]
    return result


def int32_from_wire(param_value: float) -> int:
    """The int32 of a byte-wise param_value (the inverse of `int32_to_wire`: the float32's
    four bytes read as an int32). A value that is no float32 (a float64 beyond its range) is
    packed as float32 first, as it would travel."""
    try:
        packed = struct.pack("<f", param_value)
    except OverflowError:
        packed = struct.pack("<f", math.copysign(math.inf, param_value))
    result: int = struct.unpack("<i", packed)[0]
    return result


def offered(groups: frozenset[str]) -> tuple[ParameterSpec, ...]:
    """The parameters of these groups, in table order."""
    return tuple(spec for spec in PARAMETERS if spec.group in groups)


def autopilot_values(config: AutopilotConfig) -> dict[str, float]:
    """The autopilot-driven parameters' values of a configuration (MIS_TAKEOFF_ALT and the
    MPC_* limits too)."""
    link_s = config.gcs_link_timeout_s
    preflight_s = config.preflight_disarm_timeout_s
    return {
        "MIS_TAKEOFF_ALT": config.takeoff_altitude_m,
        "MPC_XY_VEL_MAX": config.max_speed_mps,
        "MPC_Z_VEL_MAX_UP": config.max_climb_mps,
        "MPC_ACC_HOR": config.max_accel_mps2,
        "COM_DL_LOSS_T": PX4_DEFAULT_DL_LOSS_T_S if link_s is None else link_s,
        "NAV_DLL_ACT": 0.0 if link_s is None else 1.0,
        "MPC_LAND_SPEED": config.touchdown_speed_mps,
        "NAV_ACC_RAD": config.acceptance_radius_m,
        "COM_DISARM_PRFLT": PREFLIGHT_DISARM_DISABLED_S if preflight_s is None else preflight_s,
        "COM_LOW_BAT_ACT": 2.0 if config.critical_battery_lands else 0.0,
        "CDF_LDR_LOSS_T": config.leader_timeout_s,
    }


def autopilot_config(config: AutopilotConfig, values: Mapping[str, float]) -> AutopilotConfig:
    """config with the fields the parameters drive taken from values (validated by
    AutopilotConfig itself: VehicleConfigError when the combination is invalid)."""
    preflight_s = values["COM_DISARM_PRFLT"]
    return dataclasses.replace(
        config,
        takeoff_altitude_m=values["MIS_TAKEOFF_ALT"],
        max_speed_mps=values["MPC_XY_VEL_MAX"],
        max_climb_mps=values["MPC_Z_VEL_MAX_UP"],
        max_accel_mps2=values["MPC_ACC_HOR"],
        gcs_link_timeout_s=None if values["NAV_DLL_ACT"] == 0.0 else values["COM_DL_LOSS_T"],
        touchdown_speed_mps=values["MPC_LAND_SPEED"],
        acceptance_radius_m=values["NAV_ACC_RAD"],
        preflight_disarm_timeout_s=None if preflight_s <= 0.0 else preflight_s,
        critical_battery_lands=values["COM_LOW_BAT_ACT"] == 2.0,
        leader_timeout_s=values["CDF_LDR_LOSS_T"],
    )


def battery_values(thresholds: tuple[float, float, float]) -> dict[str, float]:
    """The battery parameters of (low, critical, emergency) thresholds (fractions)."""
    low, critical, emergency = thresholds
    return {"BAT_LOW_THR": low, "BAT_CRIT_THR": critical, "BAT_EMERGEN_THR": emergency}


def battery_thresholds(values: Mapping[str, float]) -> tuple[float, float, float]:
    """(low, critical, emergency) thresholds of the battery parameters."""
    return values["BAT_LOW_THR"], values["BAT_CRIT_THR"], values["BAT_EMERGEN_THR"]


def mission_limits(values: Mapping[str, float], airframe: MotionLimits) -> MotionLimits:
    """What uploaded waypoints are checked against: the MPC_* limits, never above the
    airframe's (airframe also gives max_position_m)."""
    return MotionLimits(
        min(values["MPC_XY_VEL_MAX"], airframe.max_speed_mps),
        min(values["MPC_Z_VEL_MAX_UP"], airframe.max_climb_mps),
        min(values["MPC_ACC_HOR"], airframe.max_accel_mps2),
        airframe.max_position_m,
    )


def airframe_ceilings(airframe: MotionLimits) -> dict[str, tuple[float | None, float | None]]:
    """The MPC_* bounds that the airframe's limits narrow (a set may not exceed them)."""
    return {
        "MPC_XY_VEL_MAX": (None, airframe.max_speed_mps),
        "MPC_Z_VEL_MAX_UP": (None, airframe.max_climb_mps),
        "MPC_ACC_HOR": (None, airframe.max_accel_mps2),
    }
