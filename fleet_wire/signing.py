"""MAVLink 2 message signing: the fleet key, signing outgoing frames, verifying incoming ones.

The MAVLink signing scheme (mavlink.io, "Message Signing"): a MAVLink 2 frame with incompat
flag 0x01 carries a 13-byte signature block after its CRC:

    link_id (1 byte) | timestamp (6 bytes, little-endian) | signature (6 bytes)

- the timestamp counts 10 us since 2015-01-01 00:00:00 UTC (`signing_timestamp`) and must
  grow strictly along each *stream*, a stream being one (system id, component id, link id);
- the signature is the first 6 bytes of SHA-256(secret_key + frame[:-6]), i.e. over the
  whole frame (magic to CRC, the signed flag set) plus the link id and the timestamp;
- a receiver accepts a signed frame when its signature matches and its timestamp is newer
  than the last one accepted on its stream; a stream it has never seen is accepted only if
  its timestamp is no more than one minute behind the receiver's own timestamp (the largest
  of its clock and every timestamp it accepted).

`FrameSigner` signs frames built by any encoder (it sets the flag, so it recomputes the CRC,
and stamps strictly increasing timestamps from the wall clock: never simulated time, so
that they stay monotonic across runs). `SignatureVerifier` judges frames; unlike stock
pymavlink (2.4.x `MAVLink.check_signature` stores a stream's timestamp *before* it checks
the signature, so one forged frame with a far-future timestamp makes every genuine frame of
that stream look replayed) it changes no state for a frame whose signature fails.

**On the bus** (`SignatureVerifier.verify_on_key`): every frame on
`cdf/mav/<k>/in` is signed with link id k (the ground station signs each key's copy of a
broadcast anew, so every (sender, key) pair is its own stream, in order on its key), and every
frame on `cdf/mav/<s>/out` by vehicle s itself (system id s) with link id `OUT_LINK_ID` (0).
A receiver refuses a verified frame found on another key than its link id and sender say
(`MISPLACED`): a genuine frame copied to another vehicle's key is not a new stream there.

The key is 32 bytes (`SigningKey`), kept in a file readable by its owner only
(`write_key_file`, `read_key_file`; 64 hex digits). It is never printed: `repr` and `str`
show a fingerprint (`SigningKey.key_id`, 8 hex digits of a hash), which is what logs may
name.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import fastcrc

from fleet_wire.decoder import LAYOUTS
from fleet_wire.errors import FleetWireError
from fleet_wire.private_file import PrivateFileError, read_private_file

__all__ = [
    "KEY_BYTES",
    "MISPLACED",
    "NEW_STREAM_WINDOW",
    "OUT_LINK_ID",
    "SIGNING_EPOCH_UNIX_S",
    "VERDICTS",
    "FrameSigner",
    "SignatureVerifier",
    "SigningError",
    "SigningKey",
    "default_key_path",
    "read_key_file",
    "signing_timestamp",
    "strip_signature",
    "write_key_file",
]

KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01 00:00:00 UTC, the signing timestamps' origin (Unix seconds)."""
TIMESTAMP_PER_S = 100_000
"""Signing timestamp units per second (10 us)."""
NEW_STREAM_WINDOW = 60 * TIMESTAMP_PER_S
"""How far behind the receiver's timestamp a new stream's first frame may be (one minute)."""
SIGNATURE_BYTES = 13
MAX_TIMESTAMP = (1 << 48) - 1

OK = "ok"
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAYED = "replayed"
STALE_STREAM = "stale_stream"
NOT_A_FRAME = "not_a_frame"
MISPLACED = "misplaced"
VERDICTS = (OK, UNSIGNED, BAD_SIGNATURE, REPLAYED, STALE_STREAM, NOT_A_FRAME, MISPLACED)
"""What `SignatureVerifier.verify` says of a frame: accepted; no signature (or MAVLink 1);
signature wrong (forged, tampered, another key); timestamp not newer than the stream's
last (a replay, on any link); a new stream more than a minute old; too short to be one;
genuine but on a bus key its link id or sender does not belong to (`verify_on_key`)."""

OUT_LINK_ID = 0
"""Link id of the frames a vehicle signs for its own `cdf/mav/<sysid>/out` key."""

_IFLAG_SIGNED = 0x01
_HEADER_BYTES = 10
_TIMESTAMP = struct.Struct("<Q")
_crc16 = fastcrc.crc16.mcrf4xx


class SigningError(FleetWireError):
    """A key, key file or frame that cannot be used for signing (one line, names the what)."""


@dataclass(frozen=True)
class SigningKey:
    """The fleet's 32-byte MAVLink signing secret. repr/str show only `key_id`."""

    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.secret, bytes) or len(self.secret) != KEY_BYTES:
            n = len(self.secret) if isinstance(self.secret, (bytes, bytearray)) else "?"
            raise SigningError(f"signing key: must be {KEY_BYTES} bytes, got {n}")

    @classmethod
    def generate(cls) -> SigningKey:
        """A new random key (the operating system's CSPRNG)."""
        return cls(secrets.token_bytes(KEY_BYTES))

    @property
    def key_id(self) -> str:
        """8 hex digits naming the key in logs (a hash: it reveals nothing of the secret)."""
        return hashlib.sha256(b"cdf-signing-key-id\0" + self.secret).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SigningKey(key_id={self.key_id})"

    __str__ = __repr__


