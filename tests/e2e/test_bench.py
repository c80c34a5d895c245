"""`python -m sim bench planner`: one JSON line per scenario (run as a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
KEYS = {
    "scenario",
    "cost_model",
    "runs",
    "planning_time_s_median",
    "planning_time_s_all",
    "expansions",
    "successors_validated",
    "successors_validated_per_s",
    "successors_generated",
    "successors_generated_per_s",
    "batch_validated_per_s",
    "cost",
    "dp_m",
    "n_uavs",
    "outcome",
    "plan_wall_s_median",
    "expansions_per_s",
    "search_memory_mb",
    "heuristic_start",
    "bound",
    "mode",
    "first_plan_s_median",
    "lower_bound",
}


def _bench(
    target: str, *args: str | Path, timeout_s: float = 300
) -> subprocess.CompletedProcess[str]:
    """`python -m sim bench TARGET ARGS...`, its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "sim", "bench", target, *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def _run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return _bench("planner", *args)


def test_bench_one_run_per_scenario(tmp_path: Path) -> None:
    a = tmp_path / "a.toml"
    a.write_text(small_scenario_toml())
    b = tmp_path / "b.toml"
    b.write_text(small_scenario_toml(with_zone=False))
    proc = _run("--runs", "2", a, b)
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert [r["scenario"] for r in records] == [str(a), str(b)]
    for r in records:
        assert set(r) == KEYS
        assert r["runs"] == 2 and len(r["planning_time_s_all"]) == 2
        assert r["planning_time_s_median"] == pytest.approx(
            sorted(r["planning_time_s_all"])[0] / 2 + sorted(r["planning_time_s_all"])[1] / 2
        )
        assert r["cost_model"] == "exposure"
        assert r["dp_m"] == 1.0
        assert r["expansions"] > 0 and r["successors_validated"] >= r["expansions"]
        assert r["successors_validated_per_s"] > 0
        assert r["cost"] == pytest.approx(28.727922061357855, rel=1e-9)  # zeta_h = 0: distance
        assert r["outcome"] == "optimal" and r["bound"] == 1.0
        assert r["heuristic_start"] <= r["cost"] + 1e-9
        assert r["plan_wall_s_median"] >= r["planning_time_s_median"] > 0
        assert r["expansions_per_s"] > 0 and r["search_memory_mb"] > 0


def test_bench_reports_a_refused_instance_with_its_reason() -> None:
    gate = REPO / "sim" / "scenarios" / "bench" / "gate_infeasible.toml"
    proc = _run("--runs", "1", gate)
    assert proc.returncode == 0, proc.stderr
    (record,) = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert record["outcome"] == "infeasible" and record["n_uavs"] == 18
    assert "north-block" in record["detail"] and record["plan_wall_s"] > 0


def test_bench_errors_are_one_line(tmp_path: Path) -> None:
    proc = _run("--runs", "1", tmp_path / "missing.toml")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "missing.toml" in proc.stderr
    proc = _run("--runs", "0")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_bench_baseline_and_mode(tmp_path: Path) -> None:
    """--baseline adds the plain uniform-cost search's outcome, time and cost (the same optimum
    on a small instance), and a refused instance is refused for both; --mode overrides the
    file's planner.mode."""
    a = tmp_path / "a.toml"
    a.write_text(small_scenario_toml())
    gate = REPO / "sim" / "scenarios" / "bench" / "gate_infeasible.toml"
    proc = _run("--runs", "1", "--baseline", "--mode", "anytime", a, gate)
    assert proc.returncode == 0, proc.stderr
    small, refused = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert small["mode"] == "anytime" and small["outcome"] == "optimal"
    # the plain search exceeds the file's node limit (200,000) where A* needs a few hundred
    assert small["baseline_outcome"] == "node_limit" and small["baseline_wall_at_least_s"] > 0
    assert refused["outcome"] == refused["baseline_outcome"] == "infeasible"


@pytest.mark.parametrize("seed", [1, 4])
def test_uniform_cost_baseline_finds_the_optimum(seed: int) -> None:
    """On instances small enough for it, the baseline is the optimum the planner finds."""
    from ground_station.planner.planning import plan_deformation
    from sim.bench import uniform_cost_baseline
    from tests.unit.test_planner_optimality import small_scenario

    scenario = small_scenario(seed, "exposure", False, "static")
    record = uniform_cost_baseline(scenario)
    assert record["baseline_outcome"] == "optimal"
    planned = plan_deformation(scenario, progress=False)
    assert record["baseline_cost"] == pytest.approx(planned.cost, rel=1e-9, abs=1e-12)
    assert record["baseline_expansions"] >= planned.expansions


def test_bench_host_per_fleet_size_with_its_floor() -> None:
    proc = _bench("host", "--runs", "1", "--vehicles", "3,6")
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert [r["vehicles"] for r in records] == [3, 6]
    for r in records:
        assert r["cpu_ms_per_vehicle_s_median"] > r["floor_cpu_ms_per_vehicle_s_median"] > 0
        assert r["ratio_to_floor"] > 1.0
    bad = _bench("host", "--vehicles", "245", timeout_s=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "245" in bad.stderr


def test_bench_flight_in_process_window_with_its_floor_and_frames() -> None:
    """`sim bench flight`: a 30 s window of case 1 in-process, with and without the record;
    the frame counts are the vehicles' stream rates (ATTITUDE at 10 Hz of simulated time)."""
    proc = _bench("flight", "--vehicles", "18", "--sim-s", "30",
                  "--variants", "in_process,in_process_record", timeout_s=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert [r["variant"] for r in records] == ["in_process", "in_process_record"]
    for r in records:
        assert r["vehicles"] == 18 and r["sim_s"] == pytest.approx(30.0)
        assert r["cpu_ms_per_vehicle_s"] > r["floor_cpu_ms_per_vehicle_s"] > 0
        assert r["ratio_to_floor"] > 1.0 and r["peak_rss_mb"] > 0
        assert r["mission_complete"] is False  # a window, not the whole flight
    frames = records[1]["frames_per_vehicle_s"]
    assert frames["out:ATTITUDE"] == pytest.approx(10.0, abs=0.2)
    assert frames["out:HEARTBEAT"] >= 1.0
    bad = _bench("flight", "--variants", "in_proc", timeout_s=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "in_proc" in bad.stderr
