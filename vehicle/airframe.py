"""Airframe limits and controller gains of one quadcopter (validated, frozen configuration).

Two frozen dataclasses configure the flight core:

- `AirframeParams`: what the vehicle can physically do (mass, total thrust, tilt, speed,
  acceleration and climb limits). All UAVs of the fleet are identical (paper assumption 3).
- `ControlGains`: the gains of the outer (position) loop, paper Section VIII-A with the gravity
  fix of paper notes 11, and of the inner (thrust/attitude) loop, Section VIII-B with the input
  vector and yaw law of paper notes 12.

Both validate themselves on construction and raise `VehicleConfigError(field, value, reason)`.
`airframe_from_mapping` / `gains_from_mapping` build them from a parsed TOML table (e.g. the
`[airframe]` table of `sim/scenarios/*.toml`) and reject missing or unknown keys.

`param_vector` packs both into the flat float64 vector that the compiled kernels of
`vehicle.dynamics`, `vehicle.control` and `vehicle.flight_core` read; the `P_*` constants
below are its layout.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from vehicle.errors import VehicleConfigError

GRAVITY_MPS2 = 9.81  # paper Section VII: g = 9.81 m/s^2, along -e3 (z up)


def _check_positive(field: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0.0:
        raise VehicleConfigError(field, value, "must be a finite number > 0")


@dataclass(frozen=True)
class AirframeParams:
    """Physical limits of one quadcopter.

    mass_kg: take-off mass (kg).
    max_thrust_n: largest total thrust of the rotors (N); must exceed the weight mass * g,
        otherwise the vehicle cannot hover. The thrust per mass F (state entry 6) is limited
        to max_thrust_n / mass_kg (m/s^2).
    max_tilt_rad: largest roll or pitch the outer loop may command (rad), in (0, pi/2).
    max_speed_mps: horizontal speed limit (m/s) of the position loop's velocity command.
    max_accel_mps2: horizontal acceleration limit (m/s^2) of the outer-loop command; level
        flight at this acceleration must fit within max_tilt_rad and max_thrust_n.
    max_climb_mps: vertical speed limit (m/s), up and down (take-off, landing, altitude steps).
    """

    mass_kg: float = 1.5
    max_thrust_n: float = 30.0
    max_tilt_rad: float = 0.6
    max_speed_mps: float = 5.0
    max_accel_mps2: float = 3.0
    max_climb_mps: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_positive(f.name, getattr(self, f.name))
        weight_n = self.mass_kg * GRAVITY_MPS2
        if self.max_thrust_n <= weight_n:
            raise VehicleConfigError(
                "max_thrust_n", self.max_thrust_n, f"cannot hover: weight is {weight_n:.4g} N"
            )
        if self.max_tilt_rad >= math.pi / 2:
            raise VehicleConfigError("max_tilt_rad", self.max_tilt_rad, "must be in (0, pi/2)")
        needed_n = self.mass_kg * math.hypot(GRAVITY_MPS2, self.max_accel_mps2)
        needed_tilt_rad = math.atan2(self.max_accel_mps2, GRAVITY_MPS2)
        if needed_n > self.max_thrust_n or needed_tilt_rad > self.max_tilt_rad:
            raise VehicleConfigError(
                "max_accel_mps2",
                self.max_accel_mps2,
                f"level flight at this acceleration needs {needed_n:.4g} N and "
                f"{needed_tilt_rad:.3g} rad of tilt (max_thrust_n = {self.max_thrust_n:g}, "
                f"max_tilt_rad = {self.max_tilt_rad:g})",
            )

    @property
    def max_thrust_per_mass_mps2(self) -> float:
        """Largest thrust acceleration F = thrust / mass (m/s^2)."""
        return self.max_thrust_n / self.mass_kg


@dataclass(frozen=True)
class ControlGains:
    """Gains of the cascaded controller (all > 0; units given per gain).

    Outer loop (paper eq. of Section VIII-A, gravity added per paper notes 11), per axis:
        U = acc_d + kv (v_d - v) + kp (r_d - r)
    position_kp_xy_per_s2 / position_kp_z_per_s2: kp, position-error gain (1/s^2), the
        paper's gamma_2; horizontal (x, y) and vertical (z).
    velocity_kv_xy_per_s / velocity_kv_z_per_s: kv, velocity-error gain (1/s), the paper's
        gamma_1. With kp = w^2, kv = 2 w the error dynamics are critically damped at w rad/s.

    Inner loop (Section VIII-B, paper notes 12), a second-order tracker per channel:
        u = k1 (rate_d - rate) + k2 (value_d - value)   (rate_d = 0 except for yaw's feedforward)
    thrust_k1_per_s, thrust_k2_per_s2: k_Tdot (1/s) and k_T (1/s^2) of the thrust-per-mass F.
    roll_k1_per_s, roll_k2_per_s2: k_phidot (1/s) and k_phi (1/s^2) of the roll angle phi.
    pitch_k1_per_s, pitch_k2_per_s2: k_thetadot (1/s) and k_theta (1/s^2) of the pitch theta.
    yaw_k1_per_s, yaw_k2_per_s2: k_psidot (1/s) and k_psi (1/s^2) of the yaw psi.
    Each inner channel has natural frequency sqrt(k2) and damping k1 / (2 sqrt(k2)).

    Defaults (the choice paper notes 12 leaves open): outer loop critically damped at
    1.5 rad/s (x, y) and 2 rad/s (z); attitude critically damped at 10 rad/s and thrust at
    15 rad/s, i.e. the inner loop 5 to 10 times faster than the outer one; yaw at 4 rad/s.
    Critical damping (k1 = 2 sqrt(k2)) makes each inner channel's impulse response
    non-negative, so from rest it never overshoots its command: tilt and thrust stay within
    the limits the outer loop saturates its commands to.
    """

    position_kp_xy_per_s2: float = 2.25
    velocity_kv_xy_per_s: float = 3.0
    position_kp_z_per_s2: float = 4.0
    velocity_kv_z_per_s: float = 4.0
    thrust_k1_per_s: float = 30.0
    thrust_k2_per_s2: float = 225.0
    roll_k1_per_s: float = 20.0
    roll_k2_per_s2: float = 100.0
    pitch_k1_per_s: float = 20.0
    pitch_k2_per_s2: float = 100.0
    yaw_k1_per_s: float = 8.0
    yaw_k2_per_s2: float = 16.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_positive(f.name, getattr(self, f.name))


def _number(field: str, value: object) -> float:
    # bool is an int subclass; a TOML `true` is never a meaningful gain or mass.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise VehicleConfigError(field, value, "must be a number")
    return float(value)


def _check_keys(data: Mapping[str, object], allowed: set[str], required: set[str]) -> None:
    for key in data:
        if key not in allowed:
            raise VehicleConfigError(key, data[key], f"unknown key (expected {sorted(allowed)})")
    for key in sorted(required):
        if key not in data:
            raise VehicleConfigError(key, None, "missing")


def airframe_from_mapping(data: Mapping[str, object]) -> AirframeParams:
    """Validated `AirframeParams` from a mapping such as a TOML `[airframe]` table.

    Keys: mass_kg, max_thrust_n, max_speed_mps, max_accel_mps2, max_climb_mps, and exactly
    one of max_tilt_rad or max_tilt_deg (the scenario files use degrees). Every key must be
    present; unknown keys, non-numbers, non-finite or non-positive values, a thrust that
    cannot hover and a tilt outside (0, pi/2) raise VehicleConfigError naming the field.
    """
    names = {f.name for f in fields(AirframeParams)}
    base = names - {"max_tilt_rad"}
    _check_keys(data, base | {"max_tilt_rad", "max_tilt_deg"}, base)
    values = {name: _number(name, data[name]) for name in sorted(base)}
    if ("max_tilt_rad" in data) == ("max_tilt_deg" in data):
        raise VehicleConfigError(
            "max_tilt_rad",
            data.get("max_tilt_rad", data.get("max_tilt_deg")),
            "give exactly one of max_tilt_rad or max_tilt_deg",
        )
    if "max_tilt_deg" in data:
        tilt_deg = _number("max_tilt_deg", data["max_tilt_deg"])
        if not math.isfinite(tilt_deg) or not 0.0 < tilt_deg < 90.0:
            raise VehicleConfigError("max_tilt_deg", tilt_deg, "must be in (0, 90)")
        values["max_tilt_rad"] = math.radians(tilt_deg)
    else:
        values["max_tilt_rad"] = _number("max_tilt_rad", data["max_tilt_rad"])
    return AirframeParams(**values)


def gains_from_mapping(data: Mapping[str, object]) -> ControlGains:
    """Validated `ControlGains` from a mapping: every field of ControlGains, nothing else."""
    names = {f.name for f in fields(ControlGains)}
    _check_keys(data, names, names)
    return ControlGains(**{name: _number(name, data[name]) for name in sorted(names)})


# Layout of the parameter vector read by the compiled kernels (see `param_vector`).
P_GRAVITY = 0  # g (m/s^2)
P_F_MAX = 1  # largest thrust per mass, max_thrust_n / mass_kg (m/s^2)
P_TILT_MAX = 2  # max_tilt_rad (rad)
P_SPEED_MAX = 3  # max_speed_mps (m/s), horizontal
P_ACCEL_MAX = 4  # max_accel_mps2 (m/s^2), horizontal command limit
P_CLIMB_MAX = 5  # max_climb_mps (m/s)
P_KP_XY = 6  # position_kp_xy_per_s2
P_KV_XY = 7  # velocity_kv_xy_per_s
P_KP_Z = 8  # position_kp_z_per_s2
P_KV_Z = 9  # velocity_kv_z_per_s
P_KT1 = 10  # thrust_k1_per_s
P_KT2 = 11  # thrust_k2_per_s2
P_KPHI1 = 12  # roll_k1_per_s
P_KPHI2 = 13  # roll_k2_per_s2
P_KTHETA1 = 14  # pitch_k1_per_s
P_KTHETA2 = 15  # pitch_k2_per_s2
P_KPSI1 = 16  # yaw_k1_per_s
P_KPSI2 = 17  # yaw_k2_per_s2
P_SIZE = 18


def param_vector(airframe: AirframeParams, gains: ControlGains) -> NDArray[np.float64]:
    """The airframe and gains as the flat float64 vector of the kernels (layout P_*)."""
    p = np.empty(P_SIZE, dtype=np.float64)
    p[P_GRAVITY] = GRAVITY_MPS2
    p[P_F_MAX] = airframe.max_thrust_per_mass_mps2
    p[P_TILT_MAX] = airframe.max_tilt_rad
    p[P_SPEED_MAX] = airframe.max_speed_mps
    p[P_ACCEL_MAX] = airframe.max_accel_mps2
    p[P_CLIMB_MAX] = airframe.max_climb_mps
    p[P_KP_XY] = gains.position_kp_xy_per_s2
    p[P_KV_XY] = gains.velocity_kv_xy_per_s
    p[P_KP_Z] = gains.position_kp_z_per_s2
    p[P_KV_Z] = gains.velocity_kv_z_per_s
    p[P_KT1] = gains.thrust_k1_per_s
    p[P_KT2] = gains.thrust_k2_per_s2
    p[P_KPHI1] = gains.roll_k1_per_s
    p[P_KPHI2] = gains.roll_k2_per_s2
    p[P_KTHETA1] = gains.pitch_k1_per_s
    p[P_KTHETA2] = gains.pitch_k2_per_s2
    p[P_KPSI1] = gains.yaw_k1_per_s
    p[P_KPSI2] = gains.yaw_k2_per_s2
    return p
