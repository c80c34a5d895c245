"""MAVLink 2 signing (`fleet_wire.signing`) against pymavlink's, and against attacks.

- Frames our signer signs are accepted by pymavlink's signed parser, and frames pymavlink
  signs are accepted by our verifier (same key, link id, timestamp rules).
- Every single-byte change of a signed frame, a wrong key, a replay on the same link and a
  copy moved to another link id are all refused.
- The poisoning attack that stock pymavlink 2.4.x falls for: a frame with a bad signature
  and a far-future timestamp must leave the stream's timestamp alone, so the next genuine
  frame is accepted.
- Timestamps grow strictly (several frames within 10 us, a wall clock stepped back).
- Stripping a signature gives back the unsigned frame exactly; key files are 0600, and the
  secret never shows in repr/str.
"""

from __future__ import annotations

import itertools
import os
import stat
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.decoder import LAYOUTS, WireDecoder, build_frame
from fleet_wire.mavlink import mav
from fleet_wire.signing import (
    BAD_SIGNATURE,
    MISPLACED,
    NEW_STREAM_WINDOW,
    OK,
    OUT_LINK_ID,
    REPLAYED,
    STALE_STREAM,
    UNSIGNED,
    FrameSigner,
    SignatureVerifier,
    SigningError,
    SigningKey,
    read_key_file,
    signing_timestamp,
    strip_signature,
    write_key_file,
)

pytestmark = pytest.mark.contract

KEY = SigningKey(bytes(range(32)))
OTHER_KEY = SigningKey(bytes(range(1, 33)))
NOW_S = 1_797_000_000.0  # a fixed wall time (2026)


class Clock:
    def __init__(self, t_s: float = NOW_S) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def heartbeat_frame(sysid: int = 3, seq: int = 0) -> bytes:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    m.seq = seq
    msg = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    return bytes(msg.pack(m))


def command_frame(sysid: int = 245) -> bytes:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    msg = mav.MAVLink_command_long_message(3, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(m))


def pymavlink_signed(key: SigningKey, link_id: int, timestamp: int) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    m.signing.secret_key = key.secret
    m.signing.link_id = link_id
    m.signing.timestamp = timestamp
    m.signing.sign_outgoing = True
    return m


def pymavlink_receiver(key: SigningKey) -> mav.MAVLink:
    m = mav.MAVLink(None)
    m.signing.secret_key = key.secret
    m.signing.timestamp = signing_timestamp(NOW_S)
    m.signing.allow_unsigned_callback = None
    return m


def test_our_signatures_are_pymavlinks() -> None:
    signer = FrameSigner(KEY, link_id=7, clock=Clock())
    receiver = pymavlink_receiver(KEY)
    for seq in range(5):
        signed = signer.sign(heartbeat_frame(seq=seq))
        assert len(signed) == len(heartbeat_frame()) + 13
        msg = receiver.decode(bytearray(signed))  # raises on a bad signature
        assert msg.get_type() == "HEARTBEAT" and msg.get_seq() == seq
        assert msg.get_signed() and msg.get_link_id() == 7
    wrong = pymavlink_receiver(OTHER_KEY)
    with pytest.raises(mav.MAVError):
        wrong.decode(bytearray(FrameSigner(KEY, 0, Clock()).sign(heartbeat_frame())))


def test_pymavlinks_signatures_are_ours() -> None:
    sender = pymavlink_signed(KEY, link_id=4, timestamp=signing_timestamp(NOW_S))
    verifier = SignatureVerifier(KEY, clock=Clock())
    for _ in range(5):
        frame = bytes(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(sender))
        assert verifier.verify(frame) == OK
    assert verifier.stream_timestamp(3, 1, 4) == sender.signing.timestamp - 1
    # and the signed frames are valid frames for the bus decoder
    _, frames = WireDecoder().frames("k", frame)
    assert len(frames) == 1 and frames[0].signed


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(LAYOUTS)), st.binary(min_size=0, max_size=255), st.data())
def test_any_byte_changed_is_refused_and_stripping_round_trips(
    message_id: int, payload: bytes, data: st.DataObject
) -> None:
    frame = build_frame(message_id, payload, system_id=9, component_id=1)
    signed = FrameSigner(KEY, 2, Clock()).sign(frame)
    assert strip_signature(signed) == frame
    verifier = SignatureVerifier(KEY, clock=Clock())
    i = data.draw(st.integers(0, len(signed) - 1), label="byte")
    flip = data.draw(st.integers(1, 255), label="xor")
    tampered = bytearray(signed)
    tampered[i] ^= flip
    assert verifier.verify(bytes(tampered)) != OK
    assert verifier.verify(signed) == OK  # the tampered copy changed nothing


def test_wrong_key_unsigned_replayed_and_moved_to_another_link_are_refused() -> None:
    clock = Clock()
    verifier = SignatureVerifier(KEY, clock=clock)
    signer = FrameSigner(KEY, link_id=1, clock=clock)
    assert verifier.verify(command_frame()) == UNSIGNED
    assert verifier.verify(FrameSigner(OTHER_KEY, 1, clock).sign(command_frame())) == (
        BAD_SIGNATURE
    )
    genuine = signer.sign(command_frame())
    assert verifier.verify(genuine) == OK
    assert verifier.verify(genuine) == REPLAYED  # the same bytes again
    moved = bytearray(genuine)
    moved[-13] = 2  # the link id: part of what is signed
    assert verifier.verify(bytes(moved)) == BAD_SIGNATURE
    older = FrameSigner(KEY, link_id=1, clock=Clock(NOW_S - 1.0)).sign(command_frame())
    assert verifier.verify(older) == REPLAYED  # older than the stream's last
    assert verifier.verify(signer.sign(command_frame())) == OK
    counts = verifier.counts.by_verdict
    assert counts[OK] == 2 and verifier.counts.rejected == 5


