"""Plans are verified before they fly (issue 10, point 4): ground_station.plan_verify.

The reproduction: a real plan.json of case 1, edited the ways the issue found (a waypoint moved
into a no-fly zone, collinear leaders, one follower's alpha changed with the row sum kept, a
segment made too fast), must be refused by `load_plan` with one line naming the check, where,
and the value. Before the fix `load_plan` accepted all four.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import shapely
import shapely.geometry
from hypothesis import assume, given, reject, settings
from hypothesis import strategies as st

from ground_station.deformation import deformation_eigenvalues, jacobian_and_displacement
from ground_station.errors import NoValidDeformationError, PlanFileError, PlanVerificationError
from ground_station.geometry import hull_zones_clearance_m, segment_clearance_m
from ground_station.plan_io import build_plan_document, load_plan, plan_alphas, write_json_atomic
from ground_station.plan_verify import (
    ALPHA_TOLERANCE,
    CHECK_NAMES,
    PlanVerification,
    flown_triangle_clearance_m,
    formation_clearance_m,
    grid_steps,
    segment_triangle_clearance_m,
    segments_zone_distance_m,
    uav_waypoints_xy_m,
    verify_plan,
)
from ground_station.planner.planning import plan_deformation
from ground_station.planner.result import SearchResult
from ground_station.scenario import (
    MIN_JERK_PEAK_SPEED,
    Scenario,
    load_scenario,
    scenario_from_dict,
)
from ground_station.trajectory import (
    LeaderTrajectory,
    build_leader_trajectory,
    merge_collinear,
    uav_desired_states,
)
from tests.plan_edits import EDITS, Doc, edited, too_fast
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.unit

SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"


@functools.cache
def planned_document(name: str) -> Doc:
    """The plan.json content the planner writes for sim/scenarios/<name>.toml (do not edit)."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    scenario = dataclasses.replace(
        scenario, planner=dataclasses.replace(scenario.planner, time_limit_s=300.0)
    )
    result = plan_deformation(scenario, progress=False)
    trajectory = build_leader_trajectory(result, scenario)
    doc: Doc = json.loads(json.dumps(build_plan_document(scenario, result, trajectory)))
    return doc


@pytest.fixture
def case1_doc() -> Doc:
    return copy.deepcopy(planned_document("case1"))


@pytest.fixture
def case2_doc() -> Doc:
    return copy.deepcopy(planned_document("case2"))


