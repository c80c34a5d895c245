"""A small streaming ULog writer (the flight-log format of PX4; readers: pyulog, PlotJuggler,
PX4 Flight Review, QGroundControl's log tools).

The format, as specified in PX4's "ULog File Format" (version 1; all values little-endian,
strings without a terminating NUL):

- header, 16 bytes: the magic ``55 4C 6F 67 01 12 35`` ("ULog" and three fixed bytes), the
  format version byte ``01``, and a uint64 timestamp: the start of the log in microseconds.
- then messages, each a 3-byte header (uint16 msg_size: the bytes after the header; uint8
  msg_type, an ASCII letter) and msg_size bytes. The definitions section comes first:

  - ``B`` flag bits, the first message: uint8 compat_flags[8], uint8 incompat_flags[8],
    uint64 appended_offsets[3]. All zero here (no appended data, nothing a reader must know).
  - ``I`` info: uint8 key_len, char key[key_len] = "<type> <name>" (e.g. "char[8] sys_name"),
    then the value's bytes (a string's characters, or the little-endian number).
  - ``F`` format: "<message name>:<type> <field>;<type> <field>;..." where a type is a C type
    (int8_t .. uint64_t, float, double, bool, char), optionally an array ("double[3]"), or the
    name of another format. A logged message's first field is `uint64_t timestamp` (us).
  - ``P`` parameter: as an info message, of type int32_t or float.

  The data section starts with the first ``A`` (or ``L``) message:

  - ``A`` add_logged_message (a subscription): uint8 multi_id, uint16 msg_id, char
    message_name[] (a format's name); msg_id is what data messages refer to.
  - ``D`` data: uint16 msg_id, then the fields of its format, packed (no padding).
  - ``L`` logging (a text line): uint8 log_level (ASCII '0' emergency .. '7' debug, as
    syslog), uint64 timestamp (us), char message[].

The writer is streaming: nothing is kept for a footer, so every prefix of the file that ends
on a message boundary is itself a valid log, and readers stop at a message cut short (pyulog:
"less data than expected. File is most likely cut"). `Topic` builds numpy dtypes for the data
messages of one format so that whole blocks of rows are packed with one `tobytes()`.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
FILE_VERSION = 1
FLAG_BITS_SIZE = 8 + 8 + 3 * 8

# syslog levels, as ULog's logging messages carry them (ASCII digits)
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = (
    ord(c) for c in "01234567"
)  # fmt: skip

_NUMPY_TYPES = {
    "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2",
    "int32_t": "<i4", "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8",
    "float": "<f4", "double": "<f8", "bool": "u1", "char": "S1",
}  # fmt: skip
_STRUCT_CODES = {"int32_t": "<i", "uint32_t": "<I", "int64_t": "<q", "uint64_t": "<Q",
                 "float": "<f", "double": "<d", "uint8_t": "<B", "int8_t": "<b"}  # fmt: skip
_MAX_MESSAGE = 0xFFFF


class ULogError(ValueError):
    """A message that ULog cannot hold (too long, bad type, wrong section)."""


@dataclass(frozen=True)
class Topic:
    """One logged message type: its format name, fields ((C type, name), the first
    `uint64_t timestamp`), and the msg_id of its single subscription (multi_id 0).

    `dtype` is one whole data message (3-byte header, msg_id, the fields) as a packed numpy
    record: fill an array of it (`new_messages`), set the fields, `tobytes()` is the log."""

    name: str
    fields: tuple[tuple[str, str], ...]
    msg_id: int
    dtype: np.dtype = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.fields or self.fields[0] != ("uint64_t", "timestamp"):
            raise ULogError(f"{self.name}: the first field must be 'uint64_t timestamp'")
        parts: list[tuple[str, str] | tuple[str, str, tuple[int, ...]]] = [
            ("_msg_size", "<u2"), ("_msg_type", "u1"), ("_msg_id", "<u2"),
        ]  # fmt: skip
        for ctype, name in self.fields:
            base, count = _split_array(ctype)
            if base not in _NUMPY_TYPES:
                raise ULogError(f"{self.name}.{name}: unknown ULog type {ctype!r}")
            if count:
                parts.append((name, _NUMPY_TYPES[base], (count,)))
            else:
                parts.append((name, _NUMPY_TYPES[base]))
        object.__setattr__(self, "dtype", np.dtype(parts))  # packed: no align
        if self.dtype.itemsize - 3 > _MAX_MESSAGE:
            raise ULogError(f"{self.name}: {self.dtype.itemsize} bytes is too long")

    @property
    def format_text(self) -> str:
        return f"{self.name}:" + "".join(f"{t} {n};" for t, n in self.fields)

    def new_messages(self, shape: int | tuple[int, ...]) -> np.ndarray:
        """Zeroed data messages of this topic, headers filled in."""
        out = np.zeros(shape, dtype=self.dtype)
        out["_msg_size"] = self.dtype.itemsize - 3
        out["_msg_type"] = ord("D")
        out["_msg_id"] = self.msg_id
        return out


def _split_array(ctype: str) -> tuple[str, int]:
    if ctype.endswith("]") and "[" in ctype:
        base, count = ctype[:-1].split("[")
        return base, int(count)
    return ctype, 0


def _message(msg_type: str, payload: bytes) -> bytes:
    if len(payload) > _MAX_MESSAGE:
        raise ULogError(f"a {msg_type!r} message of {len(payload)} bytes is too long")
    return struct.pack("<HB", len(payload), ord(msg_type)) + payload


def _key_value(ctype: str, key: str, value: str | int | float) -> bytes:
    if isinstance(value, str):
        raw = value.encode()
        type_key = f"char[{len(raw)}] {key}".encode()
    else:
        if ctype not in _STRUCT_CODES:
            raise ULogError(f"info {key}: unsupported type {ctype!r}")
        raw = struct.pack(_STRUCT_CODES[ctype], value)
        type_key = f"{ctype} {key}".encode()
    if len(type_key) > 255:
        raise ULogError(f"info key {key!r} is too long")
    return bytes([len(type_key)]) + type_key + raw


class ULogWriter:
    """Writes a ULog to a binary stream: `info`/`parameter`/`add_format` (definitions), then
    `subscribe`, then data (`write_data`, `log_text`). The stream is the caller's (flush and
    close it); the header and flag bits are written by the constructor."""

    def __init__(self, stream: BinaryIO, start_timestamp_us: int = 0) -> None:
        self._stream = stream
        self._in_data = False
        stream.write(MAGIC + bytes([FILE_VERSION]) + struct.pack("<Q", start_timestamp_us))
        stream.write(_message("B", bytes(FLAG_BITS_SIZE)))

    def _definition(self, msg_type: str, payload: bytes) -> None:
        if self._in_data:
            raise ULogError(f"a {msg_type!r} definition after the data section began")
        self._stream.write(_message(msg_type, payload))

    def info(self, key: str, value: str | int | float, ctype: str = "") -> None:
        """An info message: a string (char[n]) or a number of C type `ctype`."""
        self._definition("I", _key_value(ctype, key, value))

    def parameter(self, name: str, value: int | float) -> None:
        """A parameter: int32_t for an int, float for a float (ULog's two parameter types)."""
        ctype = "int32_t" if isinstance(value, int) else "float"
        self._definition("P", _key_value(ctype, name, value))

    def add_format(self, topic: Topic) -> None:
        self._definition("F", topic.format_text.encode())

    def subscribe(self, topic: Topic, multi_id: int = 0) -> None:
        """The add_logged_message of `topic` (begins the data section)."""
        self._in_data = True
        self._stream.write(
            _message("A", struct.pack("<BH", multi_id, topic.msg_id) + topic.name.encode())
        )

    def write_data(self, messages: np.ndarray) -> None:
        """Data messages as built by `Topic.new_messages` (any record dtype made of whole
        messages, e.g. several topics' messages side by side), in array order."""
        if not self._in_data:
            raise ULogError("data before any subscription")
        self._stream.write(np.ascontiguousarray(messages).tobytes())

    def log_text(self, level: int, timestamp_us: int, text: str) -> None:
        """A logging message (a line of text at a syslog level, e.g. `INFO`)."""
        self._in_data = True
        raw = text.encode()[: _MAX_MESSAGE - 9]
        self._stream.write(_message("L", struct.pack("<BQ", level, timestamp_us) + raw))


def frame_dtype(topics: Sequence[Topic]) -> np.dtype:
    """One message of each topic side by side (a packed record with a field per topic)."""
    return np.dtype([(t.name, t.dtype) for t in topics])


def new_frames(topics: Sequence[Topic], shape: int | tuple[int, ...]) -> np.ndarray:
    """Zeroed frames of `frame_dtype(topics)` with every message header filled in."""
    out = np.zeros(shape, dtype=frame_dtype(topics))
    for t in topics:
        sub = out[t.name]
        sub["_msg_size"] = t.dtype.itemsize - 3
        sub["_msg_type"] = ord("D")
        sub["_msg_id"] = t.msg_id
    return out
