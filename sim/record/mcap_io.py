"""MCAP writing and reading for the flight record (writer core + a recovering reader).

**Writer.** `RecordWriter` wraps `mcap.writer.Writer` for a recorder that may be killed at
any moment. Messages go into chunks of at most about `chunk_size_bytes` (mcap closes a chunk
once its uncompressed size passes the limit) and, at least every `flush_interval_ns` of wall
time (judged from the publish times it is given, or from `maybe_flush(now)` when idle), the
chunk in progress is closed and written and the stream flushed (`Writer.flush()`): the file
on disk then ends with complete chunks and their message indexes. No fsync (the page cache
survives a killed process; a machine crash is another matter). A clean `finish()` writes the
data end, the summary (schemas, channels, statistics, chunk/attachment/metadata indexes)
and the footer, so the file is a normal indexed MCAP. The core does no I/O of its own beyond
writing to the stream it is given: the caller passes every message as
(topic, log_time_ns, publish_time_ns, data) after declaring the topic's channel once.

**Reader.** A file whose writer was killed has no summary or footer, and may end in the
middle of a record: `mcap.reader.make_reader(...).iter_messages()` (the seeking reader)
fails on it. `read_record(path)` first walks the record framing (opcode, length) to find the
end of the last complete record, then runs mcap's `StreamReader` over that prefix only (with
chunk CRCs checked) and stops quietly at the first record it cannot read: it returns every
message of every complete chunk, in file order, and never raises on a truncated tail.

**Time base.** A flight record's log times are the run's epoch (UTC wall time in ns at the
start of the run, decided once per run and recorded as `epoch_ns` in the `run` metadata
record) plus simulated time, so that viewers show real dates and every file of a run shares
one timeline. A reader gets simulated time back as log_time - epoch (`run_epoch_ns`,
`RecoveredRecord.epoch_ns` and `sim_time_ns`; a record without an epoch has 0).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from sim.errors import SimError
from sim.record.topics import ChannelSpec

MCAP_MAGIC = b"\x89MCAP0\r\n"
DEFAULT_CHUNK_SIZE_BYTES = 256 * 1024
DEFAULT_FLUSH_INTERVAL_NS = 1_000_000_000
PROFILE = "cdf"
"""The MCAP header's profile: the project's own (raw MAVLink 2, protobuf and JSON channels)."""

_RECORD_PREFIX = struct.Struct("<BQ")


class McapFileError(SimError, ValueError):
    """A file that is not an MCAP file at all (a truncated one is not an error)."""


@dataclass(frozen=True)
class WriterConfig:
    """chunk_size_bytes: close a chunk past this size; flush_interval_ns: wall time between
    flushes (ns); compression: "zstd", "lz4" or "none"."""

    chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES
    flush_interval_ns: int = DEFAULT_FLUSH_INTERVAL_NS
    compression: str = "zstd"

    def __post_init__(self) -> None:
        if self.chunk_size_bytes < 1:
            raise ValueError(f"chunk_size_bytes must be >= 1, got {self.chunk_size_bytes}")
        if self.flush_interval_ns < 0:
            raise ValueError(f"flush_interval_ns must be >= 0, got {self.flush_interval_ns}")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be zstd, lz4 or none, got {self.compression!r}")


_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class RecordWriter:
    """Channels by topic, bounded chunks, a flush every interval, summary on finish."""

    def __init__(self, stream: IO[bytes], config: WriterConfig | None = None) -> None:
        self.config = config if config is not None else WriterConfig()
        self._stream = stream
        self._writer = Writer(
            stream,
            chunk_size=self.config.chunk_size_bytes,
            compression=_COMPRESSION[self.config.compression],
        )
        self._writer.start(profile=PROFILE, library="cdflight sim.record.mcap_io")
        self._channels: dict[str, int] = {}
        self._schemas: dict[tuple[str, bytes], int] = {}
        self._sequence: dict[int, int] = {}
        self._last_flush_ns: int | None = None
        self.messages = 0
        self.flushes = 0
        self.finished = False

    def has_channel(self, topic: str) -> bool:
        return topic in self._channels

    def declare(self, spec: ChannelSpec) -> int:
        """Register the channel of `spec.topic` (and its schema) once; returns its id."""
        channel_id = self._channels.get(spec.topic)
        if channel_id is not None:
            return channel_id
        schema_id = 0
        if spec.schema_name:
            key = (spec.schema_name, spec.schema_data)
            schema_id = self._schemas.get(key, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data
                )
                self._schemas[key] = schema_id
        channel_id = self._writer.register_channel(spec.topic, spec.message_encoding, schema_id)
        self._channels[spec.topic] = channel_id
        self._sequence[channel_id] = 0
        return channel_id

    def write(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        """Append one message to the declared channel `topic` (KeyError if undeclared)."""
        channel_id = self._channels[topic]
        sequence = self._sequence[channel_id] = self._sequence[channel_id] + 1
        self._writer.add_message(
            channel_id, log_time_ns, data, publish_time_ns, sequence=sequence & 0xFFFFFFFF
        )
        self.messages += 1
        self.maybe_flush(publish_time_ns)

    def maybe_flush(self, now_wall_ns: int) -> bool:
        """Flush if the interval has passed since the last flush (the first call starts it)."""
        if self._last_flush_ns is None:
            self._last_flush_ns = now_wall_ns
            return False
        if now_wall_ns - self._last_flush_ns < self.config.flush_interval_ns:
            return False
        self.flush(now_wall_ns)
        return True

    def flush(self, now_wall_ns: int | None = None) -> None:
        """Close the chunk in progress, write it and flush the stream."""
        self._writer.flush()  # type: ignore[no-untyped-call]
        self.flushes += 1
        if now_wall_ns is not None:
            self._last_flush_ns = now_wall_ns

    def attach(
        self, name: str, media_type: str, data: bytes, log_time_ns: int, create_time_ns: int = 0
    ) -> None:
        self._writer.add_attachment(create_time_ns, log_time_ns, name, media_type, data)

    def metadata(self, name: str, values: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, dict(values))

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer, and flush (idempotent)."""
        if not self.finished:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._stream.flush()
            self.finished = True


