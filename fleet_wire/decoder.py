"""The one validating MAVLink decoder of the fleet's bus readers.

Every process that reads MAVLink off the bus without being a MAVLink endpoint itself (the
recorder, the rerun view, the launcher's telemetry, the ground station's link in front of
MAVSDK, the UDP bridge) frames and decodes with this module, so that there is one place where
bytes from the wire are judged. A bus key or a socket carries any bytes at all: whole frames
from the fleet's encoders, but also garbage, truncated or oversized frames, frames with a bad
checksum or of unknown message ids, MAVLink 1 frames, pieces of frames cut anywhere. None of
that may raise; what is invalid is skipped and counted (`DecodeCounts`).

What makes a frame valid (the MAVLink 2 and 1 serialisation rules, as pymavlink applies them):

- MAVLink 2: magic 0xFD, a 10-byte header (payload length, incompat flags, compat flags, seq,
  sysid, compid, 24-bit message id), the payload, a 2-byte CRC-16/MCRF4XX over the header
  (without magic) and the payload followed by the message's CRC_EXTRA byte, and a 13-byte
  signature if incompat flag 0x01 (signed) is set. Any other incompat flag: not a frame (the
  spec has receivers drop it). The payload may be trimmed of trailing zero bytes: it is
  zero-padded to the message's wire size before unpacking.
- MAVLink 1: magic 0xFE, a 6-byte header (length, seq, sysid, compid, 8-bit message id), the
  payload, the CRC as above.
- The message id must be one of the dialect's (`fleet_wire.mavlink.mav`, imported here from
  pymavlink directly: `fleet_wire.mavlink` builds its codec on this module): without its
  CRC_EXTRA the checksum cannot be checked, so an unknown id is not taken for a frame.

Resynchronisation: a candidate frame that fails any rule costs one byte: the scan resumes at
the next magic byte after its first, so a stray 0xFD/0xFE inside garbage cannot swallow the
valid frames that follow it. A candidate cut short at the end of the data is held for the
key's next data (a frame split across samples), unless a complete valid frame starts inside
it: then the candidate was garbage and scanning goes on (nothing valid is held back).

Field values come out of the dialect's own wire layouts (pymavlink's `unpacker` structs and
`ordered_fieldnames`, fields in wire order, i.e. sorted by type size), so they cannot drift
from pymavlink's; a test checks this decoder against pymavlink's parser on every message id
of the dialect. Values are not range-checked here (NaN is a legal float on the wire and means
"unused" in several messages): each consumer checks what it uses.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Container, Hashable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import fastcrc
from pymavlink.dialects.v20 import common as mav  # the dialect `fleet_wire.mavlink` exports

import fleet_wire.protocol_version  # noqa: F401  (registers PROTOCOL_VERSION in the dialect)

__all__ = [
    "LAYOUTS",
    "DecodeCounts",
    "DecodedFrame",
    "MessageLayout",
    "WireDecoder",
    "build_frame",
    "fields_dict",
]

_crc16 = fastcrc.crc16.mcrf4xx
_MAGIC = re.compile(b"[\xfd\xfe]")
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_V1_HEADER = struct.Struct("<BBBBBB")
_CRC = struct.Struct("<H")
MAX_FRAME_BYTES = 10 + 255 + 2 + 13
"""The longest MAVLink frame (a signed MAVLink 2 frame with a 255-byte payload)."""


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """The wire layout of one dialect message, taken from pymavlink's generated class.

    unpacker: little-endian struct of the full payload (extensions included) in wire order;
    field_names: the fields in wire order (what `DecodedFrame.fields` follows);
    array_slices: for messages with non-char array fields, (start, stop) of each field's
    values in the unpacked tuple (None when every field is one value: the flat tuple is
    returned as it is, the fast path); crc_extra: the message's CRC_EXTRA seed byte.
    """

    message_id: int
    name: str
    unpacker: struct.Struct
    field_names: tuple[str, ...]
    crc_extra: bytes
    array_slices: tuple[tuple[int, int], ...] | None

    @property
    def size(self) -> int:
        """Payload bytes of the untrimmed message (extensions included)."""
        return self.unpacker.size


def _layout(message_id: int, cls: Any) -> MessageLayout:
    names = tuple(cls.ordered_fieldnames)
    counts = [
        1 if n == 0 or t == "char" else n
        for n, t in zip(_wire_array_lengths(cls), _wire_types(cls), strict=True)
    ]
    slices: tuple[tuple[int, int], ...] | None = None
    if any(c != 1 for c in counts):
        out: list[tuple[int, int]] = []
        start = 0
        for c in counts:
            out.append((start, start + c))
            start += c
        slices = tuple(out)
    return MessageLayout(
        message_id=message_id,
        name=cls.msgname,
        unpacker=cls.unpacker,
        field_names=names,
        crc_extra=bytes((cls.crc_extra,)),
        array_slices=slices,
    )


def _wire_array_lengths(cls: Any) -> list[int]:
    """Array length of each field in wire order (0 for a single value)."""
    return [int(n) for n in cls.array_lengths]  # pymavlink lists them in wire order


def _wire_types(cls: Any) -> list[str]:
    by_name = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    return [by_name[n] for n in cls.ordered_fieldnames]


LAYOUTS: Mapping[int, MessageLayout] = {
    int(mid): _layout(int(mid), cls) for mid, cls in mav.mavlink_map.items()
}
"""Message id -> wire layout, for every message of the dialect."""


def fields_dict(layout: MessageLayout, fields: tuple[Any, ...]) -> dict[str, Any]:
    """The fields of a decoded frame by name (wire order)."""
    return dict(zip(layout.field_names, fields, strict=True))


class DecodedFrame(NamedTuple):
    """One valid frame: where it lies in the buffer, its header and (if wanted) its fields.

    buffer[start:end] is the frame as sent (header to checksum and signature). fields: the
    payload's values in wire order (`MessageLayout.field_names`; a non-char array field is a
    tuple of its values, a char array raw bytes, NUL padding included), or None when the
    message id was not asked for.
    """

    start: int
    end: int
    version: int
    seq: int
    system_id: int
    component_id: int
    message_id: int
    signed: bool
    fields: tuple[Any, ...] | None


@dataclass
class DecodeCounts:
    """What a decoder has met so far (counts; bytes where named)."""

    frames: int = 0
    """Valid frames returned."""
    bad_crc: int = 0
    """Candidate frames of a known message id whose checksum did not match."""
    unknown_message: int = 0
    """Candidate frames whose message id is not in the dialect."""
    bad_flags: int = 0
    """MAVLink 2 candidates with an incompat flag other than 'signed'."""
    skipped_bytes: int = 0
    """Bytes that belong to no valid frame (garbage, failed candidates)."""

    @property
    def invalid(self) -> int:
        """Candidate frames dropped, every cause together."""
        return self.bad_crc + self.unknown_message + self.bad_flags

    def as_dict(self) -> dict[str, int]:
        """The counts by name (for a stopped line or summary.json)."""
        return {
            "frames": self.frames,
            "bad_crc": self.bad_crc,
            "unknown_message": self.unknown_message,
            "bad_flags": self.bad_flags,
            "skipped_bytes": self.skipped_bytes,
        }

    def line(self) -> str:
        """One line for a process's stopped line."""
        return (
            f"{self.frames} valid frames, {self.invalid} invalid dropped ({self.bad_crc} bad "
            f"CRC, {self.unknown_message} unknown id, {self.bad_flags} bad flags), "
            f"{self.skipped_bytes} bytes skipped"
        )


