"""Live safety monitor of the fleet, from downlinked telemetry only (pure, driven by t_s).

The ground station feeds it every vehicle's position as reported in LOCAL_POSITION_NED
(converted to the paper frame, x east, y north, z up, metres from home) with the report's
time stamp t_s (the fleet's shared clock: simulated time in lockstep). In lockstep every
vehicle reports at the same instants, so reports are grouped by time stamp into *fleet
samples* (`ground_station.fleet_sampling.FleetSampler`, which documents the eviction rule of
incomplete ones); on each the fleet-wide quantities are computed by
`ground_station.safety.SafetyModel` (the same computation as the recorder's safety channel,
the rerun plots and summary.json):

- min separation: the smallest distance between two UAVs (3-D), against 2 epsilon;
- lambda_1, lambda_2 of U_CD of the leaders' *actual* triangle against the initial one
  (paper notes 1, 2), against lambda_min;
- no-fly-zone clearance: the smallest horizontal distance of any UAV to any zone (0 inside),
  and the number of samples closer than epsilon (inside the zone inflated by the body
  radius: a violation);
- deviation: |r_i - r_i,HT| of every UAV during the mission window, with r_i,HT the plan's
  desired position by the homogeneous transformation (paper eq. globdespos) at the mission
  time t_s - t_start, at the formation altitude z.

A vehicle's deviation needs only its own report and the plan, so `vehicle_deviation_m` gives
it for every single report too: on a lossy link (`--link-loss`) a complete fleet sample is
rare (at 30% loss all 18 reports of one instant arrive 0.2% of the time), and the live
supervision must not depend on one.

The monitor keeps the latest value of each (the live status line) and the extrema over the
run (the summary written at the end, with the same keys as the in-process summary).

This in-flight check goes beyond the paper (paper notes 25).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ground_station.fleet_sampling import FleetSampler
from ground_station.safety import SafetyModel
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

# Desired fleet positions kept per time stamp (every vehicle reports at the same instants).
MAX_DESIRED_CACHE = 8


@dataclass(frozen=True)
class MonitorConfig:
    """What the monitor checks against (all from the plan).

    sysids: the vehicles, leaders first (their order matches alphas' rows);
    alphas_m: (N, 3) alpha-weights; initial_leaders_xy_m: (3, 2) the initial triangle;
    zones_xy_m: no-fly-zone polygons (each (m, 2)); epsilon_m, delta_m, lambda_min, z_m.
    """

    sysids: tuple[int, ...]
    alphas: FloatArray
    initial_leaders_xy_m: FloatArray
    zones_xy_m: tuple[FloatArray, ...]
    epsilon_m: float
    delta_m: float
    lambda_min: float
    z_m: float


@dataclass
class FleetStatus:
    """Latest fleet sample and the extrema over the run (NaN / inf until known)."""

    t_s: float = math.nan
    min_separation_m: float = math.inf
    lambda1: float = math.nan
    lambda2: float = math.nan
    nfz_clearance_m: float = math.inf
    deviation_m: dict[int, float] = field(default_factory=dict)
    deviation_t_s: float = math.nan
    """Time stamp (s) of the fleet sample the deviations are from (NaN: none yet)."""
    # extrema over the run
    run_min_separation_m: float = math.inf
    run_min_lambda1: float = math.inf
    run_max_lambda2: float = -math.inf
    run_min_nfz_clearance_m: float = math.inf
    run_max_deviation_m: float = -math.inf
    nfz_violations: int = 0
    fleet_samples: int = 0


class FleetMonitor:
    """Groups position reports by time stamp (`FleetSampler`) and evaluates every fleet
    sample (`SafetyModel`)."""

    def __init__(self, config: MonitorConfig, trajectory: LeaderTrajectory) -> None:
        self._config = config
        self._trajectory = trajectory
        self._index = {sysid: i for i, sysid in enumerate(config.sysids)}
        self._sampler = FleetSampler(config.sysids)
        self._latest: dict[int, tuple[float, Vec3]] = {}
        self._safety = SafetyModel(
            trajectory, config.alphas, config.initial_leaders_xy_m, config.zones_xy_m, config.z_m
        )
        self._mission_start_s = math.nan
        self._mission_end_s = math.nan
        self._desired_cache: dict[float, FloatArray] = {}
        self.status = FleetStatus()

    @property
    def latest_positions(self) -> Mapping[int, tuple[float, Vec3]]:
        """Last reported (t_s, position_enu_m) of every vehicle heard."""
        return self._latest

    def set_mission_window(self, start_s: float, end_s: float | None = None) -> None:
        """Deviation is measured from start_s (the common mission start) to end_s."""
        self._mission_start_s = float(start_s)
        self._mission_end_s = math.inf if end_s is None else float(end_s)
        self._desired_cache.clear()

    def add_position(self, sysid: int, t_s: float, position_enu_m: Vec3) -> bool:
        """One position report; returns True when it completed a fleet sample."""
        if sysid not in self._index:
            return False
        self._latest[sysid] = (t_s, position_enu_m)
        sample = self._sampler.add(sysid, t_s, position_enu_m)
        if sample is None:
            return False
        self._evaluate(t_s, sample.positions_enu_m)
        return True

    def _evaluate(self, t_s: float, positions: FloatArray) -> None:
        cfg = self._config
        st = self.status
        st.t_s = t_s
        st.fleet_samples += 1
        fig = self._safety.evaluate(
            np.array([t_s]), positions[None], (self._mission_start_s, self._mission_end_s)
        )
        st.min_separation_m = float(fig.min_separation_m[0])
        st.run_min_separation_m = min(st.run_min_separation_m, st.min_separation_m)
        st.lambda1, st.lambda2 = float(fig.lambda1[0]), float(fig.lambda2[0])
        st.run_min_lambda1 = min(st.run_min_lambda1, st.lambda1)
        st.run_max_lambda2 = max(st.run_max_lambda2, st.lambda2)
        if cfg.zones_xy_m:
            clearance = fig.nfz_clearance_m[0]
            st.nfz_clearance_m = float(clearance.min())
            st.nfz_violations += int(np.count_nonzero(clearance < cfg.epsilon_m))
            st.run_min_nfz_clearance_m = min(st.run_min_nfz_clearance_m, st.nfz_clearance_m)
        if fig.in_mission[0]:
            dev = fig.deviation_m[0]
            st.deviation_m = {s: float(dev[i]) for i, s in enumerate(cfg.sysids)}
            st.deviation_t_s = t_s
            st.run_max_deviation_m = max(st.run_max_deviation_m, float(dev.max()))

    def vehicle_deviation_m(self, sysid: int, t_s: float, position_enu_m: Vec3) -> float:
        """|r_i - r_i,HT| (m) of one report of vehicle `sysid` at its time stamp t_s (s),
        NaN outside the mission window, for an unknown vehicle or a non-finite report. The
        same value as the vehicle's deviation on a fleet sample of that instant; the run's
        extrema are not touched (they stay those of fleet samples)."""
        i = self._index.get(sysid)
        if i is None or not (
            math.isfinite(t_s) and self._mission_start_s <= t_s <= self._mission_end_s
        ):
            return math.nan
        desired = self._desired_positions(t_s)[i]
        d = math.dist(position_enu_m, (float(desired[0]), float(desired[1]), float(desired[2])))
        return d if math.isfinite(d) else math.nan

    def _desired_positions(self, t_s: float) -> FloatArray:
        """Every vehicle's desired position at t_s, cached per time stamp (in lockstep all
        vehicles report at the same instants)."""
        cached = self._desired_cache.get(t_s)
        if cached is None:
            cached = self._safety.desired_state(np.array([t_s]), self._mission_start_s)[0][0]
            if len(self._desired_cache) >= MAX_DESIRED_CACHE:
                del self._desired_cache[next(iter(self._desired_cache))]
            self._desired_cache[t_s] = cached
        return cached

    def desired_state(self, t_s: float) -> tuple[FloatArray, FloatArray] | None:
        """Every vehicle's desired position (m, ENU) and velocity (m/s) by the plan at the
        vehicles' time stamp t_s (s), rows in `config.sysids` order; None outside the
        mission window (or before it is set) and for a non-finite t_s."""
        if not (math.isfinite(t_s) and self._mission_start_s <= t_s <= self._mission_end_s):
            return None
        position, velocity = self._safety.desired_state(np.array([t_s]), self._mission_start_s)
        return position[0], velocity[0]

    def summary(self) -> dict[str, float | int | None]:
        """The run's extrema under the summary.json keys (None where never measured)."""
        st = self.status

        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "min_separation_m": finite(st.run_min_separation_m),
            "required_separation_m": 2.0 * self._config.epsilon_m,
            "max_deviation_m": finite(st.run_max_deviation_m),
            "delta_m": self._config.delta_m,
            "nfz_violations": st.nfz_violations,
            "min_nfz_clearance_m": finite(st.run_min_nfz_clearance_m),
            "min_lambda1": finite(st.run_min_lambda1),
            "max_lambda2": finite(st.run_max_lambda2),
            "lambda_min": self._config.lambda_min,
            "fleet_samples": st.fleet_samples,
        }


def final_position_error_m(
    positions_enu_m: Mapping[int, Vec3], targets_enu_m: Mapping[int, Vec3]
) -> float:
    """Largest 3-D distance of a vehicle from its target (NaN if a vehicle is missing)."""
    errors: list[float] = []
    for sysid, target in targets_enu_m.items():
        if sysid not in positions_enu_m:
            return math.nan
        p = positions_enu_m[sysid]
        errors.append(math.dist(p, target))
    return max(errors) if errors else math.nan


def targets_enu_m(
    config: MonitorConfig, leaders_target_xy_m: Sequence[Sequence[float]]
) -> dict[int, Vec3]:
    """Every vehicle's target position (alpha-weights on the leaders' targets, at z)."""
    xy = config.alphas @ np.asarray(leaders_target_xy_m, dtype=np.float64)
    return {
        s: (float(xy[i, 0]), float(xy[i, 1]), float(config.z_m))
        for i, s in enumerate(config.sysids)
    }
