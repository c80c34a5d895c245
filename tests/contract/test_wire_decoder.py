"""fleet_wire.decoder: equal to pymavlink's parser on every message id, and robust.

- Every message id of the dialect, MAVLink 2 (full, trimmed, oversized, signed) and
  MAVLink 1: the fields equal those pymavlink's own parser (`parse_buffer`) gives.
- Any cut of a stream into pieces gives the same frames; garbage between frames costs no
  valid frame; nothing raises on any bytes (the attack rows of issue 10 included).
"""

from __future__ import annotations

import math
import random
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleet_wire.decoder import LAYOUTS, MAX_FRAME_BYTES, WireDecoder, build_frame
from fleet_wire.mavlink import mav

pytestmark = pytest.mark.contract

ALL_IDS = sorted(LAYOUTS)


def _pymavlink_parse(data: bytes) -> list[Any]:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def _same(ours: Any, theirs: Any) -> bool:
    if isinstance(ours, bytes):  # char arrays: pymavlink cuts at the first NUL, ASCII
        return bool(ours.split(b"\0", 1)[0].decode("ascii", errors="replace") == theirs)
    if isinstance(ours, tuple):
        return len(ours) == len(theirs) and all(
            _same(a, b) for a, b in zip(ours, theirs, strict=True)
        )
    if isinstance(ours, float):
        return (math.isnan(ours) and math.isnan(theirs)) or ours == theirs
    return bool(ours == theirs)


def _assert_equal_to_pymavlink(frame: bytes, message_id: int) -> None:
    decoder = WireDecoder()
    _, found = decoder.frames("k", frame, wanted=ALL_IDS)
    theirs = _pymavlink_parse(frame)
    assert len(found) == 1 and len(theirs) == 1, (found, theirs)
    ours = found[0]
    msg = theirs[0]
    assert ours.message_id == message_id == msg.get_msgId()
    header = msg.get_header()
    assert (ours.seq, ours.system_id, ours.component_id) == (
        header.seq,
        header.srcSystem,
        header.srcComponent,
    )
    layout = LAYOUTS[message_id]
    assert ours.fields is not None and len(ours.fields) == len(layout.field_names)
    for name, value in zip(layout.field_names, ours.fields, strict=True):
        assert _same(value, getattr(msg, name)), (layout.name, name, value, getattr(msg, name))
    assert (ours.start, ours.end) == (0, len(frame))


@pytest.mark.slow
@settings(max_examples=len(ALL_IDS) * 6, deadline=None)
@given(
    message_id=st.sampled_from(ALL_IDS),
    data=st.data(),
    seq=st.integers(0, 255),
    sysid=st.integers(1, 255),
)
def test_every_message_id_mavlink2_equals_pymavlink(
    message_id: int, data: st.DataObject, seq: int, sysid: int
) -> None:
    size = LAYOUTS[message_id].size
    payload = data.draw(st.binary(min_size=size, max_size=size))
    shape = data.draw(st.sampled_from(["full", "trimmed", "cut", "oversized", "signed"]))
    if shape == "trimmed":  # what a MAVLink 2 sender does: trailing zeros off
        payload = payload.rstrip(b"\0") or payload[:1]
    elif shape == "cut":
        payload = payload[: data.draw(st.integers(0, size))]
    elif shape == "oversized":
        payload = payload + data.draw(st.binary(max_size=255 - size))
    signature = data.draw(st.binary(min_size=13, max_size=13)) if shape == "signed" else None
    frame = build_frame(message_id, payload, seq=seq, system_id=sysid, signature=signature)
    _assert_equal_to_pymavlink(frame, message_id)


@settings(max_examples=300, deadline=None)
@given(message_id=st.sampled_from([i for i in ALL_IDS if i < 256]), data=st.data())
def test_every_message_id_mavlink1_equals_pymavlink(message_id: int, data: st.DataObject) -> None:
    size = LAYOUTS[message_id].size
    payload = data.draw(st.binary(min_size=size, max_size=size))
    frame = build_frame(message_id, payload, version=1, seq=7, system_id=9)
    _assert_equal_to_pymavlink(frame, message_id)