# ---- the recovering reader ---------------------------------------------------------------


@dataclass(frozen=True)
class RecordedMessage:
    """One message of a record, with its channel's topic and encodings."""

    topic: str
    message_encoding: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class RecoveredRecord:
    """What `read_record` could read: messages (file order), attachments by name, metadata by
    name; complete: the footer was reached (a cleanly finished file)."""

    messages: tuple[RecordedMessage, ...]
    attachments: Mapping[str, bytes] = field(default_factory=dict)
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    complete: bool = False

    @property
    def epoch_ns(self) -> int:
        """The run's epoch (`run_epoch_ns` of the file's metadata)."""
        return run_epoch_ns(self.metadata)

    def sim_time_ns(self, message: RecordedMessage) -> int:
        """A message's simulated time: its log time minus the run's epoch (ns)."""
        return message.log_time_ns - self.epoch_ns


EPOCH_KEY = "epoch_ns"
"""The key of the run's epoch in the `run` metadata record (decimal ns since the Unix epoch)."""


def run_epoch_ns(metadata: Mapping[str, Mapping[str, str]]) -> int:
    """The run's epoch (ns since the Unix epoch, UTC) of a record's metadata: every log time
    is epoch + simulated ns since the run's start. 0 for a record without one (written
    before the epoch was recorded: its log times are simulated time). McapFileError if the
    value is not a non-negative integer."""
    text = metadata.get("run", {}).get(EPOCH_KEY)
    if text is None:
        return 0
    try:
        epoch = int(text)
    except ValueError:
        raise McapFileError(f"metadata run.{EPOCH_KEY}: not an integer ({text!r})") from None
    if epoch < 0:
        raise McapFileError(f"metadata run.{EPOCH_KEY}: negative ({epoch})")
    return epoch


def complete_prefix_bytes(stream: IO[bytes], size: int) -> int:
    """Length of the file prefix made of the magic and whole records (walks the framing)."""
    stream.seek(0)
    head = stream.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC[: len(head)]:
        raise McapFileError("not an MCAP file (bad magic)")
    if len(head) < len(MCAP_MAGIC):
        return 0
    offset = len(MCAP_MAGIC)
    while offset + _RECORD_PREFIX.size <= size:
        stream.seek(offset)
        _, length = _RECORD_PREFIX.unpack(stream.read(_RECORD_PREFIX.size))
        end = offset + _RECORD_PREFIX.size + length
        if end > size:
            break
        offset = end
    return offset


class _Bounded:
    """A read-only view of the first `limit` bytes of a stream (all StreamReader calls is
    `read(n)`)."""

    def __init__(self, stream: IO[bytes], limit: int) -> None:
        self._stream = stream
        self._left = limit
        stream.seek(0)

    def read(self, size: int = -1) -> bytes:
        n = self._left if size < 0 else min(size, self._left)
        data = self._stream.read(n) if n > 0 else b""
        self._left -= len(data)
        return data


def iter_records(path: str | Path) -> Iterator[Any]:
    """mcap records of the complete prefix of `path`, stopping quietly at a damaged tail."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        end = complete_prefix_bytes(f, size)
        if end == 0:
            return
        reader = StreamReader(cast(IO[bytes], _Bounded(f, end)), validate_crcs=True)
        try:
            yield from reader.records
        except (McapError, EOFError, struct.error, ValueError, UnicodeDecodeError):
            return  # truncated or damaged after the last whole chunk
        except Exception as exc:  # zstd / lz4 decompression errors have their own types
            if type(exc).__module__.split(".")[0] not in ("zstandard", "lz4", "_zstd"):
                raise
            return


def read_record(path: str | Path) -> RecoveredRecord:
    """Every readable message, attachment and metadata record of an MCAP file (see module)."""
    schemas: dict[int, str] = {0: ""}
    channels: dict[int, Channel] = {}
    messages: list[RecordedMessage] = []
    attachments: dict[str, bytes] = {}
    metadata: dict[str, Mapping[str, str]] = {}
    complete = False
    for record in iter_records(path):
        if isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None:
                continue
            messages.append(
                RecordedMessage(
                    ch.topic,
                    ch.message_encoding,
                    schemas.get(ch.schema_id, ""),
                    record.log_time,
                    record.publish_time,
                    record.sequence,
                    record.data,
                )
            )
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record.name)
        elif isinstance(record, Attachment):
            attachments[record.name] = record.data
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif type(record).__name__ == "Footer":
            complete = True
    return RecoveredRecord(tuple(messages), attachments, metadata, complete)


def read_messages(path: str | Path) -> list[RecordedMessage]:
    """Every message up to the last complete chunk, in file order (see `read_record`)."""
    return list(read_record(path).messages)