def test_a_forged_far_future_timestamp_does_not_poison_the_stream() -> None:
    clock = Clock()
    verifier = SignatureVerifier(KEY, clock=clock)
    signer = FrameSigner(KEY, link_id=0, clock=clock)
    assert verifier.verify(signer.sign(heartbeat_frame())) == OK
    before = verifier.stream_timestamp(3, 1, 0)
    forged = bytearray(FrameSigner(OTHER_KEY, 0, Clock(NOW_S + 10 * 365 * 86400.0)).sign(
        heartbeat_frame()
    ))  # fmt: skip
    assert verifier.verify(bytes(forged)) == BAD_SIGNATURE
    assert verifier.stream_timestamp(3, 1, 0) == before
    assert verifier.timestamp == signing_timestamp(NOW_S)
    clock.t_s += 0.001
    assert verifier.verify(signer.sign(heartbeat_frame())) == OK


def test_stock_pymavlink_falls_for_the_poisoning_frame() -> None:
    """Why `SignatureVerifier` exists: pymavlink's own check stores the forged timestamp.
    (If a pymavlink release fixes this, this test says so: it may then be dropped.)"""
    receiver = pymavlink_receiver(KEY)
    genuine = pymavlink_signed(KEY, 0, signing_timestamp(NOW_S))
    receiver.decode(bytearray(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(genuine)))
    forged = FrameSigner(OTHER_KEY, 0, Clock(NOW_S + 86400.0)).sign(heartbeat_frame())
    with pytest.raises(mav.MAVError):
        receiver.decode(bytearray(forged))
    with pytest.raises(mav.MAVError):  # the next genuine frame now looks replayed
        receiver.decode(bytearray(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(genuine)))


def test_a_new_stream_more_than_a_minute_old_is_refused() -> None:
    clock = Clock()
    verifier = SignatureVerifier(KEY, clock=clock)
    window_s = NEW_STREAM_WINDOW / 100_000
    old = FrameSigner(KEY, 0, Clock(NOW_S - window_s - 1.0)).sign(heartbeat_frame())
    assert verifier.verify(old) == STALE_STREAM
    recent = FrameSigner(KEY, 0, Clock(NOW_S - window_s + 1.0)).sign(heartbeat_frame())
    assert verifier.verify(recent) == OK


def test_timestamps_grow_strictly_even_when_the_wall_clock_steps_back() -> None:
    clock = Clock()
    signer = FrameSigner(KEY, 0, clock)
    stamps = [signer.next_timestamp() for _ in range(1000)]  # all within one 10 us tick
    clock.t_s -= 3600.0
    stamps += [signer.next_timestamp() for _ in range(10)]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert stamps[0] == signing_timestamp(NOW_S)


def test_only_mavlink2_frames_can_be_signed() -> None:
    v1 = build_frame(0, bytes(9), version=1)
    with pytest.raises(SigningError):
        FrameSigner(KEY).sign(v1)
    assert SignatureVerifier(KEY).verify(v1) == UNSIGNED


def test_key_files_are_owner_only_and_the_secret_never_prints(tmp_path: Path) -> None:
    path = tmp_path / "fleet.key"
    key = SigningKey.generate()
    write_key_file(path, key)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert read_key_file(path) == key
    with pytest.raises(SigningError, match="exists"):
        write_key_file(path, SigningKey.generate())
    for shown in (repr(key), str(key), f"{key}", repr([key])):
        assert key.secret.hex() not in shown and key.key_id in shown
    os.chmod(path, 0o644)
    with pytest.raises(SigningError, match="0644"):
        read_key_file(path)
    bad = tmp_path / "short.key"
    bad.write_text("abcd\n")
    os.chmod(bad, 0o600)
    with pytest.raises(SigningError, match="64 hex digits"):
        read_key_file(bad)
    with pytest.raises(SigningError, match="cannot open"):
        read_key_file(tmp_path / "missing.key")
    with pytest.raises(SigningError, match="32 bytes"):
        SigningKey(b"short")


def test_a_genuine_frame_copied_to_another_vehicles_key_is_misplaced() -> None:
    """The bus rule: in-key frames carry the key's sysid as link id, out-key frames their
    own vehicle's sysid and link 0; a copy elsewhere is refused and takes no timestamp."""
    clock = Clock()
    to_3 = FrameSigner(KEY, link_id=3, clock=clock).sign(command_frame())
    verifier = SignatureVerifier(KEY, clock=clock)
    assert verifier.verify_on_key(to_3, 4, "in") == MISPLACED  # copied onto cdf/mav/4/in
    assert verifier.stream_timestamp(245, 190, 3) is None
    assert verifier.verify_on_key(to_3, 3, "in") == OK
    own = FrameSigner(KEY, link_id=OUT_LINK_ID, clock=clock).sign(heartbeat_frame(sysid=3))
    assert verifier.verify_on_key(own, 7, "out") == MISPLACED  # vehicle 3's frame on out/7
    assert verifier.verify_on_key(own, 3, "in") == MISPLACED  # link 0 is not in-key 3's
    assert verifier.verify_on_key(own, 3, "out") == OK
    assert verifier.verify_on_key(command_frame(), 3, "in") == UNSIGNED
