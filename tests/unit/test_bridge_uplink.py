"""The UDP bridge's uplink policies and downlink verification (`sim.bridge.BridgeCore`, pure).

Read-only by default: an external GCS watches and commands nothing. `unsigned` lets its
frames in as they came (a fleet without a key). `sign` signs a trusted local GCS's frames
with the fleet key for each destination key (link id = the vehicle's system id), from the
trusted host only. With a key, only frames the vehicles signed on their own keys go out.
"""

from __future__ import annotations

import pytest

from fleet_wire.bus import vehicle_in_key, vehicle_out_key
from fleet_wire.mavlink import mav
from fleet_wire.signing import OK, FrameSigner, SignatureVerifier, SigningKey
from sim.bridge import READ_ONLY, SIGN, UNSIGNED, BridgeCore

GCS_HOST = "127.0.0.1"
KEY = SigningKey(bytes(range(32)))


def _command(target: int, command: int = 31010, *, v1: bool = False) -> bytes:
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = gcs.command_long_encode(target, 1, command, 0, 0, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(gcs, force_mavlink1=v1))


def _heartbeat(sysid: int) -> bytes:
    codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(codec.heartbeat_encode(2, 12, 0, 0, 4).pack(codec))


def _core(uplink: str, key: SigningKey | None = None) -> BridgeCore:
    return BridgeCore(uplink=uplink, key=key, trusted_hosts=frozenset({GCS_HOST}))


def test_the_default_is_read_only_and_counts_what_it_refuses() -> None:
    core = BridgeCore()
    assert core.uplink == READ_ONLY
    core.from_bus(vehicle_out_key(2), _heartbeat(2))
    assert core.from_udp((GCS_HOST, 14550), _command(2) + _command(0)) == []
    assert core.stats.refused_frames == 2 and core.stats.frames_to_bus == 0
    assert core.from_bus(vehicle_out_key(2), _heartbeat(2)) == _heartbeat(2)  # telemetry out


def test_unsigned_lets_the_frames_in_as_they_came() -> None:
    core = _core(UNSIGNED)
    frame = _command(2)
    assert core.from_udp(("10.1.2.3", 5000), frame) == [(vehicle_in_key(2), frame)]


def _frames(data: bytes) -> list[bytes]:
    """The whole frames in `data` (pymavlink's parser, no key: signatures kept)."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    return [bytes(m.get_msgbuf()) for m in parser.parse_buffer(data) or []]


def test_sign_signs_each_copy_for_its_key() -> None:
    core = _core(SIGN, KEY)
    for sysid in (1, 3):  # the vehicles it knows (their own signed frames)
        core.from_bus(vehicle_out_key(sysid), FrameSigner(KEY).sign(_heartbeat(sysid)))
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    broadcast = bytes(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))
    routed = dict(core.from_udp((GCS_HOST, 14550), _command(3) + broadcast))
    assert list(routed) == [vehicle_in_key(3), vehicle_in_key(1)]
    vehicle = SignatureVerifier(KEY)
    # vehicle 3 gets the command and the broadcast, each signed with link id 3
    assert [vehicle.verify_on_key(f, 3, "in") for f in _frames(routed[vehicle_in_key(3)])] == [
        OK,
        OK,
    ]
    (one,) = _frames(routed[vehicle_in_key(1)])
    assert vehicle.verify_on_key(one, 3, "in") != OK  # a copy is good on its own key only
    assert vehicle.verify_on_key(one, 1, "in") == OK
    assert core.stats.frames_to_bus == 2 and core.stats.refused_frames == 0


def test_sign_refuses_other_hosts_and_mavlink1() -> None:
    core = _core(SIGN, KEY)
    assert core.from_udp(("10.0.0.9", 14550), _command(2)) == []
    assert core.from_udp((GCS_HOST, 14550), _command(2, v1=True)) == []
    assert core.stats.refused_frames == 2 and core.stats.frames_to_bus == 0


def test_with_a_key_only_the_vehicles_own_frames_go_out() -> None:
    core = _core(READ_ONLY, KEY)
    genuine = FrameSigner(KEY).sign(_heartbeat(4))
    forged_unsigned = _heartbeat(4)
    wrong_key = FrameSigner(SigningKey(bytes(32))).sign(_heartbeat(4))
    elsewhere = FrameSigner(KEY).sign(_heartbeat(5))  # vehicle 5's frame on 4's key
    sample = forged_unsigned + genuine + wrong_key + elsewhere
    assert core.from_bus(vehicle_out_key(4), sample) == genuine
    assert core.stats.forged_frames == 3 and core.stats.frames_to_udp == 1
    assert core.from_bus(vehicle_out_key(6), _heartbeat(6)) == b""
    assert core.vehicles == (4,)  # a key that carried only forgeries names no vehicle


def test_sign_without_a_key_is_refused() -> None:
    with pytest.raises(ValueError, match="key"):
        BridgeCore(uplink=SIGN)
    with pytest.raises(ValueError, match="uplink"):
        BridgeCore(uplink="everything")
