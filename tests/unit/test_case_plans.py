"""Plans of the paper's case studies, checked by dense sampling independent of the planner."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import shapely

from ground_station.deformation import alpha_weights, safety_bounds
from ground_station.planner.planning import plan_deformation
from ground_station.planner.result import SearchResult
from ground_station.scenario import Scenario, load_scenario

pytestmark = pytest.mark.unit

SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"
BETAS = np.linspace(0.0, 1.0, 200)
TIME_BUDGET_S = 300.0  # generous: a NoValidDeformationError fails the test


@pytest.fixture(scope="module", params=["case1", "case2"])
def planned(request: pytest.FixtureRequest) -> tuple[Scenario, SearchResult]:
    scenario = load_scenario(SCENARIOS / f"{request.param}.toml")
    scenario = dataclasses.replace(
        scenario,
        planner=dataclasses.replace(
            scenario.planner, time_limit_s=max(scenario.planner.time_limit_s, TIME_BUDGET_S)
        ),
    )
    return scenario, plan_deformation(scenario, progress=False)


@pytest.mark.slow
def test_plan_endpoints_and_steps(planned: tuple[Scenario, SearchResult]) -> None:
    scenario, result = planned
    conf = result.configurations_xy_m
    assert conf.shape[1:] == (3, 2)
    np.testing.assert_allclose(conf[0], scenario.leaders_initial, atol=1e-9)
    np.testing.assert_allclose(conf[-1], scenario.leaders_target, atol=1e-9)
    steps = np.abs(np.diff(conf, axis=0))
    assert np.all(steps <= scenario.dp_m + 1e-9)
    assert result.cost_model == scenario.cost_model
    assert np.isfinite(result.cost) and result.cost > 0


@pytest.mark.slow
def test_plan_dense_sampling(planned: tuple[Scenario, SearchResult]) -> None:
    scenario, result = planned
    tri0 = scenario.leaders_initial
    everyone0 = scenario.everyone_initial
    assert everyone0.shape[0] == 18
    alphas = alpha_weights(tri0, everyone0)
    bounds = safety_bounds(tri0, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m)
    lam_min = bounds.lambda_min
    clear = scenario.epsilon_m + scenario.delta_m
    e0 = np.column_stack([tri0[1] - tri0[0], tri0[2] - tri0[0]])
    polys = [shapely.Polygon(z) for z in scenario.zones]
    worst_lam = np.inf
    for a, b in itertools.pairwise(result.configurations_xy_m):
        leaders = (1 - BETAS)[:, None, None] * a + BETAS[:, None, None] * b  # (B, 3, 2)
        edges = np.stack([leaders[:, 1] - leaders[:, 0], leaders[:, 2] - leaders[:, 0]], axis=-1)
        q = edges @ np.linalg.inv(e0)
        sv = np.linalg.svd(q, compute_uv=False)
        assert np.all(np.linalg.det(q) > 0)
        assert np.all(sv[:, -1] >= lam_min - 1e-9)
        worst_lam = min(worst_lam, float(sv[:, -1].min()))
        pos = np.einsum("nl,blj->bnj", alphas, leaders)  # (B, 18, 2)
        pts = shapely.points(pos.reshape(-1, 2))
        for poly in polys:
            assert float(shapely.distance(poly, pts).min()) >= clear - 1e-9
        diff = pos[:, :, None, :] - pos[:, None, :, :]
        dist = np.linalg.norm(diff, axis=-1)
        idx = np.arange(pos.shape[1])
        dist[:, idx, idx] = np.inf
        assert float(dist.min()) >= 2.0 * clear - 1e-9
    assert worst_lam >= lam_min - 1e-9
