"""Planner benchmark: `python -m sim bench planner [--runs N] [SCENARIO ...]`.

For each scenario file (default: sim/scenarios/case1.toml and case2.toml) one warm-up search
compiles/loads the numba kernels, then N timed searches run. Planning time is the search's own
wall time (SearchResult.planning_time_s, compilation excluded). One JSON object per scenario is
printed on stdout:
    scenario, cost_model, runs, planning_time_s_median, planning_time_s_all, expansions,
    successors_validated, successors_validated_per_s (median over runs), successors_generated,
    successors_generated_per_s (every generated move decided: off-grid, closed, pruned by the
    f-bound, or validated in full), batch_validated_per_s (the validity test alone: all 729
    moves of every configuration of the optimal path validated in full as one batch per
    configuration, repeated for BATCH_MIN_S seconds, median over runs), cost, dp_m.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIOS = (SCENARIO_DIR / "case1.toml", SCENARIO_DIR / "case2.toml")
# Shortest wall time of one batch-validation measurement (s).
BATCH_MIN_S = 0.2


def bench_planner(scenario_path: str | Path, runs: int) -> dict[str, Any]:
    """Warm up once, then time `runs` searches of one scenario; returns the JSON record."""
    from ground_station.planner.astar import build_problem, grid_indices, plan_deformation
    from ground_station.scenario import load_scenario

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    scenario = load_scenario(scenario_path)
    plan_deformation(scenario, progress=False)  # warm-up: compilation / cache load
    results = [plan_deformation(scenario, progress=False) for _ in range(runs)]
    times = [r.planning_time_s for r in results]
    rates = [r.successors_validated / max(r.planning_time_s, 1e-12) for r in results]
    gen_rates = [r.successors_generated / max(r.planning_time_s, 1e-12) for r in results]
    last = results[-1]
    problem = build_problem(scenario)
    states = grid_indices(problem, last.configurations_xy_m)
    batch_rates = [_batch_validation_rate(problem, states) for _ in range(runs)]
    return {
        "scenario": str(scenario_path),
        "cost_model": last.cost_model,
        "runs": runs,
        "planning_time_s_median": statistics.median(times),
        "planning_time_s_all": times,
        "expansions": last.expansions,
        "successors_validated": last.successors_validated,
        "successors_validated_per_s": statistics.median(rates),
        "successors_generated": last.successors_generated,
        "successors_generated_per_s": statistics.median(gen_rates),
        "batch_validated_per_s": statistics.median(batch_rates),
        "cost": last.cost,
        "dp_m": scenario.dp_m,
    }


def _batch_validation_rate(problem: Any, states: Any) -> float:
    """Moves validated in full per second by the batch validity test (see module doc)."""
    from ground_station.planner.astar import validate_all_successors

    validate_all_successors(problem, states[:1])  # warm-up
    n_done = 0
    t0 = time.perf_counter()
    while True:
        n_done += validate_all_successors(problem, states).size
        elapsed = time.perf_counter() - t0
        if elapsed >= BATCH_MIN_S:
            return n_done / elapsed


def run_bench_planner(scenarios: Sequence[str | Path], runs: int) -> int:
    """Benchmark every scenario, one JSON line each on stdout; returns exit status 0."""
    for path in scenarios or DEFAULT_SCENARIOS:
        print(json.dumps(bench_planner(path, runs)), flush=True)
    return 0
