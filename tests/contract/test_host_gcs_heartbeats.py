"""VehicleHost.gcs_heartbeats: what the bus shell's wall-time link clock is refreshed from.

Only a parsed HEARTBEAT from a ground station (MAV_TYPE_GCS) counts, once it is complete,
however the bytes are split; a vehicle's HEARTBEAT does not, and neither do 0xFD bytes that
merely look like a HEARTBEAT header inside another message's payload (the old byte sniffer
took those for one).
"""

from __future__ import annotations

import struct

import pytest

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import MavlinkCodec, mav
from vehicle.host import VehicleConfig, VehicleHost

pytestmark = pytest.mark.contract


def _gcs_heartbeat(codec: MavlinkCodec) -> bytes:
    return codec.encode(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    )


def test_counts_ground_station_heartbeats_only() -> None:
    host = VehicleHost([VehicleConfig(sysid=1), VehicleConfig(sysid=2)])
    gcs = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    assert host.gcs_heartbeats == 0
    hb = _gcs_heartbeat(gcs)
    host.receive(1, hb[:7], 0.0)
    assert host.gcs_heartbeats == 0  # incomplete
    host.receive(1, hb[7:], 0.0)
    assert host.gcs_heartbeats == 1
    host.receive(2, _gcs_heartbeat(gcs) + _gcs_heartbeat(gcs), 0.0)
    assert host.gcs_heartbeats == 3
    assert host.endpoint(2).last_gcs_heartbeat_t_s == 0.0
    # another vehicle's HEARTBEAT is no ground station's
    other = MavlinkCodec(9, 1).encode(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    )
    host.receive(1, other, 0.1)
    assert host.gcs_heartbeats == 3


def test_a_heartbeat_lookalike_inside_a_payload_does_not_count() -> None:
    host = VehicleHost([VehicleConfig(sysid=1)])
    gcs = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    # param1's float32 bytes are fd ...; param2..: zeros at the offsets of a msgid-0 header
    param1 = struct.unpack("<f", b"\x00\x00\x80\xfd")[0]
    cmd = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, param1, 0, 0, 0, 0, 0, 0
    )
    frame = gcs.encode(cmd)
    i = frame.index(b"\xfd", 1)
    assert frame[i + 7 : i + 10] == b"\0\0\0"  # what fooled the byte sniffer
    host.receive(1, frame, 0.0)
    assert host.gcs_heartbeats == 0
