"""The anytime mode (planner.anytime, planner.shape_family): every plan valid, every bound proven.

Against the independent uniform-cost search of tests.reference_planner on instances small
enough for it: the shape family's plan passes the reference's own move checks and costs what
the reference says, never less than the optimum; the anytime result's lower bound never
exceeds the optimum; the followers' exposure bound plus h0 never exceeds it either. On the
suite's hard instances the anytime mode returns a valid plan within its budget.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from pathlib import Path

import numpy as np
import pytest

from ground_station.errors import NoValidDeformationError
from ground_station.planner import kernel
from ground_station.planner.anytime import (
    followers_lower_bound,
    improve_by_windows,
    plan_anytime,
)
from ground_station.planner.astar import (
    build_problem,
    grid_indices,
    search,
    validate_all_successors,
)
from ground_station.planner.heuristic import nearest_node
from ground_station.planner.planning import plan_deformation
from ground_station.planner.shape_family import build_family, family_plan
from ground_station.scenario import load_scenario
from tests.reference_planner import Reference, uniform_cost_search
from tests.unit.test_planner_optimality import INSTANCES, UCS_NODE_LIMIT, small_scenario

pytestmark = pytest.mark.unit

BENCH = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "bench"


def test_family_holds_the_exact_start_and_target_shapes() -> None:
    start = np.array([0, 0, 15, 10, 0, 20], dtype=np.int64)
    goal = np.array([70, 5, 85, 15, 70, 25], dtype=np.int64)
    family = build_family(start, goal, lambda_min=0.6)
    s = family.shapes[family.start_shape].reshape(3, 2) + family.start_ref
    g = family.shapes[family.goal_shape].reshape(3, 2) + family.goal_ref
    np.testing.assert_array_equal(s.ravel(), start)
    np.testing.assert_array_equal(g.ravel(), goal)
    # neighbours are symmetric: a move and its reverse
    for i, row in enumerate(family.neighbours):
        for j in row[row >= 0]:
            assert i in family.neighbours[j]


@pytest.mark.parametrize(("seed", "cost_model", "zone", "bump"), INSTANCES)
def test_anytime_plans_and_bounds_are_true_on_small_instances(
    seed: int, cost_model: str, zone: bool, bump: str | None
) -> None:
    scenario = small_scenario(seed, cost_model, zone, bump)
    ref = Reference(scenario)
    optimum, _ = uniform_cost_search(ref, UCS_NODE_LIMIT)
    problem = build_problem(scenario)
    plan = family_plan(problem)
    if plan is not None:
        conf = np.array([problem.positions(idx) for idx in plan.configurations_idx])
        np.testing.assert_allclose(conf[0], scenario.leaders_initial, atol=1e-9)
        np.testing.assert_allclose(conf[-1], scenario.leaders_target, atol=1e-9)
        # every move re-checked by the reference, and costed the same
        assert ref.path_cost(conf) == pytest.approx(plan.cost, rel=1e-9, abs=1e-12)
        assert plan.cost >= optimum - 1e-9
        # the windows (moving presence too: the field shifted to each window's start time)
        better, cost, _ = improve_by_windows(
            problem, plan.configurations_idx, deadline_s=math.inf, clock=time.thread_time
        )
        improved = np.array([problem.positions(idx) for idx in better])
        assert ref.path_cost(improved) == pytest.approx(cost, rel=1e-9, abs=1e-12)
        assert optimum - 1e-9 <= cost <= plan.cost + 1e-9
        np.testing.assert_array_equal(better[-1], problem.goal_idx)
    # a budget of no time at all: the result is the family's plan or the exact one, and its
    # lower bound is a lower bound
    result = plan_anytime(
        problem,
        budget_s=0.0,
        max_expansions=100_000,
        time_limit_s=60.0,
        max_memory_mb=512.0,
        progress=False,
        cost_model_name=cost_model,
    )
    assert result.mode == "anytime"
    assert result.proven_lower_bound <= optimum + 1e-9
    assert result.cost >= optimum - 1e-9
    assert ref.path_cost(result.configurations_xy_m) == pytest.approx(result.cost, rel=1e-9)
    # with the budget to finish, the anytime mode is exact
    full = plan_anytime(
        problem,
        budget_s=60.0,
        max_expansions=100_000,
        time_limit_s=60.0,
        max_memory_mb=512.0,
        progress=False,
        cost_model_name=cost_model,
    )
    assert full.optimal and full.suboptimality_bound == 1.0
    assert full.cost == pytest.approx(optimum, rel=1e-9, abs=1e-12)


def test_followers_exposure_bound_is_admissible() -> None:
    """h0 + the followers' bound <= the optimum, on 24 random small exposure instances (with
    and without a zone, a static or a moving bump, a strong presence weight)."""
    positive = checked = 0
    for seed in range(24):
        bump = "moving" if seed % 3 == 0 else "static"
        try:
            scenario = small_scenario(seed, "exposure", zone=seed % 2 == 1, bump=bump)
            problem = build_problem(dataclasses.replace(scenario, zeta_h=5.0))
        except NoValidDeformationError:
            continue  # a random instance without a valid start
        exact = search(problem, max_expansions=100_000, time_limit_s=60.0, progress=False)
        lower = followers_lower_bound(problem)
        assert lower >= 0.0 and exact.heuristic_start + lower <= exact.cost + 1e-9, seed
        checked += 1
        positive += lower > 0.0
    assert checked >= 18 and positive >= 4, (checked, positive)


def test_nearest_node_moves_at_most_one_step_per_grid_step() -> None:
    """The followers' bound walks each follower's nearest node on the 8-connected grid: a
    point that moves at most dp per axis moves its node at most one step, half-way points
    included (numpy's round-half-even takes 0.5 -> 0 and 1.5 -> 2)."""
    rng = np.random.default_rng(0)
    a = np.concatenate(
        [rng.uniform(0.0, 20.0, (2000, 2)), np.full((4, 2), 0.5) + np.arange(4)[:, None]]
    )
    step = np.concatenate([rng.uniform(-1.0, 1.0, (2000, 2)), np.ones((4, 2))])
    i0, j0 = nearest_node(a, 0.0, 0.0, 1.0, 40, 40)
    i1, j1 = nearest_node(a + step, 0.0, 0.0, 1.0, 40, 40)
    assert np.abs(i1 - i0).max() <= 1 and np.abs(j1 - j0).max() <= 1
    i, j = nearest_node(np.array([[0.5, 1.5]]), 0.0, 0.0, 1.0, 9, 9)
    assert (int(i[0]), int(j[0])) == (1, 2)  # half up, both


def test_followers_bound_is_zero_for_the_paper_model() -> None:
    problem = build_problem(small_scenario(3, "paper", True, "static"))
    assert problem.cost_model == kernel.COST_PAPER
    assert followers_lower_bound(problem) == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gate31_paper", "gate58_exposure", "walkers2_exposure"])
def test_hard_instances_get_a_valid_plan_within_the_budget(name: str) -> None:
    """The suite's hard instances: a plan, valid move by move (the batch validity test of the
    search itself), from start to target, with cost >= lower bound >= h0."""
    scenario = load_scenario(BENCH / f"{name}.toml")
    assert scenario.planner.mode == "anytime"
    result = plan_deformation(scenario, progress=False)  # the file's mode: anytime
    assert result.mode == "anytime"
    problem = build_problem(scenario)
    idx = grid_indices(problem, result.configurations_xy_m)
    np.testing.assert_array_equal(idx[0], problem.start_idx)
    np.testing.assert_array_equal(idx[-1], problem.goal_idx)
    moves = {tuple(m): k for k, m in enumerate(problem.moves)}
    valid = validate_all_successors(problem, idx[:-1])
    for k, (a, b) in enumerate(itertools.pairwise(idx)):
        assert valid[k, moves[tuple(b - a)]], f"step {k} invalid"
    assert result.cost >= result.proven_lower_bound >= result.heuristic_start - 1e-9
    assert np.isfinite(result.suboptimality_bound)


def test_anytime_without_any_plan_is_refused_like_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    """When the family has no plan and the exact search hits a limit, the anytime mode refuses
    with the exact search's reason, it does not return a partial plan."""
    import ground_station.planner.anytime as anytime

    monkeypatch.setattr(anytime, "family_plan", lambda problem, followers=None, **_: None)
    problem = build_problem(small_scenario(4, "exposure", False, None))
    with pytest.raises(NoValidDeformationError) as err:
        plan_anytime(
            problem,
            budget_s=0.0,
            max_expansions=1,
            time_limit_s=60.0,
            max_memory_mb=512.0,
            progress=False,
        )
    assert err.value.reason == "node_limit"
