"""Leaders' desired trajectories between the planner's waypoints (paper Section VI, paper notes 6).

Between two consecutive waypoints P_c and P_n (3 leaders x [x, y], metres, x east, y north)
all three leaders share one time law:
    r_l(t) = (1 - beta(s)) P_c,l + beta(s) P_n,l,    s = (t - t_c) / T,
    beta(s) = 10 s^3 - 15 s^4 + 6 s^5 (minimum jerk),
so beta goes 0 -> 1, velocity and acceleration are zero at every waypoint (the leaders stop)
and the trajectory is C2. Because the leaders share one beta, the leading triangle passes
through exactly the configurations Q(beta) = (1 - beta) Q_c + beta Q_n that the planner
validated, whatever the timing; merging consecutive search steps that move in the same 6-D
direction into one longer segment therefore keeps every guarantee and removes the stops.

A merged segment of k search steps lasts k * dt_s, so each waypoint is reached at the same time
as in the search (which keeps a time-varying presence cost meaningful). On such a segment of
largest leader displacement L (m) and duration T (s) the peak speed is 1.875 L / T (at s = 1/2)
and the peak acceleration 5.7735 L / T^2; followers are convex combinations of the leaders and
never move farther than the farthest leader.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ground_station.deformation import desired_states
from ground_station.errors import PlanningError
from ground_station.planner.result import SearchResult
from ground_station.scenario import MIN_JERK_PEAK_ACCEL, MIN_JERK_PEAK_SPEED, Scenario

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Relative slack of the airframe-limit check (floating point of L / T, not a real margin).
LIMIT_TOLERANCE = 1e-9
# A displacement component at or below this fraction of the step's largest component is zero.
ZERO_TOLERANCE = 1e-9


def quintic(s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Minimum-jerk step beta(s) = 10 s^3 - 15 s^4 + 6 s^5 and its first two s-derivatives.

    s is the normalised time in [0, 1] (values outside are clipped: before the segment beta = 0,
    after it beta = 1, derivatives 0). beta(0) = 0, beta(1) = 1, beta' and beta'' vanish at both
    ends. Returns (beta, dbeta/ds, d2beta/ds2), arrays of the shape of s.
    """
    sc = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    s2 = sc * sc
    s3 = s2 * sc
    beta = s3 * (10.0 - 15.0 * sc + 6.0 * s2)
    dbeta = 30.0 * s2 * (1.0 - 2.0 * sc + s2)
    d2beta = 60.0 * sc * (1.0 - 3.0 * sc + 2.0 * s2)
    return (
        np.asarray(beta, dtype=np.float64),
        np.asarray(dbeta, dtype=np.float64),
        np.asarray(d2beta, dtype=np.float64),
    )


