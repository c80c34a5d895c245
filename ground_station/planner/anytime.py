"""Anytime planning: a valid plan within a CPU budget, with a proven suboptimality bound.

`planner.mode = "anytime"` (scenario file) plans within `planner.anytime_budget_s` CPU seconds
(the compiled parts are loaded before the budget starts):

1. the shape-family search (planner.shape_family): the formation flies as one shape, blended
   from the start to the target shape, rotated and compressed. Its plan is valid (every unit
   move passes the full search's checks) and its exact cost C_f is an upper bound of the
   optimum.
2. the exact A* (kernel.astar_run) with f_prune = C_f for PROOF_SHARE of the budget: it drops
   every successor whose f reaches C_f. If it reaches the target, that plan is optimal (it
   costs less than C_f); if its open list empties, nothing cheaper than C_f exists and the
   family's plan is optimal.
3. otherwise the windows (`improve_by_windows`) improve the family's plan for the rest of the
   budget, and the result carries a proven lower bound L: the larger of the F of the last node
   the A* expanded (consistent heuristic: A* expands in non-decreasing f) and h0 plus the
   followers' exposure bound (heuristic.follower_cost_to_go). cost / L is printed and written
   to plan.json.

The exact mode (`planner.mode = "exact"`, the default) is unchanged: A* alone, optimal or a
refusal. Both modes use CPU time (time.thread_time), so a loaded machine gives about the same
outcome, only later.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from ground_station.planner import kernel
from ground_station.planner.astar import (
    PlanClock,
    SearchProblem,
    bounded_search,
    grid_indices,
    limit_error,
    load_kernel,
    path_result,
    result_from_nodes,
)
from ground_station.planner.heuristic import FollowersToGo, follower_cost_to_go
from ground_station.planner.result import SearchResult
from ground_station.planner.shape_family import build_family, family_plan
from ground_station.presence import T0, T1

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

PROOF_SHARE = 0.3
"""Share of the budget the exact search has to find the optimum before the windows start."""

WINDOWS = ((12, 20_000), (8, 3_000), (6, 10_000))
"""(steps, node limit) of the windows of successive passes (one local search replaces that
many steps of the plan; windows overlap by half). Of single sizes 4 / 3,000, 6 / 10,000,
8 / 3,000 and 12 / 20,000, 12 helped the walker instance most and 8 the paper-cost gate
(measured on the suite, 3 s each); the passes take them in turn."""

WINDOW_MEMORY_MB = 256.0
"""Memory limit of one window's search."""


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
    # Load (or compile, the first time ever) the compiled parts outside the budget.
    family = build_family(p.start_idx, p.goal_idx, p.lambda_min)
    family_plan(p, family=family, max_expansions=0)
    step_costs(p, p.start_idx[None, :])
    load_kernel(p)
    t0 = clock()
    t0_wall = time.perf_counter()
    to_go = followers_to_go(p)
    first = family_plan(p, to_go, family=family)
    first_plan_s = time.perf_counter() - t0_wall
    upper = math.inf if first is None else first.cost
    # With a plan in hand the exact search tries for the optimum with a share of the budget and
    # the windows improve the plan with the rest; without a plan the exact search is the only
    # way to one, up to the scenario's own CPU time limit.
    budget_s = min(budget_s, time_limit_s)
    proof_s = time_limit_s if first is None else PROOF_SHARE * budget_s
    run = bounded_search(
        p,
        max_expansions=max_expansions,
        time_limit_s=max(0.0, proof_s - (clock() - t0)),
        max_memory_mb=max_memory_mb,
        progress=progress,
        clock=clock,
        f_prune=upper,
    )
    family_expansions = 0 if first is None else first.expansions
    if run.status == kernel.FOUND:
        wall_s = time.perf_counter() - t0_wall
        exact = result_from_nodes(p, run.nodes, run.counters, wall_s, run.h0, cost_model_name)
        return _as_anytime(exact, family_expansions, first_plan_s if first else wall_s)
    if first is None:
        raise limit_error(p, run, max_expansions, time_limit_s, max_memory_mb)
    configs, cost, window_expansions = first.configurations_idx, first.cost, 0
    if run.status == kernel.EXHAUSTED:
        lower = upper  # nothing cheaper than the family's plan exists
    else:
        configs, cost, window_expansions = improve_by_windows(
            p, configs, deadline_s=t0 + budget_s, clock=clock
        )
        lower = min(cost, max(run.lower_bound, run.h0 + followers_lower_bound(p, to_go)))
    return path_result(
        p,
        np.array([p.positions(idx) for idx in configs]),
        cost,
        run.nodes,
        run.counters,
        cost_model=cost_model_name,
        expansions=family_expansions + window_expansions + int(run.counters[kernel.C_EXPANSIONS]),
        planning_time_s=time.perf_counter() - t0_wall,
        heuristic_start=run.h0,
        mode="anytime",
        lower_bound=lower,
        first_plan_s=first_plan_s,
    )


def step_costs(p: SearchProblem, configs: IntArray, k0: int = 0) -> FloatArray:
    """The search's edge cost of every step of a path (K + 1, 6) of grid configurations whose
    first is at step index k0; raises ValueError naming the first invalid step."""
    out = np.zeros(max(configs.shape[0] - 1, 0))
    bad = kernel.path_step_costs(
        np.ascontiguousarray(configs, dtype=np.int64), k0, p.time_varying, float(p.xs_m[0]),
        float(p.ys_m[0]), float(p.xs_m[1] - p.xs_m[0]), p.e0_inv, p.alphas, p.lambda_min,
        p.zones_xy, p.zone_offsets, p.zone_boxes, p.clearance_m, p.bumps, p.bump_reach,
        p.cost_model, p.zeta_s, p.zeta_h, p.dt_s, kernel.GL_S, kernel.GL_W, kernel.GL_BETA, out,
    )  # fmt: skip
    if bad >= 0:
        raise ValueError(f"step {bad} of the path is not a valid move: {configs[bad : bad + 2]}")
    return out


