"""The UDP bridge in front of the real vehicle process: a plain pymavlink `mavutil` client
sees a heartbeat from every system id, reads positions, uploads and downloads a mission."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from fleet_wire.bus import START_KEY, session_config
from fleet_wire.clock import StartRequest
from fleet_wire.mavlink import mav
from fleet_wire.mission_items import TimedWaypointSpec, encode_leader_mission
from ground_station.scenario import load_scenario
from sim.launcher import fleet_file
from tests.e2e.test_udp_bridge import _recv, procs  # noqa: F401  (procs is a fixture)
from tests.e2e.test_world_clock import Proc, free_port
from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e


@pytest.fixture
def fleet_gcs(procs: list[Proc], tmp_path: Path) -> Iterator[tuple[Any, int]]:  # noqa: F811
    scenario_path = tmp_path / "small.toml"
    scenario_path.write_text(small_scenario_toml())
    scenario = load_scenario(scenario_path)
    fleet = tmp_path / "fleet.json"
    fleet.write_text(json.dumps(fleet_file(scenario)))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gcs_port = free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    try:
        world = Proc(["-m", "sim", "world", "--listen", endpoint, "--participants", "veh"])
        procs.append(world)
        world.expect("world ready")
        host = Proc(["-m", "vehicle", "--config", str(fleet), "--sysids",
                     f"1-{scenario.n_uavs}", "--name", "veh", "--connect", endpoint])  # fmt: skip
        procs.append(host)
        host.expect('{"ready"', 120.0)
        bridge = Proc(["-m", "sim", "bridge", "--udp", f"127.0.0.1:{gcs_port}",
                       "--connect", endpoint])  # fmt: skip
        procs.append(bridge)
        bridge.expect("bridge ready")
        import zenoh

        session = zenoh.open(session_config(connect=(endpoint,)))
        try:  # open the clock's gate so that the vehicles stream positions
            session.put(START_KEY, StartRequest().encode())
        finally:
            session.close()
        yield conn, scenario.n_uavs
    finally:
        conn.close()


def test_mavutil_sees_every_vehicle_and_its_mission(fleet_gcs: tuple[Any, int]) -> None:
    gcs, n = fleet_gcs
    pending = set(range(1, n + 1))
    while pending:
        pending.discard(_recv(gcs, "HEARTBEAT", None).get_srcSystem())
    for sysid in range(1, n + 1):
        pos = _recv(gcs, "LOCAL_POSITION_NED", sysid)
        assert pos.z == pytest.approx(0.0, abs=0.05)  # on the ground, NED down = 0
    # upload a two-waypoint leader mission to vehicle 1 through the bridge ...
    items = encode_leader_mission(
        [TimedWaypointSpec(0.0, (2.0, 2.0, 5.0)), TimedWaypointSpec(6.0, (4.0, 2.0, 5.0))]
    )
    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    for _ in items:
        req = _recv(gcs, "MISSION_REQUEST_INT", 1)
        gcs.mav.send(items[req.seq].to_message(1, 1))
    ack = _recv(gcs, "MISSION_ACK", 1)
    assert ack.type == mav.MAV_MISSION_ACCEPTED
    # ... and download it back
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert _recv(gcs, "MISSION_COUNT", 1).count == len(items)
    got = []
    for seq in range(len(items)):
        gcs.mav.mission_request_int_send(1, 1, seq, mav.MAV_MISSION_TYPE_MISSION)
        got.append(_recv(gcs, "MISSION_ITEM_INT", 1))
    gcs.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_MISSION)
    assert [(m.seq, m.command, m.x, m.y, m.param1) for m in got] == [
        (i.seq, i.command, i.x, i.y, i.param1) for i in items
    ]
