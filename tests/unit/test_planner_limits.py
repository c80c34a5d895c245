"""The search's limits are load-independent (issue 14, point 2).

The time limit is CPU time of the planning thread (time.thread_time), not wall time: wall
seconds spent elsewhere (a loaded machine; here sleeps between kernel slices) do not count,
and a node-limited search ends with the same reason and partial result either way. The memory
limit (planner.max_memory_mb) stops a search whose open list and node table outgrow it.
"""

from __future__ import annotations

import dataclasses
import re
import time
from typing import Any

import pytest

from ground_station.errors import NoValidDeformationError
from ground_station.planner import astar
from ground_station.planner.astar import (
    BYTES_PER_NODE,
    BYTES_PER_OPEN_ENTRY,
    SearchProblem,
    build_problem,
    search,
    search_memory_bytes,
)
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import Bounds, PlannerLimits, Scenario
from tests.unit.test_planner_optimality import small_scenario


def _far_scenario() -> Scenario:
    """A small instance whose target is too far for a handful of expansions."""
    base = small_scenario(4, "exposure", True, "static")
    return dataclasses.replace(
        base,
        bounds=Bounds(0.0, 12.0, 0.0, 12.0),
        leaders_target_xy_m=tuple(  # type: ignore[arg-type]
            (x + 7.0, y + 7.0) for x, y in base.leaders_initial_xy_m
        ),
        no_fly_zones=(),
    )


@pytest.fixture(scope="module")
def problem() -> SearchProblem:
    return build_problem(_far_scenario())


def _slow_slices(monkeypatch: pytest.MonkeyPatch, wall_s: float) -> None:
    """One expansion per kernel slice, each slice followed by wall_s seconds of sleep."""
    real = astar._run_kernel

    def slow(*args: Any) -> int:
        status = real(*args)
        time.sleep(wall_s)
        return status

    monkeypatch.setattr(astar, "CHUNK_EXPANSIONS", 1)
    monkeypatch.setattr(astar, "_run_kernel", slow)


def _limit_error(problem: SearchProblem, **kwargs: Any) -> NoValidDeformationError:
    with pytest.raises(NoValidDeformationError) as info:
        search(problem, progress=False, **kwargs)
    return info.value


def _without_times(message: str) -> str:
    return re.sub(r"in [0-9.]+ s CPU \([0-9.]+ s wall\)", "in <t>", message)


def test_wall_time_outside_the_thread_does_not_count(
    problem: SearchProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    quiet = _limit_error(problem, max_expansions=4, time_limit_s=0.5)
    _slow_slices(monkeypatch, 0.25)  # 4 slices: 1 s of wall time, far past 0.5 s
    t0 = time.perf_counter()
    loaded = _limit_error(problem, max_expansions=4, time_limit_s=0.5)
    assert time.perf_counter() - t0 >= 1.0
    assert loaded.reason == quiet.reason == "node_limit", str(loaded)
    assert _without_times(str(loaded)) == _without_times(str(quiet))
    assert "node limit 4 hit; closest configuration reached" in str(loaded)


def test_the_time_limit_reads_the_thread_cpu_clock(
    problem: SearchProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    cpu = iter(float(i) * 10.0 for i in range(1000))  # 10 CPU seconds per reading
    monkeypatch.setattr(time, "thread_time", lambda: next(cpu))
    monkeypatch.setattr(astar, "CHUNK_EXPANSIONS", 1)
    error = _limit_error(problem, max_expansions=100, time_limit_s=15.0)
    assert error.reason == "time_limit"
    assert "CPU time limit 15 s (planner.time_limit_s) hit; closest configuration" in str(error)
    # readings: 0 at the start, 10 after slice 1, 20 > 15 after slice 2, 30 at the end
    assert "2 expansions in 30.00 s CPU" in str(error)


def test_memory_limit_stops_the_search_and_names_the_limit(
    problem: SearchProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(astar, "CHUNK_EXPANSIONS", 1)
    assert _limit_error(problem, max_expansions=3, time_limit_s=60.0).reason == "node_limit"
    error = _limit_error(problem, max_expansions=100, time_limit_s=60.0, max_memory_mb=0.01)
    assert error.reason == "memory_limit", str(error)
    message = str(error)
    assert "memory limit 0.01 MB (planner.max_memory_mb) hit" in message
    found = re.search(r"estimated ([0-9.]+) MB \(([0-9]+) nodes, ([0-9]+) open entries\)", message)
    assert found, message
    nodes, open_entries = int(found[2]), int(found[3])
    assert float(found[1]) * 2**20 == pytest.approx(
        search_memory_bytes(nodes, open_entries), abs=0.06 * 2**20
    )
    assert search_memory_bytes(nodes, open_entries) > 0.01 * 2**20
    assert "1 expansions in" in message  # stopped at the first check


def test_memory_estimate_arithmetic() -> None:
    assert search_memory_bytes(0, 0) == 0
    assert search_memory_bytes(10, 3) == 10 * BYTES_PER_NODE + 3 * BYTES_PER_OPEN_ENTRY
    assert BYTES_PER_NODE >= 100 and BYTES_PER_OPEN_ENTRY >= 24  # the measured sizes


def test_scenario_memory_limit_reaches_the_search() -> None:
    scenario = _far_scenario()
    tight = dataclasses.replace(
        scenario, planner=dataclasses.replace(scenario.planner, max_memory_mb=0.01)
    )
    with pytest.raises(NoValidDeformationError) as info:
        plan_deformation(tight, progress=False)
    assert info.value.reason == "memory_limit"
    assert PlannerLimits().max_memory_mb == 2048.0
