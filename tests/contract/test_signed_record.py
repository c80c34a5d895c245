"""Signing verdicts in the flight record (`sim.bus.verdicts`, `sim.record`: recorder, replay).

With the fleet key the recorder keeps every sample raw, names each refused frame on
`cdf/signing/rejected` just before its sample, and decodes (and shows) the accepted frames
only; a replay, without the key, rebuilds from the raw channels and the verdicts exactly the
bytes the live view was fed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.clock import ClockTick
from fleet_wire.mavlink import mav
from fleet_wire.signing import OK, FrameSigner, SigningKey
from sim.bus.verdicts import VERDICT_TOPIC, RecordedVerdicts, SampleVerifier, verdict_json
from sim.record.mcap_io import RecordWriter, read_record
from sim.record.recorder import FlightRecorder
from sim.record.replay import read_run
from sim.record.topics import decoded

KEY = SigningKey(bytes(range(32)))
OTHER = SigningKey(bytes(32))
WALL0_NS = 1_800_000_000_000_000_000


def _position(sysid: int, t_ms: int, x_m: float) -> bytes:
    codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    msg = codec.local_position_ned_encode(t_ms, x_m, 0.0, -5.0, 0.0, 0.0, 0.0)
    return bytes(msg.pack(codec))


def _command(target: int) -> bytes:
    gcs = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    msg = gcs.command_long_encode(target, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    return bytes(msg.pack(gcs))


def _own(sysid: int, frame: bytes, signer: FrameSigner) -> bytes:
    """A frame as vehicle `sysid` sends it on its out key (link id 0)."""
    return signer.sign(frame, 0)


def test_the_verifier_keeps_own_frames_and_names_the_others() -> None:
    signer = FrameSigner(KEY)
    v = SampleVerifier(KEY)
    genuine = _own(7, _position(7, 100, 1.0), signer)
    forged = _position(7, 100, 24.0)  # unsigned, in vehicle 7's name
    wrong = FrameSigner(OTHER).sign(_position(7, 100, 24.0))
    verdict = v.judge("cdf/mav/7/out", forged + genuine + wrong)
    assert verdict is not None and verdict.genuine == genuine and verdict.frames == 3
    assert [(r.index, r.verdict) for r in verdict.rejected] == [
        (0, "unsigned"),
        (2, "bad_signature"),
    ]
    assert v.judge("cdf/sim/clock", b"x") is None  # not a vehicle key: not judged
    # on an in key the ground station's copy for that vehicle (link id = its sysid) only
    cmd = FrameSigner(KEY).sign(_command(3), 3)
    assert v.judge("cdf/mav/3/in", cmd).genuine == cmd  # type: ignore[union-attr]
    assert v.judge("cdf/mav/4/in", cmd).rejected[0].verdict == "misplaced"  # type: ignore[union-attr]
    assert v.counts.by_verdict[OK] == 2


_PIECES = st.lists(
    st.sampled_from(["genuine", "unsigned", "wrong_key", "garbage", "split"]),
    min_size=1,
    max_size=12,
)


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(samples=st.lists(_PIECES, min_size=1, max_size=8))
def test_a_replay_rebuilds_what_the_live_view_was_fed(samples: list[list[str]]) -> None:
    """Any sequence of samples mixing genuine, forged, garbage and frames split over two
    samples: the replay's bytes per sample (raw + verdicts, no key) equal the verifier's."""
    signer = FrameSigner(KEY)
    live = SampleVerifier(KEY)
    replayed = RecordedVerdicts()
    carry = b""
    t_ms = 0
    for pieces in samples:
        data = carry
        carry = b""
        for piece in pieces:
            t_ms += 10
            frame = _position(5, t_ms, 1.0)
            if piece == "genuine":
                data += _own(5, frame, signer)
            elif piece == "unsigned":
                data += frame
            elif piece == "wrong_key":
                data += FrameSigner(OTHER).sign(frame)
            elif piece == "garbage":
                data += b"\xfd\x09\x00garbage"
            else:  # a genuine frame cut across this sample and the next
                whole = _own(5, frame, signer)
                data += whole[:7]
                carry = whole[7:]
        verdict = live.judge("cdf/mav/5/out", data)
        assert verdict is not None
        if verdict.rejected:
            replayed.on_verdict(verdict_json("cdf/mav/5/out", 0, verdict))
        assert replayed.genuine("cdf/mav/5/out", data) == verdict.genuine


def _keyed_record(path: Path, key: SigningKey | None) -> FlightRecorder:
    """A small record: vehicle 7 reports 3 positions of its own, a forger one 24 m off."""
    signer = FrameSigner(KEY)
    with open(path, "wb") as f:
        core = FlightRecorder(RecordWriter(f), None, key)
        core.write_header(WALL0_NS)
        wall = WALL0_NS
        for k in range(1, 4):
            wall += 1_000_000
            core.on_sample("cdf/sim/clock", ClockTick(k, k * 0.1).encode(), wall)
            sample = _own(7, _position(7, k * 100, float(k)), signer)
            if k == 2:
                sample = _position(7, k * 100, 24.0) + sample  # the forgery first
            core.on_sample("cdf/mav/7/out", sample, wall, sent_t_ns=k * 100_000_000)
        core.writer.finish()
    return core


def test_the_record_keeps_forgeries_raw_and_decodes_own_frames_only(tmp_path: Path) -> None:
    path = tmp_path / "keyed.mcap"
    core = _keyed_record(path, KEY)
    assert core.counts.refused_by_signing == 1 and "1 refused" in core.counts.line()
    rec = read_record(path)
    assert rec.metadata["run"]["signing"].startswith(f"key {KEY.key_id}")
    topics = [m.topic for m in rec.messages]
    # the verdict comes just before the raw sample it judges
    i = topics.index(VERDICT_TOPIC)
    assert topics[i + 1] == "cdf/mav/7/out"
    verdict = json.loads(rec.messages[i].data)
    assert verdict["topic"] == "cdf/mav/7/out" and verdict["frames"] == 2
    assert [(r["index"], r["verdict"], r["system_id"]) for r in verdict["rejected"]] == [
        (0, "unsigned", 7)
    ]
    raw = [m.data for m in rec.messages if m.topic == "cdf/mav/7/out"]
    assert raw[1].startswith(_position(7, 200, 24.0))  # the evidence is kept
    poses = [decoded(m) for m in rec.messages if m.topic == "cdf/uav/7/pose"]
    xs = [p["pose"]["position"]["y"] for p in poses]  # NED north -> ENU y
    assert xs == [1.0, 2.0, 3.0]  # not the forged 24 m
    # the replay's filtering (no key) gives the accepted frames: the forgery left out
    verdicts = RecordedVerdicts()
    replayed: list[bytes] = []
    for m in rec.messages:
        if m.topic == VERDICT_TOPIC:
            verdicts.on_verdict(bytes(m.data))
        elif m.topic == "cdf/mav/7/out":
            replayed.append(verdicts.genuine(m.topic, bytes(m.data)))
    assert [len(d) for d in replayed] == [len(raw[0])] * 3
    assert replayed[1] == raw[1][len(_position(7, 200, 24.0)) :]


def test_without_a_key_nothing_is_judged(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    core = _keyed_record(path, None)
    assert core.counts.signing is None and "signing" not in core.counts.line()
    rec = read_record(path)
    assert "signing" not in rec.metadata["run"]
    assert VERDICT_TOPIC not in {m.topic for m in rec.messages}
    poses = [decoded(m) for m in rec.messages if m.topic == "cdf/uav/7/pose"]
    assert len(poses) == 4  # the forgery decoded too: without a key nothing tells it apart


def test_read_run_applies_the_verdicts(tmp_path: Path) -> None:
    """`sim.record.replay.read_run` on a keyed record with a plan attachment."""
    path = tmp_path / "keyed.mcap"
    signer = FrameSigner(KEY)
    with open(path, "wb") as f:
        writer = RecordWriter(f)
        core = FlightRecorder(writer, None, KEY)
        core.write_header(WALL0_NS)
        writer.attach("plan.json", "application/json", b"{}", 0, WALL0_NS)
        forged = _position(7, 100, 24.0)
        own = _own(7, _position(7, 100, 1.0), signer)
        core.on_sample("cdf/mav/7/out", forged + own, WALL0_NS, sent_t_ns=100_000_000)
        writer.finish()
    run = read_run(path)
    assert [m.data for m in run.messages] == [own] and run.refused_frames == 1