def _step_directions(steps: FloatArray) -> list[tuple[int, ...] | tuple[float, ...]]:
    """A hashable direction key per 6-D step: the primitive integer vector on a grid.

    Grid steps are integer multiples of one length (the grid step dp_m, inferred as the smallest
    non-zero component); the key is that integer vector divided by the gcd of its entries, so
    two steps share a key exactly when they are parallel and point the same way. Steps that are
    not on a common grid fall back to the rounded unit vector. A zero step ("stay") has key ().
    """
    mags = np.abs(steps)
    scale = np.maximum(mags.max(axis=1, keepdims=True), 1e-300)
    nonzero = mags > ZERO_TOLERANCE * scale
    keys: list[tuple[int, ...] | tuple[float, ...]] = []
    if not nonzero.any():
        return [() for _ in range(steps.shape[0])]
    unit = float(mags[nonzero].min())
    ints = np.rint(np.where(nonzero, steps, 0.0) / unit)
    on_grid = bool(np.all(np.abs(np.where(nonzero, steps, 0.0) / unit - ints) < 1e-6))
    for k in range(steps.shape[0]):
        if not nonzero[k].any():
            keys.append(())
        elif on_grid:
            v = [int(x) for x in ints[k]]
            g = 0
            for x in v:
                g = math.gcd(g, abs(x))
            keys.append(tuple(x // g for x in v))
        else:
            d = np.where(nonzero[k], steps[k], 0.0)
            keys.append(tuple(float(x) for x in np.round(d / np.linalg.norm(d), 9)))
    return keys


def merge_collinear(
    configurations_xy_m: FloatArray,
    step_times_s: FloatArray,
    may_retime: Callable[[int, int], bool] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Merge consecutive search steps with the same 6-D leader direction into one segment.

    configurations_xy_m: (K + 1, 3, 2) leader positions of the search (m); step_times_s:
    (K + 1,) their times (s). Consecutive steps whose 6-D displacement vectors are parallel and
    point the same way become one segment, and consecutive "stay" steps (all leaders still,
    time-varying searches) one hold segment. Returns (waypoints (M + 1, 3, 2), times (M + 1,)):
    a subset of the configurations, start and target kept, each at its search time.

    A merged run of k moving steps is one quintic over k dt from rest to rest, so at the
    intermediate step times the leaders are not where the search put them (beta(j / k) !=
    j / k). may_retime(a, b), if given, is asked for every moving run of configurations a..b
    (b - a >= 2 steps); a run it refuses stays step by step. A hold is always merged: the
    leaders stand still, whatever the timing.
    """
    conf = np.asarray(configurations_xy_m, dtype=np.float64)
    times = np.asarray(step_times_s, dtype=np.float64)
    if conf.ndim != 3 or conf.shape[1:] != (3, 2):
        raise ValueError(f"configurations must have shape (K + 1, 3, 2), got {conf.shape}")
    if times.shape != (conf.shape[0],):
        raise ValueError(f"step_times must have shape ({conf.shape[0]},), got {times.shape}")
    if conf.shape[0] <= 2:
        return conf.copy(), times.copy()
    keys = _step_directions(np.diff(conf, axis=0).reshape(-1, 6))
    keep = [0]
    for k in range(1, len(keys)):
        if keys[k] != keys[k - 1]:
            keep.append(k)
    keep.append(conf.shape[0] - 1)
    if may_retime is not None:
        split: list[int] = []
        for a, b in itertools.pairwise(keep):
            moving = keys[a] != ()
            if moving and b - a >= 2 and not may_retime(a, b):
                split.extend(range(a, b))
            else:
                split.append(a)
        keep = [*split, keep[-1]]
    idx = np.asarray(keep, dtype=np.int64)
    return conf[idx].copy(), times[idx].copy()


@dataclass(frozen=True)
class LeaderTrajectory:
    """Piecewise minimum-jerk trajectory of the three leaders through waypoints.

    waypoints_xy_m: (M + 1, 3, 2) leader positions (m); times_s: (M + 1,) strictly increasing
    arrival times (s); merged: whether collinear search steps were merged into one segment.
    Before times_s[0] the leaders hold the start, after times_s[-1] the target.
    """

    waypoints_xy_m: FloatArray
    times_s: FloatArray
    merged: bool

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints_xy_m, dtype=np.float64)
        ts = np.asarray(self.times_s, dtype=np.float64)
        if wp.ndim != 3 or wp.shape[1:] != (3, 2) or wp.shape[0] < 1:
            raise ValueError(f"waypoints must have shape (M + 1, 3, 2), got {wp.shape}")
        if ts.shape != (wp.shape[0],):
            raise ValueError(f"times must have shape ({wp.shape[0]},), got {ts.shape}")
        if np.any(np.diff(ts) <= 0.0):
            raise ValueError("waypoint times must be strictly increasing")
        object.__setattr__(self, "waypoints_xy_m", wp)
        object.__setattr__(self, "times_s", ts)

    @property
    def n_segments(self) -> int:
        return int(self.waypoints_xy_m.shape[0] - 1)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last waypoint (s)."""
        return float(self.times_s[-1] - self.times_s[0])

    def sample(self, ts_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Leaders' desired position (m), velocity (m/s), acceleration (m/s^2) at times ts_s.

        ts_s: (n,) times (s), any order. Returns three (n, 3, 2) arrays.
        """
        t = np.atleast_1d(np.asarray(ts_s, dtype=np.float64))
        wp = self.waypoints_xy_m
        n = t.shape[0]
        if self.n_segments == 0:
            pos = np.broadcast_to(wp[0], (n, 3, 2)).copy()
            return pos, np.zeros((n, 3, 2)), np.zeros((n, 3, 2))
        seg = np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, self.n_segments - 1)
        t0 = self.times_s[seg]
        dur = self.times_s[seg + 1] - t0
        beta, dbeta, d2beta = quintic((t - t0) / dur)
        delta = wp[seg + 1] - wp[seg]
        pos = wp[seg] + beta[:, None, None] * delta
        vel = (dbeta / dur)[:, None, None] * delta
        acc = (d2beta / (dur * dur))[:, None, None] * delta
        return pos, vel, acc

    def state(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Leaders' desired position (m), velocity (m/s), acceleration (m/s^2) at t_s, (3, 2)."""
        pos, vel, acc = self.sample(np.array([float(t_s)]))
        return pos[0], vel[0], acc[0]

    def segment_peaks(self) -> tuple[FloatArray, FloatArray]:
        """Per-segment peak speed (m/s) and peak acceleration magnitude (m/s^2), (M,) each.

        1.875 L / T and 5.7735 L / T^2 with L the largest leader displacement of the segment (m)
        and T its duration (s); no UAV of the formation moves faster.
        """
        disp = np.linalg.norm(np.diff(self.waypoints_xy_m, axis=0), axis=-1).max(axis=-1)
        dur = np.diff(self.times_s)
        return (
            np.asarray(MIN_JERK_PEAK_SPEED * disp / dur, dtype=np.float64),
            np.asarray(MIN_JERK_PEAK_ACCEL * disp / (dur * dur), dtype=np.float64),
        )


def _presence_free_run(
    scenario: Scenario, conf: FloatArray, times: FloatArray
) -> Callable[[int, int], bool]:
    """may_retime for `merge_collinear`: whether no presence bump can reach the formation
    during the run a..b, so re-timing it changes no cost (the presence under it is 0 both ways).

    Every UAV of a collinear run stays in the hull of the run's end triangles (one straight
    6-D segment, common beta), inside their bounding box; a bump is exactly 0 beyond
    cutoff_sigmas * sigma_m of its centre, which moves on a straight segment during [t_a, t_b]
    (its positions at t_a and t_b bound it). The run is presence-free if every bump's centre
    box is that far from the formation's box on x or on y (a conservative test).
    """
    bumps = scenario.presence.bumps

    def free(a: int, b: int) -> bool:
        pts = np.vstack([conf[a], conf[b]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        for bump in bumps:
            reach = bump.cutoff_sigmas * bump.sigma_m
            c = np.array([bump.centre_at(float(times[a])), bump.centre_at(float(times[b]))])
            gap = np.maximum(c.min(axis=0) - hi, lo - c.max(axis=0))
            if not np.any(gap >= reach):
                return False
        return True

    return free


def build_leader_trajectory(result: SearchResult, scenario: Scenario) -> LeaderTrajectory:
    """The leaders' trajectory of a search result, merged if scenario.planner.merge_collinear.

    With time-varying presence (and zeta_h > 0) a collinear run is merged only if no presence
    bump can reach the formation during it (`_presence_free_run`): a merged run is re-timed
    (one quintic over k dt), which would move the formation relative to a walker and change the
    cost the search paid. With time-invariant presence every collinear run is merged.

    Raises PlanningError if a segment's peak speed or acceleration exceeds the airframe's
    max_speed_mps / max_accel_mps2.
    """
    conf = np.asarray(result.configurations_xy_m, dtype=np.float64)
    times = np.asarray(result.step_times_s, dtype=np.float64)
    merged = bool(scenario.planner.merge_collinear)
    if merged:
        retime = None
        if scenario.presence.time_varying and scenario.zeta_h > 0.0:
            retime = _presence_free_run(scenario, conf, times)
        wp, ts = merge_collinear(conf, times, retime)
    else:
        wp, ts = conf.copy(), times.copy()
    traj = LeaderTrajectory(waypoints_xy_m=wp, times_s=ts, merged=merged)
    if traj.n_segments == 0:
        return traj
    speed, accel = traj.segment_peaks()
    af = scenario.airframe
    k_v = int(np.argmax(speed))
    if speed[k_v] > af.max_speed_mps * (1.0 + LIMIT_TOLERANCE):
        raise PlanningError(
            f"segment {k_v} (t = {ts[k_v]:g}..{ts[k_v + 1]:g} s) peaks at {speed[k_v]:.4g} m/s, "
            f"above airframe.max_speed_mps = {af.max_speed_mps:g}"
        )
    k_a = int(np.argmax(accel))
    if accel[k_a] > af.max_accel_mps2 * (1.0 + LIMIT_TOLERANCE):
        raise PlanningError(
            f"segment {k_a} (t = {ts[k_a]:g}..{ts[k_a + 1]:g} s) peaks at {accel[k_a]:.4g} "
            f"m/s^2, above airframe.max_accel_mps2 = {af.max_accel_mps2:g}"
        )
    return traj


def uav_desired_states(
    trajectory: LeaderTrajectory, alphas: FloatArray, ts_s: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Desired position (m), velocity (m/s), acceleration (m/s^2) of every UAV at times ts_s.

    alphas: (N, 3) alpha-weights (leaders first: unit rows). Returns three (n, N, 2) arrays;
    every UAV's state is the alpha-weighted combination of the leaders' states.
    """
    pos, vel, acc = trajectory.sample(ts_s)
    return desired_states(np.asarray(alphas, dtype=np.float64), pos, vel, acc)
