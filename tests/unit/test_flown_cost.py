"""The cost of what is flown (issue 14, point 4): ground_station.flown_cost and the merge rule.

A merged run is one quintic over k dt, so under a moving presence field it would meet a walker
at other times than the search costed; `build_leader_trajectory` merges a run only where no
bump can reach the formation. The tests re-cost the flown trajectory and compare."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from ground_station.flown_cost import flown_cost
from ground_station.plan_io import build_plan_document, plan_alphas
from ground_station.planner.planning import plan_deformation
from ground_station.planner.result import SearchResult
from ground_station.presence import PresenceBump, PresenceField
from ground_station.scenario import CostModel, Scenario
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory, merge_collinear
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.unit


def _walker(y_m: float, x0_m: float, vx_mps: float) -> PresenceBump:
    return PresenceBump(peak=1.0, centre_xy_m=(x0_m, y_m), sigma_m=1.0,
                        velocity_xy_mps=(vx_mps, 0.0), t_start_s=0.0, t_end_s=30.0)  # fmt: skip


@functools.cache
def _walker_plan(model: CostModel, walkers: int) -> tuple[Scenario, SearchResult]:
    """The small scenario with one walker along the south edge (two: and one along the north
    edge, walking east), zeta_h = 1: the plan's presence cost is not zero."""
    bumps = (_walker(1.0, 15.0, -14.0 / 30.0), _walker(11.0, 1.0, 14.0 / 30.0))[:walkers]
    scenario = small_scenario(presence=PresenceField(bumps), zeta_h=1.0, cost_model=model)
    return scenario, plan_deformation(scenario, progress=False)


def _merged_anyway(scenario: Scenario, result: SearchResult) -> LeaderTrajectory:
    """Every collinear run merged (the old rule), whatever the walkers."""
    wp, ts = merge_collinear(result.configurations_xy_m, result.step_times_s)
    return LeaderTrajectory(waypoints_xy_m=wp, times_s=ts, merged=True)


@pytest.mark.parametrize("walkers", [1, 2])
@pytest.mark.parametrize("model", ["exposure", "paper"])
def test_planned_cost_is_the_flown_cost_under_walkers(model: CostModel, walkers: int) -> None:
    scenario, result = _walker_plan(model, walkers)
    assert scenario.presence.time_varying and result.cost_presence > 0.1
    trajectory = build_leader_trajectory(result, scenario)
    if walkers == 1:  # runs far from the walker are still merged
        assert trajectory.merged and trajectory.n_segments < result.n_steps
    flown = flown_cost(scenario, trajectory, plan_alphas(scenario))
    assert flown.total == pytest.approx(result.cost, rel=1e-2)
    assert flown.distance == pytest.approx(result.cost_distance, rel=1e-12)
    assert flown.presence == pytest.approx(result.cost_presence, rel=1e-2)  # the strict part
    doc = build_plan_document(scenario, result, trajectory)
    assert doc["cost"]["flown"]["total"] == pytest.approx(flown.total)


def test_merging_every_run_would_change_the_exposure() -> None:
    """The property above can fail: the old rule re-times runs past a walker."""
    scenario, result = _walker_plan("exposure", 1)
    old = flown_cost(scenario, _merged_anyway(scenario, result), plan_alphas(scenario))
    assert abs(old.presence - result.cost_presence) > 0.05 * result.cost_presence


def test_unmerged_flight_costs_what_the_search_paid() -> None:
    """Step by step the flown trajectory is the search's: the paper cost is equal exactly, the
    exposure within the search's 3-point quadrature."""
    cases: tuple[tuple[CostModel, float], ...] = (("paper", 1e-9), ("exposure", 1e-2))
    for model, rel in cases:
        scenario, result = _walker_plan(model, 1)
        unmerged = dataclasses.replace(
            scenario, planner=dataclasses.replace(scenario.planner, merge_collinear=False)
        )
        trajectory = build_leader_trajectory(result, unmerged)
        assert trajectory.n_segments == result.n_steps
        flown = flown_cost(unmerged, trajectory, plan_alphas(unmerged))
        assert flown.total == pytest.approx(result.cost, rel=rel)


def test_static_presence_keeps_every_merge() -> None:
    """A time-invariant field (the crowd of the small scenario, case 1) merges every run."""
    scenario = small_scenario(zeta_h=0.5)
    assert not scenario.presence.time_varying
    result = plan_deformation(scenario, progress=False)
    trajectory = build_leader_trajectory(result, scenario)
    old = _merged_anyway(scenario, result)
    np.testing.assert_array_equal(trajectory.waypoints_xy_m, old.waypoints_xy_m)
    np.testing.assert_array_equal(trajectory.times_s, old.times_s)
