"""Planning a scenario: the exact A* (planner.astar) or the anytime mode (planner.anytime), as
the scenario's `[planner] mode` says; the one entry point of the ground station, the
simulation and the tests."""

from __future__ import annotations

from ground_station.planner.anytime import plan_anytime
from ground_station.planner.astar import build_problem, search
from ground_station.planner.result import SearchResult
from ground_station.scenario import Scenario


def plan_deformation(scenario: Scenario, *, progress: bool | None = None) -> SearchResult:
    """Optimal leader-configuration sequence for a scenario (A*, bounded, never hangs), or in
    planner.mode "anytime" a valid one with a proven bound within the budget (planner.anytime)."""
    problem = build_problem(scenario)
    if scenario.planner.mode == "anytime":
        return plan_anytime(
            problem,
            budget_s=scenario.planner.anytime_budget_s,
            max_expansions=scenario.planner.max_expansions,
            time_limit_s=scenario.planner.time_limit_s,
            max_memory_mb=scenario.planner.max_memory_mb,
            progress=progress,
            cost_model_name=scenario.cost_model,
        )
    return search(
        problem,
        max_expansions=scenario.planner.max_expansions,
        time_limit_s=scenario.planner.time_limit_s,
        max_memory_mb=scenario.planner.max_memory_mb,
        progress=progress,
        cost_model_name=scenario.cost_model,
    )
