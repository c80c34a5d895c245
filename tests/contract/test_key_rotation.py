"""Key rotation (`ground_station.fleet.key_rotation`) against a keyed vehicle process
(`vehicle.signed_input` in front of a `VehicleHost`, no sockets), and the record's redaction
of SETUP_SIGNING's secret (`fleet_wire.signing.redact_setup_signing`)."""

from __future__ import annotations

import pytest

from fleet_wire.bus import vehicle_out_key
from fleet_wire.decoder import WireDecoder
from fleet_wire.mavlink import mav
from fleet_wire.signing import (
    OK,
    SETUP_SIGNING_ID,
    FrameSigner,
    SignatureVerifier,
    redact_setup_signing,
)
from ground_station.fleet.key_rotation import KeyRotationError, RotationConfig, RotationCore
from sim.bus.verdicts import redact_sample
from tests.contract.test_vehicle_signing import KEY, NEW_KEY, OTHER_KEY, armed_rig, force_disarm

pytestmark = pytest.mark.contract


def test_every_vehicle_switches_and_its_frames_confirm_it() -> None:
    rig, gcs = armed_rig((1, 2))
    core = RotationCore(KEY, NEW_KEY, RotationConfig((1, 2)), clock=rig.clock)
    requests = core.requests(0.0)
    assert [k for k, _ in requests] == ["cdf/mav/1/in", "cdf/mav/2/in"]
    old = SignatureVerifier(KEY, rig.clock)
    for key, frame in requests:  # signed with the key in use, for that vehicle's link
        assert old.verify_on_key(frame, int(key.split("/")[2]), "in") == OK
    assert core.requests(0.1) == []  # not again before resend_s
    for key, frame in requests:
        rig.on_in(int(key.split("/")[2]), frame)
    assert rig.signing.key_id == NEW_KEY.key_id and rig.signing.key_rotations == 1
    assert rig.signing.dropped["setup_signing_repeats"] == 1  # vehicle 2's copy
    rig.sent_frames.clear()
    rig.step(10)
    for sysid, frame in rig.sent_frames:
        core.on_sample(vehicle_out_key(sysid), frame, 1.0)
    assert core.done() and sorted(core.confirmed) == [1, 2]
    # the old key is refused from now on
    acted = rig.acted_on
    rig.on_in(1, gcs.frame(1, force_disarm(1)))
    assert rig.acted_on == acted and rig.host.autopilot(1).armed


def test_frames_of_the_old_key_confirm_nothing_and_requests_are_repeated() -> None:
    core = RotationCore(KEY, NEW_KEY, RotationConfig((3,), resend_s=0.5))
    codec = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    heartbeat = bytes(codec.heartbeat_encode(2, 12, 0, 0, 4).pack(codec))
    core.on_sample(vehicle_out_key(3), FrameSigner(KEY).sign(heartbeat), 0.0)
    core.on_sample(vehicle_out_key(3), FrameSigner(OTHER_KEY).sign(heartbeat), 0.0)
    core.on_sample(vehicle_out_key(3), heartbeat, 0.0)
    assert not core.done()
    assert len(core.requests(0.0)) == 1 and core.requests(0.4) == []
    assert len(core.requests(0.6)) == 1 and core.sent == 2
    core.on_sample(vehicle_out_key(3), FrameSigner(NEW_KEY).sign(heartbeat), 0.7)
    assert core.done() and core.confirmed == {3: 0.7}


def test_a_rotation_to_the_same_key_or_no_vehicle_is_refused() -> None:
    with pytest.raises(KeyRotationError, match="same key"):
        RotationCore(KEY, KEY, RotationConfig((1,)))
    with pytest.raises(KeyRotationError, match="no vehicle"):
        RotationConfig(())


def test_the_record_never_holds_the_new_key() -> None:
    core = RotationCore(KEY, NEW_KEY, RotationConfig((1, 2)))
    (_, one), (_, two) = core.requests(0.0)
    codec = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    other = bytes(codec.heartbeat_encode(6, 8, 0, 0, 4).pack(codec))
    sample = other + one + two
    assert NEW_KEY.secret in sample
    redacted = redact_sample(sample)
    assert NEW_KEY.secret not in redacted and len(redacted) == len(sample)
    frames = WireDecoder().frame_bytes("k", redacted)  # still frames: CRC recomputed
    assert frames[0] == other and len(frames) == 3
    parsed = [mav.MAVLink(None).parse_char(f) for f in frames[1:]]
    assert all(
        m.get_msgId() == SETUP_SIGNING_ID and bytes(m.secret_key) == bytes(32) for m in parsed
    )
    assert redact_setup_signing(other) == other  # anything else unchanged
    assert redact_sample(other) is other
