"""The ground station's telemetry safety monitor against the plan it monitors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ground_station.deformation import safety_bounds
from ground_station.monitor import (
    FleetMonitor,
    MonitorConfig,
    final_position_error_m,
    targets_enu_m,
)
from ground_station.plan_io import plan_alphas
from ground_station.scenario import load_scenario
from ground_station.trajectory import LeaderTrajectory

pytestmark = pytest.mark.unit

CASE1 = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "case1.toml"


def _setup() -> tuple[FleetMonitor, MonitorConfig, LeaderTrajectory, np.ndarray]:
    scenario = load_scenario(CASE1)
    alphas = plan_alphas(scenario)
    # a two-segment plan: translate east by 4 m, then back
    p0 = scenario.leaders_initial
    wp = np.stack([p0, p0 + np.array([4.0, 0.0]), p0])
    traj = LeaderTrajectory(waypoints_xy_m=wp, times_s=np.array([0.0, 8.0, 16.0]), merged=True)
    bounds = safety_bounds(p0, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m)
    cfg = MonitorConfig(
        sysids=tuple(range(1, scenario.n_uavs + 1)),
        alphas=alphas,
        initial_leaders_xy_m=p0,
        zones_xy_m=scenario.zones,
        epsilon_m=scenario.epsilon_m,
        delta_m=scenario.delta_m,
        lambda_min=bounds.lambda_min,
        z_m=scenario.z_m,
    )
    return FleetMonitor(cfg, traj), cfg, traj, alphas


def _desired(traj: LeaderTrajectory, alphas: np.ndarray, t: float, z: float) -> np.ndarray:
    pos, _, _ = traj.sample(np.array([t]))
    xy = alphas @ pos[0]
    return np.column_stack([xy, np.full(len(xy), z)])


def test_plan_flown_exactly_has_zero_deviation_and_plan_geometry() -> None:
    mon, cfg, traj, alphas = _setup()
    t_start = 5.0
    mon.set_mission_window(t_start, t_start + 16.0)
    for k in range(0, 200):
        t = round(k * 0.1, 9)
        pos = _desired(traj, alphas, max(t - t_start, 0.0), cfg.z_m)
        for i, sysid in enumerate(cfg.sysids):
            completed = mon.add_position(sysid, t, tuple(pos[i]))
            assert completed == (i == len(cfg.sysids) - 1)
    s = mon.summary()
    assert s["fleet_samples"] == 200
    assert s["max_deviation_m"] == pytest.approx(0.0, abs=1e-12)
    # a translation keeps the initial formation: lambda_1 = lambda_2 = 1, separation = d_s
    assert s["min_lambda1"] == pytest.approx(1.0, abs=1e-9)
    assert s["max_lambda2"] == pytest.approx(1.0, abs=1e-9)
    p0 = np.vstack([cfg.initial_leaders_xy_m, alphas[3:] @ cfg.initial_leaders_xy_m])
    d = np.linalg.norm(p0[:, None] - p0[None], axis=-1)
    d[np.diag_indices(len(p0))] = np.inf
    assert s["min_separation_m"] == pytest.approx(float(d.min()), abs=1e-9)
    assert s["nfz_violations"] == 0


def test_deviation_separation_and_zone_violation_are_seen() -> None:
    mon, cfg, traj, alphas = _setup()
    mon.set_mission_window(0.0)
    pos = _desired(traj, alphas, 1.0, cfg.z_m)
    pos[7] += np.array([0.0, 0.3, 0.4])  # 0.5 m off
    for i, sysid in enumerate(cfg.sysids):
        mon.add_position(sysid, 1.0, tuple(pos[i]))
    assert mon.status.deviation_m[8] == pytest.approx(0.5)
    assert mon.summary()["max_deviation_m"] == pytest.approx(0.5)
    # one UAV inside a zone, and two UAVs 0.2 m apart
    zone = cfg.zones_xy_m[0]
    pos = _desired(traj, alphas, 2.0, cfg.z_m)
    pos[5, :2] = zone.mean(axis=0)
    pos[6] = pos[4] + np.array([0.2, 0.0, 0.0])
    for i, sysid in enumerate(cfg.sysids):
        mon.add_position(sysid, 2.0, tuple(pos[i]))
    s = mon.summary()
    assert s["nfz_violations"] == 1
    assert s["min_nfz_clearance_m"] == 0.0
    assert s["min_separation_m"] == pytest.approx(0.2)


def test_incomplete_groups_are_not_fleet_samples() -> None:
    mon, cfg, traj, alphas = _setup()
    pos = _desired(traj, alphas, 0.0, cfg.z_m)
    for i, sysid in enumerate(cfg.sysids[:-1]):
        assert not mon.add_position(sysid, 0.5, tuple(pos[i]))
    assert not mon.add_position(99, 0.5, (0.0, 0.0, 0.0))  # not a fleet vehicle
    assert mon.summary()["fleet_samples"] == 0
    assert mon.summary()["min_separation_m"] is None
    assert len(mon.latest_positions) == len(cfg.sysids) - 1


def test_one_report_gives_the_vehicle_deviation_a_fleet_sample_would() -> None:
    """Per-report deviation (the live supervision's, on a lossy link) equals the fleet
    sample's, is NaN outside the mission window and for a stranger, and leaves the run's
    extrema to fleet samples."""
    mon, cfg, traj, alphas = _setup()
    mon.set_mission_window(2.0, 10.0)
    rng = np.random.default_rng(3)
    for t in (2.0, 3.3, 7.1, 10.0):
        pos = _desired(traj, alphas, t - 2.0, cfg.z_m) + rng.normal(
            0.0, 0.2, (cfg.alphas.shape[0], 3)
        )
        per_report = [
            mon.vehicle_deviation_m(s, t, tuple(pos[i])) for i, s in enumerate(cfg.sysids)
        ]
        for i, sysid in enumerate(cfg.sysids):
            mon.add_position(sysid, t, tuple(pos[i]))
        assert mon.status.deviation_t_s == t
        for i, sysid in enumerate(cfg.sysids):
            assert per_report[i] == pytest.approx(mon.status.deviation_m[sysid], abs=1e-12)
    inside = tuple(_desired(traj, alphas, 0.0, cfg.z_m)[0])
    assert math.isnan(mon.vehicle_deviation_m(1, 1.9, inside))  # before the window
    assert math.isnan(mon.vehicle_deviation_m(1, 10.1, inside))  # after it
    assert math.isnan(mon.vehicle_deviation_m(99, 3.0, inside))  # not a fleet vehicle
    assert math.isnan(mon.vehicle_deviation_m(1, math.nan, inside))
    assert math.isnan(mon.vehicle_deviation_m(1, 3.0, (math.nan, 0.0, 0.0)))
    before = mon.summary()
    mon.vehicle_deviation_m(1, 3.0, (1e5, 0.0, 0.0))
    assert mon.summary() == before


def test_final_position_error() -> None:
    _, cfg, _, _ = _setup()
    scenario = load_scenario(CASE1)
    targets = targets_enu_m(cfg, scenario.leaders_target.tolist())  # as missions.py calls it
    at = dict(targets)
    assert final_position_error_m(at, targets) == 0.0
    at[3] = (at[3][0] + 0.1, at[3][1], at[3][2])
    assert final_position_error_m(at, targets) == pytest.approx(0.1)
    del at[4]
    assert math.isnan(final_position_error_m(at, targets))
