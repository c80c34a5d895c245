"""Outer (position) and inner (thrust/attitude) loops of paper Section VIII, with saturation.

Outer loop (Section VIII-A, corrected per paper notes 11). The paper's desired error dynamics
`r_ddot = U`, `U = acc_d + gamma_1 (v_d - v) + gamma_2 (r_d - r)`, per axis with kv = gamma_1
and kp = gamma_2, is written here in the equivalent cascaded form

    v_c = v_d + (kp / kv) (r_d - r)          velocity command (m/s)
    U   = acc_d + kv (v_c - v)               acceleration command (m/s^2)

which is the paper's U exactly while nothing saturates, and lets a large position error
(a 5 m step) ask for at most max_speed_mps horizontally and max_climb_mps vertically instead
of an unbounded velocity. The horizontal part of U is then limited to max_accel_mps2 (norm);
the vertical part only by the thrust range below.

The thrust acceleration the rotors must produce is a = U + g e3 (paper notes 11: the paper
omits gravity). Saturation keeps the vertical component first (altitude priority): a3 is
clipped to [0.25 g, F_max], then the horizontal part is scaled down so that the tilt
atan(|a_h| / a3) <= max_tilt_rad and |a| <= F_max = max_thrust_n / mass_kg. Then

    F_bar_d = |a|,  sin(phi_d) = (a1 S_psi - a2 C_psi) / |a|,
    tan(theta_d) = (a1 C_psi + a2 S_psi) / a3

(paper notes 11; psi is the vehicle's yaw), which makes k_b(phi_d, theta_d, psi) = a / |a|.
Both |phi_d| and |theta_d| are then at most the tilt of a, hence at most max_tilt_rad.

Inner loop (Section VIII-B, paper notes 12), a second-order tracker of each channel:

    u_T     = k_T1 (0 - F_dot)         + k_T2 (F_bar_d - F)
    u_phi   = k_phi1 (0 - phi_dot)     + k_phi2 (phi_d - phi)
    u_theta = k_theta1 (0 - theta_dot) + k_theta2 (theta_d - theta)
    u_psi   = psi_ddot_d + k_psi1 (psi_dot_d - psi_dot) + k_psi2 wrap(psi_d - psi)

with psi_dot_d = psi_ddot_d = 0 (setpoints carry a yaw angle only) and the yaw error wrapped
to [-pi, pi) so that the vehicle turns the short way.

The compiled kernels (`outer_loop`, `inner_loop`) are evaluated by `vehicle.flight_core` at
every Runge-Kutta stage; `attitude_command` and `control_inputs` wrap them for Python.

Saturation and the yaw reference are choices of this project (paper notes 14, 15).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicle._jit import kernel
from vehicle.airframe import (
    P_ACCEL_MAX,
    P_CLIMB_MAX,
    P_F_MAX,
    P_GRAVITY,
    P_KP_XY,
    P_KP_Z,
    P_KPHI1,
    P_KPHI2,
    P_KPSI1,
    P_KPSI2,
    P_KT1,
    P_KT2,
    P_KTHETA1,
    P_KTHETA2,
    P_KV_XY,
    P_KV_Z,
    P_SPEED_MAX,
    P_TILT_MAX,
    AirframeParams,
    ControlGains,
    param_vector,
)
from vehicle.dynamics import (
    I_F,
    I_F_DOT,
    I_PHI,
    I_PHI_DOT,
    I_PSI,
    I_PSI_DOT,
    I_THETA,
    I_THETA_DOT,
    I_VX,
    I_VY,
    I_VZ,
    I_X,
    I_Y,
    I_Z,
    STATE_SIZE,
)

# The outer loop never asks for less vertical thrust acceleration than this fraction of g:
# the rotors stay loaded and theta_d = atan(./a3) stays well defined while descending.
MIN_VERTICAL_THRUST_FRACTION = 0.25


@kernel
def wrap_angle_rad(angle_rad: float) -> float:
    """The angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def outer_loop(
    x: NDArray[np.float64],
    rdx: float,
    rdy: float,
    rdz: float,
    vdx: float,
    vdy: float,
    vdz: float,
    adx: float,
    ady: float,
    adz: float,
    p: NDArray[np.float64],
) -> tuple[float, float, float]:
    """(F_bar_d (m/s^2), phi_d (rad), theta_d (rad)) for desired r_d, v_d, acc_d (ground frame).

    p is the parameter vector of `vehicle.airframe.param_vector`.
    """
    g = p[P_GRAVITY]
    f_max = p[P_F_MAX]
    a_max = p[P_ACCEL_MAX]
    # Velocity command v_c = v_d + (kp/kv)(r_d - r), limited to the airframe's speeds.
    ratio_xy = p[P_KP_XY] / p[P_KV_XY]
    vcx = vdx + ratio_xy * (rdx - x[I_X])
    vcy = vdy + ratio_xy * (rdy - x[I_Y])
    speed = math.hypot(vcx, vcy)
    if speed > p[P_SPEED_MAX]:
        scale = p[P_SPEED_MAX] / speed
        vcx *= scale
        vcy *= scale
    vcz = vdz + p[P_KP_Z] / p[P_KV_Z] * (rdz - x[I_Z])
    vcz = min(max(vcz, -p[P_CLIMB_MAX]), p[P_CLIMB_MAX])
    # U = acc_d + kv (v_c - v): the paper's fictitious input (Section VIII-A).
    ux = adx + p[P_KV_XY] * (vcx - x[I_VX])
    uy = ady + p[P_KV_XY] * (vcy - x[I_VY])
    uz = adz + p[P_KV_Z] * (vcz - x[I_VZ])
    uh = math.hypot(ux, uy)
    if uh > a_max:
        scale = a_max / uh
        ux *= scale
        uy *= scale
    # Thrust acceleration a = U + g e3 (paper notes 11), vertical component first.
    a3 = min(max(uz + g, MIN_VERTICAL_THRUST_FRACTION * g), f_max)
    ah_max = min(a3 * math.tan(p[P_TILT_MAX]), math.sqrt(max(f_max * f_max - a3 * a3, 0.0)))
    uh = math.hypot(ux, uy)
    if uh > ah_max:
        scale = ah_max / uh
        ux *= scale
        uy *= scale
    a1, a2 = ux, uy
    norm = math.sqrt(a1 * a1 + a2 * a2 + a3 * a3)
    psi = x[I_PSI]
    cpsi, spsi = math.cos(psi), math.sin(psi)
    s_phi = (a1 * spsi - a2 * cpsi) / norm
    phi_d = math.asin(min(max(s_phi, -1.0), 1.0))
    theta_d = math.atan2(a1 * cpsi + a2 * spsi, a3)
    return norm, phi_d, theta_d


