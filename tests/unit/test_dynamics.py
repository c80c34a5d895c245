"""The 14-state quadcopter model (paper Section VII, paper notes 10), ground contact, the
integrator, the batch flight core's helpers and the airframe configuration.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import flight_core as fc
from vehicle.airframe import (
    GRAVITY_MPS2,
    AirframeParams,
    ControlGains,
    airframe_from_mapping,
)
from vehicle.dynamics import (
    I_F,
    I_PHI,
    I_PSI,
    I_THETA,
    I_VZ,
    I_Z,
    IX_POS,
    IX_VEL,
    STATE_SIZE,
    rk4_step,
    state_derivative,
    thrust_direction,
)
from vehicle.errors import VehicleConfigError
from vehicle.setpoint import Setpoint

pytestmark = pytest.mark.unit

AIRFRAME = AirframeParams()
GAINS = ControlGains()
F_MAX = AIRFRAME.max_thrust_per_mass_mps2
PERIOD_S = 0.02
ZERO_INPUTS = np.zeros(4)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _paper_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_{phi theta psi} of paper Section II-A: rows i_b, j_b, k_b in the ground frame."""
    c, s = math.cos, math.sin
    return np.array(
        [
            [c(theta) * c(psi), c(theta) * s(psi), -s(theta)],
            [
                s(phi) * s(theta) * c(psi) - c(phi) * s(psi),
                s(phi) * s(theta) * s(psi) + c(phi) * c(psi),
                s(phi) * c(theta),
            ],
            [
                c(phi) * s(theta) * c(psi) + s(phi) * s(psi),
                c(phi) * s(theta) * s(psi) - s(phi) * c(psi),
                c(phi) * c(theta),
            ],
        ]
    )


def _one(x: np.ndarray) -> np.ndarray:
    return x.reshape(1, STATE_SIZE)


def _hold(
    state: np.ndarray, position: tuple[float, float, float], armed: bool, t_s: float
) -> Iterator[np.ndarray]:
    """Advance one vehicle for t_s holding a fixed position setpoint; yields every period."""
    x = _one(state.copy())
    pos = np.array([position])
    zero = np.zeros((1, 3))
    yaw = np.array([state[I_PSI]])
    arm = np.array([armed])
    for _ in range(round(t_s / PERIOD_S)):
        fc.advance(x, pos, zero, zero, yaw, arm, PERIOD_S, AIRFRAME, GAINS, out=x)
        yield x[0].copy()


# --- model -------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(angles, angles, angles)
def test_thrust_direction_is_the_third_row_of_the_paper_rotation(
    phi: float, theta: float, psi: float
) -> None:
    rotation = _paper_rotation(phi, theta, psi)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(thrust_direction(phi, theta, psi), rotation[2], atol=1e-12)


def test_state_derivative_matches_the_paper_model() -> None:
    # r_dot = v, v_dot = F k_b - g e3, second derivatives of F, phi, theta, psi = inputs.
    x = np.arange(STATE_SIZE, dtype=np.float64) * 0.1
    x[I_Z] = 5.0
    u = np.array([1.0, 2.0, 3.0, 4.0])
    dx = state_derivative(x, u)
    k_b = np.array(thrust_direction(x[I_PHI], x[I_THETA], x[I_PSI]))
    np.testing.assert_allclose(dx[IX_POS], x[IX_VEL])
    np.testing.assert_allclose(dx[IX_VEL], x[I_F] * k_b - [0.0, 0.0, GRAVITY_MPS2])
    np.testing.assert_allclose(dx[6:10], x[10:14])  # F, phi, theta, psi  <- their rates
    np.testing.assert_allclose(dx[10:14], u)  # rates <- [u_T, u_phi, u_theta, u_psi]


@pytest.mark.slow
@settings(max_examples=50, deadline=None)
@given(
    st.floats(-100, 100),
    st.floats(-100, 100),
    st.floats(0.1, 100),
    angles,  # x, y, z, yaw
)
def test_hover_is_an_equilibrium(x_m: float, y_m: float, z_m: float, yaw_rad: float) -> None:
    state = fc.hover_state((x_m, y_m, z_m), yaw_rad)
    assert state[I_F] == GRAVITY_MPS2
    np.testing.assert_allclose(state_derivative(state, ZERO_INPUTS), 0.0, atol=1e-12)
    # ...and of the closed loop holding that position, over 2 s.
    for s in _hold(state, (x_m, y_m, z_m), True, 2.0):
        np.testing.assert_allclose(s, state, atol=1e-9)