def default_key_path() -> Path:
    """Where `python -m ground_station keygen` puts the fleet key unless told otherwise:
    $XDG_CONFIG_HOME/cdf/fleet.key (~/.config/cdf/fleet.key), outside every run folder."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "cdf" / "fleet.key"


def write_key_file(path: Path, key: SigningKey) -> None:
    """Write `key` to a new file at `path` (64 hex digits and a newline), mode 0600.

    Refuses to overwrite an existing file (a fleet's key is replaced on purpose, by
    removing the old file first): SigningError. A missing parent folder is created, mode
    0700."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise SigningError(
            f"key file: cannot create folder {str(path.parent)!r}: {exc.strerror}"
        ) from None
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SigningError(
            f"key file: {str(path)!r} exists (remove it to replace the key)"
        ) from None
    except OSError as exc:
        raise SigningError(f"key file: cannot create {str(path)!r}: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(fd, (key.secret.hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)


def read_key_file(path: Path) -> SigningKey:
    """The key in `path` (written by `write_key_file`). Refused (SigningError) when the file
    is missing, readable or writable by anyone but its owner (as ssh does for its keys), or
    not 64 hex digits."""
    try:
        raw = read_private_file(path, 4096)
    except PrivateFileError as exc:
        raise SigningError(f"key file: {exc}") from None
    text = raw.decode("ascii", errors="replace").strip()
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        secret = b""
    if len(secret) != KEY_BYTES:
        raise SigningError(
            f"key file: {str(path)!r} must hold {2 * KEY_BYTES} hex digits "
            f"({KEY_BYTES} bytes), it does not"
        )
    return SigningKey(secret)


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time (s)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_PER_S))


def _frame_crc(head_and_payload: bytes | bytearray | memoryview, message_id: int) -> bytes:
    layout = LAYOUTS.get(message_id)
    if layout is None:
        raise SigningError(f"frame: message id {message_id} is not in the dialect")
    return struct.pack("<H", _crc16(layout.crc_extra, _crc16(bytes(head_and_payload[1:]))))


SETUP_SIGNING_ID = 256
"""MAVLink message id of SETUP_SIGNING (its payload carries a signing key in clear)."""
_SECRET_SLICE = slice(_HEADER_BYTES + 10, _HEADER_BYTES + 10 + KEY_BYTES)
"""Where SETUP_SIGNING's secret_key sits in a MAVLink 2 frame (payload in wire order:
initial_timestamp u64, target_system u8, target_component u8, secret_key u8[32])."""


def redact_setup_signing(frame: bytes | bytearray | memoryview) -> bytes:
    """A MAVLink 2 SETUP_SIGNING frame with its secret zeroed and its CRC recomputed (so it
    still frames, for a record's readers); its signature, if any, no longer verifies. Any
    other frame is returned unchanged."""
    data = bytes(frame)
    if len(data) < _HEADER_BYTES + 2 or data[0] != 0xFD:
        return data
    if int.from_bytes(data[7:10], "little") != SETUP_SIGNING_ID:
        return data
    end = _HEADER_BYTES + data[1]  # the payload's end (a trimmed payload is shorter)
    body = bytearray(data[:end])
    zeros = max(0, min(end, _SECRET_SLICE.stop) - _SECRET_SLICE.start)
    body[_SECRET_SLICE.start : _SECRET_SLICE.start + zeros] = bytes(zeros)
    return bytes(body) + _frame_crc(body, SETUP_SIGNING_ID) + data[end + 2 :]


def _unsigned_parts(frame: bytes | bytearray | memoryview) -> tuple[bytearray, int]:
    """(header + payload with the signed flag cleared, message id) of a MAVLink 2 frame."""
    if len(frame) < _HEADER_BYTES + 2 or frame[0] != 0xFD:
        raise SigningError("frame: not a MAVLink 2 frame (only those can be signed)")
    n = frame[1]
    body = bytearray(frame[: _HEADER_BYTES + n])
    if len(body) != _HEADER_BYTES + n:
        raise SigningError("frame: shorter than its payload length")
    body[2] &= ~_IFLAG_SIGNED & 0xFF
    message_id = body[7] | (body[8] << 8) | (body[9] << 16)
    return body, message_id


def strip_signature(frame: bytes | bytearray | memoryview) -> bytes:
    """The same frame unsigned: flag cleared, CRC recomputed, signature block dropped (what a
    link layer hands to a parser that does not know the key, such as MAVSDK's)."""
    body, message_id = _unsigned_parts(frame)
    return bytes(body) + _frame_crc(body, message_id)


