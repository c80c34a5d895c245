"""The in-process ground station (the bus run's `Procedure` on the in-memory link,
`ground_station.fleet.memory_link`) against a real VehicleHost, in memory.

Three leaders and a follower (`tests.contract.test_vehicle_host`) are flown through the gated
procedure of the bus run's ground station: upload and download check, arm, take-off altitude
and take-off at t = 0 with the clock held, start-at at the first gate, land at the second,
done once all are down. The world is the in-process run's in miniature
(`tests.contract.memory_flight`): 0.1 s clock steps of five 0.02 s substeps, the ground
station's frames answered at once by the host.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import pytest

from fleet_wire.clock import step_time_s
from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import MavlinkCodec, MavlinkMessage, mav
from ground_station.fleet.memory_link import MemoryLinkConfig, MemoryLinkError
from ground_station.fleet.procedure import Phase, ProcedureConfig
from tests.contract.hosts import LEADERS, SHIFTS_M
from tests.contract.memory_flight import fly, procedure_config
from tests.contract.test_vehicle_host import make_host, missions
from vehicle.autopilot import FlightMode

pytestmark = pytest.mark.contract

SYSIDS = (1, 2, 3, 4)
DURATION_S = SHIFTS_M[-1][2]


def config_for(**procedure: float) -> ProcedureConfig:
    return procedure_config(SYSIDS, LEADERS, DURATION_S, **procedure)


def kinds(messages: list[MavlinkMessage]) -> Counter[str]:
    return Counter(
        f"COMMAND_LONG {int(m.command)}" if m.get_type() == "COMMAND_LONG" else m.get_type()
        for m in messages
    )


def test_the_gated_sequence_flies_and_lands_the_fleet() -> None:
    host = make_host()
    flight = fly(host, config_for(), missions())
    proc, link = flight.procedure, flight.link
    schedule = proc.schedule
    assert proc.phase is Phase.DONE and proc.failure is None and proc.mission_complete
    assert proc.gate is True and proc.gate_honoured
    assert proc.start_at_s == schedule.start_at_s == 26.0
    assert link.final_t_s == schedule.t_k2_s
    # the gates, in simulated time: take-off at t = 0 with the clock held (no tick yet),
    # the start at k1, the landing at k2
    at = {e["phase"]: e["t_s"] for e in proc.timeline}
    assert at["takeoff"] is None and at["climb"] is None
    assert at["start"] == schedule.t_k1_s and at["land"] == schedule.t_k2_s
    for s in SYSIDS:
        assert not host.autopilot(s).armed
        assert host.autopilot(s).mode is FlightMode.STANDBY
        assert host.position_enu_m(s)[2] < 0.05
    for s in SYSIDS:
        n = len(missions()[s])
        got = kinds(flight.sent[s])
        assert got["MISSION_COUNT"] == 1 and got["MISSION_REQUEST_LIST"] == 1
        assert got["MISSION_ITEM_INT"] == n and got["MISSION_REQUEST_INT"] == n
        assert got["MISSION_ACK"] == 1  # the download's acknowledgement
        assert got["PARAM_SET"] == 1
        for command in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF,
                        31010, mav.MAV_CMD_NAV_LAND):  # fmt: skip
            assert got[f"COMMAND_LONG {command}"] == 1, (s, command, got)
        # one GCS heartbeat per simulated second, from t = 0 to the end
        assert got["HEARTBEAT"] == int(step_time_s(flight.steps)) + 1
    # a heartbeat is one frame sent to every vehicle (the bus's broadcast): the same bytes
    beats = [d for _, d in flight.raw if d[7] == 0 and d[8] == 0 and d[9] == 0]
    assert len(beats) == len(SYSIDS) * (int(step_time_s(flight.steps)) + 1)
    assert len(set(beats)) == len(beats) // len(SYSIDS)


def test_a_refused_upload_fails_before_anything_flies() -> None:
    host = make_host()
    bad = dataclasses.replace(missions()[4][0], command=999)  # not a mission command
    flight = fly(host, config_for(), {**missions(), 4: [bad]})
    proc = flight.procedure
    assert proc.phase is Phase.FAILED and not flight.ground.flying
    assert not proc.failed_airborne and not flight.link.clock_running
    assert proc.failure is not None
    assert proc.failure.startswith(
        "mission or fence upload refused: vehicle 4: mission refused (MAV_MISSION_RESULT"
    ), proc.failure
    assert flight.steps == 0 and host.t_s == 0.0
    assert not any(host.autopilot(s).armed for s in SYSIDS)


def test_a_mission_that_differs_when_downloaded_fails_before_arming() -> None:
    host = make_host()
    codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)

    def rewrite(sysid: int, frame: bytes) -> bytes:
        """Vehicle 2 gets item 1 of its mission 1 m higher than the ground station holds."""
        if sysid != 2 or frame[7] != mav.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            return frame
        (m,) = codec.decode(frame)
        if int(m.seq) != 1:
            return frame
        m.z = float(m.z) + 1.0
        return codec.encode(m)

    flight = fly(host, config_for(), missions(), rewrite=rewrite)
    proc = flight.procedure
    assert proc.phase is Phase.FAILED and flight.steps == 0
    assert proc.failure is not None and proc.failure.startswith(
        "mission or fence download check failed: vehicle 2: downloaded mission differs: item 1"
    ), proc.failure
    assert not any(host.autopilot(s).armed for s in SYSIDS)


def test_a_vehicle_not_in_hold_at_the_gate_fails_and_the_fleet_lands() -> None:
    host = make_host()
    flight = fly(host, config_for(takeoff_allowance_s=1.0), missions())  # climbing at 1 s
    proc = flight.procedure
    assert proc.phase is Phase.FAILED and proc.failed_airborne and not flight.ground.flying
    assert proc.failure is not None and proc.failure.startswith(
        "not every vehicle in HOLD at t = 1 s (1 TAKEOFF, 2 TAKEOFF, 3 TAKEOFF, 4 TAKEOFF)"
    ), proc.failure
    # decided with the clock held at k1 (modelled wall time passed, simulated time did not)
    assert proc.timeline[-1]["t_s"] == 1.0
    assert all(kinds(flight.sent[s])[f"COMMAND_LONG {mav.MAV_CMD_NAV_LAND}"] == 1 for s in SYSIDS)
    assert all(not host.autopilot(s).armed for s in SYSIDS)  # aborted: landed, disarmed
    assert all(host.position_enu_m(s)[2] < 0.05 for s in SYSIDS)


def test_an_unanswered_request_is_a_failure() -> None:
    host = make_host()
    flight = fly(host, config_for(), missions(), deliver=lambda sysid, data: sysid != 3)
    proc = flight.procedure
    assert proc.phase is Phase.FAILED and not flight.ground.flying
    assert proc.failure == (
        "mission or fence upload refused: vehicle 3: no answer to the mission upload at t = 0 s"
    )
    assert flight.steps == 0


def test_a_silent_vehicle_is_lost() -> None:
    host = make_host()
    # vehicle 2 goes silent at t = 10 s
    flight = fly(host, config_for(), missions(), max_t_s=60.0,
                 hear=lambda sysid, t_s: not (sysid == 2 and t_s > 10.0))  # fmt: skip
    proc = flight.procedure
    assert proc.phase is Phase.FAILED
    assert proc.failure is not None and proc.failure.startswith(
        "vehicle 2 lost: no frame for 3."
    ), proc.failure


def test_a_failsafe_landing_fails_the_run_and_the_fleet_lands() -> None:
    """The ground station's HEARTBEAT stops reaching the vehicles during the climb: after
    their GCS link timeout (5 s) they brake and hold in FAILSAFE, which alone is only a
    claim; 30 s later they land in place, and that descent confirms it: the procedure fails
    and commands every vehicle to land."""
    host = make_host()

    def deliver(sysid: int, frame: bytes) -> bool:
        return not (frame[7] == 0 and host.t_s > 2.0)  # GCS HEARTBEATs lost after 2 s

    # the gate k1 (t = 60 s) after the failsafe landing: the climb is where it happens
    flight = fly(host, config_for(takeoff_allowance_s=60.0), missions(), deliver=deliver)
    proc = flight.procedure
    assert proc.phase is Phase.FAILED and proc.failed_airborne, proc.failure
    assert proc.failure is not None and proc.failure.endswith(" in FAILSAFE during climb")
    failed_t_s = proc.timeline[-1]["t_s"]
    assert failed_t_s is not None and failed_t_s > 2.0 + 5.0 + 30.0  # not on the claim alone
    assert flight.ground.aborted and not flight.ground.flying
    assert all(not host.autopilot(s).armed for s in SYSIDS)
    assert all(host.position_enu_m(s)[2] < 0.05 for s in SYSIDS)


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(MemoryLinkError, match="sysids: expected distinct"):
        MemoryLinkConfig((1, 2, 2))
    with pytest.raises(MemoryLinkError, match="heartbeat_period_s"):
        MemoryLinkConfig(SYSIDS, heartbeat_period_s=0.0)
