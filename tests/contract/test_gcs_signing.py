"""The ground station's link layer signs what MAVSDK sends and verifies what it receives
(issue 11), without sockets.

`FleetLink` is driven as its threads drive it: MAVSDK's outgoing bytes go to
`_on_mavsdk_bytes` (publishers replaced by recorders), the vehicles' samples go through the
feeder loop (`_feed_loop`, run to its stop in the test's thread) into a fake MAVSDK that
records what `pass_received_raw_bytes` gets and a fake monitor that records positions.

- uplink: each key's copy verifies at that vehicle (`verify_on_key(frame, k, "in")`), a
  broadcast's copies carry distinct timestamps, a frame MAVSDK sends again is signed anew,
  and stripping gives back MAVSDK's frame exactly; with a lossy radio a duplicate is the
  same signed bytes, which the vehicle refuses as replayed;
- downlink: unsigned, other-key, replayed, misplaced and far-future forged frames reach
  MAVSDK and the monitor 0 times; genuine frames reach both, stripped to exactly the
  unsigned frame; a reordering radio does not make a frame look misplaced;
- no key: frames travel exactly as before;
- the key's hex never shows in the report, on stderr, or in `fly --key-file`'s refusals.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import vehicle_in_key, vehicle_out_key
from fleet_wire.decoder import WireDecoder
from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.signing import (
    BAD_SIGNATURE,
    MISPLACED,
    OK,
    OUT_LINK_ID,
    REPLAYED,
    UNSIGNED,
    FrameSigner,
    SignatureVerifier,
    SigningKey,
    strip_signature,
    write_key_file,
)
from ground_station.cli import main
from ground_station.fleet import signing_report
from ground_station.fleet.link import _STOP, FleetLink
from ground_station.fleet.link_loss import LinkLossConfig

pytestmark = pytest.mark.contract

KEY = SigningKey(bytes(range(32)))
OTHER_KEY = SigningKey(bytes(range(1, 33)))
SYSIDS = (3, 7)
TEN_YEARS_S = 10 * 365 * 86400.0


class FakeMavsdk:
    def __init__(self) -> None:
        self.received = bytearray()

    def pass_received_raw_bytes(self, raw: bytes) -> None:
        self.received += raw

    def frames(self) -> list[bytes]:
        buf, found = WireDecoder().frames("mavsdk", bytes(self.received))
        assert sum(f.end - f.start for f in found) == len(buf)  # whole frames only
        return [buf[f.start : f.end] for f in found]


class FakeMonitor:
    def __init__(self) -> None:
        self.positions: list[tuple[int, float]] = []

    def add_position(self, sysid: int, t_s: float, _enu: object) -> None:
        self.positions.append((sysid, t_s))


class Recorder:
    def __init__(self, key: str, log: list[tuple[str, bytes]]) -> None:
        self.key, self.log = key, log

    def put(self, payload: bytes) -> None:
        self.log.append((self.key, bytes(payload)))


def _link(
    key: SigningKey | None = KEY, loss: LinkLossConfig | None = None, log: Any = None
) -> tuple[FleetLink, FakeMavsdk, FakeMonitor, list[tuple[str, bytes]]]:
    monitor = FakeMonitor()
    link = FleetLink(SYSIDS, "tcp/127.0.0.1:7447", monitor, link_loss=loss, key=key)  # type: ignore[arg-type]
    if log is not None and link.downlink_verifier is not None:
        link.downlink_verifier._log = log
    mavsdk = FakeMavsdk()
    link._mavsdk = mavsdk
    published: list[tuple[str, bytes]] = []
    link._session = object()  # type: ignore[assignment]
    link._publishers = {vehicle_in_key(s): Recorder(vehicle_in_key(s), published) for s in SYSIDS}
    return link, mavsdk, monitor, published


def _feed(link: FleetLink, samples: list[tuple[str, bytes]]) -> None:
    for sample in samples:
        link._queue.put(sample)
    link._queue.put(_STOP)
    link._feed_loop()
    assert link.feeder_error is None


def _positions(sysid: int, n: int, first: int = 0) -> list[bytes]:
    codec = MavlinkCodec(sysid, 1)
    return [
        codec.encode(
            mav.MAVLink_local_position_ned_message(100 * k, float(sysid), float(k), -5, 0, 0, 0)
        )
        for k in range(first, first + n)
    ]


def _vehicle_signer(sysid: int, key: SigningKey = KEY, **kw: Any) -> FrameSigner:
    return FrameSigner(key, link_id=OUT_LINK_ID, **kw)


# ---- uplink ----------------------------------------------------------------------------


def _gcs() -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=245, srcComponent=190)


def test_uplink_copies_verify_at_their_vehicle_with_distinct_timestamps() -> None:
    link, _, _, published = _link()
    m = _gcs()
    heartbeat = bytes(m.heartbeat_encode(6, 8, 0, 0, 4).pack(m))
    command = bytes(m.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))
    link._on_mavsdk_bytes(heartbeat + command)
    link._on_mavsdk_bytes(heartbeat)
    assert [k for k, _ in published] == [vehicle_in_key(s) for s in (3, 7, 3, 3, 7)]
    vehicles = {s: SignatureVerifier(KEY) for s in SYSIDS}
    stamps = []
    for key, frame in published:
        sysid = int(key.split("/")[2])
        assert frame[2] & 0x01 and frame[-13] == sysid  # signed, link id = the key's sysid
        assert vehicles[sysid].verify_on_key(frame, sysid, "in") == OK
        other = 7 if sysid == 3 else 3  # the same bytes on the other vehicle's key
        assert SignatureVerifier(KEY).verify_on_key(frame, other, "in") == MISPLACED
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert [strip_signature(f) for _, f in published] == [
        heartbeat, heartbeat, command, heartbeat, heartbeat
    ]  # fmt: skip
    assert link.frames_out == 5 and link.uplink_signer is not None
    assert link.uplink_signer.signed == 5


def test_a_frame_mavsdk_sends_again_is_signed_anew() -> None:
    link, _, _, published = _link()
    m = _gcs()
    command = bytes(m.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))
    for _ in range(3):  # MAVSDK's retries: the same unsigned bytes
        link._on_mavsdk_bytes(command)
    frames = [f for _, f in published]
    assert len(frames) == 3 and len(set(frames)) == 3
    vehicle = SignatureVerifier(KEY)
    assert [vehicle.verify_on_key(f, 3, "in") for f in frames] == [OK, OK, OK]
    assert {strip_signature(f) for f in frames} == {command}


def test_a_lossy_uplink_duplicates_the_same_signed_bytes_which_the_vehicle_refuses() -> None:
    link, _, _, published = _link(loss=LinkLossConfig(duplicate=0.4, reorder=0.2, seed=5))
    m = _gcs()
    sent = []
    for k in range(200):
        frame = bytes(m.command_long_encode(3, 1, 400, 0, float(k), 0, 0, 0, 0, 0, 0).pack(m))
        sent.append(frame)
        link._on_mavsdk_bytes(frame)
    counts = link.uplink_loss.counts
    assert counts.duplicated > 0 and counts.reordered > 0
    frames = [f for _, f in published]
    assert len(frames) == counts.delivered
    assert len(frames) - len(set(frames)) == counts.duplicated  # duplicates: the same bytes
    vehicle = SignatureVerifier(KEY)
    verdicts = [vehicle.verify_on_key(f, 3, "in") for f in frames]
    assert set(verdicts) == {OK, REPLAYED}  # never a bad signature
    assert verdicts.count(REPLAYED) >= counts.duplicated  # and the late reordered ones
    accepted = [strip_signature(f) for f, v in zip(frames, verdicts, strict=True) if v == OK]
    assert len(accepted) == len(set(accepted)) and set(accepted) <= set(sent)


def test_without_a_key_the_uplink_sends_mavsdk_s_bytes_unchanged() -> None:
    link, _, _, published = _link(key=None)
    m = _gcs()
    heartbeat = bytes(m.heartbeat_encode(6, 8, 0, 0, 4).pack(m))
    link._on_mavsdk_bytes(heartbeat)
    assert published == [(vehicle_in_key(3), heartbeat), (vehicle_in_key(7), heartbeat)]
    assert link.uplink_signer is None and signing_report(link) is None


# ---- downlink --------------------------------------------------------------------------


def test_only_genuine_frames_reach_mavsdk_and_the_monitor_stripped() -> None:
    logged: list[str] = []
    link, mavsdk, monitor, _ = _link(log=logged.append)
    signer3, signer7 = _vehicle_signer(3), _vehicle_signer(7)
    plain3 = _positions(3, 8)
    plain7 = _positions(7, 2)
    genuine = [signer3.sign(f) for f in plain3[:2]]
    other_key = FrameSigner(OTHER_KEY, OUT_LINK_ID).sign(plain3[2])
    far_future = FrameSigner(OTHER_KEY, OUT_LINK_ID, clock=lambda: 1.8e9 + TEN_YEARS_S).sign(
        plain3[3]
    )
    later = signer3.sign(plain3[4])
    misplaced = signer3.sign(plain3[5])  # vehicle 3's genuine frame, on vehicle 7's key
    genuine7 = signer7.sign(plain7[0])
    samples = [
        (vehicle_out_key(3), genuine[0] + plain3[6]),  # a genuine one and an unsigned one
        (vehicle_out_key(3), other_key + far_future),  # another key; the poisoning frame
        (vehicle_out_key(3), genuine[0]),  # replayed
        (vehicle_out_key(3), later),  # genuine after the poisoning try: still accepted
        (vehicle_out_key(7), misplaced + genuine7),
        (vehicle_out_key(3), genuine[1]),  # older than `later`: replayed
    ]
    _feed(link, samples)
    assert mavsdk.frames() == [plain3[0], plain3[4], plain7[0]]  # stripped: exactly unsigned
    assert monitor.positions == [(3, 0.0), (3, 0.4), (7, 0.0)]
    assert link.state.frames_in == 3
    report = signing_report(link)
    assert report is not None
    assert report["downlink_accepted"] == 3 and report["downlink_dropped"] == 6
    assert report["dropped_by_verdict"] == {
        UNSIGNED: 1,
        BAD_SIGNATURE: 2,
        REPLAYED: 2,
        "stale_stream": 0,
        "not_a_frame": 0,
        MISPLACED: 1,
    }
    assert report["dropped_by_source"] == {
        "3": {UNSIGNED: 1, BAD_SIGNATURE: 2, REPLAYED: 2},
        "7": {MISPLACED: 1},
    }
    assert report["key_id"] == KEY.key_id and report["uplink_signed"] == 0
    # one line per (source, verdict), naming the key it was read on
    assert len(logged) == 4
    assert any("misplaced" in line and "cdf/mav/7/out" in line for line in logged)


def test_forged_frames_never_refresh_a_vehicle_s_link_or_status() -> None:
    link, mavsdk, _, _ = _link()
    v = MavlinkCodec(3, 1)
    armed = mav.MAV_MODE_FLAG_SAFETY_ARMED
    hb = v.encode(mav.MAVLink_heartbeat_message(2, 12, armed, 0, mav.MAV_STATE_ACTIVE, 3))
    forged = FrameSigner(OTHER_KEY, OUT_LINK_ID).sign(hb)
    _feed(link, [(vehicle_out_key(3), forged + hb)])
    assert mavsdk.received == b""
    vehicle = link.state.vehicles[3]
    assert not vehicle.heartbeat and not vehicle.armed
    assert link.state.link_age_s(3, 0.0) == float("inf")  # never heard


def test_a_reordering_radio_keeps_each_frame_s_key_for_its_verdict() -> None:
    logged: list[str] = []
    loss = LinkLossConfig(duplicate=0.2, reorder=0.3, seed=11)
    link, mavsdk, monitor, _ = _link(loss=loss, log=logged.append)
    signers = {s: _vehicle_signer(s) for s in SYSIDS}
    plain = {s: _positions(s, 60) for s in SYSIDS}
    for k in range(60):
        samples = [(vehicle_out_key(s), signers[s].sign(plain[s][k])) for s in SYSIDS]
        for sample in samples:
            link._queue.put(sample)
    _feed(link, [])
    counts = link.downlink_loss.counts
    assert counts.reordered > 0 and counts.duplicated > 0
    verifier = link.downlink_verifier
    assert verifier is not None
    dropped = {v: n for v, n in verifier.dropped_by_verdict.items() if n}
    assert set(dropped) == {REPLAYED}  # duplicates and late frames; never misplaced
    assert verifier.accepted + verifier.dropped == counts.delivered
    got = mavsdk.frames()
    assert len(got) == verifier.accepted == len(set(got))
    assert set(got) <= set(plain[3]) | set(plain[7])
    assert len(monitor.positions) == verifier.accepted


def test_without_a_key_the_downlink_passes_frames_as_before() -> None:
    link, mavsdk, monitor, _ = _link(key=None)
    plain = _positions(3, 2)
    signed = _vehicle_signer(3).sign(plain[1])
    _feed(link, [(vehicle_out_key(3), plain[0] + signed)])
    assert mavsdk.frames() == [plain[0], signed]  # not judged, not stripped
    assert len(monitor.positions) == 2 and link.downlink_verifier is None


# ---- the key never shows ---------------------------------------------------------------


def test_the_key_never_shows_in_the_report_or_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    link, _, _, _ = _link()  # the verifier's default log: stderr
    forged = FrameSigner(OTHER_KEY, OUT_LINK_ID).sign(_positions(3, 1)[0])
    _feed(link, [(vehicle_out_key(3), forged + _positions(3, 1)[0])])
    link._on_mavsdk_bytes(bytes(_gcs().heartbeat_encode(6, 8, 0, 0, 4).pack(_gcs())))
    text = json.dumps(signing_report(link)) + repr(link.downlink_verifier.__dict__)
    err = capsys.readouterr().err
    assert "bad_signature" in err and "unsigned" in err
    for secret in (KEY.secret.hex(), KEY.secret.hex().upper(), OTHER_KEY.secret.hex()):
        assert secret not in text and secret not in err


@pytest.mark.parametrize("problem", ["missing", "mode", "not_hex"])
def test_a_bad_key_file_is_refused_in_one_line_naming_the_option(
    problem: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "fleet.key"
    if problem != "missing":
        write_key_file(path, KEY)
    if problem == "mode":
        os.chmod(path, 0o644)
    if problem == "not_hex":
        path.write_text("zz" * 32 + "\n")
    # the plan does not exist either: the key file is judged first, before anything else
    status = main(["fly", str(tmp_path / "no-plan.json"), "--key-file", str(path)])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    assert err.startswith("error: --key-file: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and KEY.secret.hex() not in err
