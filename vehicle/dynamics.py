"""The quadcopter model of paper Section VII (eq. UAVdynamics1), with ground contact.

State (14 entries, the paper's X_i with the last entry psi_dot, paper notes 10), ground frame
x east, y north, z up (metres, seconds, radians):

    index  0..2   r = (x, y, z)                 position (m)                 IX_POS
           3..5   v = (vx, vy, vz)              velocity (m/s)               IX_VEL
           6      F  = thrust / mass            thrust per mass (m/s^2)      I_F
           7..9   phi, theta, psi               roll, pitch, yaw (rad)       IX_ATT
           10     F_dot                         (m/s^3)                      I_F_DOT
           11..13 phi_dot, theta_dot, psi_dot   (rad/s)                      IX_ATT_RATE

Inputs [u_T, u_phi, u_theta, u_psi] are the second derivatives of F, phi, theta, psi (the
rows of G with the identity, paper notes 10). Translational dynamics:

    r_dot = v,   v_dot = F k_b - g e3,
    k_b = [C_phi S_theta C_psi + S_phi S_psi, C_phi S_theta S_psi - S_phi C_psi, C_phi C_theta]

(k_b is the third row of the paper's rotation matrix R_{phi theta psi}, Section II-A).

Ground contact (not in the paper): the ground is the plane z = 0. A vehicle at z <= 0 whose
vertical thrust F k_b,z does not exceed g is held there with zero velocity (it rests on its
legs, friction holds it horizontally); a vehicle reaching the ground stops (inelastic
touchdown). A disarmed vehicle (F = 0) therefore sits still. The thrust per mass F is an
actuator quantity: it is kept in [0, max_thrust_n / mass_kg].

The compiled kernels here (`thrust_direction`, `derivative_into`, `enforce_limits_into`,
`rk4_step_into`) are what `vehicle.flight_core` integrates; `state_derivative` and `rk4_step`
are their plain-array wrappers for tests and offline use.

Ground contact and the thrust range are choices of this project (paper notes 16, 14).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vehicle._jit import kernel
from vehicle.airframe import GRAVITY_MPS2

STATE_SIZE = 14
INPUT_SIZE = 4  # [u_T, u_phi, u_theta, u_psi]

# Scalar indices (usable inside compiled kernels).
I_X, I_Y, I_Z = 0, 1, 2  # position (m)
I_VX, I_VY, I_VZ = 3, 4, 5  # velocity (m/s)
I_F = 6  # thrust per mass F (m/s^2)
I_PHI, I_THETA, I_PSI = 7, 8, 9  # roll, pitch, yaw (rad)
I_F_DOT = 10  # dF/dt (m/s^3)
I_PHI_DOT, I_THETA_DOT, I_PSI_DOT = 11, 12, 13  # Euler angle rates (rad/s)

# Slices for Python code.
IX_POS = slice(0, 3)  # position r (m)
IX_VEL = slice(3, 6)  # velocity v (m/s)
IX_ATT = slice(7, 10)  # (phi, theta, psi) (rad)
IX_ATT_RATE = slice(11, 14)  # (phi_dot, theta_dot, psi_dot) (rad/s)

# A vehicle is resting when its vertical thrust is at most g (up to this margin, m/s^2):
# the margin keeps a vehicle commanded to hover exactly at z = 0 from creeping up on
# rounding errors.
LIFT_MARGIN_MPS2 = 1e-9


@kernel
def thrust_direction(
    phi_rad: float, theta_rad: float, psi_rad: float
) -> tuple[float, float, float]:
    """Unit thrust direction k_b in the ground frame (paper notes 10)."""
    cphi, sphi = math.cos(phi_rad), math.sin(phi_rad)
    cth, sth = math.cos(theta_rad), math.sin(theta_rad)
    cpsi, spsi = math.cos(psi_rad), math.sin(psi_rad)
    return (
        cphi * sth * cpsi + sphi * spsi,
        cphi * sth * spsi - sphi * cpsi,
        cphi * cth,
    )


@kernel
def derivative_into(
    x: NDArray[np.float64],
    u_t: float,
    u_phi: float,
    u_theta: float,
    u_psi: float,
    g_mps2: float,
    out: NDArray[np.float64],
) -> None:
    """out = X_dot = F(X) + G V (paper eq. UAVdynamics), with the ground held at z = 0."""
    kx, ky, kz = thrust_direction(x[I_PHI], x[I_THETA], x[I_PSI])
    f = x[I_F]
    if x[I_Z] <= 0.0 and f * kz <= g_mps2 + LIFT_MARGIN_MPS2:
        # Resting on the ground: the normal and friction forces cancel thrust and weight.
        for k in range(6):
            out[k] = 0.0
    else:
        out[I_X] = x[I_VX]
        out[I_Y] = x[I_VY]
        out[I_Z] = x[I_VZ]
        out[I_VX] = f * kx  # f_4
        out[I_VY] = f * ky  # f_5
        out[I_VZ] = f * kz - g_mps2  # f_6
    out[I_F] = x[I_F_DOT]
    out[I_PHI] = x[I_PHI_DOT]
    out[I_THETA] = x[I_THETA_DOT]
    out[I_PSI] = x[I_PSI_DOT]
    out[I_F_DOT] = u_t
    out[I_PHI_DOT] = u_phi
    out[I_THETA_DOT] = u_theta
    out[I_PSI_DOT] = u_psi


@kernel
def enforce_limits_into(x: NDArray[np.float64], g_mps2: float, f_max_mps2: float) -> None:
    """After a step: thrust within [0, f_max], ground contact, yaw wrapped to [-pi, pi)."""
    if x[I_F] <= 0.0:
        x[I_F] = 0.0
        x[I_F_DOT] = max(x[I_F_DOT], 0.0)
    elif x[I_F] >= f_max_mps2:
        x[I_F] = f_max_mps2
        x[I_F_DOT] = min(x[I_F_DOT], 0.0)
    if x[I_Z] <= 0.0:
        kz = math.cos(x[I_PHI]) * math.cos(x[I_THETA])
        lifting = x[I_F] * kz > g_mps2 + LIFT_MARGIN_MPS2
        x[I_Z] = 0.0
        if not (lifting and x[I_VZ] >= 0.0):
            # Touchdown or resting: the legs stop the vehicle.
            x[I_VX] = 0.0
            x[I_VY] = 0.0
            x[I_VZ] = 0.0
    psi = x[I_PSI]
    if psi >= math.pi or psi < -math.pi:
        x[I_PSI] = (psi + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def rk4_step_into(
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    dt_s: float,
    g_mps2: float,
    f_max_mps2: float,
    out: NDArray[np.float64],
) -> None:
    """One classical Runge-Kutta step of the open-loop model with inputs u held over dt_s."""
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    derivative_into(x, u[0], u[1], u[2], u[3], g_mps2, k1)
    for j in range(n):
        tmp[j] = x[j] + 0.5 * dt_s * k1[j]
    derivative_into(tmp, u[0], u[1], u[2], u[3], g_mps2, k2)
    for j in range(n):
        tmp[j] = x[j] + 0.5 * dt_s * k2[j]
    derivative_into(tmp, u[0], u[1], u[2], u[3], g_mps2, k3)
    for j in range(n):
        tmp[j] = x[j] + dt_s * k3[j]
    derivative_into(tmp, u[0], u[1], u[2], u[3], g_mps2, k4)
    for j in range(n):
        out[j] = x[j] + dt_s / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    enforce_limits_into(out, g_mps2, f_max_mps2)


def _state(state: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.ascontiguousarray(state, dtype=np.float64)
    if x.shape != (STATE_SIZE,):
        raise ValueError(f"state must have shape ({STATE_SIZE},), got {x.shape}")
    return x


def _inputs(inputs: NDArray[np.float64]) -> NDArray[np.float64]:
    u = np.ascontiguousarray(inputs, dtype=np.float64)
    if u.shape != (INPUT_SIZE,):
        raise ValueError(f"inputs must have shape ({INPUT_SIZE},), got {u.shape}")
    return u


def state_derivative(
    state: NDArray[np.float64], inputs: NDArray[np.float64], g_mps2: float = GRAVITY_MPS2
) -> NDArray[np.float64]:
    """X_dot of the open-loop model for inputs [u_T, u_phi, u_theta, u_psi]."""
    x, u = _state(state), _inputs(inputs)
    out = np.empty(STATE_SIZE)
    derivative_into(x, u[0], u[1], u[2], u[3], g_mps2, out)
    return out


def rk4_step(
    state: NDArray[np.float64],
    inputs: NDArray[np.float64],
    dt_s: float,
    f_max_mps2: float,
    g_mps2: float = GRAVITY_MPS2,
) -> NDArray[np.float64]:
    """The state after dt_s of the open-loop model with the inputs held (RK4, then limits)."""
    if not math.isfinite(dt_s) or dt_s <= 0.0:
        raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    out = np.empty(STATE_SIZE)
    rk4_step_into(_state(state), _inputs(inputs), dt_s, g_mps2, f_max_mps2, out)
    return out
