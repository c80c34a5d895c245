"""`python -m ground_station plan`: outputs, summary and exit statuses (run as a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import pytest

from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 300  # the first run may compile the numba kernels
FIGURES = ["fig2_paths.png", "fig3_eigenvalues.png", "fig5_xy.png", "fig7_snapshots.png"]


def _run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ground_station", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def _write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _assert_one_line_error(proc: subprocess.CompletedProcess[str], code: int) -> str:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def test_plan_writes_plan_and_figures(tmp_path: Path) -> None:
    scenario = _write(tmp_path, small_scenario_toml())
    out = tmp_path / "out"
    proc = _run("plan", scenario, "--out", out, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    doc = json.loads((out / "plan.json").read_text())
    assert doc["format"] == "cdflight.plan/1"
    assert doc["scenario"]["name"] == "small"
    assert doc["leader_waypoints"][0]["leaders_xy_m"] == [[2.0, 2.0], [8.0, 4.0], [2.0, 9.0]]
    assert doc["leader_waypoints"][-1]["leaders_xy_m"] == [[14.0, 3.0], [14.0, 9.0], [9.0, 6.0]]
    assert doc["safety"]["min_lambda1_along_plan"] >= doc["safety"]["lambda_min"]
    for name in FIGURES:
        assert mpimg.imread(out / name).shape[0] > 300
    assert sorted(p.name for p in out.iterdir()) == sorted(["plan.json", *FIGURES])
    # the summary states the figures of the plan
    assert f"{doc['cost']['total']:.4f}" in proc.stdout
    assert f"expansions    {doc['expansions']}" in proc.stdout
    assert str(out / "plan.json") in proc.stdout


def test_no_figures(tmp_path: Path) -> None:
    scenario = _write(tmp_path, small_scenario_toml(with_zone=False))
    out = tmp_path / "out"
    proc = _run("plan", scenario, "--out", out, "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert [p.name for p in out.iterdir()] == ["plan.json"]
    assert json.loads((out / "plan.json").read_text())["safety"]["min_nfz_clearance_m"] is None


def test_bad_scenario_exit_2_names_field(tmp_path: Path) -> None:
    text = small_scenario_toml().replace("dt_s = 2.0", 'dt_s = "fast"')
    proc = _run("plan", _write(tmp_path, text), "--out", tmp_path / "out")
    line = _assert_one_line_error(proc, 2)
    assert "timing.dt_s" in line
    assert not (tmp_path / "out").exists()


def test_target_violating_lambda_min_exit_2(tmp_path: Path) -> None:
    text = small_scenario_toml().replace(
        "leaders_target_xy_m = [[14.0, 3.0], [14.0, 9.0], [9.0, 6.0]]",
        "leaders_target_xy_m = [[14.0, 3.0], [14.0, 6.0], [12.0, 5.0]]",
    )
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 2)
    assert "leaders_target_xy_m" in line


def test_missing_file_and_bad_arguments_exit_2(tmp_path: Path) -> None:
    line = _assert_one_line_error(_run("plan", tmp_path / "nope.toml", "--out", tmp_path), 2)
    assert "nope.toml" in line
    _assert_one_line_error(_run("plan", tmp_path / "nope.toml"), 2)  # --out missing
    _assert_one_line_error(_run("fly"), 2)


def _east_behind(walls: str, extra_planner: str = "") -> str:
    """The small scenario with its target moved 8 m east on a wider grid, behind `walls`
    (TOML no-fly-zone tables), with `extra_planner` lines added to its [planner] table."""
    return (
        small_scenario_toml(with_zone=False)
        .replace(
            "leaders_target_xy_m = [[14.0, 3.0], [14.0, 9.0], [9.0, 6.0]]",
            "leaders_target_xy_m = [[22.0, 3.0], [22.0, 9.0], [17.0, 6.0]]",
        )
        .replace("x_max_m = 16.0", "x_max_m = 24.0")
        .replace("[[presence.bumps]]", walls + "\n[[presence.bumps]]")
        .replace("merge_collinear = true", "merge_collinear = true\n" + extra_planner)
    )


def test_exhausted_search_exit_3(tmp_path: Path) -> None:
    # behind a wall across the whole grid (refused before the search by planner.feasibility;
    # the search itself would exhaust, see test_planner_optimality)
    wall = (
        '\n[[no_fly_zones]]\nname = "wall"\n'
        "vertices_xy_m = [[12.0, -1.0], [12.5, -1.0], [12.5, 13.0], [12.0, 13.0]]\n"
    )
    text = _east_behind(wall)
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 3)
    assert "no valid deformation" in line


def _through_a_gap(extra_planner: str) -> str:
    """The target 8 m east behind a wall with a 5 m gap: wide enough that the proofs before
    the search cannot refuse it (planner.feasibility: 3.8 m clear against a 3.58 m narrowest
    triangle), hard enough that the search expands thousands of nodes (200,000 without a
    plan), so the limits are what stops it. (A 2 or 4 m gap is refused before the search.)"""
    walls = (
        '\n[[no_fly_zones]]\nname = "wall_south"\n'
        "vertices_xy_m = [[12.0, -1.0], [12.5, -1.0], [12.5, 3.5], [12.0, 3.5]]\n"
        '\n[[no_fly_zones]]\nname = "wall_north"\n'
        "vertices_xy_m = [[12.0, 8.5], [12.5, 8.5], [12.5, 13.0], [12.0, 13.0]]\n"
    )
    return _east_behind(walls, extra_planner)


def test_memory_limit_exit_3_names_the_limit(tmp_path: Path) -> None:
    text = _through_a_gap("max_memory_mb = 0.1")
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 3)
    assert (
        "no valid deformation (memory_limit): memory limit 0.1 MB (planner.max_memory_mb) hit"
        in line
    )
    assert "closest configuration reached" in line
    assert not (tmp_path / "plan.json").exists()


def test_bad_memory_limit_exit_2_names_field_and_value(tmp_path: Path) -> None:
    text = _through_a_gap("max_memory_mb = -5")
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 2)
    assert "planner.max_memory_mb" in line and "-5" in line


def test_cpu_time_limit_exit_3_says_cpu(tmp_path: Path) -> None:
    text = _through_a_gap("").replace("time_limit_s = 30.0", "time_limit_s = 0.001")
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 3)
    assert "(time_limit): CPU time limit 0.001 s (planner.time_limit_s) hit" in line
    assert "s CPU (" in line and "s wall)" in line


def test_a_gate_too_narrow_is_refused_before_the_search(tmp_path: Path) -> None:
    """Issue 14, point 2: the same wall with a 4 m gap is proved impassable, naming both walls
    and the lambda_1 passing would need, with no search (no expansions reported)."""
    text = (
        _through_a_gap("")
        .replace("12.5, 3.5], [12.0, 3.5]", "12.5, 4.0], [12.0, 4.0]")
        .replace("[[12.0, 8.5], [12.5, 8.5]", "[[12.0, 8.0], [12.5, 8.0]")
    )
    line = _assert_one_line_error(_run("plan", _write(tmp_path, text), "--out", tmp_path), 3)
    assert "no valid deformation (infeasible):" in line
    assert "'wall_south'" in line and "'wall_north'" in line and "4.00 m wide" in line
    assert "passing would need lambda_1 <=" in line and "expansions" not in line
    assert not (tmp_path / "plan.json").exists()


def test_anytime_plan_prints_and_writes_its_proven_bound(tmp_path: Path) -> None:
    """A suite instance in anytime mode: a verified plan, and its bound on the terminal and in
    plan.json (cost / lower bound >= 1, the lower bound at least h0)."""
    scenario = REPO / "sim" / "scenarios" / "bench" / "gate31_paper.toml"
    out = tmp_path / "out"
    proc = _run("plan", scenario, "--out", out, "--no-figures", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "plan.json").read_text())
    planner = doc["planner"]
    assert planner["mode"] == "anytime"
    assert planner["lower_bound"] <= doc["cost"]["total"] + 1e-9
    assert planner["suboptimality_bound"] == pytest.approx(
        doc["cost"]["total"] / planner["lower_bound"]
    )
    if planner["optimal"]:
        assert "optimality    optimal (anytime mode)" in proc.stdout
    else:
        assert f"within {planner['suboptimality_bound']:.4f} x the optimum" in proc.stdout
    assert doc["safety"]["min_lambda1_along_plan"] >= doc["safety"]["lambda_min"]