def test_free_fall_follows_g_t2_over_2_until_the_ground() -> None:
    z0_m, dt_s = 20.0, 0.01
    state = fc.hover_state((0.0, 0.0, z0_m))
    state[I_F] = 0.0
    t_ground_s = math.sqrt(2.0 * z0_m / GRAVITY_MPS2)
    t_s = 0.0
    for _ in range(400):
        state = rk4_step(state, ZERO_INPUTS, dt_s, F_MAX)
        t_s += dt_s
        if t_s < t_ground_s:
            # RK4 integrates a constant acceleration exactly.
            assert state[I_Z] == pytest.approx(z0_m - 0.5 * GRAVITY_MPS2 * t_s**2, abs=1e-9)
            assert state[I_VZ] == pytest.approx(-GRAVITY_MPS2 * t_s, abs=1e-9)
        elif t_s > t_ground_s + dt_s:
            assert state[I_Z] == 0.0
            np.testing.assert_array_equal(state[IX_VEL], 0.0)


def test_disarmed_vehicle_falls_and_then_sits_still() -> None:
    z0_m = 3.0
    state = fc.hover_state((1.0, 2.0, z0_m), 0.3)
    samples = list(_hold(state, (1.0, 2.0, z0_m), False, 3.0))
    t_ground_s = math.sqrt(2.0 * z0_m / GRAVITY_MPS2)
    for k, s in enumerate(samples):
        t_s = (k + 1) * PERIOD_S
        assert s[I_F] == 0.0
        if t_s < t_ground_s:
            assert s[I_Z] == pytest.approx(z0_m - 0.5 * GRAVITY_MPS2 * t_s**2, abs=1e-9)
    rest = samples[-1]
    assert rest[I_Z] == 0.0
    np.testing.assert_array_equal(rest[IX_VEL], 0.0)
    np.testing.assert_allclose(rest[IX_POS][:2], (1.0, 2.0))
    # On the ground, disarmed, for a long time: nothing moves.
    for s in _hold(rest, (5.0, 5.0, 5.0), False, 5.0):
        np.testing.assert_array_equal(s, rest)


def test_ground_holds_a_vehicle_whose_thrust_cannot_lift_it() -> None:
    state = fc.hover_state((0.0, 0.0, 0.0))
    state[I_F] = 0.9 * GRAVITY_MPS2
    state[I_THETA] = 0.2  # tilted thrust does not push it sideways either
    for _ in range(100):
        state = rk4_step(state, ZERO_INPUTS, 0.01, F_MAX)
    np.testing.assert_array_equal(state[IX_POS], 0.0)
    np.testing.assert_array_equal(state[IX_VEL], 0.0)
    # Armed with the setpoint on the ground: F settles at g, the vehicle stays put.
    rest = fc.hover_state((0.0, 0.0, 0.0))
    for s in _hold(rest, (0.0, 0.0, 0.0), True, 3.0):
        assert s[I_Z] == 0.0
        np.testing.assert_array_equal(s[IX_VEL], 0.0)
        assert 0.0 <= s[I_F] <= GRAVITY_MPS2 + 1e-9


def test_thrust_is_kept_within_the_actuator_range() -> None:
    state = fc.hover_state((0.0, 0.0, 10.0))
    for u_t in (1e4, -1e4):
        s = state.copy()
        for _ in range(50):
            s = rk4_step(s, np.array([u_t, 0.0, 0.0, 0.0]), 0.01, F_MAX)
            assert 0.0 <= s[I_F] <= F_MAX


# --- integrator ----------------------------------------------------------------------------


