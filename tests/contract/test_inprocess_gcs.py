"""The in-process ground station (`sim.run.inprocess_gcs`) against a real VehicleHost, in memory.

Three leaders and a follower (`tests.contract.test_vehicle_host`) are flown through the gated
sequence of the bus run's ground station: upload and download check, arm, take-off altitude and
take-off at t = 0, start-at at the first gate, land at the second, done once all are down. The
shell here is the in-process run's in miniature: 0.1 s clock steps of five 0.02 s substeps,
the ground station's frames answered at once by the host.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable

import pytest

from fleet_wire.clock import step_time_s
from fleet_wire.mavlink import MavlinkCodec, MavlinkMessage, mav
from fleet_wire.mission_items import MissionItemInt
from ground_station.fleet.procedure import Phase, ProcedureConfig, gate_schedule
from sim.run.inprocess_gcs import GcsConfig, GcsError, InProcessGroundStation
from tests.contract.hosts import LEADERS, SHIFTS_M
from tests.contract.test_vehicle_host import make_host, missions
from vehicle.autopilot import FlightMode
from vehicle.host import VehicleHost

pytestmark = pytest.mark.contract

SYSIDS = (1, 2, 3, 4)
DURATION_S = SHIFTS_M[-1][2]


def gcs_for(**procedure: float) -> InProcessGroundStation:
    config = ProcedureConfig(
        sysids=SYSIDS, leader_sysids=LEADERS, z_m=10.0, duration_s=DURATION_S, **procedure
    )
    items = {s: tuple(m) for s, m in missions().items()}
    return InProcessGroundStation(GcsConfig(SYSIDS, LEADERS, items, 10.0, gate_schedule(config)))


@dataclasses.dataclass
class Flight:
    """What the ground side sent (decoded), by destination, and where the run ended."""

    sent: dict[int, list[MavlinkMessage]]
    raw: list[tuple[int, bytes]]
    steps: int


def fly(
    host: VehicleHost,
    gcs: InProcessGroundStation,
    *,
    max_t_s: float = 120.0,
    deliver: Callable[[int, bytes], bool] = lambda sysid, data: True,
) -> Flight:
    parser = MavlinkCodec(0, 0)
    sent: dict[int, list[MavlinkMessage]] = {s: [] for s in SYSIDS}
    raw: list[tuple[int, bytes]] = []

    def exchange(t_s: float, step: int) -> None:
        while frames := gcs.poll(t_s, step):
            for sysid, data in frames:
                raw.append((sysid, data))
                sent[sysid] += parser.decode(data)
                if deliver(sysid, data):
                    gcs.receive(sysid, host.receive(sysid, data, t_s), t_s)
        gcs.settle(t_s)

    for sysid, data in host.keepalive().items():
        gcs.receive(sysid, data, 0.0)
    exchange(0.0, 0)
    step = 0
    while gcs.clock_open and host.t_s < max_t_s:
        step += 1
        t_end = step_time_s(step)
        out: dict[int, bytes] = {}
        for j in range(1, 6):
            t = t_end if j == 5 else round(host.t_s + 0.02, 9)
            for sysid, data in host.step(t).items():
                out[sysid] = out.get(sysid, b"") + data
        for sysid, data in out.items():
            gcs.receive(sysid, data, t_end)
        exchange(t_end, step)
    return Flight(sent, raw, step)


def kinds(messages: list[MavlinkMessage]) -> Counter[str]:
    return Counter(
        f"COMMAND_LONG {int(m.command)}" if m.get_type() == "COMMAND_LONG" else m.get_type()
        for m in messages
    )


def test_the_gated_sequence_flies_and_lands_the_fleet() -> None:
    host = make_host()
    gcs = gcs_for()
    schedule = gcs.config.schedule
    flight = fly(host, gcs)
    assert gcs.phase is Phase.DONE and gcs.failure is None and gcs.finished
    assert gcs.start_at_s == schedule.start_at_s == 26.0
    assert gcs.final_t_s == schedule.t_k2_s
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
    gcs = gcs_for()
    bad = dataclasses.replace(missions()[4][0], command=999)  # not a mission command
    config = dataclasses.replace(gcs.config, missions={**gcs.config.missions, 4: (bad,)})
    gcs = InProcessGroundStation(config)
    flight = fly(host, gcs)
    assert gcs.phase is Phase.FAILED and gcs.finished and not gcs.clock_open
    assert gcs.failure is not None
    assert gcs.failure.startswith("mission upload refused: vehicle 4: MAV_MISSION_RESULT"), (
        gcs.failure
    )
    assert flight.steps == 0 and host.t_s == 0.0
    assert not any(host.autopilot(s).armed for s in SYSIDS)


def test_a_vehicle_not_in_hold_at_the_gate_fails_and_the_fleet_lands() -> None:
    host = make_host()
    gcs = gcs_for(takeoff_allowance_s=1.0)  # still climbing at t_k1 = 1 s
    flight = fly(host, gcs)
    assert gcs.phase is Phase.FAILED and gcs.finished
    assert gcs.failure is not None and gcs.failure.startswith(
        "not every vehicle in HOLD at t = 1 s (1 TAKEOFF, 2 TAKEOFF, 3 TAKEOFF, 4 TAKEOFF)"
    ), gcs.failure
    assert all(kinds(flight.sent[s])[f"COMMAND_LONG {mav.MAV_CMD_NAV_LAND}"] == 1 for s in SYSIDS)
    assert all(not host.autopilot(s).armed for s in SYSIDS)  # aborted: landed, disarmed
    assert all(host.position_enu_m(s)[2] < 0.05 for s in SYSIDS)


def test_an_unanswered_request_is_a_failure() -> None:
    host = make_host()
    gcs = gcs_for()
    flight = fly(host, gcs, deliver=lambda sysid, data: sysid != 3)
    assert gcs.phase is Phase.FAILED and gcs.finished
    assert gcs.failure == "no answer to the mission upload from vehicles 3 at t = 0 s"
    assert flight.steps == 0


def test_a_silent_vehicle_is_lost() -> None:
    host = make_host()
    gcs = gcs_for()
    real_receive = gcs.receive

    def receive(sysid: int, data: bytes, t_s: float) -> None:
        if not (sysid == 2 and t_s > 10.0):  # vehicle 2 goes silent at t = 10 s
            real_receive(sysid, data, t_s)

    gcs.receive = receive  # type: ignore[method-assign]
    fly(host, gcs, max_t_s=60.0)
    assert gcs.phase is Phase.FAILED
    assert gcs.failure is not None and gcs.failure.startswith("vehicle 2 lost: no frame for 3."), (
        gcs.failure
    )


def test_bad_configuration_is_refused() -> None:
    schedule = gcs_for().config.schedule
    items: dict[int, tuple[MissionItemInt, ...]] = {s: tuple(m) for s, m in missions().items()}
    with pytest.raises(GcsError, match="missions: none for vehicles \\[5\\]"):
        GcsConfig((1, 2, 3, 4, 5), LEADERS, items, 10.0, schedule)
    with pytest.raises(GcsError, match="leader_sysids"):
        GcsConfig(SYSIDS, (1, 9), items, 10.0, schedule)
    with pytest.raises(GcsError, match="z_m"):
        GcsConfig(SYSIDS, LEADERS, items, 0.0, schedule)
