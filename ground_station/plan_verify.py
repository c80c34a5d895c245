"""Verification of a plan before it flies (issue 10, point 4): what is flown, checked exactly.

A plan is the leaders' waypoints, their times and every UAV's alpha-weights. What the fleet
flies follows from them alone: on segment k every leader moves on the straight line from its
waypoint k to waypoint k + 1 with the shared minimum-jerk law beta(s) = 10 s^3 - 15 s^4 + 6 s^5
(paper notes 6), and every UAV's desired position is the alpha-combination of the leaders'
(paper eq. globdespos), r_i = sum_l alpha_il P_l. Since the combination is fixed, UAV i also
moves on a straight segment, from r_i(k) to r_i(k + 1), with the same beta. Every check below
uses that structure to be exact along the whole segment, not sampled:

- `alphas`: each UAV's alpha row equals the barycentric weights of its initial position in the
  scenario's initial leading triangle (paper eq. alphaa), within `ALPHA_TOLERANCE`;
- `triangle`: the leading triangle is non-degenerate and keeps the initial orientation. Its area
  ratio to the initial triangle is det Q_CD, quadratic in beta along a segment, so its exact
  minimum is taken; Theorem 1 needs det Q_CD = lambda_1 lambda_2 >= lambda_min^2 (collinear
  leaders give 0, a flipped triangle a negative value);
- `theorem1`: lambda_1 of U_CD >= lambda_min over every segment (Theorem 1, paper notes 2, 3,
  5), with lambda_min computed from the scenario's initial formation and the exact segment
  minimum of `deformation.segment_min_lambda1`;
- `separation`: every pair of UAVs' desired positions stays >= 2 (epsilon + delta) apart: the
  difference of two UAVs is affine in beta, so its smallest norm is a point-to-segment
  distance. Theorem 1 implies it (lambda_1 d_s >= lambda_min d_s >= 2 (delta + epsilon)); it is
  checked on the flown positions too, so it holds whatever the alphas are;
- `bounds`: every UAV stays in the scenario's motion space (the grid rectangle; a straight
  segment is inside a rectangle when its ends are);
- `nfz`: every UAV, followers included, stays >= epsilon + delta from every no-fly zone
  (condition con3, paper notes 4): the exact distance of each UAV's straight segment to each
  convex zone;
- `speed`, `accel`: on segment k of duration T_k a UAV that moves L (m) peaks at
  1.875 L / T_k (m/s) and 5.7735 L / T_k^2 (m/s^2); both must stay within the scenario's
  airframe limits (`Scenario.airframe`, the limits the launcher also gives every vehicle in
  fleet.json; the ground station does not import the vehicle package).

`verify_plan` runs them all and returns a `PlanVerification` (every check with its worst value,
bound, where and wall time); `PlanVerification.raise_if_refused` raises `PlanVerificationError`
with one line naming the first failing check, where and the value.

`flown_triangle_clearance_m` is the exact clearance of every leading triangle flown (the figure
of plan.json's certificate, `plan_io.plan_safety`). `formation_clearance_m` is the planner's own,
conservative test (paper notes 4): the hull of the triangles at the ends of every grid step (a
merged segment is cut back into steps of at most dp_m per coordinate), which contains every
triangle between them. The hull of a merged segment's end triangles alone is far larger than
the area swept, and cuts building corners (case 2: 0.499 m; per step 0.868 m; flown 0.905 m).

These checks go beyond the paper (paper notes 21).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
    segment_min_lambda1,
)
from ground_station.errors import PlanVerificationError
from ground_station.geometry import hull_zone_distance, hull_zones_clearance_m
from ground_station.scenario import MIN_JERK_PEAK_ACCEL, MIN_JERK_PEAK_SPEED, Scenario
from ground_station.trajectory import LIMIT_TOLERANCE, LeaderTrajectory

FloatArray = npt.NDArray[np.float64]

ALPHA_TOLERANCE = 1e-6
"""Largest difference (dimensionless) allowed between a plan's alpha and the recomputed one.

