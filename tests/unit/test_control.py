"""Outer and inner loops (paper Section VIII, paper notes 11 and 12): the thrust/attitude
mapping, saturation, and closed-loop behaviour of the flight core (step, tracking, take-off).

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from vehicle import flight_core as fc
from vehicle.airframe import (
    GRAVITY_MPS2,
    AirframeParams,
    ControlGains,
    gains_from_mapping,
)
from vehicle.control import (
    MIN_VERTICAL_THRUST_FRACTION,
    AttitudeCommand,
    attitude_command,
    control_inputs,
)
from vehicle.dynamics import (
    I_F,
    I_PHI,
    I_PSI,
    I_THETA,
    IX_POS,
    IX_VEL,
    STATE_SIZE,
    thrust_direction,
)
from vehicle.errors import VehicleConfigError

pytestmark = pytest.mark.unit

AIRFRAME = AirframeParams()
GAINS = ControlGains()
# An airframe whose tilt and thrust limits bind: f_max = 12 m/s^2, 0.35 rad of tilt.
TIGHT = AirframeParams(
    mass_kg=1.5,
    max_thrust_n=18.0,
    max_tilt_rad=0.35,
    max_speed_mps=8.0,
    max_accel_mps2=3.5,
    max_climb_mps=3.0,
)
PERIOD_S = 0.02
DELTA_M = 0.5  # allowed tracking deviation delta of case 1 (sim/scenarios/case1.toml)
E3 = np.array([0.0, 0.0, 1.0])

angles = st.floats(-math.pi, math.pi, allow_nan=False)
Trajectory = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _tilt_rad(phi: float, theta: float) -> float:
    """Angle between k_b and e3: cos(tilt) = C_phi C_theta."""
    return math.acos(min(1.0, math.cos(phi) * math.cos(theta)))


def _paper_u(state: np.ndarray, r_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray) -> np.ndarray:
    """U = acc_d + kv (v_d - v) + kp (r_d - r) (paper Section VIII-A), gains per axis."""
    kp = np.array([GAINS.position_kp_xy_per_s2] * 2 + [GAINS.position_kp_z_per_s2])
    kv = np.array([GAINS.velocity_kv_xy_per_s] * 2 + [GAINS.velocity_kv_z_per_s])
    return np.asarray(a_d + kv * (v_d - state[IX_VEL]) + kp * (r_d - state[IX_POS]))


def _thrust_accel(cmd: AttitudeCommand, psi: float) -> np.ndarray:
    return np.asarray(
        cmd.thrust_per_mass_mps2 * np.array(thrust_direction(cmd.roll_rad, cmd.pitch_rad, psi))
    )


def _fly(
    state: np.ndarray,
    trajectory: Trajectory,
    t_s: float,
    yaw_rad: float = 0.0,
    airframe: AirframeParams = AIRFRAME,
) -> Iterator[tuple[float, np.ndarray]]:
    """Closed loop of one vehicle; yields (t_s, state) at the end of every period."""
    x = state.reshape(1, STATE_SIZE).copy()
    yaw, arm = np.array([yaw_rad]), np.array([True])
    for k in range(round(t_s / PERIOD_S)):
        r, v, a = trajectory(k * PERIOD_S)
        fc.advance(x, r[None], v[None], a[None], yaw, arm, PERIOD_S, airframe, GAINS, out=x)
        yield (k + 1) * PERIOD_S, x[0].copy()


def _fixed(position: tuple[float, float, float]) -> Trajectory:
    r, zero = np.array(position, dtype=np.float64), np.zeros(3)
    return lambda t_s: (r, zero, zero)


def _min_jerk(start: np.ndarray, end: np.ndarray, duration_s: float) -> Trajectory:
    """The quintic time law 10 s^3 - 15 s^4 + 6 s^5 (paper notes 6) from start to end."""
    d = end - start

    def at(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = min(max(t_s / duration_s, 0.0), 1.0)
        beta = 10 * s**3 - 15 * s**4 + 6 * s**5
        beta_dot = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
        beta_ddot = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
        return start + beta * d, beta_dot * d, beta_ddot * d

    return at


# --- outer loop: thrust and attitude from the acceleration command (paper notes 11) -------


@pytest.mark.slow
@settings(max_examples=50, deadline=None)
@given(angles)
def test_hover_command_is_g_and_level(psi: float) -> None:
    state = fc.hover_state((1.0, 2.0, 10.0), psi)
    cmd = attitude_command(state, (1.0, 2.0, 10.0), (0, 0, 0), (0, 0, 0), AIRFRAME, GAINS)
    assert cmd.thrust_per_mass_mps2 == pytest.approx(GRAVITY_MPS2, abs=1e-12)
    assert cmd.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert cmd.pitch_rad == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(control_inputs(state, cmd, psi, AIRFRAME, GAINS), 0, atol=1e-9)


def test_plus_x_acceleration_at_zero_yaw_pitches_forward() -> None:
    state = fc.hover_state((0.0, 0.0, 10.0), 0.0)
    cmd = attitude_command(state, (0, 0, 10.0), (0, 0, 0), (1.0, 0, 0), AIRFRAME, GAINS)
    assert cmd.pitch_rad > 0.0
    assert cmd.pitch_rad == pytest.approx(math.atan2(1.0, GRAVITY_MPS2))
    assert cmd.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert cmd.thrust_per_mass_mps2 == pytest.approx(math.hypot(1.0, GRAVITY_MPS2))
    # +y at zero yaw rolls left (phi < 0 for this rotation matrix: k_b,y = -S_phi).
    cmd = attitude_command(state, (0, 0, 10.0), (0, 0, 0), (0, 1.0, 0), AIRFRAME, GAINS)
    assert cmd.roll_rad < 0.0


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    angles,
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),  # position error (m)
    st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3),  # velocity error (m/s)
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),  # feed-forward accel (m/s^2)
)
def test_unsaturated_command_produces_the_paper_acceleration(
    psi: float, dr: list[float], dv: list[float], a_d: list[float]
) -> None:
    # F_bar_d k_b(phi_d, theta_d, psi) - g e3 = U for any yaw (paper notes 11).
    state = fc.hover_state((3.0, -2.0, 10.0), psi)
    r_d, v_d, acc = state[IX_POS] + dr, np.array(dv), np.array(a_d)
    cmd = attitude_command(state, r_d, v_d, acc, AIRFRAME, GAINS)
    expected = _paper_u(state, r_d, v_d, acc)
    # the premise: no saturation (the ranges reach past it: dr = (0.5, 0.5, 0) with
    # a_d = (1, 1, 0) asks 3.005 m/s^2 of a 3.0 airframe, found by hypothesis in a fresh clone)
    assume(np.hypot(*expected[:2]) < AIRFRAME.max_accel_mps2)
    np.testing.assert_allclose(_thrust_accel(cmd, psi) - GRAVITY_MPS2 * E3, expected, atol=1e-9)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    angles,
    st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3),  # position error (m)
    st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3),  # velocity (m/s)
    st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3),  # feed-forward accel (m/s^2)
    st.sampled_from([AIRFRAME, TIGHT]),
)
def test_commands_respect_tilt_thrust_and_acceleration_limits(
    psi: float, dr: list[float], v: list[float], a_d: list[float], airframe: AirframeParams
) -> None:
    state = fc.hover_state((0.0, 0.0, 10.0), psi)
    state[IX_VEL] = v
    accel = np.asarray(a_d, dtype=np.float64)  # what attitude_command makes of the list
    cmd = attitude_command(state, state[IX_POS] + dr, (0, 0, 0), accel, airframe, GAINS)
    tilt = airframe.max_tilt_rad
    assert abs(cmd.roll_rad) <= tilt + 1e-12
    assert abs(cmd.pitch_rad) <= tilt + 1e-12
    assert _tilt_rad(cmd.roll_rad, cmd.pitch_rad) <= tilt + 1e-9
    f_max = airframe.max_thrust_per_mass_mps2
    assert cmd.thrust_per_mass_mps2 >= MIN_VERTICAL_THRUST_FRACTION * GRAVITY_MPS2 - 1e-9
    assert cmd.thrust_per_mass_mps2 <= f_max + 1e-9
    a = _thrust_accel(cmd, psi)
    assert np.hypot(a[0], a[1]) <= airframe.max_accel_mps2 + 1e-9
    assert a[2] >= MIN_VERTICAL_THRUST_FRACTION * GRAVITY_MPS2 - 1e-9


def test_saturation_keeps_the_vertical_component_first() -> None:
    # TIGHT: a 30 m climb asks for U3 = kv_z * max_climb = 12 m/s^2, a3 = 21.8 > f_max = 12:
    # all thrust goes up, none sideways (altitude priority).
    state = fc.hover_state((0.0, 0.0, 10.0))
    cmd = attitude_command(state, (50.0, 0, 40.0), (0, 0, 0), (0, 0, 0), TIGHT, GAINS)
    a = _thrust_accel(cmd, 0.0)
    assert a[2] == pytest.approx(TIGHT.max_thrust_per_mass_mps2)
    assert np.hypot(a[0], a[1]) == pytest.approx(0.0, abs=1e-9)
    # Level but far: the full horizontal acceleration limit, vertical exactly g.
    cmd = attitude_command(state, (50.0, 0, 10.0), (0, 0, 0), (0, 0, 0), TIGHT, GAINS)
    a = _thrust_accel(cmd, 0.0)
    assert a[2] == pytest.approx(GRAVITY_MPS2)
    assert a[0] == pytest.approx(TIGHT.max_accel_mps2)
    # Descending hard: a3 at its floor of 0.25 g; the tilt limit cuts the horizontal part.
    cmd = attitude_command(state, (50.0, 0, -30.0), (0, 0, 0), (0, 0, 0), TIGHT, GAINS)
    a = _thrust_accel(cmd, 0.0)
    assert a[2] == pytest.approx(MIN_VERTICAL_THRUST_FRACTION * GRAVITY_MPS2)
    assert a[0] == pytest.approx(a[2] * math.tan(TIGHT.max_tilt_rad))
    assert a[0] < TIGHT.max_accel_mps2


@settings(max_examples=40, deadline=None)
@given(angles, angles)
def test_commanded_acceleration_goes_in_the_commanded_direction(psi: float, heading: float) -> None:
    # Feed-forward acceleration of 1 m/s^2 along `heading`, at yaw psi, position and
    # velocity setpoints following it: after 1 s the vehicle moves that way.
    direction = np.array([math.cos(heading), math.sin(heading), 0.0])
    state = fc.hover_state((0.0, 0.0, 10.0), psi)
    x = fc.advance(
        state[None], state[None, IX_POS], np.zeros((1, 3)), direction[None],
        np.array([psi]), np.array([True]), 1.0, AIRFRAME, GAINS,
    )[0]  # fmt: skip
    velocity = x[IX_VEL]
    assert np.dot(velocity, direction) > 0.8  # ~1 m/s after 1 s, minus the inner-loop lag
    assert np.linalg.norm(velocity - np.dot(velocity, direction) * direction) < 0.02
    if abs(psi) < 1e-9 and abs(heading) < 1e-9:
        assert x[I_THETA] > 0.0


def test_plus_x_at_zero_yaw_in_closed_loop() -> None:
    state = fc.hover_state((0.0, 0.0, 10.0), 0.0)
    x = fc.advance(
        state[None], state[None, IX_POS], np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]),
        np.zeros(1), np.array([True]), 1.0, AIRFRAME, GAINS,
    )[0]  # fmt: skip
    assert x[I_THETA] > 0.0
    assert x[3] > 0.8


# --- closed loop ---------------------------------------------------------------------------


@pytest.mark.parametrize("yaw_rad", [0.0, 2.0])
@pytest.mark.parametrize(
    "step_m", [(5.0, 0.0, 0.0), (0.0, -5.0, 0.0), (3.0, 4.0, 0.0), (0.0, 0.0, 5.0)]
)
def test_position_step_of_5_m_settles_without_overshoot(
    step_m: tuple[float, float, float], yaw_rad: float
) -> None:
    # Bounds: overshoot below 2 % of the step (0.1 m), inside 0.1 m of the target by 6 s,
    # inside 1 mm and below 1 mm/s by 15 s (seen: no overshoot, 0.1 m reached at 4.6 s).
    start = np.array([0.0, 0.0, 10.0])
    target = start + step_m
    direction = np.array(step_m) / 5.0
    samples = list(
        _fly(fc.hover_state(tuple(start), yaw_rad), _fixed(tuple(target)), 15.0, yaw_rad)
    )
    for t_s, s in samples:
        progress = np.dot(s[IX_POS] - start, direction)
        assert progress <= 5.0 + 0.1
        if t_s >= 6.0:
            assert np.linalg.norm(s[IX_POS] - target) < 0.1
        np.testing.assert_allclose(s[I_PSI], yaw_rad, atol=1e-9)
    final = samples[-1][1]
    assert np.linalg.norm(final[IX_POS] - target) < 1e-3
    assert np.linalg.norm(final[IX_VEL]) < 1e-3


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),  # velocity (m/s)
    st.lists(st.floats(-0.3, 0.3), min_size=2, max_size=2),  # roll, pitch (rad)
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),  # angle rates (rad/s)
    st.floats(5.0, 15.0),  # thrust per mass (m/s^2)
    angles,
)
def test_closed_loop_recovers_from_perturbed_states(
    v: list[float], att: list[float], rates: list[float], f: float, psi: float
) -> None:
    state = fc.hover_state((0.0, 0.0, 20.0), 0.0)
    state[IX_VEL] = v
    state[I_PHI], state[I_THETA] = att
    state[11:14] = rates
    state[I_F] = f
    samples = list(_fly(state, _fixed((0.0, 0.0, 20.0)), 15.0, psi))
    final = samples[-1][1]
    assert np.linalg.norm(final[IX_POS] - (0.0, 0.0, 20.0)) < 1e-2
    assert np.linalg.norm(final[IX_VEL]) < 1e-2
    assert abs(math.remainder(final[I_PSI] - psi, 2 * math.pi)) < 1e-3


@pytest.mark.parametrize("heading_rad", [0.0, 0.7, -2.0, math.pi])
@pytest.mark.parametrize("yaw_rad", [0.0, 1.2, -3.0])
def test_min_jerk_segment_is_tracked_within_delta(heading_rad: float, yaw_rad: float) -> None:
    # 12 m in 8 s: peak speed 1.875 * 12 / 8 = 2.8 m/s, peak acceleration 5.77 * 12 / 64 =
    # 1.08 m/s^2, inside the airframe's 5 m/s and 3 m/s^2. Seen: at most 0.056 m of deviation.
    start = np.array([1.0, 2.0, 10.0])
    end = start + 12.0 * np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    trajectory = _min_jerk(start, end, 8.0)
    peak_v = max(np.linalg.norm(trajectory(t)[1]) for t in np.linspace(0, 8, 801))
    peak_a = max(np.linalg.norm(trajectory(t)[2]) for t in np.linspace(0, 8, 801))
    assert peak_v < AIRFRAME.max_speed_mps
    assert peak_a < AIRFRAME.max_accel_mps2
    worst_m = 0.0
    for t_s, s in _fly(fc.hover_state(tuple(start), yaw_rad), trajectory, 12.0, yaw_rad):
        worst_m = max(worst_m, float(np.linalg.norm(s[IX_POS] - trajectory(t_s)[0])))
    assert worst_m < DELTA_M
    assert worst_m < 0.1  # regression guard on the tuned gains


def test_take_off_climb_to_10_m_is_tracked_within_delta() -> None:
    # From the ground with the motors at rest (F = 0), climb 10 m in 10 s (peak 1.875 m/s,
    # below the 2 m/s climb limit). Seen: at most 0.02 m of deviation.
    start, end = np.array([3.0, 4.0, 0.0]), np.array([3.0, 4.0, 10.0])
    trajectory = _min_jerk(start, end, 10.0)
    samples = list(_fly(fc.hover_state(tuple(start)), trajectory, 15.0))
    for t_s, s in samples:
        assert np.linalg.norm(s[IX_POS] - trajectory(t_s)[0]) < DELTA_M
        assert s[IX_POS][2] >= 0.0
    assert np.linalg.norm(samples[-1][1][IX_POS] - end) < 1e-3


@pytest.mark.parametrize(
    "target", [(40.0, -30.0, 10.0), (-30.0, 10.0, 30.0), (25.0, 25.0, 1.0), (0.0, 50.0, 25.0)]
)
def test_tilt_and_thrust_limits_hold_in_every_sample(target: tuple[float, float, float]) -> None:
    # Large steps on the TIGHT airframe, where the tilt and thrust limits bind. The
    # critically damped attitude loop (equal roll and pitch gains) never overshoots its
    # commands, so the vehicle's own tilt stays inside the limit too.
    state = fc.hover_state((0.0, 0.0, 10.0), 0.4)
    bound_hit = False
    for _, s in _fly(state, _fixed(target), 30.0, 0.4, TIGHT):
        cmd = attitude_command(s, target, (0, 0, 0), (0, 0, 0), TIGHT, GAINS)
        assert _tilt_rad(cmd.roll_rad, cmd.pitch_rad) <= TIGHT.max_tilt_rad + 1e-9
        assert cmd.thrust_per_mass_mps2 <= TIGHT.max_thrust_per_mass_mps2 + 1e-9
        assert _tilt_rad(s[I_PHI], s[I_THETA]) <= TIGHT.max_tilt_rad + 1e-6
        assert 0.0 <= s[I_F] <= TIGHT.max_thrust_per_mass_mps2
        # The speed limit is on the velocity command; the inner-loop lag adds < 2 %.
        assert np.hypot(s[3], s[4]) <= 1.02 * TIGHT.max_speed_mps
        a = _thrust_accel(cmd, s[I_PSI])
        limit = min(TIGHT.max_accel_mps2, a[2] * math.tan(TIGHT.max_tilt_rad))
        bound_hit |= np.hypot(a[0], a[1]) > limit - 1e-6
    assert bound_hit  # the test did exercise a limit


def test_yaw_turns_the_short_way_and_settles() -> None:
    start = fc.hover_state((0.0, 0.0, 10.0), math.pi - 0.1)
    target_yaw = -math.pi + 0.1  # 0.2 rad away across +-pi, not 6.08 rad
    worst = 0.0
    samples = list(_fly(start, _fixed((0.0, 0.0, 10.0)), 5.0, target_yaw))
    for _, s in samples:
        worst = max(worst, abs(math.remainder(s[I_PSI] - math.pi, 2 * math.pi)))
    assert worst <= 0.1 + 1e-6
    assert abs(math.remainder(samples[-1][1][I_PSI] - target_yaw, 2 * math.pi)) < 1e-3


def test_inner_loop_is_several_times_faster_and_critically_damped() -> None:
    outer = math.sqrt(max(GAINS.position_kp_xy_per_s2, GAINS.position_kp_z_per_s2))
    for k1, k2 in [
        (GAINS.thrust_k1_per_s, GAINS.thrust_k2_per_s2),
        (GAINS.roll_k1_per_s, GAINS.roll_k2_per_s2),
        (GAINS.pitch_k1_per_s, GAINS.pitch_k2_per_s2),
    ]:
        assert math.sqrt(k2) >= 5.0 * outer
        assert k1 == pytest.approx(2.0 * math.sqrt(k2))  # damping ratio 1
    for kp, kv in [
        (GAINS.position_kp_xy_per_s2, GAINS.velocity_kv_xy_per_s),
        (GAINS.position_kp_z_per_s2, GAINS.velocity_kv_z_per_s),
    ]:
        assert kv == pytest.approx(2.0 * math.sqrt(kp))


# --- gains configuration -------------------------------------------------------------------


def test_gains_from_mapping() -> None:
    table: dict[str, object] = {k: float(v) for k, v in vars(GAINS).items()}
    assert gains_from_mapping(table) == GAINS
    with pytest.raises(VehicleConfigError) as info:
        gains_from_mapping({**table, "roll_k2_per_s2": -1.0})
    assert info.value.field == "roll_k2_per_s2"
    with pytest.raises(VehicleConfigError) as info:
        gains_from_mapping({**table, "kp": 1.0})
    assert info.value.field == "kp"
    missing = dict(table)
    del missing["yaw_k1_per_s"]
    with pytest.raises(VehicleConfigError) as info:
        gains_from_mapping(missing)
    assert info.value.field == "yaw_k1_per_s"
    with pytest.raises(VehicleConfigError) as info:
        ControlGains(thrust_k1_per_s=math.inf)
    assert info.value.field == "thrust_k1_per_s"