class WireDecoder:
    """Validated frames out of byte streams that arrive in pieces, one stream per key.

    `frames(key, data, wanted)` joins the key's held partial frame with `data`, returns the
    buffer and every valid frame completed in it (fields unpacked for message ids in
    `wanted`), and holds a partial frame at the end for the key's next data. Streams of
    different keys never mix. Nothing raises: invalid bytes are skipped and counted in
    `counts`. At most `MAX_FRAME_BYTES - 1` bytes are held per key.
    """

    def __init__(self) -> None:
        self.counts = DecodeCounts()
        self._tails: dict[Hashable, bytes] = {}

    def pending_bytes(self, key: Hashable) -> int:
        """Bytes of `key`'s partial frame, held for its next data."""
        return len(self._tails.get(key, b""))

    def frames(
        self, key: Hashable, data: bytes, wanted: Container[int] = ()
    ) -> tuple[bytes, list[DecodedFrame]]:
        """(buffer, frames): the key's held bytes and `data` joined, and its valid frames."""
        tails = self._tails
        if tails:
            tail = tails.pop(key, None)
            if tail:
                data = tail + data
        found, rest = self._scan(data, wanted, probe=False)
        if rest < len(data):
            tails[key] = data[rest:]
        return data, found

    def frame_bytes(self, key: Hashable, data: bytes) -> list[bytes]:
        """The valid frames completed by `data` (and the key's held bytes), as bytes."""
        buffer, found = self.frames(key, data)
        return [buffer[f.start : f.end] for f in found]

    # The scan is the hot path of every bus reader: locals for globals, literals for header
    # sizes (MAVLink 2: header 10 + CRC 2 (+ signature 13); MAVLink 1: header 6 + CRC 2).
    def _scan(
        self, buf: bytes, wanted: Container[int], probe: bool
    ) -> tuple[list[DecodedFrame], int]:
        """(valid frames, index of the first byte not consumed) of buf.

        probe: only find out whether a complete valid frame is in buf (returns at the first;
        a candidate cut off at the end is skipped, not held; nothing is counted)."""
        counts = self.counts
        layouts = LAYOUTS
        crc16 = _crc16
        crc_at = _CRC.unpack_from
        v2 = _V2_HEADER.unpack_from
        v1 = _V1_HEADER.unpack_from
        found: list[DecodedFrame] = []
        append = found.append
        new = tuple.__new__  # a NamedTuple without its Python-level __new__ (3x faster)
        n = len(buf)
        i = 0
        skipped = 0
        while i < n:
            magic = buf[i]
            if magic != 0xFD and magic != 0xFE:
                m = _MAGIC.search(buf, i)
                j = n if m is None else m.start()
                skipped += j - i
                i = j
                continue
            if magic == 0xFD:
                if i + 10 > n:
                    break  # header cut short: wait for the rest
                _, plen, flags, _, seq, sysid, compid, lo, hi = v2(buf, i)
                msgid = lo | hi << 16
                header = 10
                signed = flags == 1
                if flags and not signed:
                    counts.bad_flags += 1
                    i += 1
                    skipped += 1
                    continue
                end = i + 12 + plen + (13 if signed else 0)
            else:
                if i + 6 > n:
                    break
                _, plen, seq, sysid, compid, msgid = v1(buf, i)
                header = 6
                signed = False
                end = i + 8 + plen
            layout = layouts.get(msgid)
            if layout is None:
                counts.unknown_message += 1
                i += 1
                skipped += 1
                continue
            if end > n:
                if probe or self._valid_frame_within(buf, i + 1, n):
                    counts.bad_crc += 1  # a cut-off candidate with a valid frame inside it
                    i += 1
                    skipped += 1
                    continue
                break  # a frame split across samples: hold it
            crc_end = i + header + plen
            crc = crc16(layout.crc_extra, crc16(buf[i + 1 : crc_end]))
            if crc != crc_at(buf, crc_end)[0]:
                counts.bad_crc += 1
                i += 1
                skipped += 1
                continue
            fields: tuple[Any, ...] | None = None
            if msgid in wanted:
                unpacker = layout.unpacker
                a = i + header
                if plen >= unpacker.size:
                    fields = unpacker.unpack_from(buf, a)
                else:  # MAVLink 2 trims the payload's trailing zeros
                    fields = unpacker.unpack(buf[a : a + plen].ljust(unpacker.size, b"\0"))
                if layout.array_slices is not None:
                    flat = fields
                    fields = tuple(
                        flat[s] if e == s + 1 else flat[s:e] for s, e in layout.array_slices
                    )
            append(
                new(
                    DecodedFrame,
                    (i, end, 2 if header == 10 else 1, seq, sysid, compid, msgid, signed, fields),
                )
            )
            if probe:
                return found, end
            i = end
        if probe:
            return found, i
        counts.skipped_bytes += skipped
        counts.frames += len(found)
        return found, i

    @staticmethod
    def _valid_frame_within(buf: bytes, start: int, n: int) -> bool:
        """Whether a complete, valid frame starts in buf[start:n] (looked for only behind a
        candidate cut off at the end, so at most MAX_FRAME_BYTES bytes are searched)."""
        found, _ = WireDecoder()._scan(buf[start:n], (), probe=True)
        return bool(found)