def _min_jerk(
    t_s: float, start: np.ndarray, end: np.ndarray, duration_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = min(max(t_s / duration_s, 0.0), 1.0)
    beta = 10 * s**3 - 15 * s**4 + 6 * s**5
    beta_dot = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    beta_ddot = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    d = end - start
    return start + beta * d, beta_dot * d, beta_ddot * d


def _fly(rate_hz: float, t_s: float) -> np.ndarray:
    start, end = np.array([0.0, 0.0, 10.0]), np.array([12.0, -3.0, 12.0])
    x = _one(fc.hover_state(tuple(start), 0.5))
    yaw, arm = np.array([1.0]), np.array([True])
    rows = []
    for k in range(round(t_s / PERIOD_S)):
        r, v, a = _min_jerk(k * PERIOD_S, start, end, 8.0)
        fc.advance(x, r[None], v[None], a[None], yaw, arm, PERIOD_S, AIRFRAME, GAINS, rate_hz, x)
        rows.append(x[0].copy())
    return np.array(rows)


def test_integrator_matches_a_16_times_finer_step() -> None:
    # The default 200 Hz RK4 against 3200 Hz over a 12 m manoeuvre with a yaw turn: the
    # error bound is 1e-6 m in position and 1e-6 m/s in velocity (seen: ~1e-9).
    coarse = _fly(fc.DEFAULT_PHYSICS_RATE_HZ, 10.0)
    fine = _fly(16 * fc.DEFAULT_PHYSICS_RATE_HZ, 10.0)
    assert np.max(np.abs(coarse[:, IX_POS] - fine[:, IX_POS])) < 1e-6
    assert np.max(np.abs(coarse[:, IX_VEL] - fine[:, IX_VEL])) < 1e-6
    assert np.max(np.abs(coarse[:, 6:] - fine[:, 6:])) < 1e-5


def test_open_loop_rk4_is_fourth_order() -> None:
    state = fc.hover_state((0.0, 0.0, 10.0))
    state[7:10] = (0.2, -0.1, 0.4)
    state[10:14] = (0.5, 0.3, -0.2, 0.1)
    u = np.array([0.3, -0.5, 0.4, 0.2])

    def run(dt_s: float) -> np.ndarray:
        s = state.copy()
        for _ in range(round(1.0 / dt_s)):
            s = rk4_step(s, u, dt_s, F_MAX)
        return s

    exact = run(1e-3)
    e1 = np.max(np.abs(run(0.1) - exact))
    e2 = np.max(np.abs(run(0.05) - exact))
    assert e2 < e1 / 12.0  # 2^4 = 16 for a fourth-order method


def test_physics_substeps_split_the_period_evenly() -> None:
    assert fc.physics_substeps(0.02) == 4
    assert fc.physics_substeps(0.021) == 5
    assert fc.physics_substeps(1e-4) == 1
    assert fc.physics_substeps(0.02, 1000.0) == 20


# --- batch interface -----------------------------------------------------------------------


def test_advance_is_per_vehicle_and_matches_single_calls() -> None:
    rng = np.random.default_rng(7)
    n = 5
    states = np.array([fc.hover_state((i, 2.0 * i, 5.0 + i), 0.1 * i) for i in range(n)])
    pos = states[:, IX_POS] + rng.normal(size=(n, 3))
    vel = rng.normal(size=(n, 3)) * 0.5
    acc = rng.normal(size=(n, 3)) * 0.5
    yaw = rng.normal(size=n)
    armed = np.array([True, False, True, True, False])
    batch = fc.advance(states, pos, vel, acc, yaw, armed, 0.05, AIRFRAME, GAINS)
    assert batch.shape == (n, STATE_SIZE)
    for i in range(n):
        one = fc.advance(
            states[i : i + 1], pos[i : i + 1], vel[i : i + 1], acc[i : i + 1],
            yaw[i : i + 1], armed[i : i + 1], 0.05, AIRFRAME, GAINS,
        )  # fmt: skip
        np.testing.assert_array_equal(one[0], batch[i])
    assert np.all(states[:, I_F] == GRAVITY_MPS2)  # input not modified


def test_advance_rejects_bad_arguments() -> None:
    x = _one(fc.hover_state((0.0, 0.0, 1.0)))
    p, z, yaw, arm = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), np.ones(1, dtype=bool)
    with pytest.raises(ValueError, match="pos_d"):
        fc.advance(x, np.zeros((2, 3)), z, z, yaw, arm, 0.02, AIRFRAME, GAINS)
    with pytest.raises(ValueError, match="duration_s"):
        fc.advance(x, p, z, z, yaw, arm, 0.0, AIRFRAME, GAINS)
    with pytest.raises(ValueError, match="non-finite"):
        fc.advance(x, np.full((1, 3), np.nan), z, z, yaw, arm, 0.02, AIRFRAME, GAINS)
    with pytest.raises(ValueError, match="states"):
        fc.advance(np.zeros((1, 13)), p, z, z, yaw, arm, 0.02, AIRFRAME, GAINS)


