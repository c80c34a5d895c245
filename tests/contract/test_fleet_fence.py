"""The fence the ground station uploads (issue 10, point 4): what it carries, and how the
link uploads it, checks it back and reports a vehicle that refuses it.

No sockets: the fence is built from the small scenario and decoded back with the wire
contract's `decode_fence`; the link's MissionRaw plugins are stand-ins that record what
`upload_geofence` was given and answer `download_geofence` (or refuse, with the vehicle's
STATUSTEXT in the telemetry, as a real vehicle does).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from fleet_wire.mavlink import mav
from fleet_wire.mission_items import (
    FENCE_EXCLUSION_COMMAND,
    FENCE_INCLUSION_COMMAND,
    FENCE_MISSION_TYPE,
    decode_fence,
)
from ground_station.fleet.link import FleetLink
from ground_station.fleet.missions import fleet_fence, flight_plan, from_mavsdk_items
from ground_station.plan_io import plan_alphas
from ground_station.planner.planning import plan_deformation
from ground_station.trajectory import build_leader_trajectory
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.contract


def test_the_fence_is_the_motion_space_and_every_no_fly_zone() -> None:
    scenario = small_scenario()
    spec = fleet_fence(scenario)
    b = scenario.bounds
    (motion,) = spec.inclusions
    assert motion.vertices_enu_m == (
        (b.x_min_m, b.y_min_m),
        (b.x_max_m, b.y_min_m),
        (b.x_max_m, b.y_max_m),
        (b.x_min_m, b.y_max_m),
    )
    assert [p.vertices_enu_m for p in spec.exclusions] == [
        tuple((float(x), float(y)) for x, y in z) for z in scenario.no_fly_zones
    ]
    assert len(spec.exclusions) >= 1
    plan = flight_plan(
        scenario,
        build_leader_trajectory(plan_deformation(scenario, progress=False), scenario),
        plan_alphas(scenario),
    )
    items = plan.fence
    assert {it.mission_type for it in items} == {FENCE_MISSION_TYPE}
    assert [it.command for it in items[:4]] == [FENCE_INCLUSION_COMMAND] * 4
    assert {it.command for it in items[4:]} == {FENCE_EXCLUSION_COMMAND}
    back = decode_fence(items)
    for got, want in zip(back.polygons, spec.polygons, strict=True):
        assert got.inclusion == want.inclusion
        for (ge, gn), (we, wn) in zip(got.vertices_enu_m, want.vertices_enu_m, strict=True):
            assert math.isclose(ge, we, abs_tol=1e-4) and math.isclose(gn, wn, abs_tol=1e-4)


def test_a_scenario_without_zones_still_fences_the_motion_space() -> None:
    spec = fleet_fence(small_scenario(no_fly_zones=()))
    assert len(spec.polygons) == 1 and spec.polygons[0].inclusion


class FakeMissionRaw:
    """MissionRaw's fence calls, answered as a vehicle would (or refused)."""

    def __init__(self, refuse: str | None = None, alter: bool = False) -> None:
        self.refuse = refuse
        self.alter = alter
        self.fence: list[Any] = []
        self.says: Any = None  # called while refusing: the vehicle's STATUSTEXT arrives

    def upload_geofence(self, items: list[Any]) -> None:
        if self.refuse is not None:
            if self.says is not None:
                self.says()
            raise RuntimeError(self.refuse)
        self.fence = list(items)

    def download_geofence(self) -> list[Any]:
        items = from_mavsdk_items(self.fence)
        if self.alter and items:
            items[0] = replace(items[0], x=items[0].x + 1)
        return items


def _link(fakes: dict[int, FakeMissionRaw]) -> FleetLink:
    link = FleetLink(tuple(fakes), "tcp/127.0.0.1:7447")
    link.mission = dict(fakes)
    return link


def _items() -> Any:
    from fleet_wire.mission_items import encode_fence

    return tuple(encode_fence(fleet_fence(small_scenario())))


def _as_dataclass_items(items: Any) -> Any:
    # MAVSDK's MissionItem is a plain class; the fake keeps it as given, so compare fields
    return from_mavsdk_items(items)


def test_every_vehicle_gets_the_fence_and_it_is_checked_back() -> None:
    fakes = {1: FakeMissionRaw(), 2: FakeMissionRaw()}
    link = _link(fakes)
    fence = _items()
    assert all(o.ok for o in link.upload_fences(fence))
    for fake in fakes.values():
        assert tuple(_as_dataclass_items(fake.fence)) == fence
    assert all(o.ok for o in link.verify_fences(fence))


def test_a_vehicle_that_refuses_the_fence_fails_with_its_reason() -> None:
    fakes = {1: FakeMissionRaw(), 2: FakeMissionRaw(refuse="DENIED; origin: upload_geofence()")}
    link = _link(fakes)
    text = "Fence refused: item 3 of the mission is inside exclusion polygon 1"
    link.state.events.append({"sysid": 2, "severity": 3, "text": "an older warning"})

    def says() -> None:
        with link.changed:
            event = {"sysid": 2, "severity": int(mav.MAV_SEVERITY_WARNING), "text": text}
            link.state.events.append(event)

    fakes[2].says = says
    outcomes = {o.sysid: o for o in link.upload_fences(_items())}
    assert outcomes[1].ok and not outcomes[2].ok
    assert outcomes[2].reason == f"fence refused (DENIED; origin: upload_geofence()): {text}"


def test_a_fence_that_comes_back_different_fails_the_check() -> None:
    fakes = {1: FakeMissionRaw(alter=True)}
    link = _link(fakes)
    fence = _items()
    assert all(o.ok for o in link.upload_fences(fence))
    (outcome,) = link.verify_fences(fence)
    assert not outcome.ok and outcome.reason.startswith("downloaded fence differs: item 0 x")