def build_frame(
    message_id: int,
    payload: bytes,
    *,
    version: int = 2,
    seq: int = 0,
    system_id: int = 1,
    component_id: int = 1,
    signature: bytes | None = None,
) -> bytes:
    """A frame carrying `payload` as is (any length 0..255), with a correct checksum.

    For tests and fuzzing: unlike a dialect message's pack(), the payload is not checked
    against the message's layout, so trimmed, short or oversized payloads can be framed.
    version 2 with `signature` (13 bytes: link id, timestamp, signature) sets the signed
    flag; the signature itself is not computed. The CRC uses the message's CRC_EXTRA when the
    id is in the dialect, else 0.
    """
    if not 0 <= len(payload) <= 255:
        raise ValueError(f"payload must be 0..255 bytes, got {len(payload)}")
    layout = LAYOUTS.get(message_id)
    extra = layout.crc_extra if layout is not None else b"\0"
    if version == 2:
        flags = 0 if signature is None else 1
        header = struct.pack(
            "<BBBBBBBHB",
            0xFD,
            len(payload),
            flags,
            0,
            seq,
            system_id,
            component_id,
            message_id & 0xFFFF,
            message_id >> 16,
        )
    elif version == 1:
        if not 0 <= message_id <= 255:
            raise ValueError(f"a MAVLink 1 message id is 0..255, got {message_id}")
        header = struct.pack(
            "<BBBBBB", 0xFE, len(payload), seq, system_id, component_id, message_id
        )
    else:
        raise ValueError(f"version must be 1 or 2, got {version}")
    body = header + payload
    crc = _crc16(extra, _crc16(body[1:]))
    frame = body + _CRC.pack(crc)
    if version == 2 and signature is not None:
        if len(signature) != 13:
            raise ValueError(f"a signature block is 13 bytes, got {len(signature)}")
        frame += signature
    return frame
