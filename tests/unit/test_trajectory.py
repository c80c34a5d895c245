"""Leaders' time law, collinear merging and sampling (ground_station.trajectory).

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ground_station.errors import PlanningError
from ground_station.planner.planning import plan_deformation
from ground_station.planner.result import SearchResult
from ground_station.scenario import Scenario
from ground_station.trajectory import (
    LeaderTrajectory,
    build_leader_trajectory,
    merge_collinear,
    quintic,
    uav_desired_states,
)
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.unit

DT_S = 2.0


@pytest.fixture(scope="module")
def planned() -> tuple[Scenario, SearchResult]:
    scenario = small_scenario()
    return scenario, plan_deformation(scenario, progress=False)


def _configs_from_moves(moves: list[tuple[int, ...]], dp_m: float = 1.0) -> np.ndarray:
    start = np.array([[2.0, 2.0], [8.0, 4.0], [2.0, 9.0]])
    steps = np.asarray(moves, dtype=np.float64).reshape(-1, 3, 2) * dp_m
    return np.concatenate([start[None], start[None] + np.cumsum(steps, axis=0)], axis=0)


# ---- quintic ------------------------------------------------------------------------------


def test_quintic_boundary_conditions_and_peaks() -> None:
    beta, dbeta, d2beta = quintic(np.array([0.0, 1.0]))
    np.testing.assert_allclose(beta, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(dbeta, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(d2beta, [0.0, 0.0], atol=1e-15)
    s = np.linspace(0.0, 1.0, 100_001)
    beta, dbeta, d2beta = quintic(s)
    assert np.all(np.diff(beta) >= 0.0)  # monotone 0 -> 1 (paper notes 6)
    assert dbeta.max() == pytest.approx(1.875, rel=1e-8)
    assert s[np.argmax(dbeta)] == pytest.approx(0.5)
    assert np.abs(d2beta).max() == pytest.approx(10.0 / np.sqrt(3.0), rel=1e-6)
    # derivatives are consistent
    np.testing.assert_allclose(np.gradient(beta, s), dbeta, atol=1e-6)
    np.testing.assert_allclose(np.gradient(dbeta, s)[1:-1], d2beta[1:-1], atol=1e-6)
    # clipped outside [0, 1]
    b, db, d2b = quintic(np.array([-0.5, 1.5]))
    np.testing.assert_allclose(b, [0.0, 1.0])
    np.testing.assert_allclose(db, [0.0, 0.0])
    np.testing.assert_allclose(d2b, [0.0, 0.0])


# ---- merging ------------------------------------------------------------------------------


def test_merge_groups_same_direction_and_stays() -> None:
    a = (1, 0, 1, 1, 0, 1)
    b = (1, 0, 0, 0, -1, 1)
    stay = (0,) * 6
    conf = _configs_from_moves([a, a, a, b, stay, stay, a, a])
    times = DT_S * np.arange(conf.shape[0], dtype=np.float64)
    wp, ts = merge_collinear(conf, times)
    np.testing.assert_array_equal(ts, DT_S * np.array([0, 3, 4, 6, 8]))
    np.testing.assert_array_equal(wp, conf[[0, 3, 4, 6, 8]])


def test_merge_distinguishes_opposite_directions() -> None:
    a = (1, 0, 1, 0, 1, 0)
    minus_a = tuple(-x for x in a)
    conf = _configs_from_moves([a, minus_a, a])
    wp, _ts = merge_collinear(conf, DT_S * np.arange(4, dtype=np.float64))
    assert wp.shape[0] == 4  # nothing merged


_MOVE = st.tuples(*[st.integers(-1, 1)] * 6)


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    moves=st.lists(
        st.sampled_from([(1, 0, 1, 0, 1, 0), (0,) * 6, (1, 1, 0, 1, -1, 0)]) | _MOVE,
        min_size=1,
        max_size=25,
    ),
    dp_m=st.sampled_from([0.5, 1.0, 2.5]),
)
def test_merge_keeps_every_configuration_and_its_time(
    moves: list[tuple[int, ...]], dp_m: float
) -> None:
    conf = _configs_from_moves(moves, dp_m)
    times = DT_S * np.arange(conf.shape[0], dtype=np.float64)
    wp, ts = merge_collinear(conf, times)
    # waypoints are configurations of the search, reached at the search's time
    idx = np.rint(ts / DT_S).astype(int)
    np.testing.assert_array_equal(wp, conf[idx])
    assert idx[0] == 0 and idx[-1] == conf.shape[0] - 1
    # every original configuration lies on its merged segment, at the affine fraction of time
    traj = LeaderTrajectory(wp, ts, merged=True)
    for k in range(conf.shape[0]):
        i = min(int(np.searchsorted(idx, k, side="right")) - 1, len(idx) - 2)
        frac = (k - idx[i]) / (idx[i + 1] - idx[i])
        np.testing.assert_allclose(conf[k], wp[i] + frac * (wp[i + 1] - wp[i]), atol=1e-12)
    # maximal: two consecutive merged segments never share a direction
    seg = np.diff(wp, axis=0).reshape(-1, 6)
    for u, v in itertools.pairwise(seg):
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        if nu == 0.0 and nv == 0.0:
            pytest.fail("two consecutive hold segments")
        if nu > 0.0 and nv > 0.0:
            assert np.dot(u, v) / (nu * nv) < 1.0 - 1e-9
    assert traj.duration_s == pytest.approx(times[-1])


# ---- sampling -----------------------------------------------------------------------------


def _traj() -> LeaderTrajectory:
    a = (1, 0, 1, 1, 0, 1)
    b = (1, 1, 0, 0, -1, 1)
    conf = _configs_from_moves([a, a, b, (0,) * 6, b, a])
    wp, ts = merge_collinear(conf, DT_S * np.arange(conf.shape[0], dtype=np.float64))
    return LeaderTrajectory(wp, ts, merged=True)


def test_waypoints_reproduced_with_zero_velocity_and_acceleration() -> None:
    traj = _traj()
    pos, vel, acc = traj.sample(traj.times_s)
    np.testing.assert_allclose(pos, traj.waypoints_xy_m, atol=1e-12)
    np.testing.assert_allclose(vel, 0.0, atol=1e-12)
    np.testing.assert_allclose(acc, 0.0, atol=1e-12)
    # C2 at every interior waypoint: limits from both sides agree (and vanish)
    eps = 1e-7
    for t in traj.times_s[1:-1]:
        left = traj.sample(np.array([t - eps]))
        right = traj.sample(np.array([t + eps]))
        for lhs, rhs in zip(left, right, strict=True):
            np.testing.assert_allclose(lhs, rhs, atol=1e-5)


def test_holds_before_start_and_after_end() -> None:
    traj = _traj()
    for t, k in ((-5.0, 0), (traj.times_s[-1] + 7.0, -1)):
        pos, vel, acc = traj.state(t)
        np.testing.assert_allclose(pos, traj.waypoints_xy_m[k])
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)


def test_numerical_derivatives_match() -> None:
    traj = _traj()
    ts = np.linspace(0.0, traj.times_s[-1], 20_001)
    pos, vel, acc = traj.sample(ts)
    h = ts[1] - ts[0]
    np.testing.assert_allclose(np.gradient(pos, h, axis=0)[1:-1], vel[1:-1], atol=1e-5)
    # the jerk jumps at waypoints (the law is C2, not C3): compare away from them
    away = np.abs(ts[:, None] - traj.times_s[None, :]).min(axis=1) > 2.0 * h
    away[[0, -1]] = False
    np.testing.assert_allclose(np.gradient(vel, h, axis=0)[away], acc[away], atol=1e-5)


def test_segment_peaks_bound_and_are_attained() -> None:
    traj = _traj()
    speed_peak, accel_peak = traj.segment_peaks()
    ts = np.linspace(0.0, traj.times_s[-1], 40_001)
    _, vel, acc = traj.sample(ts)
    seg = np.clip(np.searchsorted(traj.times_s, ts, side="right") - 1, 0, traj.n_segments - 1)
    speed = np.linalg.norm(vel, axis=-1).max(axis=-1)
    accel = np.linalg.norm(acc, axis=-1).max(axis=-1)
    for i in range(traj.n_segments):
        assert speed[seg == i].max() <= speed_peak[i] * (1 + 1e-9)
        assert speed[seg == i].max() == pytest.approx(speed_peak[i], rel=1e-3, abs=1e-12)
        assert accel[seg == i].max() <= accel_peak[i] * (1 + 1e-9)
        assert accel[seg == i].max() == pytest.approx(accel_peak[i], rel=1e-3, abs=1e-12)


def test_trajectory_rejects_bad_times() -> None:
    wp = np.zeros((2, 3, 2))
    with pytest.raises(ValueError, match="increasing"):
        LeaderTrajectory(wp, np.array([1.0, 1.0]), merged=False)


# ---- from a real plan ---------------------------------------------------------------------


def test_build_from_plan_respects_airframe_limits(planned: tuple[Scenario, SearchResult]) -> None:
    scenario, result = planned
    traj = build_leader_trajectory(result, scenario)
    assert traj.merged
    np.testing.assert_allclose(traj.waypoints_xy_m[0], result.configurations_xy_m[0])
    np.testing.assert_allclose(traj.waypoints_xy_m[-1], result.configurations_xy_m[-1])
    assert traj.duration_s == pytest.approx(result.step_times_s[-1])
    speed, accel = traj.segment_peaks()
    assert speed.max() <= scenario.airframe.max_speed_mps
    assert accel.max() <= scenario.airframe.max_accel_mps2
    unmerged = build_leader_trajectory(
        result,
        dataclasses.replace(
            scenario,
            planner=dataclasses.replace(scenario.planner, merge_collinear=False),
        ),
    )
    assert not unmerged.merged
    np.testing.assert_array_equal(unmerged.waypoints_xy_m, result.configurations_xy_m)
    assert traj.n_segments <= unmerged.n_segments


def test_build_rejects_too_fast_segments(planned: tuple[Scenario, SearchResult]) -> None:
    scenario, result = planned
    af = scenario.airframe
    slow = dataclasses.replace(scenario, airframe=dataclasses.replace(af, max_speed_mps=0.1))
    with pytest.raises(PlanningError, match="max_speed_mps"):
        build_leader_trajectory(result, slow)
    sluggish = dataclasses.replace(scenario, airframe=dataclasses.replace(af, max_accel_mps2=0.01))
    with pytest.raises(PlanningError, match="max_accel_mps2"):
        build_leader_trajectory(result, sluggish)


def test_uav_desired_states(planned: tuple[Scenario, SearchResult]) -> None:
    scenario, result = planned
    traj = build_leader_trajectory(result, scenario)
    ts = np.linspace(-1.0, traj.times_s[-1] + 1.0, 301)
    lp, lv, la = traj.sample(ts)
    pos, vel, acc = uav_desired_states(traj, np.eye(3), ts)
    np.testing.assert_allclose(pos, lp, atol=1e-12)
    np.testing.assert_allclose(vel, lv, atol=1e-12)
    np.testing.assert_allclose(acc, la, atol=1e-12)
    alphas = np.array([[1 / 3, 1 / 3, 1 / 3], [0.5, 0.25, 0.25]])
    pos, vel, _ = uav_desired_states(traj, alphas, ts)
    np.testing.assert_allclose(pos[:, 0], lp.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(vel[:, 1], 0.5 * lv[:, 0] + 0.25 * (lv[:, 1] + lv[:, 2]), atol=1e-12)
    # followers never move faster than the fastest leader
    fastest = np.linalg.norm(lv, axis=-1).max(axis=-1)
    assert np.all(np.linalg.norm(vel, axis=-1).max(axis=-1) <= fastest + 1e-12)
