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
from fleet_wire.signing import SigningKey, write_key_file
from ground_station.scenario import load_scenario
from sim.run.files import fleet_file
from tests.e2e.test_udp_bridge import _recv
from tests.e2e.test_world_clock import Proc, free_port
from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e


def _fleet_behind_bridge(
    started: list[Proc], tmp_path: Path, bridge_args: list[str], vehicle_args: list[str]
) -> Iterator[tuple[Any, int]]:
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
        started.append(world)
        world.expect("world ready")
        host = Proc(["-m", "vehicle", "--config", str(fleet), "--sysids",
                     f"1-{scenario.n_uavs}", "--name", "veh", "--connect", endpoint,
                     *vehicle_args])  # fmt: skip
        started.append(host)
        host.expect('{"ready"', 120.0)
        bridge = Proc(["-m", "sim", "bridge", "--udp", f"127.0.0.1:{gcs_port}",
                       "--connect", endpoint, *bridge_args])  # fmt: skip
        started.append(bridge)
        bridge.expect("bridge ready")
        import zenoh

        session = zenoh.open(session_config(connect=(endpoint,)))
        try:  # open the clock's gate so that the vehicles stream positions
            session.put(START_KEY, StartRequest().encode())
        finally:
            session.close()  # type: ignore[no-untyped-call]
        yield conn, scenario.n_uavs
        # A lockstep run ends at the world: its SIGTERM sends the stop tick and the vehicle
        # host ends by itself, each with 0. (The host stopped first, the world drops it from
        # the lockstep and ends the run a failure on its own: exit 1, or -15 when the
        # fixture's SIGTERM came while it was exiting, as once in a loaded suite.)
        world.popen.terminate()
        assert world.popen.wait(timeout=60) == 0, world.stderr()
        assert host.popen.wait(timeout=60) == 0, host.stderr()
    finally:
        conn.close()


@pytest.fixture
def fleet_gcs(procs: list[Proc], tmp_path: Path) -> Iterator[tuple[Any, int]]:
    """An unkeyed fleet behind a bridge that lets the GCS's frames in as they came."""
    yield from _fleet_behind_bridge(procs, tmp_path, ["--allow-commands"], [])


@pytest.fixture
def keyed_fleet_gcs(procs: list[Proc], tmp_path: Path) -> Iterator[tuple[Any, int]]:
    """A keyed fleet (it obeys signed frames only) behind a bridge that signs the unsigned
    GCS's frames on its behalf (`--allow-commands --key-file`)."""
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, SigningKey.generate())
    yield from _fleet_behind_bridge(
        procs, tmp_path, ["--allow-commands", "--key-file", str(key_file)],
        ["--key-file", str(key_file)],
    )  # fmt: skip


def _upload_and_download(gcs: Any) -> None:
    """Upload a two-waypoint leader mission to vehicle 1 and download it back."""
    items = encode_leader_mission(
        [TimedWaypointSpec(0.0, (2.0, 2.0, 5.0)), TimedWaypointSpec(6.0, (4.0, 2.0, 5.0))]
    )
    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    for _ in items:
        req = _recv(gcs, "MISSION_REQUEST_INT", 1)
        gcs.mav.send(items[req.seq].to_message(1, 1))
    ack = _recv(gcs, "MISSION_ACK", 1)
    assert ack.type == mav.MAV_MISSION_ACCEPTED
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


def test_an_unsigned_gcs_flies_a_keyed_fleet_through_a_signing_bridge(
    keyed_fleet_gcs: tuple[Any, int],
) -> None:
    """The vehicles obey signed frames only; the GCS does not sign; the bridge signs for it.
    Its downlink is the vehicles' own signed frames (a GCS without the key parses them)."""
    gcs, n = keyed_fleet_gcs
    pending = set(range(1, n + 1))
    while pending:
        hb = _recv(gcs, "HEARTBEAT", None)
        assert hb.get_msgbuf()[2] & 0x01, "the vehicles sign what they send (incompat flag)"
        pending.discard(hb.get_srcSystem())
    _upload_and_download(gcs)


def test_mavutil_sees_every_vehicle_and_its_mission(fleet_gcs: tuple[Any, int]) -> None:
    gcs, n = fleet_gcs
    pending = set(range(1, n + 1))
    while pending:
        pending.discard(_recv(gcs, "HEARTBEAT", None).get_srcSystem())
    for sysid in range(1, n + 1):
        pos = _recv(gcs, "LOCAL_POSITION_NED", sysid)
        assert pos.z == pytest.approx(0.0, abs=0.05)  # on the ground, NED down = 0
    # upload a two-waypoint leader mission to vehicle 1 through the bridge, and back
    _upload_and_download(gcs)