The alphas of a plan are written as float64 JSON and read back exactly, so a planned plan
differs by 0; 1e-6 moves a follower by at most 1e-6 x the triangle's size (micrometres)."""

LAMBDA_TOLERANCE = 1e-9
"""Rounding slack (dimensionless) of lambda_1 >= lambda_min and det Q_CD >= lambda_min^2: a merged
segment is evaluated in one piece, the planner validated it step by step."""

DISTANCE_TOLERANCE_M = 1e-9
"""Rounding slack (m) of the separation, motion-space and no-fly-zone checks."""

CHECK_NAMES = ("alphas", "triangle", "theorem1", "separation", "bounds", "nfz", "speed", "accel")
"""The checks in the order they run; the first failing one names the refusal."""


@dataclass(frozen=True)
class PlanLimits:
    """The bounds a plan must respect, all derived from its scenario.

    lambda_min: Theorem 1's smallest admissible lambda_1 (dimensionless, paper notes 5);
    min_area_ratio: lambda_min^2, the smallest det Q_CD Theorem 1 allows; min_separation_m:
    2 (epsilon + delta), the desired-position separation Theorem 1 guarantees;
    min_clearance_m: epsilon + delta (m) from every zone (con3); max_speed_mps and
    max_accel_mps2: the airframe's horizontal limits; alpha_tolerance: see ALPHA_TOLERANCE.
    """

    lambda_min: float
    min_area_ratio: float
    min_separation_m: float
    min_clearance_m: float
    max_speed_mps: float
    max_accel_mps2: float
    alpha_tolerance: float = ALPHA_TOLERANCE


def plan_limits(scenario: Scenario) -> PlanLimits:
    """The `PlanLimits` of a scenario (Theorem 1 from its initial formation, its airframe)."""
    bounds = safety_bounds(
        scenario.leaders_initial, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m
    )
    clearance = scenario.epsilon_m + scenario.delta_m
    return PlanLimits(
        lambda_min=float(bounds.lambda_min),
        min_area_ratio=float(bounds.lambda_min) ** 2,
        min_separation_m=2.0 * clearance,
        min_clearance_m=clearance,
        max_speed_mps=scenario.airframe.max_speed_mps,
        max_accel_mps2=scenario.airframe.max_accel_mps2,
    )


@dataclass(frozen=True)
class CheckResult:
    """One verification check: its worst value over the plan, the bound, where, and its time.

    name: one of CHECK_NAMES; passed: whether the plan satisfies it; value and bound in `unit`
    (value is the smallest found for lower bounds, the largest for upper bounds); where: the
    segment and/or UAV of the worst value ("" when there is none, e.g. no zones); detail: one
    sentence with the numbers; wall_time_s: time the check took (s).
    """

    name: str
    passed: bool
    value: float
    bound: float
    unit: str
    where: str
    detail: str
    wall_time_s: float

    def line(self) -> str:
        """`name: detail`, one line."""
        return f"{self.name}: {self.detail}"


