"""plan.json: building, atomic writing and loading (ground_station.plan_io)."""

from __future__ import annotations

import copy
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground_station.deformation import (
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.errors import PlanFileError
from ground_station.geometry import hull_zones_clearance_m, segment_clearance_m
from ground_station.plan_io import (
    PLAN_FORMAT,
    build_plan_document,
    load_plan,
    write_json_atomic,
)
from ground_station.plan_verify import formation_clearance_m
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import Scenario, load_scenario
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory, merge_collinear
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def plan() -> tuple[Scenario, LeaderTrajectory, dict[str, Any]]:
    scenario = small_scenario()
    result = plan_deformation(scenario, progress=False)
    traj = build_leader_trajectory(result, scenario)
    return scenario, traj, build_plan_document(scenario, result, traj)


def test_document_content(plan: tuple[Scenario, LeaderTrajectory, dict[str, Any]]) -> None:
    scenario, traj, doc = plan
    assert doc["format"] == PLAN_FORMAT
    assert doc["cost_model"] == "exposure"
    assert doc["merge_collinear"] is True
    assert doc["uav_ids"] == list(range(1, scenario.n_uavs + 1))
    alphas = np.asarray(doc["alphas"])
    assert alphas.shape == (scenario.n_uavs, 3)
    np.testing.assert_allclose(alphas.sum(axis=1), 1.0)
    np.testing.assert_allclose(alphas[:3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(alphas @ scenario.leaders_initial, scenario.everyone_initial)
    assert len(doc["leader_waypoints"]) == traj.n_segments + 1
    assert len(doc["search_steps"]) >= len(doc["leader_waypoints"])
    steps_t = [s["t_s"] for s in doc["search_steps"]]
    assert {w["t_s"] for w in doc["leader_waypoints"]} <= set(steps_t)
    c = doc["cost"]
    assert c["total"] == pytest.approx(c["distance"] + c["presence"])
    assert doc["duration_s"] == pytest.approx(steps_t[-1])
    s = doc["safety"]
    bounds = safety_bounds(
        scenario.leaders_initial, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m
    )
    assert s["lambda_min"] == pytest.approx(bounds.lambda_min)
    assert s["required_clearance_m"] == pytest.approx(scenario.epsilon_m + scenario.delta_m)
    # the plan is safe: lambda_1 stays above lambda_min along every segment, zones are cleared
    # by every flown triangle, and by every UAV's path (a point of that triangle)
    assert s["min_lambda1_along_plan"] >= s["lambda_min"] - 1e-12
    assert s["min_nfz_clearance_m"] >= s["required_clearance_m"] - 1e-9
    assert s["min_uav_nfz_clearance_m"] >= s["min_nfz_clearance_m"] - 1e-12
    # exact segment minimum is not above the densely sampled one
    pos, _, _ = traj.sample(np.linspace(0.0, traj.times_s[-1], 5001))
    lam1, _ = deformation_eigenvalues(jacobian_and_displacement(pos, scenario.leaders_initial)[0])
    assert s["min_lambda1_along_plan"] <= lam1.min() + 1e-12
    assert s["min_lambda1_along_plan"] == pytest.approx(lam1.min(), abs=1e-4)
    json.dumps(doc, allow_nan=False)  # strict JSON


def test_no_zones_gives_null_clearance() -> None:
    scenario = small_scenario(no_fly_zones=())
    result = plan_deformation(scenario, progress=False)
    doc = build_plan_document(scenario, result, build_leader_trajectory(result, scenario))
    assert doc["safety"]["min_nfz_clearance_m"] is None
    assert doc["safety"]["min_uav_nfz_clearance_m"] is None


def test_case2_clearance_is_what_is_flown() -> None:
    """Case 2's certificate is the flown leading triangles' exact clearance (0.905 m), above the
    required 0.85 m. It used to report the hull of each merged segment's end triangles
    (0.499 m), an area the formation never sweeps, which made a valid plan look unsafe, and
    then the planner's per-step hull (0.868 m), a bound and not what is flown."""
    scenario = load_scenario(Path(__file__).resolve().parents[2] / "sim/scenarios/case2.toml")
    result = plan_deformation(scenario, progress=False)
    traj = build_leader_trajectory(result, scenario)
    s = build_plan_document(scenario, result, traj)["safety"]
    assert s["min_nfz_clearance_m"] == pytest.approx(0.905, abs=1e-3)
    assert s["min_nfz_clearance_m"] >= s["required_clearance_m"]
    assert s["min_uav_nfz_clearance_m"] >= s["min_nfz_clearance_m"]
    all_runs, _ = merge_collinear(result.configurations_xy_m, result.step_times_s)  # old rule
    merged_hull = min(
        segment_clearance_m(a, b, scenario.zones) for a, b in itertools.pairwise(all_runs)
    )
    per_step, _ = formation_clearance_m(scenario, traj)
    assert merged_hull < s["required_clearance_m"] < per_step < s["min_nfz_clearance_m"]
    # the figure is the flown one: the densely sampled triangles agree
    pos, _, _ = traj.sample(np.linspace(0.0, traj.times_s[-1], 20001))
    sampled = min(hull_zones_clearance_m(p, scenario.zones) for p in pos)
    assert s["min_nfz_clearance_m"] == pytest.approx(sampled, abs=1e-3)
    assert s["min_nfz_clearance_m"] <= sampled + 1e-12


def test_round_trip(
    plan: tuple[Scenario, LeaderTrajectory, dict[str, Any]], tmp_path: Path
) -> None:
    scenario, traj, doc = plan
    path = write_json_atomic(tmp_path / "plan.json", doc)
    loaded_scenario, loaded_traj, loaded_doc = load_plan(path)
    assert loaded_scenario == scenario
    np.testing.assert_array_equal(loaded_traj.waypoints_xy_m, traj.waypoints_xy_m)
    np.testing.assert_array_equal(loaded_traj.times_s, traj.times_s)
    assert loaded_traj.merged == traj.merged
    assert loaded_doc == json.loads(json.dumps(doc))
    ts = np.linspace(0.0, traj.duration_s, 97)
    for a, b in zip(loaded_traj.sample(ts), traj.sample(ts), strict=True):
        np.testing.assert_array_equal(a, b)


def test_atomic_write_keeps_old_file_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "plan.json"
    write_json_atomic(path, {"format": "old"})
    before = path.read_bytes()
    with pytest.raises(TypeError):
        write_json_atomic(path, {"format": "new", "bad": object()})
    with pytest.raises(ValueError):
        write_json_atomic(path, {"format": "new", "bad": float("nan")})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "plan.json"
    write_json_atomic(path, {"a": 1})
    write_json_atomic(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in path.parent.iterdir()] == ["plan.json"]


def _mutated(doc: dict[str, Any], edit: Any) -> dict[str, Any]:
    out = copy.deepcopy(doc)
    edit(out)
    return out


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.update(format="cdflight.plan/0"), "format"),
        (lambda d: d.pop("scenario"), "scenario"),
        (lambda d: d["scenario"].update(dt_s="4"), "dt_s"),
        (lambda d: d["scenario"].pop("epsilon_m"), "epsilon_m"),
        (lambda d: d.update(alphas=[[1.0, 0.0]]), "alphas"),
        (lambda d: d.pop("merge_collinear"), "merge_collinear"),
        (lambda d: d.pop("leader_waypoints"), "leader_waypoints"),
        (lambda d: d["leader_waypoints"][1].pop("t_s"), "leader_waypoints[1].t_s"),
        (lambda d: d["leader_waypoints"][2].update(t_s=0.0), "leader_waypoints[2].t_s"),
        (
            lambda d: d["leader_waypoints"][1].update(leaders_xy_m=[[0, 0], [1, "x"], [2, 2]]),
            "leader_waypoints[1].leaders_xy_m",
        ),
        (
            lambda d: d["leader_waypoints"][0].update(leaders_xy_m=[[0, 0], [1, 0], [0, 1]]),
            "leader_waypoints[0]",
        ),
    ],
)
def test_malformed_plan_names_the_field(
    plan: tuple[Scenario, LeaderTrajectory, dict[str, Any]],
    tmp_path: Path,
    edit: Any,
    field: str,
) -> None:
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(_mutated(plan[2], edit)))
    with pytest.raises(PlanFileError) as info:
        load_plan(path)
    message = str(info.value)
    assert field in message
    assert "\n" not in message


def test_unreadable_or_not_json(tmp_path: Path) -> None:
    with pytest.raises(PlanFileError, match="cannot read"):
        load_plan(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PlanFileError, match="not JSON"):
        load_plan(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(PlanFileError, match="JSON object"):
        load_plan(bad)
