"""Guidance laws (vehicle.guidance): the leaders' quintic time law, formation combination,
take-off and landing profiles.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ground_station.trajectory import LeaderTrajectory, merge_collinear, quintic
from vehicle.errors import VehicleConfigError
from vehicle.guidance import (
    MIN_JERK_PEAK_ACCEL,
    MIN_JERK_PEAK_SPEED,
    GuidanceLimits,
    LandingProfile,
    LeaderGuidance,
    MinJerkMove,
    extrapolate,
    formation_setpoint,
    formation_state,
    min_jerk,
    move_duration_s,
    takeoff_move,
)
from vehicle.mission import LeaderMission, TimedWaypoint
from vehicle.setpoint import Setpoint

pytestmark = pytest.mark.unit

Z_HT_M = 10.0


def _mission(points_xy_m: np.ndarray, times_s: np.ndarray, z_m: float = Z_HT_M) -> LeaderMission:
    return LeaderMission(
        tuple(
            TimedWaypoint(float(t), (float(p[0]), float(p[1]), z_m))
            for t, p in zip(times_s, points_xy_m, strict=True)
        )
    )


def _sample_plan() -> tuple[np.ndarray, np.ndarray]:
    """A grid plan of 3 leaders (K + 1, 3, 2) with collinear runs, merged as the planner does."""
    rng = np.random.default_rng(7)
    start = np.array([[0.0, 0.0], [12.0, 2.0], [4.0, 11.0]])
    moves = rng.integers(-1, 2, size=(12, 3, 2)).astype(np.float64)
    moves = np.repeat(moves, rng.integers(1, 4, size=12), axis=0)  # collinear runs
    conf = np.concatenate([start[None], start[None] + np.cumsum(moves * 1.5, axis=0)], axis=0)
    times = 2.0 * np.arange(conf.shape[0], dtype=np.float64)
    return merge_collinear(conf, times)


# ----------------------------------------------------------------------------------------------
# The quintic


def test_min_jerk_boundary_conditions() -> None:
    # paper notes 6: beta goes 0 -> 1 with zero first and second derivatives at both ends.
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    assert min_jerk(-0.3) == (0.0, 0.0, 0.0)
    assert min_jerk(1.7) == (1.0, 0.0, 0.0)
    beta, dbeta, d2beta = min_jerk(0.5)
    assert beta == pytest.approx(0.5)
    assert dbeta == pytest.approx(MIN_JERK_PEAK_SPEED)
    assert d2beta == pytest.approx(0.0, abs=1e-12)


def test_min_jerk_is_the_printed_polynomial_and_its_derivatives() -> None:
    for s in np.linspace(0.0, 1.0, 101):
        beta, dbeta, d2beta = min_jerk(float(s))
        assert beta == pytest.approx(10 * s**3 - 15 * s**4 + 6 * s**5, abs=1e-14)
        assert dbeta == pytest.approx(30 * s**2 - 60 * s**3 + 30 * s**4, abs=1e-12)
        assert d2beta == pytest.approx(60 * s - 180 * s**2 + 120 * s**3, abs=1e-12)


def test_min_jerk_agrees_bit_for_bit_with_ground_station() -> None:
    s = np.linspace(-0.2, 1.2, 1401)
    b, db, d2b = quintic(s)
    for k, sk in enumerate(s):
        assert min_jerk(float(sk)) == (float(b[k]), float(db[k]), float(d2b[k]))


def test_min_jerk_peak_constants() -> None:
    s = np.linspace(0.0, 1.0, 100001)
    _, db, d2b = quintic(s)
    assert float(db.max()) == pytest.approx(MIN_JERK_PEAK_SPEED, rel=1e-8)
    assert float(np.abs(d2b).max()) == pytest.approx(MIN_JERK_PEAK_ACCEL, rel=1e-6)


# ----------------------------------------------------------------------------------------------
# Leaders


@pytest.mark.slow
def test_leader_guidance_matches_ground_station_leader_trajectory() -> None:
    waypoints, times = _sample_plan()
    traj = LeaderTrajectory(waypoints_xy_m=waypoints, times_s=times, merged=True)
    guidances = [LeaderGuidance(_mission(waypoints[:, l], times)) for l in range(3)]
    ts = np.concatenate(
        [
            np.linspace(-3.0, times[-1] + 3.0, 997),
            times,  # exactly at every waypoint
            times[1:] - 1e-9,
            times[:-1] + 1e-9,
        ]
    )
    pos, vel, acc = traj.sample(ts)
    for k, t in enumerate(ts):
        for l, g in enumerate(guidances):
            p, v, a = g.evaluate(float(t))
            np.testing.assert_allclose(p[:2], pos[k, l], rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(v[:2], vel[k, l], rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(a[:2], acc[k, l], rtol=0.0, atol=1e-12)
            assert p[2] == Z_HT_M
            assert v[2] == 0.0
            assert a[2] == 0.0


def test_leader_guidance_independent_numbers() -> None:
    # One segment (0, 0, 10) -> (10, 20, 10) over 4 s, computed by hand.
    mission = LeaderMission(
        (TimedWaypoint(0.0, (0.0, 0.0, 10.0)), TimedWaypoint(4.0, (10.0, 20.0, 10.0)))
    )
    g = LeaderGuidance(mission)
    p, v, a = g.evaluate(2.0)  # s = 1/2: beta = 1/2, dbeta/ds = 15/8, d2beta/ds2 = 0
    assert p == pytest.approx((5.0, 10.0, 10.0))
    assert v == pytest.approx((10.0 * 1.875 / 4.0, 20.0 * 1.875 / 4.0, 0.0))
    assert a == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    p, v, a = g.evaluate(1.0)  # s = 1/4
    s = 0.25
    beta = 10 * s**3 - 15 * s**4 + 6 * s**5
    dbeta = (30 * s**2 - 60 * s**3 + 30 * s**4) / 4.0
    d2beta = (60 * s - 180 * s**2 + 120 * s**3) / 16.0
    assert p == pytest.approx((10.0 * beta, 20.0 * beta, 10.0))
    assert v == pytest.approx((10.0 * dbeta, 20.0 * dbeta, 0.0))
    assert a == pytest.approx((10.0 * d2beta, 20.0 * d2beta, 0.0))


def test_leader_guidance_before_start_and_after_end() -> None:
    waypoints, times = _sample_plan()
    g = LeaderGuidance(_mission(waypoints[:, 0], times))
    first = (float(waypoints[0, 0, 0]), float(waypoints[0, 0, 1]), Z_HT_M)
    last = (float(waypoints[-1, 0, 0]), float(waypoints[-1, 0, 1]), Z_HT_M)
    assert g.evaluate(-5.0) == (first, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert g.evaluate(float(times[-1])) == (last, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert g.evaluate(float(times[-1]) + 100.0) == (last, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert g.duration_s == float(times[-1])


def test_leader_guidance_is_c2_and_derivatives_are_consistent() -> None:
    waypoints, times = _sample_plan()
    g = LeaderGuidance(_mission(waypoints[:, 1], times))
    h = 1e-5
    for t in np.linspace(0.01, float(times[-1]) - 0.01, 301):
        pm, vm, _ = g.evaluate(float(t) - h)
        pp, vp, _ = g.evaluate(float(t) + h)
        _, v, a = g.evaluate(float(t))
        for i in range(3):
            assert (pp[i] - pm[i]) / (2 * h) == pytest.approx(v[i], abs=1e-5)
            assert (vp[i] - vm[i]) / (2 * h) == pytest.approx(a[i], abs=1e-4)
    for t in times:  # zero velocity and acceleration at each waypoint, both sides
        for dt in (-1e-9, 0.0, 1e-9):
            _, v, a = g.evaluate(float(t) + dt)
            assert max(abs(x) for x in v) < 1e-6
            assert max(abs(x) for x in a) < 1e-6


def test_leader_guidance_segment_index_and_single_waypoint() -> None:
    mission = LeaderMission(
        (
            TimedWaypoint(0.0, (0.0, 0.0, 10.0)),
            TimedWaypoint(2.0, (1.0, 0.0, 10.0)),
            TimedWaypoint(5.0, (1.0, 3.0, 10.0)),
        )
    )
    g = LeaderGuidance(mission)
    assert [g.segment_index(t) for t in (-1.0, 0.0, 1.9, 2.0, 4.9, 5.0, 9.0)] == [
        0,
        0,
        0,
        1,
        1,
        1,
        1,
    ]
    single = LeaderGuidance(LeaderMission((TimedWaypoint(0.0, (3.0, 4.0, 10.0)),)))
    assert single.segment_index(2.0) == 0
    assert single.evaluate(2.0)[0] == (3.0, 4.0, 10.0)
    sp = g.setpoint(100.0, 1.0, 0.25)
    assert sp.t_s == 100.0
    assert sp.yaw_rad == 0.25
    assert (sp.position_enu_m, sp.velocity_enu_m_s, sp.accel_enu_m_s2) == g.evaluate(1.0)


# ----------------------------------------------------------------------------------------------
# Followers


def test_formation_state_is_the_alpha_weighted_leader_state() -> None:
    waypoints, times = _sample_plan()
    guidances = [LeaderGuidance(_mission(waypoints[:, l], times)) for l in range(3)]
    alphas = (0.2, 0.5, 0.3)
    traj = LeaderTrajectory(waypoints_xy_m=waypoints, times_s=times, merged=True)
    for t in np.linspace(0.0, float(times[-1]), 113):
        sps = [g.setpoint(float(t), float(t)) for g in guidances]
        p, v, a = formation_state(float(t), sps, alphas)
        lp, lv, la = traj.state(float(t))
        np.testing.assert_allclose(p[:2], np.asarray(alphas) @ lp, atol=1e-12)
        np.testing.assert_allclose(v[:2], np.asarray(alphas) @ lv, atol=1e-12)
        np.testing.assert_allclose(a[:2], np.asarray(alphas) @ la, atol=1e-12)
        assert p[2] == pytest.approx(Z_HT_M, abs=1e-12)


def test_formation_state_extrapolates_old_setpoints() -> None:
    sps = [
        Setpoint(1.0, (0.0, 0.0, 10.0), (1.0, 0.0, 0.0), (0.0, 2.0, 0.0)),
        Setpoint(1.1, (4.0, 0.0, 10.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0)),
        Setpoint(1.2, (0.0, 4.0, 10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    ]
    alphas = (0.5, 0.25, 0.25)
    t = 1.2
    p, v, a = formation_state(t, sps, alphas)
    expected = [extrapolate(sp, t) for sp in sps]
    assert expected[0][0] == pytest.approx((0.2, 0.5 * 2.0 * 0.2**2, 10.0))
    assert expected[0][1] == pytest.approx((1.0, 0.4, 0.0))
    assert expected[1][0] == pytest.approx((4.0, 0.1, 10.0))
    assert expected[2][0] == pytest.approx((0.0, 4.0, 10.0))
    for i in range(3):
        assert p[i] == pytest.approx(
            sum(w * e[0][i] for w, e in zip(alphas, expected, strict=True))
        )
        assert v[i] == pytest.approx(
            sum(w * e[1][i] for w, e in zip(alphas, expected, strict=True))
        )
        assert a[i] == pytest.approx(
            sum(w * e[2][i] for w, e in zip(alphas, expected, strict=True))
        )
    sp = formation_setpoint(t, sps, alphas, 0.0)
    assert sp.t_s == t
    assert sp.position_enu_m == p
    assert sp.yaw_rad == 0.0


# ----------------------------------------------------------------------------------------------
# Take-off, landing, transfers


def _peaks(setpoints: list[Setpoint]) -> tuple[float, float, float]:
    """Largest horizontal speed, vertical speed and acceleration magnitude seen."""
    vh = max(math.hypot(sp.velocity_enu_m_s[0], sp.velocity_enu_m_s[1]) for sp in setpoints)
    vz = max(abs(sp.velocity_enu_m_s[2]) for sp in setpoints)
    acc = max(math.sqrt(sum(x * x for x in sp.accel_enu_m_s2)) for sp in setpoints)
    return vh, vz, acc


@pytest.mark.parametrize("altitude_m", [1.0, 10.0, 40.0])
def test_takeoff_respects_climb_rate_and_reaches_altitude(altitude_m: float) -> None:
    limits = GuidanceLimits(max_speed_mps=5.0, max_climb_mps=2.0, max_accel_mps2=3.0)
    move = takeoff_move(3.0, (1.0, 2.0, 0.05), altitude_m, limits)
    sps = [move.setpoint(float(t)) for t in np.linspace(2.0, move.end_t_s + 1.0, 4001)]
    vh, vz, acc = _peaks(sps)
    assert vh == 0.0
    assert vz <= limits.max_climb_mps * (1 + 1e-9)
    assert acc <= limits.max_accel_mps2 * (1 + 1e-6)
    # The tighter of the two limits is active (the move is as fast as allowed).
    assert max(vz / limits.max_climb_mps, acc / limits.max_accel_mps2) == pytest.approx(
        1.0, rel=1e-3
    )
    assert all(sp.position_enu_m[:2] == (1.0, 2.0) for sp in sps)
    assert sps[0].position_enu_m[2] == 0.05
    assert sps[-1].position_enu_m == (1.0, 2.0, altitude_m)
    assert move.finished(move.end_t_s)
    assert not move.finished(move.end_t_s - 1e-6)
    zs = [sp.position_enu_m[2] for sp in sps]
    assert all(b >= a for a, b in itertools.pairwise(zs))  # monotone climb


def test_landing_profile_descends_within_limits_then_pushes_into_the_ground() -> None:
    limits = GuidanceLimits(max_climb_mps=1.5)
    prof = LandingProfile(0.0, (3.0, -2.0, 12.0), limits, touchdown_speed_mps=0.3)
    end = prof.descent_end_t_s
    assert end == pytest.approx(MIN_JERK_PEAK_SPEED * 12.0 / 1.5)
    sps = [prof.setpoint(float(t)) for t in np.linspace(0.0, end + 2.0, 5001)]
    _, vz, _ = _peaks(sps)
    assert vz <= 1.5 * (1 + 1e-9)
    assert all(sp.position_enu_m[:2] == (3.0, -2.0) for sp in sps)
    assert prof.setpoint(end).position_enu_m == (3.0, -2.0, 0.0)
    tail = prof.setpoint(end + 2.0)
    assert tail.position_enu_m[2] == pytest.approx(-0.6)
    assert tail.velocity_enu_m_s == (0.0, 0.0, -0.3)
    zs = [sp.position_enu_m[2] for sp in sps]
    assert all(b <= a for a, b in itertools.pairwise(zs))  # monotone descent


def test_landing_from_the_ground_is_only_the_tail() -> None:
    prof = LandingProfile(5.0, (0.0, 0.0, 0.0), GuidanceLimits(), touchdown_speed_mps=0.2)
    assert prof.descent_end_t_s == 5.0
    assert prof.setpoint(6.0).position_enu_m == pytest.approx((0.0, 0.0, -0.2))


def test_transfer_move_respects_horizontal_speed() -> None:
    limits = GuidanceLimits(max_speed_mps=2.0, max_climb_mps=1.0, max_accel_mps2=10.0)
    start, end = (0.0, 0.0, 10.0), (30.0, 40.0, 12.0)
    dur = move_duration_s(start, end, limits)
    assert dur == pytest.approx(1.875 * 50.0 / 2.0)
    move = MinJerkMove.within_limits(1.0, start, end, limits)
    sps = [move.setpoint(float(t)) for t in np.linspace(0.0, move.end_t_s + 1, 3001)]
    vh, vz, _ = _peaks(sps)
    assert vh <= 2.0 * (1 + 1e-9)
    assert vz <= 1.0
    assert move.setpoint(0.5).position_enu_m == start
    assert move.setpoint(move.end_t_s).position_enu_m == end
    assert move_duration_s(start, start, limits) == 0.0
    jump = MinJerkMove(0.0, start, end, 0.0)
    assert jump.setpoint(0.0).position_enu_m == end


def test_limits_validation() -> None:
    with pytest.raises(VehicleConfigError, match="max_climb_mps"):
        GuidanceLimits(max_climb_mps=0.0)
    with pytest.raises(VehicleConfigError, match="max_speed_mps"):
        GuidanceLimits(max_speed_mps=math.nan)
    with pytest.raises(ValueError, match="duration"):
        MinJerkMove(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), -1.0)


def test_formation_state_needs_three_leaders() -> None:
    sp = Setpoint(0.0, (0.0, 0.0, 10.0))
    with pytest.raises(ValueError, match="3 leader setpoints"):
        formation_state(0.0, [sp, sp], (0.5, 0.5))


@pytest.mark.slow
def test_leader_guidance_matches_a_planned_small_scenario() -> None:
    # The planner's own output (A* on the small test scenario, collinear steps merged): each
    # leader's mission, evaluated on the vehicle, equals the ground station's trajectory.
    from ground_station.planner.planning import plan_deformation
    from ground_station.trajectory import build_leader_trajectory
    from tests.scenarios_small import small_scenario

    scenario = small_scenario()
    traj = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    assert traj.n_segments >= 2
    z_m = float(scenario.z_m)
    times = traj.times_s - traj.times_s[0]
    guidances = [LeaderGuidance(_mission(traj.waypoints_xy_m[:, l], times, z_m)) for l in range(3)]
    ts = np.linspace(-1.0, float(times[-1]) + 1.0, 2001)
    pos, vel, acc = traj.sample(ts + traj.times_s[0])
    for k, t in enumerate(ts):
        for l, g in enumerate(guidances):
            p, v, a = g.evaluate(float(t))
            np.testing.assert_allclose(p, (*pos[k, l], z_m), rtol=0.0, atol=1e-9)
            np.testing.assert_allclose(v, (*vel[k, l], 0.0), rtol=0.0, atol=1e-9)
            np.testing.assert_allclose(a, (*acc[k, l], 0.0), rtol=0.0, atol=1e-9)
