"""One ground-station sequence (issue 12, point 5): the bus run (the MAVSDK `FleetLink`) and
the in-process run (the in-memory link) fly the same `Procedure`, so on the small scenario
they pass its gates at the same simulated times: take-off at t = 0 with the clock held, the
start at k1, the landing at k2, and the mission starts and ends at the same times
(ground_station.json's gates and phase timeline, summary.json's mission times)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 900
GATE_KEYS = ("used", "honoured", "k1", "t_k1_s", "start_at_s", "mission_end_s", "k2", "t_k2_s")
GATED_PHASES = ("takeoff", "climb", "start", "mission", "land")
"""Phases entered at a gate (t = 0 before the first tick, k1, k2): the same simulated time."""


def _fly(scenario: Path, out: Path, *mode: str) -> tuple[dict[str, Any], dict[str, Any]]:
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
         "--no-figures", "--no-status", "--rerun", "off", "--no-record", *mode],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    ground = json.loads((out / "ground_station.json").read_text())
    return summary, ground


def _phase_t_s(ground: dict[str, Any]) -> dict[str, float]:
    """Simulated time each phase was entered (0 before the clock's first tick)."""
    return {e["phase"]: 0.0 if e["t_s"] is None else float(e["t_s"]) for e in ground["phases"]}


def test_bus_and_in_process_runs_pass_the_gates_at_the_same_times(tmp_path: Path) -> None:
    scenario = tmp_path / "small.toml"
    scenario.write_text(small_scenario_toml())
    bus_summary, bus = _fly(scenario, tmp_path / "bus")
    mem_summary, mem = _fly(scenario, tmp_path / "in-process", "--in-process")
    for summary in (bus_summary, mem_summary):
        assert summary["mission_complete"] is True, summary.get("failure")
    assert mem["mode"] == "in-process"
    assert {k: mem["gate"][k] for k in GATE_KEYS} == {k: bus["gate"][k] for k in GATE_KEYS}
    assert mem["gate"]["used"] is True and mem["gate"]["honoured"] is True
    bus_t, mem_t = _phase_t_s(bus), _phase_t_s(mem)
    assert [e["phase"] for e in mem["phases"]] == [e["phase"] for e in bus["phases"]]
    for phase in GATED_PHASES:
        assert mem_t[phase] == pytest.approx(bus_t[phase], abs=1e-9), phase
    assert mem_t["takeoff"] == 0.0
    assert mem_t["start"] == mem["gate"]["t_k1_s"] and mem_t["land"] == mem["gate"]["t_k2_s"]
    for key in ("mission_start_s", "mission_end_s"):
        assert mem_summary[key] == pytest.approx(bus_summary[key], abs=1e-6), key
