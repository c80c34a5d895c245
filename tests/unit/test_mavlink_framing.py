"""The one MAVLink framer of fleet_wire: split_frames, FrameStream and the frame_* accessors.

Frames are encoded by pymavlink (MAVLink 2, signed MAVLink 2 and MAVLink 1, payloads full of
0xFD / 0xFE bytes), concatenated, cut anywhere and fed piece by piece: the framer must give
back exactly the frames that were sent, skip bytes that start no frame, and never find a frame
inside a payload when it frames from a frame boundary.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.mavlink import (
    MAVLINK1_HEADER,
    MAVLINK2_HEADER,
    FrameStream,
    MavlinkCodec,
    f32,
    frame_component_id,
    frame_message_id,
    frame_payload,
    frame_sequence,
    frame_system_id,
    frame_target_system,
    mav,
    split_frames,
)

pytestmark = pytest.mark.unit


@dataclass(frozen=True)
class Sent:
    """One encoded frame and what went into its header."""

    frame: bytes
    version: str  # "v1", "v2" or "v2-signed"
    sysid: int
    compid: int
    seq: int
    msgid: int


def _sender(version: str, sysid: int, compid: int, seq: int) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.seq = seq
    if version == "v1":
        m.WIRE_PROTOCOL_VERSION = "1.0"
    elif version == "v2-signed":
        m.signing.secret_key = bytes(range(32))
        m.signing.sign_outgoing = True
        m.signing.link_id = 1
        m.signing.timestamp = 1
    return m


def _encode(message: mav.MAVLink_message, version: str, sysid: int, compid: int, seq: int) -> Sent:
    frame = bytes(
        message.pack(_sender(version, sysid, compid, seq), force_mavlink1=version == "v1")
    )
    return Sent(frame, version, sysid, compid, seq, int(message.get_msgId()))


u8 = st.integers(0, 255)
floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)
# Payload bytes rich in magic bytes (0xFD, 0xFE) and zeros (MAVLink 2 trims trailing zeros).
payload_bytes = st.lists(st.sampled_from([0x00, 0x01, 0xFD, 0xFE, 0x7F]) | u8, max_size=50).map(
    bytes
)

messages = st.one_of(
    st.builds(
        lambda t, a, b, c, s: mav.MAVLink_heartbeat_message(t, a, b, c, s, 3),
        u8,
        u8,
        u8,
        st.integers(0, 2**32 - 1),
        u8,
    ),
    st.builds(lambda sev, text: mav.MAVLink_statustext_message(sev, text, 0, 0), u8, payload_bytes),
    st.builds(
        lambda ts, tc, cmd, p: mav.MAVLink_command_long_message(ts, tc, cmd, 0, *p),
        u8,
        u8,
        st.integers(0, 65535),
        st.lists(floats, min_size=7, max_size=7),
    ),
    st.builds(
        lambda t, p: mav.MAVLink_local_position_ned_message(t, *p),
        st.integers(0, 2**32 - 1),
        st.lists(floats, min_size=6, max_size=6),
    ),
    st.builds(
        lambda values: mav.MAVLink_memory_vect_message(0xFDFD, 0xFE, 0xFD, values),
        st.lists(st.integers(-128, 127), min_size=32, max_size=32),
    ),
)
"""Messages of ids below 256 (MAVLink 1 can carry them) with arbitrary contents."""


@st.composite
def sent_frames(draw: st.DrawFn) -> Sent:
    return _encode(
        draw(messages),
        draw(st.sampled_from(["v1", "v2", "v2-signed"])),
        draw(st.integers(1, 255)),
        draw(u8),
        draw(u8),
    )


def _cut(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    bounds = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


# ---- whole frames out of a stream cut anywhere ------------------------------------------


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(
    frames=st.lists(sent_frames(), min_size=1, max_size=20), cuts=st.lists(st.integers(0, 10**6))
)
def test_frames_cut_anywhere_come_back_exactly(frames: list[Sent], cuts: list[int]) -> None:
    stream = b"".join(s.frame for s in frames)
    framer = FrameStream()
    got: list[bytes] = []
    for piece in _cut(stream, cuts):
        got += framer.feed("cdf/mav/1/out", piece)
    assert got == [s.frame for s in frames]
    assert framer.pending_bytes("cdf/mav/1/out") == 0
    assert framer.skipped_bytes == 0


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(frames=st.lists(sent_frames(), min_size=1, max_size=20))
def test_spans_and_header_accessors(frames: list[Sent]) -> None:
    stream = b"".join(s.frame for s in frames)
    spans, tail, skipped = split_frames(stream)
    assert (tail, skipped) == (len(stream), 0)
    assert [stream[a:e] for a, e in spans] == [s.frame for s in frames]
    for (a, _), s in zip(spans, frames, strict=True):
        assert frame_message_id(stream, a) == s.msgid
        assert frame_system_id(stream, a) == s.sysid
        assert frame_component_id(stream, a) == s.compid
        assert frame_sequence(stream, a) == s.seq
        header = 6 if s.version == "v1" else 10
        assert frame_payload(stream, a) == s.frame[header : header + s.frame[1]]
        if s.version == "v1":
            _, _, seq, sysid, compid, msgid = MAVLINK1_HEADER.unpack_from(stream, a)
        else:
            _, _, _, _, seq, sysid, compid, lo, hi = MAVLINK2_HEADER.unpack_from(stream, a)
            msgid = lo | (hi << 16)
        assert (seq, sysid, compid, msgid) == (s.seq, s.sysid, s.compid, s.msgid)
    # a valid stream for pymavlink too (checksums and signatures included)
    parser = mav.MAVLink(None)
    parser.signing.secret_key = bytes(range(32))
    parser.signing.allow_unsigned_callback = lambda *_: True
    decoded = parser.parse_buffer(stream) or []
    assert [m.get_msgId() for m in decoded] == [s.msgid for s in frames]


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(frames=st.lists(sent_frames(), min_size=1, max_size=10), data=st.data())
def test_framing_from_any_frame_boundary(frames: list[Sent], data: st.DataObject) -> None:
    stream = b"".join(s.frame for s in frames)
    k = data.draw(st.integers(0, len(frames)))
    start = sum(len(s.frame) for s in frames[:k])
    spans, tail, skipped = split_frames(stream, start)
    assert [stream[a:e] for a, e in spans] == [s.frame for s in frames[k:]]
    assert (tail, skipped) == (len(stream), 0)


no_magic = st.lists(u8.filter(lambda b: b not in (0xFD, 0xFE)), max_size=40).map(bytes)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(
    parts=st.lists(st.tuples(no_magic, sent_frames()), min_size=1, max_size=10),
    trailer=no_magic,
    cuts=st.lists(st.integers(0, 10**6)),
)
def test_garbage_before_and_between_frames_is_skipped(
    parts: list[tuple[bytes, Sent]], trailer: bytes, cuts: list[int]
) -> None:
    stream = b"".join(g + s.frame for g, s in parts) + trailer
    framer = FrameStream()
    got: list[bytes] = []
    for piece in _cut(stream, cuts):
        got += framer.feed(3, piece)
    assert got == [s.frame for _, s in parts]
    assert framer.skipped_bytes == sum(len(g) for g, _ in parts) + len(trailer)
    assert framer.skipped_by_key == ({3: framer.skipped_bytes} if framer.skipped_bytes else {})
    assert framer.pending_bytes(3) == 0


@pytest.mark.slow
@settings(max_examples=500, deadline=None)
@given(data=st.binary(max_size=400), start=st.integers(0, 50))
def test_any_bytes_partition_into_frames_skipped_bytes_and_a_tail(data: bytes, start: int) -> None:
    start = min(start, len(data))
    spans, tail, skipped = split_frames(data, start)
    assert start <= tail <= len(data)
    at = start
    framed = 0
    for a, e in spans:
        assert at <= a < e <= tail
        assert data[a] in (0xFD, 0xFE)
        header_and_crc = 12 if data[a] == 0xFD else 8
        signature = 13 if data[a] == 0xFD and data[a + 2] & 0x01 else 0
        assert e - a == header_and_crc + data[a + 1] + signature
        framed += e - a
        at = e
    assert framed + skipped == tail - start
    if tail < len(data):  # what is left is the start of a frame still incomplete
        assert data[tail] in (0xFD, 0xFE)


# ---- the cases one by one ---------------------------------------------------------------


def test_magic_bytes_inside_a_payload_start_no_frame() -> None:
    # Every payload byte is 0xFD, and the bytes after the first 0xFD of the payload would
    # read as a HEARTBEAT header (msgid 0): a scan for 0xFD from inside the frame would
    # find frames that were never sent.
    tricky = mav.MAVLink_statustext_message(
        6, b"\xfd\x00\x00\x00\x00\x00\x00\x00\x00\x00" * 5, 0, 0
    )
    memory = mav.MAVLink_memory_vect_message(0xFDFD, 0xFD, 0xFD, [-3] * 32)  # -3 = 0xFD
    frames = [MavlinkCodec(1, 1).encode(m) for m in (tricky, memory)]
    stream = b"".join(frames)
    spans, tail, skipped = split_frames(stream)
    assert [stream[a:e] for a, e in spans] == frames
    assert (tail, skipped) == (len(stream), 0)
    assert [frame_message_id(stream, a) for a, _ in spans] == [253, 249]


def test_partial_frame_waits_and_keys_never_mix() -> None:
    a = [MavlinkCodec(1, 1).encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))] * 2
    b = [MavlinkCodec(2, 1).encode(mav.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0))] * 2
    framer = FrameStream()
    assert framer.feed("a", a[0][:4]) == []
    assert framer.feed("b", b[0][:13]) == []
    assert (framer.pending_bytes("a"), framer.pending_bytes("b")) == (4, 13)
    assert framer.feed("a", a[0][4:] + a[1][:1]) == [a[0]]
    assert framer.feed("b", b[0][13:] + b[1]) == b
    assert framer.feed("a", a[1][1:]) == [a[1]]
    assert framer.pending_bytes("a") == framer.pending_bytes("b") == 0


def test_split_returns_the_buffer_and_spans() -> None:
    frame = MavlinkCodec(4, 1).encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    framer = FrameStream()
    buf, spans = framer.split("k", frame + frame[:3])
    assert [buf[a:e] for a, e in spans] == [frame]
    buf, spans = framer.split("k", frame[3:])
    assert buf == frame and spans == [(0, len(frame))]


def test_unknown_incompat_flags_do_not_start_a_frame() -> None:
    frame = MavlinkCodec(4, 1).encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    stray = b"\xfd\x40\x80"  # a 0xFD whose "incompat_flags" has an undefined bit
    spans, tail, skipped = split_frames(stray + frame)
    assert spans == [(3, 3 + len(frame))]
    assert (tail, skipped) == (len(stray + frame), 3)


def test_incomplete_header_is_kept() -> None:
    for head in (b"\xfd", b"\xfd\x09", b"\xfe"):
        assert split_frames(b"xy" + head) == ([], 2, 2)
    assert split_frames(b"") == ([], 0, 0)
    assert split_frames(b"abc") == ([], 3, 3)


def test_payload_decodes_with_the_message_layout() -> None:
    msg = mav.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.0, 0.0, 0.0)
    layout = mav.MAVLink_local_position_ned_message.unpacker
    for version in ("v1", "v2", "v2-signed"):
        s = _encode(msg, version, 7, 1, 9)
        payload = frame_payload(s.frame)
        if version != "v1":
            assert len(payload) == 16  # trailing zero velocities trimmed
        values = layout.unpack(payload.ljust(layout.size, b"\0"))
        assert values == (1234, 1.5, -2.25, -10.0, 0.0, 0.0, 0.0)
        assert f32(values[2]) == -2.25


def test_target_system_read_from_v1_and_v2_payloads() -> None:
    cmd = mav.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    to_all = mav.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    for version in ("v1", "v2", "v2-signed"):
        assert frame_target_system(_encode(cmd, version, 245, 190, 0).frame) == 42
        # MAVLink 2 trims the zero target off the payload: a target beyond it is 0
        assert frame_target_system(_encode(to_all, version, 245, 190, 0).frame) == 0
        assert frame_target_system(_encode(hb, version, 245, 190, 0).frame) is None
    two = _encode(hb, "v2", 245, 190, 0).frame + _encode(cmd, "v1", 245, 190, 1).frame
    spans, _, _ = split_frames(two)
    assert [frame_target_system(two, a) for a, _ in spans] == [None, 42]