def test_hover_state_and_kinematic_state() -> None:
    ground = fc.hover_state((1.0, 2.0, 0.0), 4.0)
    assert ground[I_F] == 0.0
    assert ground[I_PSI] == pytest.approx(4.0 - 2.0 * math.pi)
    k = fc.kinematic_state(ground, 3.5)
    assert k.t_s == 3.5
    assert k.position_enu_m == (1.0, 2.0, 0.0)
    assert k.on_ground
    air = fc.hover_state((1.0, 2.0, 10.0))
    assert air[I_F] == GRAVITY_MPS2
    assert not fc.kinematic_state(air, 0.0).on_ground
    with pytest.raises(ValueError, match="below the ground"):
        fc.hover_state((0.0, 0.0, -1.0))


def test_pack_setpoints_rows() -> None:
    sps = [
        Setpoint(0.0, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.0, 0.0, -0.5), 1.5),
        Setpoint(0.0, (4.0, 5.0, 6.0)),
    ]
    pos, vel, acc, yaw = fc.pack_setpoints(sps)
    np.testing.assert_array_equal(pos, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(vel, [[0.1, 0.2, 0.3], [0, 0, 0]])
    np.testing.assert_array_equal(acc, [[0, 0, -0.5], [0, 0, 0]])
    np.testing.assert_array_equal(yaw, [1.5, 0.0])


# --- airframe configuration ----------------------------------------------------------------

CASE1_AIRFRAME = {
    "mass_kg": 1.5,
    "max_thrust_n": 30.0,
    "max_tilt_deg": 30.0,
    "max_speed_mps": 5.0,
    "max_accel_mps2": 3.0,
    "max_climb_mps": 2.0,
}


def test_airframe_defaults_and_the_scenario_table() -> None:
    assert AirframeParams().max_thrust_per_mass_mps2 == pytest.approx(20.0)
    af = airframe_from_mapping(CASE1_AIRFRAME)
    assert af.max_tilt_rad == pytest.approx(math.radians(30.0))
    by_rad = {k: v for k, v in CASE1_AIRFRAME.items() if k != "max_tilt_deg"}
    assert airframe_from_mapping({**by_rad, "max_tilt_rad": 0.6}) == AirframeParams()


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("mass_kg", 0.0, "mass_kg"),
        ("mass_kg", -1.0, "mass_kg"),
        ("mass_kg", math.nan, "mass_kg"),
        ("mass_kg", "heavy", "mass_kg"),
        ("mass_kg", True, "mass_kg"),
        ("max_thrust_n", 14.0, "max_thrust_n"),  # weight is 14.7 N
        ("max_thrust_n", math.inf, "max_thrust_n"),
        ("max_tilt_deg", 90.0, "max_tilt_deg"),
        ("max_tilt_deg", 0.0, "max_tilt_deg"),
        ("max_tilt_deg", 10.0, "max_accel_mps2"),  # 3 m/s^2 level needs 17 deg
        ("max_speed_mps", 0.0, "max_speed_mps"),
        ("max_climb_mps", -2.0, "max_climb_mps"),
        ("max_accel_mps2", 0.0, "max_accel_mps2"),
        ("wingspan_m", 1.0, "wingspan_m"),
    ],
)
def test_bad_airframe_values_name_the_field(key: str, value: object, field: str) -> None:
    with pytest.raises(VehicleConfigError) as info:
        airframe_from_mapping({**CASE1_AIRFRAME, key: value})
    assert info.value.field == field
    assert field in str(info.value)


def test_airframe_missing_keys_and_tilt_forms() -> None:
    for key in CASE1_AIRFRAME:
        partial = {k: v for k, v in CASE1_AIRFRAME.items() if k != key}
        with pytest.raises(VehicleConfigError) as info:
            airframe_from_mapping(partial)
        assert info.value.field in (key, "max_tilt_rad")
    with pytest.raises(VehicleConfigError, match="exactly one"):
        airframe_from_mapping({**CASE1_AIRFRAME, "max_tilt_rad": 0.5})
    with pytest.raises(VehicleConfigError) as info:
        AirframeParams(max_tilt_rad=2.0)
    assert info.value.field == "max_tilt_rad"
