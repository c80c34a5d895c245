"""Anytime planning: a valid plan within a CPU budget, with a proven suboptimality bound.

`planner.mode = "anytime"` (scenario file) plans in two steps within `planner.anytime_budget_s`
CPU seconds:

1. the shape-family search (planner.shape_family): the formation flies as one shape from a
   small family of blended and uniformly scaled start/target shapes. Its plan is valid (every
   unit move passes the full search's checks) and its exact cost C_f is an upper bound of
   the optimum.
2. the exact A* (kernel.astar_run) with f_prune = C_f for the rest of the budget: it drops
   every successor whose f reaches C_f. If it reaches the target, that plan is optimal (it
   costs less than C_f); if its open list empties, nothing cheaper than C_f exists and the
   family's plan is optimal; if the budget (or the node or memory limit) ends it first, the
   F of the last node it expanded is a lower bound L of the optimal cost (consistent
   heuristic: A* expands in non-decreasing f), and the result is the family plan with the
   bound C_f / L printed and written to plan.json.

The exact mode (`planner.mode = "exact"`, the default) is unchanged: A* alone, optimal or a
refusal. Both modes use CPU time (time.thread_time), so a loaded machine gives the same
outcome, only later.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from ground_station.planner import kernel
from ground_station.planner.astar import (
    PlanClock,
    SearchProblem,
    bounded_search,
    limit_error,
    result_from_nodes,
    search_memory_bytes,
)
from ground_station.planner.heuristic import follower_exposure_lower_bound
from ground_station.planner.result import SearchResult
from ground_station.planner.shape_family import family_plan


def plan_anytime(
    problem: SearchProblem,
    *,
    budget_s: float,
    max_expansions: int,
    time_limit_s: float,
    max_memory_mb: float,
    progress: bool | None = None,
    cost_model_name: str = "exposure",
    clock: PlanClock | None = None,
) -> SearchResult:
    """Plan within min(budget_s, time_limit_s) CPU seconds (module doc); raises
    NoValidDeformationError only when neither step found a plan (the exact search then runs
    up to time_limit_s)."""
    p = problem
    if clock is None:
        clock = time.thread_time
    t0 = clock()
    t0_wall = time.perf_counter()
    first = family_plan(p)
    first_plan_s = time.perf_counter() - t0_wall
    upper = math.inf if first is None else first.cost
    # with a plan in hand the exact search only tightens the bound, within the budget; without
    # one it is the only way to a plan, up to the scenario's own CPU time limit
    limit_s = min(budget_s, time_limit_s) if first is not None else time_limit_s
    remaining_s = max(0.0, limit_s - (clock() - t0))
    run = bounded_search(
        p,
        max_expansions=max_expansions,
        time_limit_s=remaining_s,
        max_memory_mb=max_memory_mb,
        progress=progress,
        clock=clock,
        f_prune=upper,
    )
    wall_s = time.perf_counter() - t0_wall
    family_expansions = 0 if first is None else first.expansions
    if run.status == kernel.FOUND:
        exact = result_from_nodes(p, run.nodes, run.counters, wall_s, run.h0, cost_model_name)
        return _as_anytime(exact, family_expansions, first_plan_s if first else wall_s)
    if first is None:
        raise limit_error(p, run, max_expansions, time_limit_s, max_memory_mb)
    if run.status == kernel.EXHAUSTED:
        lower = upper  # nothing cheaper than the family's plan exists
    else:
        lower = min(upper, max(run.lower_bound, run.h0 + followers_lower_bound(p)))
    conf = np.array([p.positions(idx) for idx in first.configurations_idx])
    distance = float(p.zeta_s * np.linalg.norm(np.diff(conf, axis=0), axis=-1).sum())
    return SearchResult(
        cost_model=cost_model_name,
        configurations_xy_m=conf,
        step_times_s=p.dt_s * np.arange(conf.shape[0], dtype=np.float64),
        cost=first.cost,
        cost_distance=distance,
        cost_presence=max(first.cost - distance, 0.0),
        expansions=family_expansions + int(run.counters[kernel.C_EXPANSIONS]),
        successors_validated=int(run.counters[kernel.C_VALIDATED]),
        successors_generated=int(run.counters[kernel.C_GENERATED]),
        planning_time_s=wall_s,
        heuristic_start=run.h0,
        search_memory_bytes=search_memory_bytes(len(run.nodes), int(run.counters[kernel.C_OPEN])),
        mode="anytime",
        lower_bound=lower,
        first_plan_s=first_plan_s,
    )


def followers_lower_bound(p: SearchProblem) -> float:
    """The followers' exposure that every plan pays (heuristic.follower_exposure_lower_bound;
    0 for the paper cost model, which counts only the leaders)."""
    if p.cost_model != kernel.COST_EXPOSURE:
        return 0.0
    zones = tuple(
        p.zones_xy[p.zone_offsets[z] : p.zone_offsets[z + 1]]
        for z in range(p.zone_offsets.size - 1)
    )
    return follower_exposure_lower_bound(
        p.xs_m, p.ys_m, zones, p.clearance_m, p.alphas, p.positions(p.start_idx),
        p.positions(p.goal_idx), p.bumps, zeta_h=p.zeta_h, dt_s=p.dt_s,
    )  # fmt: skip


def _as_anytime(exact: SearchResult, family_expansions: int, first_plan_s: float) -> SearchResult:
    """The exact search's optimal plan, as the anytime mode reports it."""
    return replace(
        exact,
        expansions=exact.expansions + family_expansions,
        mode="anytime",
        first_plan_s=first_plan_s,
    )