@kernel
def inner_loop(
    x: NDArray[np.float64],
    f_d: float,
    phi_d: float,
    theta_d: float,
    psi_d: float,
    p: NDArray[np.float64],
) -> tuple[float, float, float, float]:
    """Inputs (u_T, u_phi, u_theta, u_psi) tracking F_bar_d, phi_d, theta_d, psi_d."""
    u_t = -p[P_KT1] * x[I_F_DOT] + p[P_KT2] * (f_d - x[I_F])
    u_phi = -p[P_KPHI1] * x[I_PHI_DOT] + p[P_KPHI2] * (phi_d - x[I_PHI])
    u_theta = -p[P_KTHETA1] * x[I_THETA_DOT] + p[P_KTHETA2] * (theta_d - x[I_THETA])
    u_psi = -p[P_KPSI1] * x[I_PSI_DOT] + p[P_KPSI2] * wrap_angle_rad(psi_d - x[I_PSI])
    return u_t, u_phi, u_theta, u_psi


@dataclass(frozen=True)
class AttitudeCommand:
    """Outer-loop output: thrust per mass (m/s^2), roll and pitch (rad) to track."""

    thrust_per_mass_mps2: float
    roll_rad: float
    pitch_rad: float


def _vec3(
    name: str, value: tuple[float, float, float] | NDArray[np.float64]
) -> NDArray[np.float64]:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must have 3 entries, got shape {v.shape}")
    return v


def _state(state: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.ascontiguousarray(state, dtype=np.float64)
    if x.shape != (STATE_SIZE,):
        raise ValueError(f"state must have shape ({STATE_SIZE},), got {x.shape}")
    return x


def attitude_command(
    state: NDArray[np.float64],
    position_enu_m: tuple[float, float, float] | NDArray[np.float64],
    velocity_enu_m_s: tuple[float, float, float] | NDArray[np.float64],
    accel_enu_m_s2: tuple[float, float, float] | NDArray[np.float64],
    airframe: AirframeParams,
    gains: ControlGains,
) -> AttitudeCommand:
    """The outer loop's saturated (F_bar_d, phi_d, theta_d) for one state and setpoint."""
    r, v, a = (
        _vec3("position_enu_m", position_enu_m),
        _vec3("velocity_enu_m_s", velocity_enu_m_s),
        _vec3("accel_enu_m_s2", accel_enu_m_s2),
    )
    f_d, phi_d, theta_d = outer_loop(
        _state(state), r[0], r[1], r[2], v[0], v[1], v[2], a[0], a[1], a[2],
        param_vector(airframe, gains),
    )  # fmt: skip
    return AttitudeCommand(float(f_d), float(phi_d), float(theta_d))


def control_inputs(
    state: NDArray[np.float64],
    command: AttitudeCommand,
    yaw_rad: float,
    airframe: AirframeParams,
    gains: ControlGains,
) -> NDArray[np.float64]:
    """The inner loop's inputs [u_T, u_phi, u_theta, u_psi] for one state and command."""
    u = inner_loop(
        _state(state),
        command.thrust_per_mass_mps2,
        command.roll_rad,
        command.pitch_rad,
        yaw_rad,
        param_vector(airframe, gains),
    )
    return np.array(u, dtype=np.float64)