class FrameSigner:
    """Signs the MAVLink 2 frames one sender sends on one link (`link_id`, 0..255).

    `sign(frame)` takes a whole frame as any encoder built it (unsigned, or signed with
    another key or link: the old block is replaced) and returns it signed. Timestamps come
    from `clock` (Unix seconds, the wall clock) and grow strictly: several frames within
    10 us, or a wall clock stepped back, still get increasing timestamps.
    """

    def __init__(
        self, key: SigningKey, link_id: int = 0, clock: Callable[[], float] = time.time
    ) -> None:
        if not 0 <= link_id <= 255:
            raise SigningError(f"link id: must be 0..255, got {link_id}")
        self._secret = key.secret
        self._link = bytes([link_id])
        self._clock = clock
        self.last_timestamp = 0
        self.signed = 0

    def next_timestamp(self) -> int:
        """The timestamp the next frame gets (and consumes)."""
        t = max(signing_timestamp(self._clock()), self.last_timestamp + 1)
        self.last_timestamp = min(t, MAX_TIMESTAMP)
        return self.last_timestamp

    def sign(self, frame: bytes | bytearray | memoryview, link_id: int | None = None) -> bytes:
        """`frame` signed with the signer's link id, or `link_id` (0..255) for this frame
        (a sender on several links, one timestamp sequence: the ground station's copies of
        a frame for each vehicle's key)."""
        link = self._link if link_id is None else bytes([link_id])
        body, message_id = _unsigned_parts(frame)
        body[2] |= _IFLAG_SIGNED
        signed = bytes(body) + _frame_crc(body, message_id)
        signed += link + _TIMESTAMP.pack(self.next_timestamp())[:6]
        self.signed += 1
        return signed + hashlib.sha256(self._secret + signed).digest()[:6]


@dataclass
class VerifierCounts:
    """Frames judged, by verdict (`VERDICTS`)."""

    by_verdict: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VERDICTS, 0))

    @property
    def rejected(self) -> int:
        return sum(n for v, n in self.by_verdict.items() if v != OK)


class SignatureVerifier:
    """Judges signed frames against one key, with replay protection per stream.

    `verify(frame)` returns a verdict of `VERDICTS` and updates the stream's timestamp only
    for an accepted frame. `clock` (Unix seconds) sets the receiver's own timestamp, which
    a new stream must be within `NEW_STREAM_WINDOW` of.
    """

    def __init__(self, key: SigningKey, clock: Callable[[], float] = time.time) -> None:
        self._secret = key.secret
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._highest = 0
        self.counts = VerifierCounts()

    @property
    def timestamp(self) -> int:
        """The receiver's timestamp: its clock's, or the newest it accepted if later."""
        return max(signing_timestamp(self._clock()), self._highest)

    def stream_timestamp(self, system_id: int, component_id: int, link_id: int) -> int | None:
        """The last accepted timestamp of a stream (None: never seen)."""
        return self._streams.get((system_id, component_id, link_id))

    def verify(self, frame: bytes | bytearray | memoryview) -> str:
        verdict = self._judge(frame)
        self.counts.by_verdict[verdict] += 1
        return verdict

    def verify_on_key(
        self, frame: bytes | bytearray | memoryview, key_sysid: int, direction: str
    ) -> str:
        """`verify`, for a frame read on bus key `cdf/mav/<key_sysid>/<direction>`: on an
        "in" key it must be signed with link id key_sysid, on an "out" key by system
        key_sysid with link id OUT_LINK_ID; else MISPLACED (checked before the timestamp
        is taken, so a misplaced copy changes no stream)."""
        if len(frame) >= _HEADER_BYTES + 2 + SIGNATURE_BYTES and frame[0] == 0xFD:
            link_id = frame[-13]
            if direction == "in":
                misplaced = link_id != key_sysid
            else:
                misplaced = link_id != OUT_LINK_ID or frame[5] != key_sysid
            if misplaced and frame[2] & _IFLAG_SIGNED:
                self.counts.by_verdict[MISPLACED] += 1
                return MISPLACED
        return self.verify(frame)

    def _judge(self, frame: bytes | bytearray | memoryview) -> str:
        if len(frame) < _HEADER_BYTES + 2 or frame[0] != 0xFD:
            return UNSIGNED if len(frame) >= 8 and frame[0] == 0xFE else NOT_A_FRAME
        if not frame[2] & _IFLAG_SIGNED:
            return UNSIGNED
        end = _HEADER_BYTES + frame[1] + 2 + SIGNATURE_BYTES
        if len(frame) != end:
            return NOT_A_FRAME
        data = bytes(frame)
        # the signature first: a frame that fails it changes nothing (pymavlink 2.4.x stores
        # the timestamp before this check, which a forged far-future timestamp poisons)
        if not secrets.compare_digest(
            hashlib.sha256(self._secret + data[:-6]).digest()[:6], data[-6:]
        ):
            return BAD_SIGNATURE
        link_id = data[-13]
        stamp = _TIMESTAMP.unpack(data[-12:-6] + b"\0\0")[0]
        stream = (data[5], data[6], link_id)
        last = self._streams.get(stream)
        if last is not None:
            if stamp <= last:
                return REPLAYED
        elif stamp + NEW_STREAM_WINDOW < self.timestamp:
            return STALE_STREAM
        self._streams[stream] = stamp
        self._highest = max(self._highest, stamp)
        return OK
