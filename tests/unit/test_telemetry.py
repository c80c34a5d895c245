"""The launcher's bus telemetry: frames split anyhow, positions grouped, digest, start time."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from fleet_wire.mavlink import CMD_START_MISSION_AT, MavlinkCodec, encode_start_at
from sim.run.telemetry import FleetTelemetry

pytestmark = pytest.mark.unit


def _stream(sysid: int, n: int, noise: bool = False) -> bytes:
    codec = MavlinkCodec(sysid, 1)
    out = b""
    for k in range(n):
        t_ms = 100 * k
        msgs = [
            mav.MAVLink_local_position_ned_message(t_ms, 1.0 * sysid, 2.0 * k, -10.0, 0, 0, 0),
            mav.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0, 0, 0),
        ]
        if noise and k % 3 == 0:  # an answer to a ground station, not part of the digest
            msgs.insert(0, mav.MAVLink_command_ack_message(400, 0))
        if k == n - 1:
            msgs.append(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        out += b"".join(codec.encode(m) for m in msgs)
    return out


def _feed(tel: FleetTelemetry, key: str, data: bytes, chunk: int) -> None:
    for i in range(0, len(data), chunk):
        tel.feed(key, data[i : i + chunk])


@pytest.mark.parametrize("chunk", [1, 7, 64, 10_000])
def test_positions_grouped_across_vehicles_whatever_the_split(chunk: int) -> None:
    tel = FleetTelemetry((1, 2))
    _feed(tel, "cdf/mav/1/out", _stream(1, 5), chunk)
    _feed(tel, "cdf/mav/2/out", _stream(2, 5), chunk)
    t, pos = tel.fleet_samples()
    assert t.tolist() == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert pos.shape == (5, 2, 3)
    # NED (north 1*sysid, east 2k, down -10) -> paper frame (x east, y north, z up)
    assert pos[3, 1].tolist() == [6.0, 2.0, 10.0]
    assert tel.links[2].heartbeats == 1 and not tel.links[2].armed
    assert tel.incomplete_groups == 0


def test_digest_ignores_split_and_interleaved_answers_but_not_content() -> None:
    a, b, c = FleetTelemetry((1,)), FleetTelemetry((1,)), FleetTelemetry((1,))
    _feed(a, "cdf/mav/1/out", _stream(1, 6), 5)
    _feed(b, "cdf/mav/1/out", _stream(1, 6, noise=True), 999)
    _feed(c, "cdf/mav/1/out", _stream(1, 7), 999)
    assert a.telemetry_digest() == b.telemetry_digest()
    assert a.telemetry_digest() != c.telemetry_digest()
    assert a.telemetry_digest()["1"]["messages"] == 12


def test_mission_start_read_from_the_ground_station_command() -> None:
    tel = FleetTelemetry((1,))
    assert math.isnan(tel.mission_start_s)
    gcs = MavlinkCodec(245, 190)
    p1, p2, p3 = encode_start_at(26.0)
    cmd = mav.MAVLink_command_long_message(1, 1, CMD_START_MISSION_AT, 0, p1, p2, p3, 0, 0, 0, 0)
    tel.feed("cdf/mav/1/in", gcs.encode(cmd))
    assert tel.mission_start_s == pytest.approx(26.0)
    tel.feed("not/a/vehicle/key", b"\xfd")  # ignored


def test_with_the_key_only_the_vehicles_own_signed_frames_count() -> None:
    """A keyed launcher (sim run --key-file): the vehicle's signed frames give the unsigned
    run's digest and figures; a forged (unsigned or other-key) position in its name, a
    replay and a copy on another vehicle's key are refused and counted, never digested."""
    from fleet_wire.decoder import WireDecoder
    from fleet_wire.signing import OUT_LINK_ID, FrameSigner, SigningKey

    key, other = SigningKey(bytes(32)), SigningKey(bytes(range(32)))
    plain = _stream(1, 6)
    frames = WireDecoder().frame_bytes("k", plain)
    signer = FrameSigner(key, OUT_LINK_ID)
    signed = b"".join(signer.sign(f) for f in frames)
    reference = FleetTelemetry((1, 2))
    _feed(reference, "cdf/mav/1/out", plain, 999)
    tel = FleetTelemetry((1, 2), key)
    _feed(tel, "cdf/mav/1/out", signed, 13)
    assert tel.telemetry_digest()["1"] == reference.telemetry_digest()["1"]
    forged_position = MavlinkCodec(1, 1).encode(
        mav.MAVLink_local_position_ned_message(600, 24.0, 24.0, -10.0, 0, 0, 0)
    )
    _feed(tel, "cdf/mav/1/out", forged_position, 999)  # unsigned, in vehicle 1's name
    _feed(tel, "cdf/mav/1/out", FrameSigner(other, OUT_LINK_ID).sign(forged_position), 999)
    _feed(tel, "cdf/mav/1/out", signed, 999)  # the genuine frames again: replays
    _feed(tel, "cdf/mav/2/out", signer.sign(frames[0]), 999)  # vehicle 1's frame on out/2
    assert tel.telemetry_digest()["1"] == reference.telemetry_digest()["1"]
    assert tel.telemetry_digest()["2"]["messages"] == 0
    dropped = tel.signing_dropped
    assert dropped == {
        "unsigned": 1, "bad_signature": 1, "replayed": len(frames), "misplaced": 1
    }  # fmt: skip
    assert tel.fleet_samples()[1][:, 0].tolist() == reference.fleet_samples()[1][:, 0].tolist()