@pytest.mark.parametrize("name", sorted(EDITS))
def test_edited_plan_is_refused_by_load_plan(case1_doc: Doc, tmp_path: Path, name: str) -> None:
    """The reproduction of issue 10 point 4: each edit must be refused, with one line."""
    edit, check, where = EDITS[name]
    path = write_json_atomic(tmp_path / "plan.json", edited(case1_doc, edit))
    with pytest.raises(PlanFileError) as info:
        load_plan(path)
    message = str(info.value)
    assert "\n" not in message
    assert f"plan refused ({check})" in message, message
    assert where in message, message


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_planned_case_plans_load(name: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    doc = request.getfixturevalue(f"{name}_doc")
    path = write_json_atomic(tmp_path / "plan.json", doc)
    scenario, trajectory, _ = load_plan(path)
    assert scenario.name == name
    assert trajectory.n_segments == len(doc["leader_waypoints"]) - 1


# ---- the error and the entry point's options ------------------------------------------------


def test_refusal_error_carries_the_check(case1_doc: Doc, tmp_path: Path) -> None:
    path = write_json_atomic(tmp_path / "plan.json", edited(case1_doc, too_fast))
    with pytest.raises(PlanVerificationError) as info:
        load_plan(path)
    err = info.value
    assert isinstance(err, PlanFileError)
    assert err.check == "speed"
    assert err.failing == ("speed", "accel")
    assert err.value == pytest.approx(MIN_JERK_PEAK_SPEED * 6.0 / 2.0)
    assert err.bound == 5.0
    assert err.where == "UAV 1 on segment 24 (t = 116..118 s)"
    assert str(err).startswith(f"{path}: plan refused (speed): UAV 1 on segment 24")
    # a viewer of a recorded plan may still read it
    _, trajectory, _ = load_plan(path, verify=False)
    assert trajectory.n_segments == len(case1_doc["leader_waypoints"]) - 1


def test_flipped_and_squeezed_triangles(case1_doc: Doc, tmp_path: Path) -> None:
    def swap_leaders(doc: Doc) -> None:  # leaders 2 and 3 exchanged: orientation reversed
        tri = doc["leader_waypoints"][24]["leaders_xy_m"]
        tri[1], tri[2] = tri[2], tri[1]

    def squeeze(doc: Doc) -> None:  # y shrunk by 0.8 about the centroid: lambda_1 < lambda_min
        tri = np.asarray(doc["leader_waypoints"][18]["leaders_xy_m"])
        c = tri.mean(axis=0)
        doc["leader_waypoints"][18]["leaders_xy_m"] = (c + (tri - c) * [1.0, 0.8]).tolist()

    path = write_json_atomic(tmp_path / "flip.json", edited(case1_doc, swap_leaders))
    with pytest.raises(PlanVerificationError, match=r"\(triangle\): .* flipped") as info:
        load_plan(path)
    assert info.value.value < 0.0
    path = write_json_atomic(tmp_path / "squeeze.json", edited(case1_doc, squeeze))
    with pytest.raises(PlanVerificationError) as info:
        load_plan(path)
    assert info.value.check == "theorem1"
    assert info.value.value < info.value.bound == pytest.approx(0.6601155758)


def test_hold_segment_verifies(case1_doc: Doc, tmp_path: Path) -> None:
    """A hold (all leaders still: a zero-length segment for every UAV) is a valid plan."""

    def hold(doc: Doc) -> None:
        wps = doc["leader_waypoints"]
        for w in wps[11:]:
            w["t_s"] += 4.0
        wps.insert(11, {"t_s": wps[10]["t_s"] + 4.0, "leaders_xy_m": wps[10]["leaders_xy_m"]})

    path = write_json_atomic(tmp_path / "plan.json", edited(case1_doc, hold))
    scenario, trajectory, doc = load_plan(path)
    report = verify_plan(scenario, trajectory, np.asarray(doc["alphas"]))
    assert report.ok
    assert report.check("nfz").value == pytest.approx(1.0)


# ---- the planned plans verify, quickly --------------------------------------------------------


def _report(doc: Doc, tmp_path: Path) -> tuple[Scenario, LeaderTrajectory, PlanVerification]:
    path = write_json_atomic(tmp_path / "plan.json", doc)
    scenario, trajectory, loaded = load_plan(path, verify=False)
    return scenario, trajectory, verify_plan(scenario, trajectory, np.asarray(loaded["alphas"]))


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_planned_plans_pass_every_check(
    name: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    doc = request.getfixturevalue(f"{name}_doc")
    scenario, trajectory, report = _report(doc, tmp_path)
    assert report.ok, report.refusal()
    assert tuple(c.name for c in report.checks) == CHECK_NAMES
    assert report.refusal() == ""
    limits = report.limits
    assert limits.lambda_min == pytest.approx(0.6601155758)
    assert limits.min_clearance_m == pytest.approx(0.85)
    assert report.check("theorem1").value == pytest.approx(doc["safety"]["min_lambda1_along_plan"])
    assert report.check("nfz").value >= limits.min_clearance_m
    # warm (the numba kernel of the exact lambda_1 minimum loaded): a few milliseconds
    best = min(
        _timed(lambda: verify_plan(scenario, trajectory, np.asarray(doc["alphas"])))
        for _ in range(3)
    )
    assert best < 0.25, f"verification took {best:.3f} s"


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def test_case2_swept_clearance_is_per_step_not_merged_hull(case2_doc: Doc, tmp_path: Path) -> None:
    """A merged segment's end-triangle hull cuts a building corner; the steps do not. (Every
    collinear run merged, as before the walker rule of `build_leader_trajectory`.)"""
    scenario, trajectory, report = _report(case2_doc, tmp_path)
    steps = case2_doc["search_steps"]
    all_runs, _ = merge_collinear(
        np.asarray([s["leaders_xy_m"] for s in steps]), np.asarray([s["t_s"] for s in steps])
    )
    merged_hull = min(
        segment_clearance_m(a, b, scenario.zones) for a, b in itertools.pairwise(all_runs)
    )
    assert merged_hull == pytest.approx(0.499, abs=1e-3)  # the old, wrong figure
    per_step, _ = formation_clearance_m(scenario, trajectory)
    assert per_step == pytest.approx(0.868, abs=1e-3)
    assert per_step >= scenario.epsilon_m + scenario.delta_m
    flown, _, _ = flown_triangle_clearance_m(scenario, trajectory)
    assert flown == pytest.approx(0.905, abs=1e-3)  # the triangles flown
    assert case2_doc["safety"]["min_nfz_clearance_m"] == pytest.approx(flown)
    assert per_step <= flown <= report.check("nfz").value  # hull >= triangle >= its UAVs


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_grid_steps_are_the_search_steps(name: str, request: pytest.FixtureRequest) -> None:
    doc = request.getfixturevalue(f"{name}_doc")
    scenario = scenario_from_dict(doc["scenario"])
    trajectory = _trajectory(doc)
    conf, seg_of = grid_steps(trajectory, scenario.dp_m)
    steps = np.asarray([s["leaders_xy_m"] for s in doc["search_steps"]])
    np.testing.assert_allclose(conf, steps, atol=1e-9)
    assert len(seg_of) == steps.shape[0] - 1
    assert seg_of == sorted(seg_of)


def _trajectory(doc: Doc) -> LeaderTrajectory:
    return LeaderTrajectory(
        waypoints_xy_m=np.asarray([w["leaders_xy_m"] for w in doc["leader_waypoints"]]),
        times_s=np.asarray([w["t_s"] for w in doc["leader_waypoints"]]),
        merged=bool(doc["merge_collinear"]),
    )


# ---- exact, checked against dense sampling and shapely -------------------------------------


@pytest.mark.slow
def test_checks_are_exact_against_dense_sampling(case2_doc: Doc) -> None:
    scenario = scenario_from_dict(case2_doc["scenario"])
    trajectory = _trajectory(case2_doc)
    alphas = np.asarray(case2_doc["alphas"])
    report = verify_plan(scenario, trajectory, alphas)
    ts = np.concatenate([np.linspace(a, b, 801) for a, b in itertools.pairwise(trajectory.times_s)])
    pos, vel, acc = uav_desired_states(trajectory, alphas, ts)  # (T, N, 2)
    # no-fly zones: the exact value equals shapely's distance of every UAV's polyline
    paths = [shapely.LineString(uav_waypoints_xy_m(trajectory, alphas)[:, i]) for i in range(18)]
    exact = min(shapely.Polygon(z).distance(p) for z in scenario.zones for p in paths)
    assert report.check("nfz").value == pytest.approx(exact, abs=1e-9)
    sampled = min(
        float(shapely.distance(shapely.Polygon(z), shapely.points(pos.reshape(-1, 2))).min())
        for z in scenario.zones
    )
    assert exact <= sampled + 1e-12
    assert sampled - exact < 1e-3
    # separation: exact <= sampled, and close
    iu, ju = np.triu_indices(18, k=1)
    sep = float(np.linalg.norm(pos[:, iu] - pos[:, ju], axis=-1).min())
    assert report.check("separation").value <= sep + 1e-12
    assert sep - report.check("separation").value < 1e-3
    # Theorem 1 and the triangle's area ratio, leaders' positions sampled
    q, _ = jacobian_and_displacement(pos[:, :3], scenario.leaders_initial)
    lam1, _ = deformation_eigenvalues(q)
    assert report.check("theorem1").value <= lam1.min() + 1e-12
    assert lam1.min() - report.check("theorem1").value < 1e-4
    det = np.linalg.det(q)
    assert report.check("triangle").value <= det.min() + 1e-12
    assert det.min() - report.check("triangle").value < 1e-4
    # peaks of the quintic law: exact >= sampled, and close
    speed = float(np.linalg.norm(vel, axis=-1).max())
    accel = float(np.linalg.norm(acc, axis=-1).max())
    assert speed <= report.check("speed").value + 1e-12
    assert report.check("speed").value - speed < 1e-4
    assert accel <= report.check("accel").value + 1e-12
    assert report.check("accel").value - accel < 2e-3


_coord = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(
    a=st.tuples(_coord, _coord),
    b=st.tuples(_coord, _coord),
    pts=st.lists(st.tuples(_coord, _coord), min_size=3, max_size=8),
)
def test_segment_zone_distance_equals_shapely(
    a: tuple[float, float], b: tuple[float, float], pts: list[tuple[float, float]]
) -> None:
    hull = shapely.MultiPoint(pts).convex_hull
    assume(isinstance(hull, shapely.Polygon) and hull.area > 1e-3)
    ring = shapely.geometry.polygon.orient(hull, 1.0).exterior.coords[:-1]
    zone = np.asarray(ring, dtype=np.float64)
    got = float(segments_zone_distance_m(np.asarray([a]), np.asarray([b]), zone)[0])
    line = shapely.LineString([a, b]) if a != b else shapely.Point(a)
    assert got == pytest.approx(line.distance(hull), abs=1e-9)


_tri_coord = st.floats(-6.0, 6.0, allow_nan=False, allow_infinity=False)
_triangle = st.tuples(*[st.tuples(_tri_coord, _tri_coord)] * 3)


@settings(max_examples=150, deadline=None)
@given(tc=_triangle, tn=_triangle, pts=st.lists(st.tuples(_coord, _coord), min_size=3, max_size=6))
def test_flown_triangle_clearance_is_exact(
    tc: tuple[tuple[float, float], ...],
    tn: tuple[tuple[float, float], ...],
    pts: list[tuple[float, float]],
) -> None:
    """The exact clearance of T(beta) = (1 - beta) T_c + beta T_n equals shapely's distance of
    densely sampled triangles, within how far a vertex moves between two samples."""
    hull = shapely.MultiPoint(pts).convex_hull
    assume(isinstance(hull, shapely.Polygon) and hull.area > 1e-3)
    zone = np.asarray(shapely.geometry.polygon.orient(hull, 1.0).exterior.coords[:-1])
    a, b = np.asarray(tc), np.asarray(tn)
    got = segment_triangle_clearance_m(a, b, zone)
    betas = np.linspace(0.0, 1.0, 2001)
    tris = a[None] + betas[:, None, None] * (b - a)[None]
    sampled = min(
        hull.distance(shapely.MultiPoint(t.tolist()).convex_hull) for t in tris
    )  # a degenerate triangle is a segment or a point
    assert got <= sampled + 1e-9
    assert sampled - got <= float(np.linalg.norm(b - a, axis=-1).max()) / 2000 + 1e-9


_SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
_DIAMOND = [[0.8, -0.8], [1.1, -0.5], [0.8, -0.2], [0.5, -0.5]]


@pytest.mark.parametrize(
    ("tc", "tn", "zone"),
    [  # an edge turns about its midpoint across the diamond's corner (true clearance 0)
        ([[-2.0, 0.0], [2.0, 0.0], [-1.0, 3.0]], [[0.0, 2.0], [0.0, -2.0], [-3.0, -1.0]], _DIAMOND),
        # an edge's envelope passes the square's corner at 0.48 m
        ([[-2.3, 0.0], [-3.2, 0.1], [2.3, 4.0]], [[-0.2, -1.6], [0.6, -1.0], [-3.1, 0.2]], _SQUARE),
    ],
)  # fmt: skip
def test_flown_triangle_clearance_in_mid_segment(
    tc: list[list[float]], tn: list[list[float]], zone: list[list[float]]
) -> None:
    """A triangle's edge sweeps past a zone's corner: the closest approach is in mid-segment,
    nearer than either end triangle and than any vertex's path, and the exact figure has it."""
    a, b, z = np.asarray(tc), np.asarray(tn), np.asarray(zone)
    got = segment_triangle_clearance_m(a, b, z)
    poly = shapely.Polygon(z)
    sampled = min(
        poly.distance(shapely.Polygon(a + beta * (b - a))) for beta in np.linspace(0.0, 1.0, 4001)
    )
    assert got <= sampled + 1e-12
    assert got == pytest.approx(sampled, abs=2e-3)
    ends = min(poly.distance(shapely.Polygon(a)), poly.distance(shapely.Polygon(b)))
    paths = float(segments_zone_distance_m(a, b, z).min())
    assert got < min(ends, paths) - 0.15


# ---- property tests of the verdicts ---------------------------------------------------------


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(
    uav=st.integers(3, 17),
    cols=st.permutations([0, 1, 2]),
    size=st.floats(1.0, 1e5),
    big=st.booleans(),
)
def test_any_alpha_change_beyond_tolerance_is_refused(
    uav: int, cols: list[int], size: float, big: bool
) -> None:
    """Move `amount` of one follower's weight from one leader to another (row sum kept)."""
    amount = ALPHA_TOLERANCE * (1.0 + size * 1e-5 if big else 0.5 * size / 1e5)
    doc = planned_document("case1")
    scenario = scenario_from_dict(doc["scenario"])
    alphas = np.asarray(doc["alphas"])
    alphas[uav, cols[0]] += amount
    alphas[uav, cols[1]] -= amount
    report = verify_plan(scenario, _trajectory(doc), alphas)
    assert report.check("alphas").passed is not big
    if big:
        assert report.failures[0].name == "alphas"
        assert report.failures[0].where == f"UAV {uav + 1}"
    else:
        assert report.ok


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 33), dx=st.floats(-3.0, 3.0), dy=st.floats(-3.0, 3.0))
def test_moved_waypoint_nfz_verdict_matches_shapely(k: int, dx: float, dy: float) -> None:
    """Translate waypoint k (Q_CD unchanged): refused for the zones iff some UAV's path is."""
    doc = planned_document("case1")
    scenario = scenario_from_dict(doc["scenario"])
    trajectory = _trajectory(doc)
    wp = trajectory.waypoints_xy_m.copy()
    wp[k] += [dx, dy]
    moved = LeaderTrajectory(waypoints_xy_m=wp, times_s=trajectory.times_s, merged=True)
    alphas = np.asarray(doc["alphas"])
    report = verify_plan(scenario, moved, alphas)
    pts = uav_waypoints_xy_m(moved, alphas)
    truth = min(
        shapely.Polygon(z).distance(shapely.LineString(pts[:, i]))
        for z in scenario.zones
        for i in range(pts.shape[1])
    )
    assert report.check("nfz").value == pytest.approx(truth, abs=1e-9)
    assert report.check("nfz").passed == (truth >= 0.85 - 1e-9)
    for name in ("alphas", "triangle", "theorem1", "separation"):
        assert report.check(name).passed, name


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 33), duration_s=st.floats(0.05, 30.0))
def test_segment_duration_verdict_matches_the_quintic_peaks(k: int, duration_s: float) -> None:
    doc = planned_document("case1")
    scenario = scenario_from_dict(doc["scenario"])
    trajectory = _trajectory(doc)
    ts = trajectory.times_s.copy()
    ts[k + 1 :] += duration_s - (ts[k + 1] - ts[k])
    timed = LeaderTrajectory(waypoints_xy_m=trajectory.waypoints_xy_m, times_s=ts, merged=True)
    alphas = np.asarray(doc["alphas"])
    report = verify_plan(scenario, timed, alphas)
    samples = np.linspace(ts[k], ts[k + 1], 2001)
    _, vel, acc = uav_desired_states(timed, alphas, samples)
    speed = float(np.linalg.norm(vel, axis=-1).max())
    accel = float(np.linalg.norm(acc, axis=-1).max())
    if speed > 5.0 * (1 + 1e-6):
        assert not report.check("speed").passed
    if report.check("speed").passed:
        assert speed <= 5.0 * (1 + 1e-9)
    if accel > 3.0 * (1 + 1e-6):
        assert not report.check("accel").passed
    if report.check("accel").passed:
        assert accel <= 3.0 * (1 + 1e-9)


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(
    dx=st.integers(-5, 0),
    dy=st.integers(-2, 2),
    with_zone=st.booleans(),
    merge=st.booleans(),
)
def test_planner_plans_always_verify(dx: int, dy: int, with_zone: bool, merge: bool) -> None:
    """A plan from the planner passes every check (small scenario, targets moved on the grid)."""
    base = small_scenario()
    (x1, y1), (x2, y2), (x3, y3) = base.leaders_target_xy_m
    target = ((x1 + dx, y1 + dy), (x2 + dx, y2 + dy), (x3 + dx, y3 + dy))
    scenario = dataclasses.replace(
        base,
        leaders_target_xy_m=target,
        no_fly_zones=base.no_fly_zones if with_zone else (),
        planner=dataclasses.replace(base.planner, merge_collinear=merge),
    )
    try:
        result = plan_deformation(scenario, progress=False)
    except NoValidDeformationError:
        reject()
    trajectory = build_leader_trajectory(result, scenario)
    report = verify_plan(scenario, trajectory, plan_alphas(scenario))
    assert report.ok, report.refusal()
    if with_zone:
        swept, _ = formation_clearance_m(scenario, trajectory)
        assert swept >= scenario.epsilon_m + scenario.delta_m - 1e-9
        assert report.check("nfz").value >= swept - 1e-9
        _assert_certificate_is_the_flown_truth(scenario, trajectory, result)


