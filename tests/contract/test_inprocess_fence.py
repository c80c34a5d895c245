"""The in-process run's ground station uploads the fence (issue 10, point 4) as the bus one does.

The fleet is the in-process run's own (`sim.run.inprocess.in_process_fleet`: the ground station's
`flight_plan`, whose fence is the motion space and every no-fly zone, one `VehicleHost` of
every vehicle, the procedure's configuration), for the small scenario, its ground station the
procedure on the in-memory link (`tests.contract.memory_flight.gate`). At the gate (t = 0) the
ground station uploads the missions, then the fence (mission protocol, mission_type FENCE),
downloads both back and compares them, and only then arms: afterwards every vehicle holds the
fence and refuses a leader mission into the no-fly zone. A vehicle that refuses the fence
fails the run before anything is armed, with the vehicle's reason.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, VEHICLE_COMPONENT_ID
from fleet_wire.mavlink import MavlinkCodec, MavlinkMessage, StatustextAssembler, mav
from fleet_wire.mission_items import (
    FENCE_MISSION_TYPE,
    R_ACCEPTED,
    R_DENIED,
    FencePolygon,
    FenceSpec,
    MissionItemInt,
    TimedWaypointSpec,
    decode_fence,
    encode_fence,
    encode_leader_mission,
)
from ground_station.fleet.missions import fleet_fence
from ground_station.fleet.procedure import Phase
from ground_station.plan_io import plan_alphas
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory
from sim.run.inprocess import InProcessFleet, in_process_fleet
from tests.contract.memory_flight import Flight
from tests.contract.memory_flight import gate as memory_gate
from tests.scenarios_small import small_scenario

pytestmark = pytest.mark.contract

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture(scope="module")
def planned() -> tuple[Scenario, LeaderTrajectory]:
    scenario = small_scenario()
    trajectory = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    return scenario, trajectory


def fleet_of(planned: tuple[Scenario, LeaderTrajectory]) -> InProcessFleet:
    scenario, trajectory = planned
    return in_process_fleet(scenario, trajectory, plan_alphas(scenario))


def gate(fleet: InProcessFleet) -> Flight:
    """The in-process run's t = 0: every vehicle heard once, then the ground station's
    set-up (the clock held), each frame answered at once by its vehicle."""
    return memory_gate(fleet.host, fleet.config, fleet.plan.missions, fleet.plan.fence)


def upload(fleet: InProcessFleet, sysid: int, items: list[MissionItemInt]) -> list[str]:
    """Upload a mission (mission_type MISSION) to one vehicle over MAVLink, as a ground
    station would: the MISSION_ACK result first, then the vehicle's STATUSTEXTs."""
    codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    parser = MavlinkCodec(0, 0)
    comp = VEHICLE_COMPONENT_ID

    def send(message: MavlinkMessage) -> list[MavlinkMessage]:
        return parser.decode(fleet.host.receive(sysid, codec.encode(message), 0.0))

    answers = send(mav.MAVLink_mission_count_message(sysid, comp, len(items), 0))
    for _ in range(len(items)):
        asked = [m for m in answers if m.get_type() == "MISSION_REQUEST_INT"]
        assert asked, [m.get_type() for m in answers]
        answers = send(items[int(asked[-1].seq)].to_message(sysid, comp))
    acks = [m for m in answers if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1
    assembler = StatustextAssembler()
    texts = [
        text
        for m in answers
        if m.get_type() == "STATUSTEXT"
        for text in assembler.feed(sysid, m.text, int(m.id), int(m.chunk_seq))
    ]
    return [str(int(acks[0].type)), *texts]


def into_the_zone(scenario: Scenario) -> list[MissionItemInt]:
    """Leader 3's mission from its start straight into the middle of the no-fly zone."""
    (zone,) = scenario.no_fly_zones
    centre = np.mean(np.asarray(zone, dtype=np.float64), axis=0)
    x0, y0 = scenario.leaders_initial[2]
    z = scenario.z_m
    return encode_leader_mission(
        [
            TimedWaypointSpec(0.0, (float(x0), float(y0), z)),
            TimedWaypointSpec(20.0, (float(centre[0]), float(centre[1]), z)),
        ]
    )


def test_every_vehicle_holds_the_fence_before_it_is_armed(
    planned: tuple[Scenario, LeaderTrajectory],
) -> None:
    fleet = fleet_of(planned)
    fence = fleet.plan.fence
    assert fence and decode_fence(fence) == decode_fence(encode_fence(fleet_fence(planned[0])))
    flight = gate(fleet)
    sent, proc = flight.sent, flight.procedure
    assert proc.failure is None and proc.phase is Phase.CLIMB and flight.link.clock_running
    for s in fleet.host.sysids:
        assert fleet.host.endpoint(s).fence_items == fence
        held = fleet.host.autopilot(s).fence
        assert held is not None and held.spec == decode_fence(fence)
        # the fence went over the mission protocol (upload, then the download check), all of
        # it before the arm command
        kinds = [
            (m.get_type(), int(getattr(m, "mission_type", 0)))
            for m in sent[s]
            if m.get_type() != "HEARTBEAT"
        ]
        fence_count = kinds.index(("MISSION_COUNT", FENCE_MISSION_TYPE))
        fence_list = kinds.index(("MISSION_REQUEST_LIST", FENCE_MISSION_TYPE))
        arm = next(
            k for k, m in enumerate(x for x in sent[s] if x.get_type() != "HEARTBEAT")
            if m.get_type() == "COMMAND_LONG" and int(m.command) == ARM
        )  # fmt: skip
        assert kinds.index(("MISSION_COUNT", 0)) < fence_count < fence_list < arm
        assert kinds.count(("MISSION_ITEM_INT", FENCE_MISSION_TYPE)) == len(fence)
        assert kinds.count(("MISSION_REQUEST_INT", FENCE_MISSION_TYPE)) == len(fence)
        assert kinds.count(("MISSION_ACK", FENCE_MISSION_TYPE)) == 1  # the download's


def test_after_the_upload_a_mission_into_a_no_fly_zone_is_refused(
    planned: tuple[Scenario, LeaderTrajectory],
) -> None:
    scenario = planned[0]
    bad = into_the_zone(scenario)
    unfenced = fleet_of(planned)  # the same mission without the fence: accepted
    assert upload(unfenced, 3, bad)[0] == str(R_ACCEPTED)
    fleet = fleet_of(planned)
    assert gate(fleet).procedure.failure is None
    before = fleet.host.endpoint(3).mission_items
    answer = upload(fleet, 3, bad)
    assert answer[0] == str(R_DENIED)
    reason = next(t for t in answer[1:] if t.startswith("Mission rejected"))
    assert "enters fence exclusion polygon 1" in reason and "previous mission kept" in reason
    assert fleet.host.endpoint(3).mission_items == before  # the planned mission kept


def test_a_refused_fence_fails_the_run_before_arming_with_the_vehicles_reason(
    planned: tuple[Scenario, LeaderTrajectory],
) -> None:
    fleet = fleet_of(planned)
    x0, y0 = planned[0].leaders_initial[0]
    box = ((x0 - 1, y0 - 1), (x0 + 1, y0 - 1), (x0 + 1, y0 + 1), (x0 - 1, y0 + 1))
    on_leader_1 = FenceSpec((FencePolygon(tuple((float(x), float(y)) for x, y in box), False),))
    plan = dataclasses.replace(fleet.plan, fence=tuple(encode_fence(on_leader_1)))
    fleet = dataclasses.replace(fleet, plan=plan)
    flight = gate(fleet)
    sent, proc = flight.sent, flight.procedure
    assert proc.phase is Phase.FAILED and not flight.ground.flying
    assert not flight.link.clock_running
    assert proc.failure is not None
    assert proc.failure.startswith(
        "mission or fence upload refused: vehicle 1: fence refused "
        f"(MAV_MISSION_RESULT {R_DENIED}): "
    ), proc.failure
    assert "Fence rejected" in proc.failure and "violates it" in proc.failure
    assert fleet.host.autopilot(1).fence is None
    for s in fleet.host.sysids:
        assert not any(m.get_type() == "COMMAND_LONG" for m in sent[s])
        assert not fleet.host.autopilot(s).armed