def octile_tables(p: SearchProblem, goal_idx: IntArray) -> FloatArray:
    """(3, nx, ny) zeta_s times each leader's octile grid distance to its goal cell: an
    admissible, consistent heuristic for any goal (presence >= 0, zones ignored)."""
    i = np.arange(p.nx)[:, None]
    j = np.arange(p.ny)[None, :]
    dp = float(p.xs_m[1] - p.xs_m[0])
    tables = np.empty((3, p.nx, p.ny))
    for l in range(3):
        di = np.abs(i - goal_idx[2 * l])
        dj = np.abs(j - goal_idx[2 * l + 1])
        tables[l] = p.zeta_s * dp * (np.maximum(di, dj) + (kernel.SQRT2 - 1.0) * np.minimum(di, dj))
    return tables


def improve_by_windows(
    p: SearchProblem, configs: IntArray, *, deadline_s: float, clock: PlanClock
) -> tuple[IntArray, float, int]:
    """Improve a valid path window by window until the CPU deadline: the exact A* from the
    configuration at step a to the one at step a + n (octile heuristic, a node limit, pruned
    at the window's present cost) replaces the window when it finds a cheaper way; windows
    overlap by half. Passes over the plan take the window sizes of WINDOWS in turn and stop
    when a whole round of them improves nothing. Returns the path, its cost (re-costed step
    by step) and the expansions spent."""
    costs = step_costs(p, configs)
    expansions = 0
    a, n_pass, idle_passes = 0, 0, 0
    pass_start_cost = float(costs.sum())
    while clock() < deadline_s:
        if a >= configs.shape[0] - 1:  # one pass over the plan done
            improved = float(costs.sum()) < pass_start_cost
            idle_passes = 0 if improved else idle_passes + 1
            if idle_passes >= len(WINDOWS):
                break
            a, n_pass, pass_start_cost = 0, n_pass + 1, float(costs.sum())
        steps, node_limit = WINDOWS[n_pass % len(WINDOWS)]
        b = min(a + steps, configs.shape[0] - 1)
        window = replace(
            p,
            start_idx=configs[a].copy(),
            goal_idx=configs[b].copy(),
            h_tables=octile_tables(p, configs[b]),
            bumps=_bumps_from_step(p, a),
            nt=max(1, p.nt - a) if p.time_varying else 1,
        )
        run = bounded_search(
            window,
            max_expansions=node_limit,
            time_limit_s=max(0.0, deadline_s - clock()),
            max_memory_mb=WINDOW_MEMORY_MB,
            progress=False,
            clock=clock,
            f_prune=float(costs[a:b].sum()),
        )
        expansions += int(run.counters[kernel.C_EXPANSIONS])
        if run.status == kernel.FOUND:
            found = result_from_nodes(window, run.nodes, run.counters, 0.0, run.h0, "")
            middle = grid_indices(p, found.configurations_xy_m)
            spliced = np.concatenate([configs[:a], middle, configs[b + 1 :]])
            spliced_costs = step_costs(p, spliced)
            # under moving presence a window of another length re-times the rest of the plan
            if spliced_costs.sum() < costs.sum():
                configs, costs = spliced, spliced_costs
        a += steps // 2
    return configs, float(costs.sum()), expansions


def _bumps_from_step(p: SearchProblem, k0: int) -> FloatArray:
    """The presence field of a problem that starts at step k0 instead of 0: a moving field
    shifted k0 dt earlier (each bump's start and end times: Pr(x, t + k0 dt) of the original
    is Pr(x, t) of the shifted one); a static one as it is."""
    if not p.time_varying:
        return p.bumps
    bumps = p.bumps.copy()
    bumps[:, T0] -= k0 * p.dt_s
    bumps[:, T1] -= k0 * p.dt_s
    return np.ascontiguousarray(bumps)


def followers_to_go(p: SearchProblem) -> FollowersToGo | None:
    """The followers' relaxed exposure cost to go (heuristic.follower_cost_to_go); None for
    the paper cost model, which counts only the leaders."""
    if p.cost_model != kernel.COST_EXPOSURE:
        return None
    bounds = p.zone_offsets
    zones = tuple(p.zones_xy[bounds[z] : bounds[z + 1]] for z in range(bounds.size - 1))
    return follower_cost_to_go(
        p.xs_m, p.ys_m, zones, p.clearance_m, p.alphas, p.positions(p.goal_idx), p.bumps,
        zeta_h=p.zeta_h, dt_s=p.dt_s, gl_w=kernel.GL_W, gl_beta=kernel.GL_BETA,
    )  # fmt: skip


def followers_lower_bound(p: SearchProblem, to_go: FollowersToGo | None = None) -> float:
    """The followers' exposure that every plan pays at least (0 for the paper cost model)."""
    to_go = followers_to_go(p) if to_go is None else to_go
    if to_go is None:
        return 0.0
    return to_go.lower_bound(p.alphas, p.positions(p.start_idx))


def _as_anytime(exact: SearchResult, family_expansions: int, first_plan_s: float) -> SearchResult:
    """The exact search's optimal plan, as the anytime mode reports it."""
    return replace(
        exact,
        expansions=exact.expansions + family_expansions,
        mode="anytime",
        first_plan_s=first_plan_s,
    )
