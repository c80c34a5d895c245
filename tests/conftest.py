"""Fixtures shared by more than one test module (pytest finds them here; never import them).

Helpers that are plain functions stay in the module of their concern (`tests.scenarios_small`,
`tests.e2e.bus_runs`, ...) and are imported as usual.
"""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_plan_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """plan.json of the six-UAV test scenario (planned once per session)."""
    from ground_station.plan_io import build_plan_document, write_json_atomic
    from ground_station.planner.planning import plan_deformation
    from ground_station.trajectory import build_leader_trajectory
    from tests.scenarios_small import small_scenario

    scenario = small_scenario()
    result = plan_deformation(scenario)
    trajectory = build_leader_trajectory(result, scenario)
    doc = build_plan_document(scenario, result, trajectory)
    return write_json_atomic(tmp_path_factory.mktemp("plan") / "plan.json", doc)