def _assert_certificate_is_the_flown_truth(
    scenario: Scenario, trajectory: LeaderTrajectory, result: SearchResult
) -> None:
    """plan.json's clearances are those of the flown trajectory (densely sampled in time on
    the merged quintic segments) and never below the requirement epsilon + delta."""
    safety = build_plan_document(scenario, result, trajectory)["safety"]
    required = safety["required_clearance_m"]
    assert safety["min_nfz_clearance_m"] >= required - 1e-9
    assert safety["min_uav_nfz_clearance_m"] >= required - 1e-9
    ts = np.linspace(trajectory.times_s[0], trajectory.times_s[-1], 4001)
    pos, _, _ = uav_desired_states(trajectory, plan_alphas(scenario), ts)  # (T, N, 2)
    tri = min(hull_zones_clearance_m(p[:3], scenario.zones) for p in pos)
    uavs = min(
        float(shapely.distance(shapely.Polygon(z), shapely.points(pos.reshape(-1, 2))).min())
        for z in scenario.zones
    )
    # exact <= sampled; sampled - exact <= how far a UAV moves between two samples
    step_m = float(np.linalg.norm(np.diff(pos, axis=0), axis=-1).max())
    assert safety["min_nfz_clearance_m"] <= tri + 1e-9
    assert tri - safety["min_nfz_clearance_m"] <= step_m + 1e-9
    assert safety["min_uav_nfz_clearance_m"] <= uavs + 1e-9
    assert uavs - safety["min_uav_nfz_clearance_m"] <= step_m + 1e-9


