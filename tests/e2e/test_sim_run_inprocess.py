"""`python -m sim run --in-process`: the whole formation of case 1 and case 2 flies within the
bound that Theorem 1 assumes (issue 3, section 2), checked on summary.json."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sim" / "scenarios"
TIMEOUT_S = 600  # first runs compile the numba kernels
SUMMARY_KEYS = {
    "mission_complete",
    "vehicles",
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
    "min_separation_m",
    "required_separation_m",
    "max_deviation_m",
    "delta_m",
    "nfz_violations",
    "min_nfz_clearance_m",
    "final_position_error_m",
}


def _run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim", "run", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def _assert_flight_within_bounds(summary: dict[str, object], vehicles: int) -> None:
    assert summary.keys() >= SUMMARY_KEYS
    assert summary["mission_complete"] is True
    assert summary["vehicles"] == vehicles
    assert summary["failsafes"] == 0
    assert summary["max_deviation_m"] <= summary["delta_m"]  # type: ignore[operator]
    assert summary["min_separation_m"] >= summary["required_separation_m"]  # type: ignore[operator]
    assert summary["nfz_violations"] == 0
    assert summary["min_nfz_clearance_m"] >= 0.0  # type: ignore[operator]
    assert summary["final_position_error_m"] <= summary["delta_m"]  # type: ignore[operator]
    assert summary["sim_time_s"] > 0.0  # type: ignore[operator]


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_case_flies_within_theorem_bounds(case: str, tmp_path: Path) -> None:
    out = tmp_path / case
    extra = [] if case == "case1" else ["--no-figures"]  # figures drawn once
    proc = _run(SCENARIOS / f"{case}.toml", "--in-process", "--log-dir", out, *extra)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_flight_within_bounds(summary, 18)
    plan = json.loads((out / "plan.json").read_text())
    figures = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figures) == (4 if case == "case1" else 0), figures
    # the mission lasted as planned: start to the leaders' completion is the plan's duration
    flown = summary["mission_end_s"] - summary["mission_start_s"]
    assert flown == pytest.approx(plan["duration_s"], abs=0.05)
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    # every leader reached every waypoint, in order
    for sysid in (1, 2, 3):
        items = [e["item"] for e in events if e["sysid"] == sysid and e["kind"] == "item_reached"]
        assert items == list(range(len(plan["leader_waypoints"])))
    # every UAV took off, flew the mission and landed (mode changes in this order)
    for sysid in range(1, 19):
        modes = [
            e["text"].split(":")[0] for e in events if e["sysid"] == sysid and e["kind"] == "mode"
        ]
        assert modes == [
            "mode standby -> takeoff",
            "mode takeoff -> hold",
            "mode hold -> mission",
            "mode mission -> hold",
            "mode hold -> land",
            "mode land -> standby",
        ], modes


def test_flies_a_given_plan(tmp_path: Path) -> None:
    planned = tmp_path / "planned"
    proc = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", SCENARIOS / "case1.toml",
         "--out", planned, "--no-figures"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "flown"
    proc = _run("--plan", planned / "plan.json", "--in-process", "--log-dir", out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    _assert_flight_within_bounds(json.loads((out / "summary.json").read_text()), 18)
    # the plan flown is the plan given
    given = json.loads((planned / "plan.json").read_text())
    flown = json.loads((out / "plan.json").read_text())
    assert flown["leader_waypoints"] == given["leader_waypoints"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["sim/scenarios/case1.toml", "--log-dir", "X", "--speed", "0"], "--speed"),
        (["sim/scenarios/case1.toml", "--log-dir", "X", "--bus", "nonsense"], "--bus"),
        (["--in-process", "--log-dir", "X"], "scenario"),
        (["missing.toml", "--in-process", "--log-dir", "X"], "missing.toml"),
        (["--plan", "missing.json", "--in-process", "--log-dir", "X"], "missing.json"),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], needle: str, tmp_path: Path) -> None:
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    proc = _run(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
    assert not (tmp_path / "X").exists()


def test_plan_for_another_scenario_is_refused(tmp_path: Path) -> None:
    planned = tmp_path / "planned"
    proc = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", SCENARIOS / "case1.toml",
         "--out", planned, "--no-figures"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "flown"
    proc = _run(SCENARIOS / "case2.toml", "--plan", planned / "plan.json", "--in-process",
                "--log-dir", out)  # fmt: skip
    assert proc.returncode == 2
    assert "planned for scenario 'case1'" in proc.stderr
    assert not out.exists()
