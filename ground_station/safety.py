"""The fleet's safety figures over fleet samples, vectorised (numpy; pure).

One function computes them for every consumer: the ground station's live monitor
(`ground_station.monitor`, one sample at a time), the recorder's `cdf/fleet/safety` and
`cdf/uav/<sysid>/deviation` channels, the rerun view's safety plots and the run's
summary.json (`sim.run.metrics.flight_metrics`, the whole flight at once). Input: T fleet
samples (`ground_station.fleet_sampling`), times t_s (T,) in seconds of the fleet's clock and
positions (T, N, 3) in metres, paper frame (x east, y north, z up from home), rows leaders
first. Per sample it gives

- min_separation_m (T,): the smallest 3-D distance between two UAVs (judged against
  2 epsilon: Theorem 1's collision avoidance, paper notes 5);
- lambda1, lambda2 (T,): the eigenvalues lambda_1 <= lambda_2 of U_CD of the leaders'
  *actual* triangle (x/y of rows 0-2) against the initial one (paper notes 1, 2); lambda_1
  is signed (negative for a flipped triangle) and judged against lambda_min;
- nfz_clearance_m (T, N): every UAV's horizontal distance to the nearest no-fly zone (0
  inside, inf without zones); closer than epsilon is a violation (paper notes 4);
- deviation_m (T, N): |r_i - r_i,HT| in 3-D, r_i,HT the plan's desired position by the
  homogeneous transformation (paper eq. globdespos, paper notes 1) at mission time
  t_s - t_start, at the formation altitude z; NaN outside the mission window [t_start,
  t_end]. Judged against delta (paper notes 5).

Checking these in flight goes beyond the paper (paper notes 25).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.

The arithmetic is that of the monitor, sample by sample: a batch gives bit for bit the
figures of its samples one at a time (stacked `np.matmul` and the elementwise operations do
not depend on the batch; `tests/unit/test_safety.py` checks this and a loop reference).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from ground_station.deformation import deformation_eigenvalues, jacobian_and_displacement
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]

PAIR_VALUES_PER_CHUNK = 1 << 22
"""Pairwise differences computed at once (x 8 bytes: 32 MB), bounding the memory of long
flights of many UAVs (the min separation is exact whatever the chunking)."""

KD_TREE_MIN_UAVS = 64
"""From this many UAVs on, min_separation_m uses a k-d tree a sample instead of every pair."""


@dataclass(frozen=True)
class SafetySeries:
    """The safety figures of T fleet samples (module docstring for each)."""

    t_s: FloatArray
    min_separation_m: FloatArray
    lambda1: FloatArray
    lambda2: FloatArray
    nfz_clearance_m: FloatArray
    deviation_m: FloatArray
    in_mission: npt.NDArray[np.bool_]
    """(T,) whether the sample lies in the mission window (its deviations are measured)."""

    @property
    def fleet_nfz_clearance_m(self) -> FloatArray:
        """(T,) the smallest clearance of any UAV (inf without zones or UAVs)."""
        c = self.nfz_clearance_m
        return c.min(axis=1) if c.shape[1] else np.full(c.shape[0], np.inf)

    @property
    def max_deviation_m(self) -> FloatArray:
        """(T,) the largest deviation of any UAV, NaN outside the mission window."""
        out = np.full(self.deviation_m.shape[0], np.nan)
        inside = self.in_mission
        if inside.any() and self.deviation_m.shape[1]:
            out[inside] = self.deviation_m[inside].max(axis=1)
        return out


class SafetyModel:
    """What the figures are measured against: the plan (module docstring).

    trajectory: the leaders' planned trajectory; alphas (N, 3): every UAV's alpha-weights
    (rows leaders first); initial_leaders_xy_m (3, 2): the initial triangle; zones_xy_m:
    no-fly-zone polygons ((m, 2) each, m); z_m: the formation altitude (m).
    """

    def __init__(
        self,
        trajectory: LeaderTrajectory,
        alphas: FloatArray,
        initial_leaders_xy_m: FloatArray,
        zones_xy_m: Sequence[FloatArray],
        z_m: float,
    ) -> None:
        self.trajectory = trajectory
        self.alphas = np.asarray(alphas, dtype=np.float64)
        self.initial_leaders_xy_m = np.asarray(initial_leaders_xy_m, dtype=np.float64)
        self.zones = tuple(shapely.Polygon(z) for z in zones_xy_m)
        self.z_m = float(z_m)

    @property
    def n_uavs(self) -> int:
        return int(self.alphas.shape[0])

    def desired_state(
        self, t_s: FloatArray, mission_start_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """Every UAV's desired position (T, N, 3) (m) and velocity (T, N, 3) (m/s) by the
        homogeneous transformation at the fleet's times t_s (T,) (s), the mission having
        started at mission_start_s (plan time t_s - mission_start_s + the plan's first
        time), at altitude z (vertical velocity 0)."""
        t = np.asarray(t_s, dtype=np.float64)
        traj = self.trajectory
        pos_l, vel_l, _ = traj.sample(t - mission_start_s + float(traj.times_s[0]))
        n, count = self.n_uavs, t.shape[0]
        position = np.empty((count, n, 3))
        position[..., :2] = np.matmul(self.alphas, pos_l)
        position[..., 2] = self.z_m
        velocity = np.zeros((count, n, 3))
        velocity[..., :2] = np.matmul(self.alphas, vel_l)
        return position, velocity

    def evaluate(
        self,
        t_s: FloatArray,
        positions_enu_m: FloatArray,
        mission_window_s: tuple[float, float] = (math.nan, math.nan),
    ) -> SafetySeries:
        """The figures of fleet samples t_s (T,), positions_enu_m (T, N, 3); deviations in
        the mission window [start, end] (s; NaN start: no window, NaN end: open-ended)."""
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        p = np.asarray(positions_enu_m, dtype=np.float64)
        count, n = p.shape[0], p.shape[1]
        deviation = np.full((count, n), np.nan)
        start, end = mission_window_s
        inside = np.zeros(count, dtype=bool)
        if not math.isnan(start):
            inside = (t >= start) & (t <= (math.inf if math.isnan(end) else end))
            if inside.any():
                desired, _ = self.desired_state(t[inside], start)
                deviation[inside] = np.linalg.norm(p[inside] - desired, axis=-1)
        if count and n >= 3:
            q, _ = jacobian_and_displacement(p[:, :3, :2], self.initial_leaders_xy_m)
            lam1, lam2 = deformation_eigenvalues(q)
        else:
            lam1 = lam2 = np.full(count, np.nan)
        return SafetySeries(
            t_s=t,
            min_separation_m=min_separation_m(p),
            lambda1=np.asarray(lam1, dtype=np.float64),
            lambda2=np.asarray(lam2, dtype=np.float64),
            nfz_clearance_m=zone_clearance_m(self.zones, p),
            deviation_m=deviation,
            in_mission=inside,
        )


def min_separation_m(positions_enu_m: FloatArray) -> FloatArray:
    """(T,) the smallest 3-D distance (m) between two UAVs of each sample (T, N, 3); inf
    with fewer than two UAVs.

    Up to KD_TREE_MIN_UAVS UAVs every pair is measured (in chunks of PAIR_VALUES_PER_CHUNK
    values); above, each sample's nearest neighbours come from a k-d tree (scipy's cKDTree,
    O(N log N) a sample and O(N) memory instead of N^2 / 2 pairs: issue 15 measured 2 GB of
    temporaries a block at 193 UAVs). Both are exact.
    """
    p = positions_enu_m
    count, n = p.shape[0], p.shape[1]
    out = np.full(count, np.inf)
    if n < 2:
        return out
    if n >= KD_TREE_MIN_UAVS:
        from scipy.spatial import cKDTree

        for k in range(count):
            sample = p[k]
            if not np.all(np.isfinite(sample)):  # as the pairs: a NaN UAV makes the sample NaN
                out[k] = _pairs_min(sample[None])[0]
                continue
            distances, _ = cKDTree(sample).query(sample, k=2)
            out[k] = distances[:, 1].min()
        return out
    return _pairs_min(p)


def _pairs_min(p: FloatArray) -> FloatArray:
    """min_separation_m by every pair, PAIR_VALUES_PER_CHUNK values at a time."""
    count, n = p.shape[0], p.shape[1]
    iu, ju = np.triu_indices(n, k=1)
    out = np.full(count, np.inf)
    rows = max(1, PAIR_VALUES_PER_CHUNK // (3 * iu.size))
    for k in range(0, count, rows):
        diff = p[k : k + rows, iu] - p[k : k + rows, ju]
        out[k : k + rows] = np.sqrt((diff * diff).sum(axis=-1)).min(axis=1)
    return out


def zone_clearance_m(zones: Sequence[shapely.Polygon], positions_enu_m: FloatArray) -> FloatArray:
    """(T, N) horizontal distance (m) of every UAV of every sample to the nearest zone (0
    inside; inf without zones)."""
    shape = positions_enu_m.shape[:2]
    best = np.full(shape[0] * shape[1], np.inf)
    if zones and best.size:
        points = shapely.points(positions_enu_m[..., :2].reshape(-1, 2))
        for zone in zones:
            best = np.minimum(best, shapely.distance(zone, points))
    return np.asarray(best.reshape(shape), dtype=np.float64)