def test_waypoint_outside_the_motion_space(case1_doc: Doc) -> None:
    scenario = scenario_from_dict(case1_doc["scenario"])
    trajectory = _trajectory(case1_doc)
    wp = trajectory.waypoints_xy_m.copy()
    wp[1] -= [7.0, 0.0]  # leaders 1 and 3 at x = -1 m (the grid is x 0..55 m)
    moved = LeaderTrajectory(waypoints_xy_m=wp, times_s=trajectory.times_s, merged=True)
    report = verify_plan(scenario, moved, np.asarray(case1_doc["alphas"]))
    bounds = report.check("bounds")
    assert not bounds.passed
    assert bounds.value == pytest.approx(wp[1, :, 0].min())
    assert bounds.where.startswith("UAV ") and bounds.where.endswith(" at waypoint 1")
    assert report.check("theorem1").passed and report.check("alphas").passed


def test_alphas_of_the_wrong_shape_are_refused(case1_doc: Doc) -> None:
    scenario = scenario_from_dict(case1_doc["scenario"])
    report = verify_plan(scenario, _trajectory(case1_doc), np.ones((17, 3)) / 3.0)
    assert [c.name for c in report.failures] == list(CHECK_NAMES)
    assert report.refusal().startswith("plan refused (alphas): expected 18 rows of 3 weights")


def test_the_command_line_names_the_same_checks() -> None:
    from ground_station.cli import CHECKS

    assert CHECKS == CHECK_NAMES


def test_separation_in_chunks_finds_the_whole_searchs_pair() -> None:
    """`_check_separation` over chunks of (segment, pair) values reports the value and the
    pair (the first in segment, pair order: lattices have many equal distances) that one
    search over every pair at once does."""
    from ground_station import plan_verify
    from sim.bench_flight import scaled_case1

    scenario = scaled_case1(10)  # 39 UAVs, many at equal distances
    trajectory = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    alphas = plan_alphas(scenario)

    def separation(per_chunk: int) -> tuple[object, ...]:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(plan_verify, "SEPARATION_VALUES_PER_CHUNK", per_chunk)
            c = verify_plan(scenario, trajectory, alphas).check("separation")
        return c.passed, c.value, c.bound, c.where, c.detail

    whole = separation(1 << 40)
    for per_chunk in (64, 1000, 5000):  # 2, 31 and 156 pairs of 32 segments a chunk
        assert separation(per_chunk) == whole, per_chunk
