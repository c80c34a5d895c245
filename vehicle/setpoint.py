"""What flows between guidance, the controllers and the link: setpoints and kinematic state.

All vectors are in the paper's ground frame (x east, y north, z up), metres and seconds,
relative to the home position; `fleet_wire.frames` converts them to MAVLink's NED.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Setpoint:
    """Desired position (m), velocity (m/s), acceleration (m/s^2) and yaw (rad) at t_s.

    This is what a leader broadcasts in POSITION_TARGET_LOCAL_NED and what a follower
    combines with its alpha-weights (paper Section VI-B).
    """

    t_s: float
    position_enu_m: Vec3
    velocity_enu_m_s: Vec3 = ZERO3
    accel_enu_m_s2: Vec3 = ZERO3
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class KinematicState:
    """The part of the 14-state vector that the autopilot and the link need, at t_s."""

    t_s: float
    position_enu_m: Vec3
    velocity_enu_m_s: Vec3
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    on_ground: bool = True