@dataclass(frozen=True)
class PlanVerification:
    """The result of every check of one plan (see the module docstring)."""

    checks: tuple[CheckResult, ...]
    limits: PlanLimits

    @property
    def ok(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> tuple[CheckResult, ...]:
        return tuple(c for c in self.checks if not c.passed)

    @property
    def wall_time_s(self) -> float:
        """Total time of the checks (s)."""
        return float(sum(c.wall_time_s for c in self.checks))

    def check(self, name: str) -> CheckResult:
        """The result of the check called `name`."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def refusal(self) -> str:
        """One line: the first failing check in full, the names of the others ("" if ok)."""
        bad = self.failures
        if not bad:
            return ""
        text = f"plan refused ({bad[0].name}): {bad[0].detail}"
        if len(bad) > 1:
            text += f" (also failing: {', '.join(c.name for c in bad[1:])})"
        return text

    def raise_if_refused(self, source: str) -> None:
        """Raise PlanVerificationError("<source>: plan refused (<check>): ...") if not ok."""
        bad = self.failures
        if bad:
            first = bad[0]
            raise PlanVerificationError(
                f"{source}: {self.refusal()}",
                check=first.name,
                where=first.where,
                value=first.value,
                bound=first.bound,
                failing=tuple(c.name for c in bad),
            )


# ---- the flown positions -----------------------------------------------------------------------


def _segment_name(trajectory: LeaderTrajectory, k: int) -> str:
    t = trajectory.times_s
    return f"segment {k} (t = {t[k]:g}..{t[k + 1]:g} s)"


def uav_waypoints_xy_m(trajectory: LeaderTrajectory, alphas: FloatArray) -> FloatArray:
    """(M + 1, N, 2) every UAV's desired position (m) at every waypoint: alphas @ leaders.

    Between waypoints k and k + 1 UAV i moves on the straight segment between rows k and k + 1
    (its weights are fixed and the leaders share one beta).
    """
    return np.asarray(
        np.einsum("nl,klj->knj", np.asarray(alphas, np.float64), trajectory.waypoints_xy_m),
        dtype=np.float64,
    )


def _segments(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Start and end (M, N, 2) of every UAV's straight segments (M = 0: one of zero length)."""
    if points.shape[0] == 1:
        return points, points
    return points[:-1], points[1:]


def point_segment_distance_m(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance (m) of points p (..., 2) to segments a-b (..., 2), broadcasting; a = b allowed."""
    ab = b - a
    den = np.sum(ab * ab, axis=-1)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    t = np.where(den > 0.0, t, 0.0)
    return np.asarray(np.linalg.norm(p - (a + t[..., None] * ab), axis=-1), dtype=np.float64)


def segments_zone_distance_m(a: FloatArray, b: FloatArray, zone_xy_m: FloatArray) -> FloatArray:
    """Exact distance (m) of segments a-b (..., 2) to a convex polygon (m, 2); 0 if they meet.

    Intersection by separating axes (the zone's edge normals and the segment's normal suffice
    for two convex sets in the plane); otherwise the distance of two disjoint convex sets is
    attained at a vertex of one against an edge of the other: the segment's ends against the
    zone's edges, the zone's vertices against the segment.
    """
    z = np.asarray(zone_xy_m, dtype=np.float64)
    za, zb = z, np.roll(z, -1, axis=0)  # zone edges za[j] -> zb[j]
    a3 = a[..., None, :]
    b3 = b[..., None, :]
    # distances between the shapes' boundaries
    d_ends = np.minimum(
        point_segment_distance_m(a3, za, zb).min(axis=-1),
        point_segment_distance_m(b3, za, zb).min(axis=-1),
    )
    d_verts = point_segment_distance_m(z, a3, b3).min(axis=-1)
    dist = np.minimum(d_ends, d_verts)
    # separating axes: zone edge normals, then the segment's normal
    edge = zb - za
    normals = np.stack([-edge[:, 1], edge[:, 0]], axis=-1)  # (m, 2)
    zproj = z @ normals.T  # (m vertices, m axes)
    zmin, zmax = zproj.min(axis=0), zproj.max(axis=0)
    pa = a @ normals.T  # (..., m)
    pb = b @ normals.T
    separated = np.any((np.maximum(pa, pb) < zmin) | (np.minimum(pa, pb) > zmax), axis=-1)  # (...,)
    seg = b - a
    sn = np.stack([-seg[..., 1], seg[..., 0]], axis=-1)  # (..., 2), zero for a point
    s_line = np.sum(a * sn, axis=-1)  # the segment projects to one value on its normal
    zs = np.einsum("vj,...j->...v", z, sn)  # (..., m vertices)
    has_normal = np.any(sn != 0.0, axis=-1)
    separated |= has_normal & ((zs.max(axis=-1) < s_line) | (zs.min(axis=-1) > s_line))
    return np.asarray(np.where(separated, dist, 0.0), dtype=np.float64)


# ---- the checks -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Finding:
    """What one check found: passed, worst value, bound (in unit), where, one-line detail."""

    passed: bool
    value: float
    bound: float
    unit: str
    where: str
    detail: str


def _check_alphas(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    expected = alpha_weights(scenario.leaders_initial, scenario.everyone_initial)
    if alphas.shape != expected.shape:
        detail = f"expected {expected.shape[0]} rows of 3 weights, got shape {alphas.shape}"
        return _Finding(False, math.inf, limits.alpha_tolerance, "", "", detail)
    err = np.nan_to_num(np.abs(alphas - expected).max(axis=1), nan=np.inf)
    i = int(np.argmax(err))
    value = float(err[i])
    where = f"UAV {i + 1}"
    got = ", ".join(f"{x + 0.0:.6g}" for x in alphas[i])  # + 0.0: no "-0"
    want = ", ".join(f"{x + 0.0:.6g}" for x in expected[i])
    detail = (
        f"{where} flies alphas [{got}], its initial position gives [{want}] (largest difference "
        f"{value:.3g}, tolerance {limits.alpha_tolerance:g})"
    )
    return _Finding(
        value <= limits.alpha_tolerance, value, limits.alpha_tolerance, "", where, detail
    )


def _check_triangle(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    q, _ = jacobian_and_displacement(trajectory.waypoints_xy_m, scenario.leaders_initial)
    qc, qn = (q, q) if trajectory.n_segments == 0 else (q[:-1], q[1:])
    dq = qn - qc
    # det(Qc + beta dQ) = c0 + c1 beta + c2 beta^2 (2x2 matrices), exact minimum over [0, 1]
    c0 = np.linalg.det(qc)
    c1 = qc[:, 0, 0] * dq[:, 1, 1] + qc[:, 1, 1] * dq[:, 0, 0]
    c1 = c1 - qc[:, 0, 1] * dq[:, 1, 0] - qc[:, 1, 0] * dq[:, 0, 1]
    c2 = np.linalg.det(dq)
    vertex = np.where(c2 > 0.0, -c1 / np.where(c2 > 0.0, 2.0 * c2, 1.0), 0.0)
    vertex = np.clip(vertex, 0.0, 1.0)
    betas = np.stack([np.zeros_like(c0), np.ones_like(c0), vertex], axis=-1)
    dets = c0[:, None] + c1[:, None] * betas + c2[:, None] * betas * betas
    j = np.argmin(dets, axis=1)
    seg_min = dets[np.arange(dets.shape[0]), j]
    k = int(np.argmin(seg_min))
    value = float(seg_min[k])
    beta = float(betas[k, j[k]])
    bound = limits.min_area_ratio
    where = "waypoint 0" if trajectory.n_segments == 0 else _segment_name(trajectory, k)
    if abs(value) <= LAMBDA_TOLERANCE:
        kind = "degenerate (collinear leaders)"
    else:
        kind = "flipped (orientation reversed)" if value < 0.0 else "too flat"
    at = f" at beta = {beta:.3f}"
    if beta in (0.0, 1.0) and trajectory.n_segments > 0:
        at += f" (waypoint {k + int(beta)})"
    detail = (
        f"{where}{at}: the leading triangle is {kind}, area / initial area = det Q_CD = "
        f"{value:.4g} (Theorem 1 needs >= lambda_min^2 = {bound:.4g})"
    )
    return _Finding(value >= bound - LAMBDA_TOLERANCE, value, bound, "", where, detail)


def _check_theorem1(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    q, _ = jacobian_and_displacement(trajectory.waypoints_xy_m, scenario.leaders_initial)
    if trajectory.n_segments == 0:
        value, beta, where = float(deformation_eigenvalues(q)[0][0]), 0.0, "waypoint 0"
    else:
        minima = [segment_min_lambda1(q[i], q[i + 1]) for i in range(trajectory.n_segments)]
        k = int(np.argmin([m[0] for m in minima]))
        value, beta = minima[k]
        where = _segment_name(trajectory, k)
    bound = limits.lambda_min
    detail = (
        f"{where}: min lambda_1 of U_CD = {value:.4f} at beta = {beta:.3f} "
        f"({'>=' if value >= bound - LAMBDA_TOLERANCE else '<'} lambda_min = {bound:.4f})"
    )
    return _Finding(value >= bound - LAMBDA_TOLERANCE, float(value), bound, "", where, detail)


SEPARATION_VALUES_PER_CHUNK = 1 << 20
"""(segment, UAV pair) distances `_check_separation` computes at once (x ~6 arrays of 8-16
bytes: about 100 MB), whatever the fleet."""


def _check_separation(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    start, end = _segments(uav_waypoints_xy_m(trajectory, alphas))
    n = start.shape[1]
    iu, ju = np.triu_indices(n, k=1)
    # r_i - r_j = (1 - beta) d_c + beta d_n: distance of the origin to the segment d_c-d_n,
    # for SEPARATION_VALUES_PER_CHUNK (segment, pair) values at a time (exact; the memory
    # bounded: all pairs at once took 1.9 GB and 13 s for 993 UAVs)
    per_chunk = max(1, SEPARATION_VALUES_PER_CHUNK // max(1, start.shape[0]))
    value, k, p = math.inf, 0, 0
    for lo in range(0, iu.shape[0], per_chunk):
        i, j = iu[lo : lo + per_chunk], ju[lo : lo + per_chunk]
        dist = point_segment_distance_m(
            np.zeros(2), start[:, i] - start[:, j], end[:, i] - end[:, j]
        )
        at = np.unravel_index(int(np.argmin(dist)), dist.shape)
        here = (float(dist[at]), int(at[0]), lo + int(at[1]))
        # the minimum argmin finds over all pairs at once: the first in (segment, pair) order
        # (a NaN, which argmin takes first, ends the search)
        if math.isnan(here[0]):
            value, k, p = here
            break
        if here[0] < value or (here[0] == value and here[1:] < (k, p)):
            value, k, p = here
    bound = limits.min_separation_m
    seg = "waypoint 0" if trajectory.n_segments == 0 else _segment_name(trajectory, int(k))
    where = f"UAVs {iu[p] + 1} and {ju[p] + 1} on {seg}"
    detail = f"{where} come within {value:.3f} m (required 2 (epsilon + delta) = {bound:.3f} m)"
    return _Finding(value >= bound - DISTANCE_TOLERANCE_M, value, bound, "m", where, detail)


def _check_bounds(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    pts = uav_waypoints_xy_m(trajectory, alphas)  # (M + 1, N, 2)
    b = scenario.bounds
    # signed margin inside the rectangle (m): negative outside
    margin = np.minimum.reduce(
        [
            pts[..., 0] - b.x_min_m,
            b.x_max_m - pts[..., 0],
            pts[..., 1] - b.y_min_m,
            b.y_max_m - pts[..., 1],
        ]
    )
    k, i = np.unravel_index(int(np.argmin(margin)), margin.shape)
    value = float(margin[k, i])
    where = f"UAV {i + 1} at waypoint {k}"
    x, y = pts[k, i]
    detail = (
        f"{where} is at ({x:.3f}, {y:.3f}) m, {value:.3f} m inside the motion space "
        f"x {b.x_min_m:g}..{b.x_max_m:g} m, y {b.y_min_m:g}..{b.y_max_m:g} m (required >= 0)"
    )
    return _Finding(value >= -DISTANCE_TOLERANCE_M, value, 0.0, "m", where, detail)


def uav_zone_clearance_m(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray
) -> tuple[float, int, int, int]:
    """Exact smallest distance (m) of any UAV's desired path to any zone (condition con3).

    Returns (clearance, segment, uav index, zone index); (inf, -1, -1, -1) without zones.
    """
    start, end = _segments(uav_waypoints_xy_m(trajectory, alphas))
    best = (math.inf, -1, -1, -1)
    for z, zone in enumerate(scenario.zones):
        d = segments_zone_distance_m(start, end, zone)  # (M, N)
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        if float(d[k, i]) < best[0]:
            best = (float(d[k, i]), int(k), int(i), z)
    return best


def _check_nfz(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    bound = limits.min_clearance_m
    value, k, i, z = uav_zone_clearance_m(scenario, trajectory, alphas)
    if z < 0:
        return _Finding(True, math.inf, bound, "m", "", "no no-fly zones")
    seg = "waypoint 0" if trajectory.n_segments == 0 else _segment_name(trajectory, k)
    where = f"UAV {i + 1} on {seg}"
    state = "enters" if value == 0.0 else "comes within"
    amount = "" if value == 0.0 else f" {value:.3f} m of"
    detail = (
        f"{where} {state}{amount} no-fly zone {z} (required clearance epsilon + delta = "
        f"{bound:.3f} m)"
    )
    if value > 0.0 and value >= bound - DISTANCE_TOLERANCE_M:
        detail = f"{where} keeps {value:.3f} m from no-fly zone {z} (required {bound:.3f} m)"
    return _Finding(value >= bound - DISTANCE_TOLERANCE_M, value, bound, "m", where, detail)


def _peaks(
    trajectory: LeaderTrajectory, alphas: FloatArray, power: int, gain: float
) -> tuple[FloatArray, FloatArray]:
    """(M, N) peak gain * L / T^power of every UAV on every segment, and its L (m)."""
    pts = uav_waypoints_xy_m(trajectory, alphas)
    length = np.linalg.norm(np.diff(pts, axis=0), axis=-1)  # (M, N)
    dur = np.diff(trajectory.times_s)[:, None]
    return np.asarray(gain * length / dur**power, dtype=np.float64), length


def _check_limit(
    trajectory: LeaderTrajectory, alphas: FloatArray, power: int, gain: float, limit: float,
    quantity: str, unit: str, field: str,
) -> _Finding:  # fmt: skip
    if trajectory.n_segments == 0:
        return _Finding(True, 0.0, limit, unit, "", "a single waypoint: no motion")
    peak, length = _peaks(trajectory, alphas, power, gain)
    k, i = np.unravel_index(int(np.argmax(peak)), peak.shape)
    value = float(peak[k, i])
    where = f"UAV {i + 1} on {_segment_name(trajectory, int(k))}"
    dur = float(trajectory.times_s[k + 1] - trajectory.times_s[k])
    detail = (
        f"{where} moves {float(length[k, i]):.3f} m in {dur:g} s: peak {quantity} "
        f"{value:.4g} {unit} (airframe.{field} = {limit:g})"
    )
    return _Finding(value <= limit * (1.0 + LIMIT_TOLERANCE), value, limit, unit, where, detail)


def _check_speed(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    return _check_limit(trajectory, alphas, 1, MIN_JERK_PEAK_SPEED, limits.max_speed_mps,
                        "speed", "m/s", "max_speed_mps")  # fmt: skip


def _check_accel(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray, limits: PlanLimits
) -> _Finding:
    return _check_limit(trajectory, alphas, 2, MIN_JERK_PEAK_ACCEL, limits.max_accel_mps2,
                        "acceleration", "m/s^2", "max_accel_mps2")  # fmt: skip


_Check = Callable[[Scenario, LeaderTrajectory, FloatArray, PlanLimits], _Finding]
_CHECKS: dict[str, _Check] = {
    "alphas": _check_alphas,
    "triangle": _check_triangle,
    "theorem1": _check_theorem1,
    "separation": _check_separation,
    "bounds": _check_bounds,
    "nfz": _check_nfz,
    "speed": _check_speed,
    "accel": _check_accel,
}
assert tuple(_CHECKS) == CHECK_NAMES


def verify_plan(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray
) -> PlanVerification:
    """Run every check (CHECK_NAMES, in order) on what the plan makes the fleet fly.

    scenario: the plan's resolved scenario (its initial formation, safety radii, zones, motion
    space and airframe define the bounds); trajectory: the leaders' waypoints and times;
    alphas: (N, 3) the weights every UAV will be sent (leaders first). The checks after
    `alphas` use these alphas, not recomputed ones: they verify what would fly.
    """
    a = np.asarray(alphas, dtype=np.float64)
    limits = plan_limits(scenario)
    results: list[CheckResult] = []
    for name, fn in _CHECKS.items():
        t0 = time.perf_counter()
        if name != "alphas" and a.shape != (scenario.n_uavs, 3):  # nothing to fly
            found = _Finding(False, math.nan, math.nan, "", "", f"alphas of shape {a.shape}")
        else:
            found = fn(scenario, trajectory, a, limits)
        results.append(
            CheckResult(
                name=name,
                passed=bool(found.passed),
                value=float(found.value),
                bound=float(found.bound),
                unit=found.unit,
                where=found.where,
                detail=found.detail,
                wall_time_s=time.perf_counter() - t0,
            )
        )
    return PlanVerification(checks=tuple(results), limits=limits)


# ---- the formation's swept clearance (reported in plan.json's safety certificate) -------------


def grid_steps(trajectory: LeaderTrajectory, step_m: float) -> tuple[FloatArray, list[int]]:
    """The leader configurations at the ends of every step of at most step_m per coordinate.

    Segment k is cut into n_k = ceil(max |leader displacement component| / step_m) equal parts
    in beta (one part for a hold); the triangles at the cuts are on the segment (common beta).
    A merged planner segment of n grid steps is cut back into exactly those n steps (its steps
    are equal 6-D moves of +-dp_m or 0 per coordinate). Returns ((S + 1, 3, 2) configurations,
    the segment of each of the S steps).
    """
    wp = trajectory.waypoints_xy_m
    if trajectory.n_segments == 0:
        return wp.copy(), []
    out = [wp[0]]
    seg_of: list[int] = []
    for k in range(trajectory.n_segments):
        d = wp[k + 1] - wp[k]
        n = max(1, math.ceil(float(np.abs(d).max()) / step_m - 1e-9))
        for j in range(1, n + 1):
            out.append(wp[k] + (j / n) * d)
            seg_of.append(k)
    return np.asarray(out), seg_of


def formation_clearance_m(scenario: Scenario, trajectory: LeaderTrajectory) -> tuple[float, int]:
    """Clearance (m) of the swept leading triangle from the zones, step by step (paper notes 4).

    The smallest distance from any zone of the hull of the 6 vertices of each grid step (see
    `grid_steps`, steps of at most dp_m per coordinate), which contains every triangle flown
    during the step and so every UAV; a lower bound of `uav_zone_clearance_m`. Returns
    (clearance, segment of the worst step); (inf, -1) without zones.
    """
    zones = scenario.zones
    if not zones:
        return math.inf, -1
    conf, seg_of = grid_steps(trajectory, scenario.dp_m)
    if not seg_of:
        return hull_zones_clearance_m(conf[0], zones), 0
    best, where = math.inf, -1
    for s in range(len(seg_of)):
        c = hull_zones_clearance_m(np.vstack([conf[s], conf[s + 1]]), zones)
        if c < best:
            best, where = c, seg_of[s]
    return best, where


# ---- the flown leading triangle's clearance, exact (plan.json's safety certificate) -----------


def _zone_vertex_edge_candidates(
    z: FloatArray, a_c: FloatArray, a_n: FloatArray, b_c: FloatArray, b_n: FloatArray
) -> FloatArray:
    """The betas where zone vertex z (2,) can be closest to the moving edge A(beta)-B(beta).

    A(beta) = a_c + beta (a_n - a_c), B likewise (common beta, paper notes 3). The distance of z
    to the edge's line is |q(beta)| / sqrt(r(beta)) with q = cross(B - A, z - A) quadratic and
    r = |B - A|^2 quadratic in beta, so its interior minima are the roots of q (the edge sweeps
    over z) and of 2 q' r - q r' (a cubic). Returns those roots' real parts clipped to [0, 1],
    plus 0 and 1; a spurious candidate is harmless (each is evaluated as a true distance).
    """
    pp = np.polynomial.polynomial
    e0, e1 = b_c - a_c, (b_n - b_c) - (a_n - a_c)
    w0, w1 = z - a_c, -(a_n - a_c)

    def cross(u: FloatArray, v: FloatArray) -> float:
        return float(u[0] * v[1] - u[1] * v[0])

    q = np.array([cross(e0, w0), cross(e0, w1) + cross(e1, w0), cross(e1, w1)])
    r = np.array([float(e0 @ e0), 2.0 * float(e0 @ e1), float(e1 @ e1)])
    crit = pp.polysub(2.0 * pp.polymul(pp.polyder(q), r), pp.polymul(q, pp.polyder(r)))
    out = [0.0, 1.0]
    for poly in (q, crit):
        scale = float(np.abs(poly).max())
        if scale == 0.0:
            continue
        trimmed = pp.polytrim(poly / scale, 1e-14)
        if trimmed.shape[0] > 1:
            out.extend(float(x) for x in np.real(pp.polyroots(trimmed)))
    return np.clip(np.asarray(out, dtype=np.float64), 0.0, 1.0)


def segment_triangle_clearance_m(
    triangle_start_xy_m: FloatArray, triangle_end_xy_m: FloatArray, zone_xy_m: FloatArray
) -> float:
    """Exact smallest distance (m) of the flown leading triangle T(beta) to one convex zone.

    T(beta) = (1 - beta) T_c + beta T_n, beta in [0, 1] (the shared time law moves all three
    leaders on their straight segments, paper notes 6), whatever the timing, so this is the
    clearance of every triangle a merged segment flies through. The smallest distance of two
    moving convex polygons is reached at beta = 0 or 1, or while a triangle vertex is closest
    to the zone (the exact distance of that vertex's straight path, `segments_zone_distance_m`),
    or while a zone vertex is closest to a triangle edge (`_zone_vertex_edge_candidates`);
    every candidate is the distance of a flown triangle, so the minimum is exact. A triangle
    that touches or overlaps the zone gives 0 (its first contact is one of those cases).
    """
    tc = np.asarray(triangle_start_xy_m, dtype=np.float64)
    tn = np.asarray(triangle_end_xy_m, dtype=np.float64)
    zone = np.ascontiguousarray(zone_xy_m, dtype=np.float64)
    best = min(float(hull_zone_distance(np.ascontiguousarray(t), zone)) for t in (tc, tn))
    # triangle vertices (leaders) against the zone: exact distance of their straight paths
    best = min(best, float(segments_zone_distance_m(tc, tn, zone).min()))
    # zone vertices against the moving triangle edges
    for a, b in ((0, 1), (1, 2), (2, 0)):
        for z in zone:
            betas = _zone_vertex_edge_candidates(z, tc[a], tn[a], tc[b], tn[b])
            pa = tc[a] + betas[:, None] * (tn[a] - tc[a])
            pb = tc[b] + betas[:, None] * (tn[b] - tc[b])
            best = min(best, float(point_segment_distance_m(z, pa, pb).min()))
    return best


def flown_triangle_clearance_m(
    scenario: Scenario, trajectory: LeaderTrajectory
) -> tuple[float, int, int]:
    """Exact clearance (m) from the zones of the leading triangle as flown, segment by segment.

    Every triangle the leaders fly through on every (merged) segment is measured
    (`segment_triangle_clearance_m`); every UAV is inside its triangle (followers strictly), so
    this is a lower bound of `uav_zone_clearance_m`, and at least `formation_clearance_m` (the
    planner's per-step hull contains the triangles). Returns (clearance, segment, zone index);
    (inf, -1, -1) without zones.
    """
    wp = trajectory.waypoints_xy_m
    pairs = [(wp[0], wp[0])] if trajectory.n_segments == 0 else list(itertools.pairwise(wp))
    best = (math.inf, -1, -1)
    for z, zone in enumerate(scenario.zones):
        for k, (tc, tn) in enumerate(pairs):
            d = segment_triangle_clearance_m(tc, tn, zone)
            if d < best[0]:
                best = (d, k, z)
    return best
