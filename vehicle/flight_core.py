"""Batch flight core: the closed loop of n quadcopters advanced over one guidance period.

`advance` takes the 14-entry states of n vehicles (layout in `vehicle.dynamics`, re-exported
here: IX_POS, IX_VEL, I_F, IX_ATT, ...) and one setpoint per vehicle, and returns the states
duration_s later. Inside, one compiled kernel substeps the model of paper Section VII with
the outer and inner loops of Section VIII (`vehicle.control`) at the physics rate.

Choices, and why:

- Physics rate 200 Hz (h = 5 ms), classical RK4. The fastest closed-loop poles are the
  thrust channel's double pole at 15 rad/s (default gains); RK4 is stable up to
  |lambda h| ~ 2.8 and its local error grows as (lambda h)^5 / 120, which at
  lambda h = 0.075 is ~2e-8 of the state per step: over a 12 m manoeuvre the position
  differs from a 16x finer step by well under a millimetre (the unit test bounds it). 5 ms
  also resolves touchdown to a few millimetres at climb speed, and is the order of a real
  autopilot's attitude loop (PX4: 250 Hz). A period of duration_s is split into
  ceil(duration_s * rate) equal substeps, so period boundaries are hit exactly.
- Outer and inner loops are evaluated at every Runge-Kutta stage: the paper's controllers
  are continuous-time laws, so the closed loop is one smooth vector field and RK4 keeps its
  fourth order on it (a per-substep zero-order hold would make the error first order in h).
  This costs four controller evaluations per substep, a few hundred nanoseconds compiled.
- The setpoint is held for the period as the trajectory it samples: at a time tau into the
  period the loops track r_d + v_d tau + acc_d tau^2 / 2 and v_d + acc_d tau (exact for the
  quintic time law to O(tau^3)); a hold setpoint (v_d = acc_d = 0) is held literally. This
  removes the half-period lag a constant position would add at speed.
- Disarmed vehicles get zero thrust (F = F_dot = 0) and no attitude input; they fall if in
  the air and rest level on the ground at z = 0 (see the contact model in `vehicle.dynamics`).

Speed (`python -c "import vehicle.flight_core as f; f._benchmark()"`, 0.02 s periods,
median of 7 runs of 10 simulated seconds, 2-core machine under other load): about 260 us of
wall time per vehicle per simulated second in one batch of 18 (18 vehicles: ~5 ms per
simulated second, ~200x real time on one core), about 750 us for single-vehicle calls, of
which ~60 % is the Python wrapper and numba's dispatch (~15 us per call).

The integration choices above are listed as paper notes 17.
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from vehicle._jit import kernel
from vehicle.airframe import (
    GRAVITY_MPS2,
    P_F_MAX,
    P_GRAVITY,
    AirframeParams,
    ControlGains,
    param_vector,
)
from vehicle.control import inner_loop, outer_loop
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
    IX_ATT,
    IX_ATT_RATE,
    IX_POS,
    IX_VEL,
    STATE_SIZE,
    derivative_into,
    enforce_limits_into,
)
from vehicle.setpoint import KinematicState, Setpoint

__all__ = [
    "DEFAULT_PHYSICS_RATE_HZ",
    "IX_ATT",
    "IX_ATT_RATE",
    "IX_POS",
    "IX_VEL",
    "I_F",
    "I_F_DOT",
    "I_PHI",
    "I_PHI_DOT",
    "I_PSI",
    "I_PSI_DOT",
    "I_THETA",
    "I_THETA_DOT",
    "I_VX",
    "I_VY",
    "I_VZ",
    "I_X",
    "I_Y",
    "I_Z",
    "ON_GROUND_HEIGHT_M",
    "STATE_SIZE",
    "advance",
    "hover_state",
    "kinematic_state",
    "pack_setpoints",
    "physics_substeps",
]

DEFAULT_PHYSICS_RATE_HZ = 200.0
# kinematic_state reports on_ground when z is at most this (m); the contact model holds a
# resting vehicle at exactly z = 0.
ON_GROUND_HEIGHT_M = 1e-3


@kernel
def _closed_loop_derivative(
    x: NDArray[np.float64],
    tau_s: float,
    sp: NDArray[np.float64],
    p: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """X_dot under the outer and inner loops; sp = [r_d(3), v_d(3), acc_d(3), psi_d] at tau = 0."""
    half_tau2 = 0.5 * tau_s * tau_s
    f_d, phi_d, theta_d = outer_loop(
        x,
        sp[0] + sp[3] * tau_s + sp[6] * half_tau2,
        sp[1] + sp[4] * tau_s + sp[7] * half_tau2,
        sp[2] + sp[5] * tau_s + sp[8] * half_tau2,
        sp[3] + sp[6] * tau_s,
        sp[4] + sp[7] * tau_s,
        sp[5] + sp[8] * tau_s,
        sp[6],
        sp[7],
        sp[8],
        p,
    )
    u_t, u_phi, u_theta, u_psi = inner_loop(x, f_d, phi_d, theta_d, sp[9], p)
    derivative_into(x, u_t, u_phi, u_theta, u_psi, p[P_GRAVITY], out)


@kernel
def _advance_kernel(
    states: NDArray[np.float64],
    pos_d: NDArray[np.float64],
    vel_d: NDArray[np.float64],
    acc_d: NDArray[np.float64],
    yaw_d: NDArray[np.float64],
    armed: NDArray[np.bool_],
    duration_s: float,
    substeps: int,
    p: NDArray[np.float64],
    out: NDArray[np.float64],
) -> int:
    """Writes the advanced states into out; returns -1, or the first row with a non-finite
    setpoint (then nothing is written)."""
    n = states.shape[0]
    for i in range(n):
        total = yaw_d[i]
        for j in range(3):
            total += pos_d[i, j] + vel_d[i, j] + acc_d[i, j]
        if not math.isfinite(total):
            return i
    g = p[P_GRAVITY]
    f_max = p[P_F_MAX]
    h = duration_s / substeps
    x = np.empty(STATE_SIZE)
    tmp = np.empty(STATE_SIZE)
    k1 = np.empty(STATE_SIZE)
    k2 = np.empty(STATE_SIZE)
    k3 = np.empty(STATE_SIZE)
    k4 = np.empty(STATE_SIZE)
    sp = np.empty(10)
    for i in range(n):
        for j in range(STATE_SIZE):
            x[j] = states[i, j]
        for j in range(3):
            sp[j] = pos_d[i, j]
            sp[3 + j] = vel_d[i, j]
            sp[6 + j] = acc_d[i, j]
        sp[9] = yaw_d[i]
        if armed[i]:
            for s in range(substeps):
                t0 = s * h
                _closed_loop_derivative(x, t0, sp, p, k1)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + 0.5 * h * k1[j]
                _closed_loop_derivative(tmp, t0 + 0.5 * h, sp, p, k2)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + 0.5 * h * k2[j]
                _closed_loop_derivative(tmp, t0 + 0.5 * h, sp, p, k3)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + h * k3[j]
                _closed_loop_derivative(tmp, t0 + h, sp, p, k4)
                for j in range(STATE_SIZE):
                    x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                enforce_limits_into(x, g, f_max)
        else:
            # Motors off: no thrust, no torque (paper inputs all zero).
            x[I_F] = 0.0
            x[I_F_DOT] = 0.0
            for _ in range(substeps):
                derivative_into(x, 0.0, 0.0, 0.0, 0.0, g, k1)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + 0.5 * h * k1[j]
                derivative_into(tmp, 0.0, 0.0, 0.0, 0.0, g, k2)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + 0.5 * h * k2[j]
                derivative_into(tmp, 0.0, 0.0, 0.0, 0.0, g, k3)
                for j in range(STATE_SIZE):
                    tmp[j] = x[j] + h * k3[j]
                derivative_into(tmp, 0.0, 0.0, 0.0, 0.0, g, k4)
                for j in range(STATE_SIZE):
                    x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                enforce_limits_into(x, g, f_max)
                if x[I_Z] <= 0.0:
                    # Resting on its legs: level, not rotating.
                    x[I_PHI] = 0.0
                    x[I_THETA] = 0.0
                    x[I_PHI_DOT] = 0.0
                    x[I_THETA_DOT] = 0.0
                    x[I_PSI_DOT] = 0.0
        for j in range(STATE_SIZE):
            out[i, j] = x[j]
    return -1


@lru_cache(maxsize=32)
def _params(airframe: AirframeParams, gains: ControlGains) -> NDArray[np.float64]:
    return param_vector(airframe, gains)


def physics_substeps(duration_s: float, physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ) -> int:
    """Number of equal RK4 substeps that `advance` uses for one period of duration_s."""
    return max(1, math.ceil(duration_s * physics_rate_hz - 1e-9))


def _rows(name: str, value: NDArray[np.float64], n: int, width: int) -> NDArray[np.float64]:
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.shape != (n, width):
        raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
    return a


def advance(
    states: NDArray[np.float64],
    pos_d: NDArray[np.float64],
    vel_d: NDArray[np.float64],
    acc_d: NDArray[np.float64],
    yaw_d: NDArray[np.float64],
    armed: NDArray[np.bool_],
    duration_s: float,
    airframe: AirframeParams,
    gains: ControlGains,
    physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The (n, 14) states of n vehicles after duration_s under their setpoints.

    states: (n, 14) current states (layout of `vehicle.dynamics`), not modified unless it is
        also `out`.
    pos_d, vel_d, acc_d: (n, 3) desired position (m), velocity (m/s), acceleration (m/s^2),
        ground frame x east, y north, z up, sampled at the period start and extrapolated
        over the period (see the module docstring).
    yaw_d: (n,) desired yaw (rad, from east towards north).
    armed: (n,) bool; a disarmed vehicle has zero thrust.
    duration_s: the period (s), > 0; split into `physics_substeps(duration_s, rate)` RK4 steps.
    out: optional (n, 14) float64 C-contiguous array to write into (may be `states`).
    Raises ValueError for wrong shapes, a non-positive duration or non-finite setpoints.
    """
    x = np.ascontiguousarray(states, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != STATE_SIZE:
        raise ValueError(f"states must have shape (n, {STATE_SIZE}), got {x.shape}")
    n = x.shape[0]
    r = _rows("pos_d", pos_d, n, 3)
    v = _rows("vel_d", vel_d, n, 3)
    a = _rows("acc_d", acc_d, n, 3)
    psi = np.ascontiguousarray(yaw_d, dtype=np.float64)
    arm = np.ascontiguousarray(armed, dtype=np.bool_)
    if psi.shape != (n,) or arm.shape != (n,):
        raise ValueError(f"yaw_d and armed must have shape ({n},), got {psi.shape}, {arm.shape}")
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
    if out is None:
        out = np.empty((n, STATE_SIZE), dtype=np.float64)
    elif out.shape != (n, STATE_SIZE) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float64 array of shape ({n}, {STATE_SIZE})")
    substeps = physics_substeps(duration_s, physics_rate_hz)
    bad = _advance_kernel(x, r, v, a, psi, arm, duration_s, substeps, _params(airframe, gains), out)
    if bad >= 0:
        raise ValueError(f"non-finite setpoint for vehicle row {bad}")
    return out


def hover_state(
    position_enu_m: tuple[float, float, float], yaw_rad: float = 0.0
) -> NDArray[np.float64]:
    """A vehicle at rest at position_enu_m with yaw yaw_rad, level, all rates zero.

    On the ground (z = 0) the motors are off (F = 0); above it (z > 0) it hovers with F = g,
    the equilibrium of the model. A position below the ground raises ValueError.
    """
    x_m, y_m, z_m = (float(c) for c in position_enu_m)
    if not all(math.isfinite(c) for c in (x_m, y_m, z_m, yaw_rad)):
        raise ValueError(f"non-finite position or yaw: {position_enu_m}, {yaw_rad}")
    if z_m < 0.0:
        raise ValueError(f"position is below the ground: z = {z_m} m")
    state = np.zeros(STATE_SIZE, dtype=np.float64)
    state[IX_POS] = (x_m, y_m, z_m)
    state[I_PSI] = (yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
    state[I_F] = GRAVITY_MPS2 if z_m > 0.0 else 0.0
    return state


def kinematic_state(state_row: NDArray[np.float64], t_s: float) -> KinematicState:
    """The autopilot's and link's view of one 14-entry state at time t_s."""
    s = [float(c) for c in state_row]
    if len(s) != STATE_SIZE:
        raise ValueError(f"state must have {STATE_SIZE} entries, got {len(s)}")
    return KinematicState(
        t_s=t_s,
        position_enu_m=(s[I_X], s[I_Y], s[I_Z]),
        velocity_enu_m_s=(s[I_VX], s[I_VY], s[I_VZ]),
        roll_rad=s[I_PHI],
        pitch_rad=s[I_THETA],
        yaw_rad=s[I_PSI],
        on_ground=s[I_Z] <= ON_GROUND_HEIGHT_M,
    )


def pack_setpoints(
    setpoints: Sequence[Setpoint],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(pos_d (n,3), vel_d (n,3), acc_d (n,3), yaw_d (n,)) for `advance`, one row per setpoint."""
    n = len(setpoints)
    pos = np.empty((n, 3), dtype=np.float64)
    vel = np.empty((n, 3), dtype=np.float64)
    acc = np.empty((n, 3), dtype=np.float64)
    yaw = np.empty(n, dtype=np.float64)
    for i, sp in enumerate(setpoints):
        pos[i] = sp.position_enu_m
        vel[i] = sp.velocity_enu_m_s
        acc[i] = sp.accel_enu_m_s2
        yaw[i] = sp.yaw_rad
    return pos, vel, acc, yaw


def _benchmark(repeats: int = 7, sim_s: float = 10.0, period_s: float = 0.02) -> None:
    """Print microseconds of wall time per vehicle per simulated second (median of repeats)."""
    airframe, gains = AirframeParams(), ControlGains()
    for n in (1, 18):
        states = np.tile(hover_state((0.0, 0.0, 10.0)), (n, 1))
        pos = np.tile((1.0, 2.0, 10.0), (n, 1))
        zero = np.zeros((n, 3))
        yaw = np.zeros(n)
        armed = np.ones(n, dtype=np.bool_)
        advance(states, pos, zero, zero, yaw, armed, period_s, airframe, gains)  # compile
        periods = round(sim_s / period_s)
        samples = []
        for _ in range(repeats):
            x = states.copy()
            t0 = time.perf_counter()
            for _ in range(periods):
                advance(x, pos, zero, zero, yaw, armed, period_s, airframe, gains, out=x)
            samples.append((time.perf_counter() - t0) / (n * sim_s) * 1e6)
        print(f"n = {n:2d}: {float(np.median(samples)):8.1f} us per vehicle per simulated second")
