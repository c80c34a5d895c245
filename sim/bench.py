"""Planner benchmark: `python -m sim bench planner [--runs N] [SCENARIO ...]`.

For each scenario file (default: sim/scenarios/case1.toml and case2.toml) one warm-up search
compiles/loads the numba kernels, then N timed searches run. Planning time is the search's own
wall time (SearchResult.planning_time_s, compilation excluded). One JSON object per scenario is
printed on stdout:
    scenario, cost_model, runs, planning_time_s_median, planning_time_s_all, expansions,
    successors_validated, successors_validated_per_s (median over runs), successors_generated,
    successors_generated_per_s (every generated move decided: off-grid, closed, pruned by the
    f-bound, or validated in full), cost, dp_m.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIOS = (SCENARIO_DIR / "case1.toml", SCENARIO_DIR / "case2.toml")


def bench_planner(scenario_path: str | Path, runs: int) -> dict[str, Any]:
    """Warm up once, then time `runs` searches of one scenario; returns the JSON record."""
    from ground_station.planner.astar import plan_deformation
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
        "cost": last.cost,
        "dp_m": scenario.dp_m,
    }


def run_bench_planner(scenarios: Sequence[str | Path], runs: int) -> int:
    """Benchmark every scenario, one JSON line each on stdout; returns exit status 0."""
    for path in scenarios or DEFAULT_SCENARIOS:
        print(json.dumps(bench_planner(path, runs)), flush=True)
    return 0
