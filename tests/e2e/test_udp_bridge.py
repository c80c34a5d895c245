"""The UDP bridge: its pure router (framing, routing) and, end to end, a plain pymavlink ground
station that sees three fake vehicles on the bus through `python -m sim bridge`."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink import mavutil

from fleet_wire.bus import vehicle_in_key, vehicle_out_key
from fleet_wire.mavlink import mav
from sim.bridge import UNSIGNED, BridgeCore
from tests.e2e.test_world_clock import REPO, TIMEOUT_S, Proc, free_port

pytestmark = pytest.mark.e2e

SYSIDS = (1, 2, 3)


# ---- the pure core -----------------------------------------------------------------------


def _gcs() -> Any:
    return mav.MAVLink(None, srcSystem=255, srcComponent=190)


def _command(gcs: Any, target: int, command: int, *, v1: bool = False) -> bytes:
    msg = gcs.command_long_encode(target, 1, command, 0, 0, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(gcs, force_mavlink1=v1))


def _vehicle_frames(sysid: int, n: int) -> bytes:
    codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return b"".join(bytes(codec.heartbeat_encode(2, 12, 0, 0, 4).pack(codec)) for _ in range(n))


def test_core_learns_vehicles_and_reframes_their_samples() -> None:
    core = BridgeCore(uplink=UNSIGNED)
    frames = _vehicle_frames(2, 3)
    one = len(frames) // 3
    # Split in the middle of the second frame: only whole frames leave, in order, unchanged.
    assert core.from_bus(vehicle_out_key(2), frames[: one + 5]) == frames[:one]
    assert core.from_bus(vehicle_out_key(2), frames[one + 5 :]) == frames[one:]
    assert core.vehicles == (2,)
    assert core.from_bus(vehicle_in_key(7), frames) == b""  # not an out key
    assert core.vehicles == (2,)


def test_core_routes_a_frame_split_over_two_datagrams() -> None:
    core = BridgeCore(uplink=UNSIGNED)
    frame = _command(_gcs(), 2, 31010)
    assert core.from_udp(("127.0.0.1", 5000), frame[:7]) == []
    assert core.from_udp(("127.0.0.1", 5000), frame[7:]) == [(vehicle_in_key(2), frame)]


def test_core_routes_three_merged_frames_to_their_targets() -> None:
    core = BridgeCore(uplink=UNSIGNED)
    gcs = _gcs()
    frames = [_command(gcs, 1, 1), _command(gcs, 3, 2, v1=True), _command(gcs, 1, 3)]
    routed = core.from_udp("gcs", b"".join(frames))
    assert routed == [(vehicle_in_key(1), frames[0] + frames[2]), (vehicle_in_key(3), frames[1])]
    assert core.stats.frames_to_bus == 3


def test_core_broadcasts_untargeted_frames_to_every_known_vehicle() -> None:
    core = BridgeCore(uplink=UNSIGNED)
    gcs = _gcs()
    heartbeat = bytes(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))
    assert core.from_udp("gcs", heartbeat) == []  # no vehicle known yet
    assert core.stats.unroutable_frames == 1
    for sysid in (3, 1):
        core.from_bus(vehicle_out_key(sysid), _vehicle_frames(sysid, 1))
    assert core.from_udp("gcs", heartbeat) == [
        (vehicle_in_key(1), heartbeat),
        (vehicle_in_key(3), heartbeat),
    ]
    to_all = _command(gcs, 0, 511)  # target_system 0: everyone
    assert [k for k, _ in core.from_udp("gcs", to_all)] == [vehicle_in_key(1), vehicle_in_key(3)]


def test_core_drops_garbage_and_keeps_one_stream_per_sender() -> None:
    core = BridgeCore(uplink=UNSIGNED)
    gcs = _gcs()
    frame = _command(gcs, 2, 7)
    corrupt = bytearray(frame)
    corrupt[-1] ^= 0xFF  # bad CRC
    assert core.from_udp("a", frame[:5]) == []
    assert core.from_udp("b", b"\x00garbage" + bytes(corrupt)) == []  # b's stream, not a's
    assert core.stats.bad_frames >= 1
    assert core.from_udp("a", frame[5:]) == [(vehicle_in_key(2), frame)]


def test_core_peers_are_the_fixed_one_and_recent_senders() -> None:
    core = BridgeCore(fixed_peers=(("127.0.0.1", 14550),), peer_timeout_s=10.0)
    core.heard_from(("127.0.0.1", 14550), 0.0)  # the fixed peer is not repeated
    core.heard_from(("10.0.0.2", 40000), 1.0)
    assert core.peers(5.0) == [("127.0.0.1", 14550), ("10.0.0.2", 40000)]
    assert core.peers(11.5) == [("127.0.0.1", 14550)]


# ---- end to end ---------------------------------------------------------------------------


def _recv(conn: Any, kind: str, sysid: int | None = None, timeout_s: float = TIMEOUT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.5)
        if msg is not None and (sysid is None or msg.get_srcSystem() == sysid):
            return msg
    pytest.fail(f"no {kind} from system {sysid} within {timeout_s} s")


def _recv_text(conn: Any, sysid: int, text: str, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = _recv(conn, "STATUSTEXT", sysid, deadline - time.monotonic())
        if msg.text == text:
            return
    pytest.fail(f"no STATUSTEXT {text!r} from system {sysid}")


def _fake_fleet_behind_bridge(
    started: list[Proc], uplink: str, *bridge_args: str
) -> tuple[Any, Proc]:
    """The world, the fake fleet and a bridge (its uplink policy `uplink`) to a pymavlink
    GCS on udpin: (GCS, bridge)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gcs_port = free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    try:
        world = Proc(["-m", "sim", "world", "--listen", endpoint])
        started.append(world)
        world.expect("world ready")
        vehicles = Proc(["-m", "tests.e2e.fake_vehicles", "--connect", endpoint])
        started.append(vehicles)
        vehicles.expect("vehicles ready")
        bridge = Proc(["-m", "sim", "bridge", "--udp", f"127.0.0.1:{gcs_port}",
                       "--connect", endpoint, *bridge_args])  # fmt: skip
        started.append(bridge)
        assert f"uplink {uplink}" in bridge.expect("bridge ready")
    except BaseException:
        conn.close()
        raise
    return conn, bridge