def test_messages_packed_by_pymavlink_decode_to_their_values() -> None:
    """The fleet's own encoder (pymavlink pack, trimmed MAVLink 2) round-trips."""
    link = mav.MAVLink(None, srcSystem=4, srcComponent=1)
    messages = [
        mav.MAVLink_heartbeat_message(2, 12, 157, 4 << 16 | 4 << 24, 4, 3),
        mav.MAVLink_local_position_ned_message(1000, 1.5, -2.0, -10.0, 0.0, 0.0, 0.0),
        mav.MAVLink_position_target_local_ned_message(
            20, 1, 0, 1.0, 2.0, -3.0, 0.5, 0, 0, math.nan, 0, 0, 0.25, 0
        ),
        mav.MAVLink_statustext_message(6, b"mission starts at t = 26.000 s", 0, 0),
        mav.MAVLink_command_long_message(3, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0),
    ]
    stream = b"".join(m.pack(link) for m in messages)
    _, found = WireDecoder().frames("k", stream, wanted=ALL_IDS)
    assert [f.message_id for f in found] == [m.get_msgId() for m in messages]
    for f, m in zip(found, messages, strict=True):
        layout = LAYOUTS[f.message_id]
        assert f.fields is not None
        for name, value in zip(layout.field_names, f.fields, strict=True):
            expected = getattr(m, name)
            if isinstance(expected, float):
                expected = struct.unpack("<f", struct.pack("<f", expected))[0]
            assert _same(value, expected.decode() if isinstance(expected, bytes) else expected)


def _valid_frames(rng: random.Random, n: int) -> list[bytes]:
    ids = [30, 32, 85, 253, 0, 76, 33, 42, 147]
    out = []
    for k in range(n):
        mid = rng.choice(ids)
        size = LAYOUTS[mid].size
        payload = bytes(rng.randrange(256) for _ in range(size)).rstrip(b"\0") or b"\1"
        out.append(build_frame(mid, payload, seq=k % 256, system_id=1 + k % 18))
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), cuts=st.lists(st.integers(0, 4000), max_size=12))
def test_any_cut_gives_the_same_frames(seed: int, cuts: list[int]) -> None:
    frames = _valid_frames(random.Random(seed), 40)
    stream = b"".join(frames)
    points = sorted({min(c, len(stream)) for c in cuts})
    pieces = [stream[a:b] for a, b in zip([0, *points], [*points, len(stream)], strict=True)]
    decoder = WireDecoder()
    got = [f for piece in pieces for f in decoder.frame_bytes("k", piece)]
    assert got == frames
    assert decoder.counts.invalid == 0 and decoder.counts.skipped_bytes == 0
    assert decoder.pending_bytes("k") == 0


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    garbage=st.lists(st.binary(max_size=300), min_size=1, max_size=8),
    magic_heavy=st.booleans(),
)
def test_garbage_between_frames_costs_no_valid_frame(
    seed: int, garbage: list[bytes], magic_heavy: bool
) -> None:
    """A stray magic byte with a plausible header (even one whose length runs past the
    following frames, or past the end) never swallows a valid frame."""
    rng = random.Random(seed)
    frames = _valid_frames(rng, len(garbage))
    if magic_heavy:  # garbage made of magic bytes and long lengths: the hard case
        garbage = [bytes(b if k % 3 else rng.choice((0xFD, 0xFE)) for k, b in enumerate(g))
                   for g in garbage]  # fmt: skip
    stream = b"".join(g + f for g, f in zip(garbage, frames, strict=True))
    decoder = WireDecoder()
    got = decoder.frame_bytes("k", stream)
    assert got == frames
    assert decoder.counts.skipped_bytes == sum(map(len, garbage))


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2000), more=st.binary(max_size=600))
def test_no_bytes_raise_and_little_is_held(data: bytes, more: bytes) -> None:
    decoder = WireDecoder()
    decoder.frames("a", data, wanted=ALL_IDS)
    decoder.frames("a", more, wanted=ALL_IDS)
    assert decoder.pending_bytes("a") < MAX_FRAME_BYTES


def test_issue10_short_mavlink1_frame_is_dropped_and_counted() -> None:
    """The 8-byte MAVLink 1 frame that killed the recorder (struct.error on a 10-byte
    header): dropped as a bad frame, and the valid frame behind it still comes out."""
    good = build_frame(0, bytes(9), system_id=5)
    decoder = WireDecoder()
    got = decoder.frame_bytes("cdf/mav/5/out", b"\xfe\0\0\0\0\0\0\0" + good)
    assert got == [good]
    assert decoder.counts.bad_crc == 1
    assert decoder.counts.skipped_bytes == 8


def test_signed_and_bad_flag_frames() -> None:
    good = build_frame(0, bytes(9), signature=bytes(13))
    _, found = WireDecoder().frames("k", good)
    assert len(found) == 1 and found[0].signed and found[0].end == len(good)
    bad = bytearray(good)
    bad[2] = 0x02  # an incompat flag this dialect does not know
    decoder = WireDecoder()
    assert decoder.frames("k", bytes(bad))[1] == []
    assert decoder.counts.bad_flags == 1
