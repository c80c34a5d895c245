"""A fleet as several MAVLink networks flies as it does as one (issue 15, point 4).

The network size is made small (FOLLOWERS_PER_NETWORK, read at call time) so that the six
UAVs of the small scenario fly as three networks: network 0 the leaders and one follower,
networks 1 and 2 one follower each, every follower hearing the leaders relayed. The same
plan flown as one network is the reference: the same mission, within float32 rounding (a
relayed setpoint crosses the wire as MAVLink's float32; one host hands its followers the
leaders' float64 values).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

import fleet_wire.ids as ids
from ground_station.fleet import load_flight_plan
from ground_station.fleet.errors import FleetInputError
from ground_station.plan_io import build_plan_document, plan_alphas, write_json_atomic
from ground_station.planner.planning import plan_deformation
from ground_station.trajectory import build_leader_trajectory
from sim.errors import SimInputError
from sim.run.inprocess import fly_in_process
from sim.run.metrics import FlightSummary
from tests.scenarios_small import small_scenario


def _fly(
    per_network: int | None, monkeypatch: pytest.MonkeyPatch
) -> tuple[FlightSummary, list[dict[str, Any]]]:
    scenario = small_scenario()
    trajectory = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    events: list[dict[str, Any]] = []
    with monkeypatch.context() as mp:
        if per_network is not None:
            mp.setattr(ids, "FOLLOWERS_PER_NETWORK", per_network)
            mp.setattr(ids, "MAX_VEHICLES", ids.LEADER_COUNT + per_network)
        summary = fly_in_process(
            scenario, trajectory, plan_alphas(scenario), on_event=events.append
        )
    return summary, events


def test_three_networks_fly_the_mission_of_one(monkeypatch: pytest.MonkeyPatch) -> None:
    one, one_events = _fly(None, monkeypatch)
    three, three_events = _fly(1, monkeypatch)
    assert one.mission_complete and three.mission_complete, (one.failure, three.failure)
    assert three.vehicles == one.vehicles == 6
    assert three.mission_start_s == one.mission_start_s
    assert three.mission_end_s == one.mission_end_s
    for name in ("max_deviation_m", "min_separation_m", "final_position_error_m"):
        assert getattr(three, name) == pytest.approx(getattr(one, name), abs=1e-4), name
    assert three.max_deviation_m < three.delta_m
    assert "network" not in one_events[0]
    assert {e["network"] for e in three_events} == {0, 1, 2}
    # every follower, in every network, completes its mission with the leaders
    done = {(e["network"], e["sysid"]) for e in three_events if e["kind"] == "mission_complete"}
    assert {(0, 1), (0, 2), (0, 3), (0, 4), (1, 4), (2, 4)} <= done
    assert len(three_events) == len(one_events)


def test_more_networks_than_one_are_refused_where_not_flown(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    """The record (in-process) and the bus ground station refuse a fleet of several networks
    with one line, before anything is written or sent."""
    scenario = small_scenario()
    result = plan_deformation(scenario, progress=False)
    trajectory = build_leader_trajectory(result, scenario)
    plan = write_json_atomic(
        tmp_path / "plan.json", build_plan_document(scenario, result, trajectory)
    )
    monkeypatch.setattr(ids, "FOLLOWERS_PER_NETWORK", 1)
    monkeypatch.setattr(ids, "MAX_VEHICLES", ids.LEADER_COUNT + 1)
    with pytest.raises(SimInputError, match=r"6 UAVs flies as 3 MAVLink networks.*--no-record"):
        fly_in_process(scenario, trajectory, plan_alphas(scenario), sink=lambda *a: None)
    with pytest.raises(FleetInputError, match=r"6 UAVs need 3 MAVLink networks.*in-process"):
        load_flight_plan(str(plan))
    assert math.isfinite(result.cost)


def test_a_networks_fleet_file_holds_all_its_leaders_or_none() -> None:
    """A later network's fleet file lists the leaders it hears relayed, hosting none of them;
    one that hosts some of the leaders but not all is refused, naming the missing one."""
    from sim.run.files import fleet_file
    from vehicle.errors import VehicleConfigError
    from vehicle.fleet_config import fleet_config_from_mapping

    data = fleet_file(small_scenario())
    assert fleet_config_from_mapping(data).leader_sysids == (1, 2, 3)
    later = dict(data, vehicles=[v for v in data["vehicles"] if v["sysid"] > 3])
    assert [v.sysid for v in fleet_config_from_mapping(later).vehicles] == [4, 5, 6]
    partial = dict(data, vehicles=[v for v in data["vehicles"] if v["sysid"] != 2])
    with pytest.raises(VehicleConfigError, match=r"leader_sysids.*2 is not a vehicle"):
        fleet_config_from_mapping(partial)