@pytest.fixture
def gcs(procs: list[Proc]) -> Iterator[Any]:
    """A plain pymavlink ground station on udpin, seeing the fake fleet through a bridge that
    lets its frames in (`--allow-commands`: the fake fleet has no key)."""
    conn, _ = _fake_fleet_behind_bridge(procs, "unsigned", "--allow-commands")
    try:
        yield conn
    finally:
        conn.close()


def test_gcs_sees_every_vehicle_and_its_position(gcs: Any) -> None:
    pending = set(SYSIDS)
    deadline = time.monotonic() + TIMEOUT_S
    while pending and time.monotonic() < deadline:
        msg = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None:
            pending.discard(msg.get_srcSystem())
    assert not pending, f"no heartbeat from systems {sorted(pending)}"
    for sysid in SYSIDS:
        pos = _recv(gcs, "LOCAL_POSITION_NED", sysid)
        assert pos.x == pytest.approx(10.0 * sysid)


def test_gcs_downloads_a_mission_through_the_bridge(gcs: Any) -> None:
    _recv(gcs, "HEARTBEAT", 2)  # the bridge has sent to us: our replies go back to it
    gcs.mav.mission_request_list_send(2, 1, mav.MAV_MISSION_TYPE_MISSION)
    count = _recv(gcs, "MISSION_COUNT", 2)
    assert count.count == 1
    assert (count.target_system, count.target_component) == (255, 0)
    gcs.mav.mission_request_int_send(2, 1, 0, mav.MAV_MISSION_TYPE_MISSION)
    item = _recv(gcs, "MISSION_ITEM_INT", 2)
    assert (item.seq, item.x, item.command) == (0, 2000, mav.MAV_CMD_NAV_WAYPOINT)
    gcs.mav.mission_ack_send(2, 1, mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_MISSION)
    _recv_text(gcs, 2, f"mission ack {mav.MAV_MISSION_ACCEPTED}")


def test_split_merged_mavlink1_and_broadcast_frames_reach_their_vehicles(gcs: Any) -> None:
    for sysid in SYSIDS:  # the bridge knows every vehicle once it has heard from it
        _recv(gcs, "HEARTBEAT", sysid)
    codec = gcs.mav
    split = _command(codec, 2, 31010)
    gcs.write(split[:9])
    gcs.write(split[9:])
    ack = _recv(gcs, "COMMAND_ACK", 2)
    assert ack.command == 31010
    merged = [_command(codec, s, 31010 + s, v1=(s == 3)) for s in SYSIDS]
    gcs.write(b"".join(merged))
    for sysid in SYSIDS:
        ack = _recv(gcs, "COMMAND_ACK", sysid)
        assert ack.command == 31010 + sysid
    gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    for sysid in SYSIDS:
        _recv_text(gcs, sysid, f"heard gcs {sysid}")


def test_a_bridge_is_read_only_by_default(procs: list[Proc]) -> None:
    """Without --allow-commands the GCS sees the fleet and commands nothing: its command gets
    no answer while the vehicles' telemetry keeps flowing, and the bridge counts it refused."""
    conn, bridge = _fake_fleet_behind_bridge(procs, "read-only")
    try:
        _recv(conn, "HEARTBEAT", 2)
        for _ in range(3):
            conn.write(_command(conn.mav, 2, 31010))
        # the fake vehicle answers a command at once; ten of its heartbeats (5 Hz) later,
        # none came back
        acks = 0
        for _ in range(10):
            deadline = time.monotonic() + TIMEOUT_S
            while time.monotonic() < deadline:
                msg = conn.recv_match(type=["HEARTBEAT", "COMMAND_ACK"], blocking=True, timeout=0.5)
                if msg is not None and msg.get_type() == "COMMAND_ACK":
                    acks += 1
                elif msg is not None and msg.get_srcSystem() == 2:
                    break
        assert acks == 0
        bridge.popen.terminate()
        assert bridge.popen.wait(timeout=TIMEOUT_S) == 0
        stopped = bridge.expect("bridge stopped")
        assert "0 frames to the bus" in stopped and "3 refused (uplink read-only)" in stopped
    finally:
        conn.close()


def test_bad_command_line_is_one_error_line() -> None:
    for args, needle in (
        (["--key-file", "/nonexistent/fleet.key"], "key file"),
        (["--udp", "127.0.0.1"], "--udp"),
        (["--udp", "127.0.0.1:0"], "--udp"),
        (["--connect", "nowhere"], "--connect"),
        (["--bind", "no.such.host.invalid:1"], "--bind"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "sim", "bridge", *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], args


def test_bind_conflict_is_an_error_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "sim", "bridge", "--bind", f"127.0.0.1:{port}"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    assert done.returncode == 2
    assert done.stderr.startswith("error: --bind") and "Traceback" not in done.stderr
