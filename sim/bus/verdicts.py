"""Signing verdicts in the flight record (issue 11): forensics in the raw channels, only the
vehicles' own frames in everything decoded from them.

With the fleet key (`sim run --key-file`, `sim record --key-file`, `sim view --key-file`)
every sample on a vehicle key (`cdf/mav/<k>/in|out`) is judged frame by frame on the bus
rule of `fleet_wire.signing` (`SignatureVerifier.verify_on_key`: on `in/<k>` signed by the
ground station with link id k, on `out/<s>` by vehicle s itself with link id 0):

- the **raw channel keeps the sample unchanged** (every frame, forged or not: the record is
  the evidence);
- a sample with any frame refused gets, just before it in the file, one message on
  `cdf/signing/rejected` (JSON, `cdf.SigningVerdict`): the raw topic, how many whole frames
  the sample completed and, for each refused one, its index among them, the verdict
  (`fleet_wire.signing.VERDICTS`), system, component, message id and sequence number;
- the **decoded channels and the live view** are computed from the accepted frames only
  (`SampleVerdict.genuine`: the sample's accepted whole frames, signatures kept).

`python -m sim replay` has no key. It rebuilds the same view from the raw channels and the
verdicts (`RecordedVerdicts`): it frames every vehicle key's samples in file order with the
same validating decoder the recorder used, so the i-th whole frame of a sample is the same
frame on both sides, and drops those the verdict before the sample names. A record without
the `signing` metadata is replayed as before (nothing judged).

The key itself is never written: the record's `run` metadata names it by its key id. A key
rotation's SETUP_SIGNING carries the *new* key in clear (`ground_station.fleet.key_rotation`);
`redact_setup_signing` blanks that secret in every in-key sample before the recorder writes it, key
or no key (the raw channel then holds the frame with its secret zeroed and its CRC
recomputed, so it still frames; its signature no longer verifies).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fleet_wire.bus import BusKeyError, parse_vehicle_key
from fleet_wire.decoder import WireDecoder
from fleet_wire.signing import (
    OK,
    SETUP_SIGNING_ID,
    SignatureVerifier,
    SigningKey,
    VerifierCounts,
    redact_setup_signing,
)

VERDICT_TOPIC = "cdf/signing/rejected"
VERDICT_SCHEMA: dict[str, Any] = {
    "title": "cdf.SigningVerdict",
    "description": "Frames of one raw vehicle sample refused by MAVLink 2 signing (the raw "
    "sample follows this message on `topic`; `index` counts the sample's whole frames)",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "topic": {"type": "string"},
        "frames": {"type": "integer"},
        "rejected": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "index": {"type": "integer"},
                    "verdict": {"type": "string"},
                    "system_id": {"type": "integer"},
                    "component_id": {"type": "integer"},
                    "message_id": {"type": "integer"},
                    "seq": {"type": "integer"},
                },
            },
        },
    },
}


@dataclass(frozen=True)
class RejectedFrame:
    """One refused frame of a sample: its index among the sample's whole frames, why."""

    index: int
    verdict: str
    system_id: int
    component_id: int
    message_id: int
    seq: int


@dataclass(frozen=True)
class SampleVerdict:
    """A vehicle-key sample judged: its accepted whole frames (bytes, signatures kept), how
    many whole frames it completed, and the refused ones."""

    genuine: bytes
    frames: int
    rejected: tuple[RejectedFrame, ...]


def _vehicle_direction(key: str) -> tuple[int, str] | None:
    try:
        return parse_vehicle_key(key)
    except BusKeyError:
        return None


class SampleVerifier:
    """Judges the frames of vehicle-key samples with the fleet key, in arrival order per key
    (a frame split over two samples is judged with the sample that completes it)."""

    def __init__(self, key: SigningKey) -> None:
        self.key_id = key.key_id
        self._decoder = WireDecoder()
        self._verifier = SignatureVerifier(key)

    @property
    def counts(self) -> VerifierCounts:
        """Frames judged, by verdict."""
        return self._verifier.counts

    def judge(self, key: str, data: bytes) -> SampleVerdict | None:
        """The verdict on a sample of `key`; None if it is not a vehicle key."""
        where = _vehicle_direction(key)
        if where is None:
            return None
        sysid, direction = where
        verify = self._verifier.verify_on_key
        buf, frames = self._decoder.frames(key, data)
        kept: list[bytes] = []
        rejected: list[RejectedFrame] = []
        for i, f in enumerate(frames):
            frame = buf[f.start : f.end]
            verdict = verify(frame, sysid, direction)
            if verdict == OK:
                kept.append(bytes(frame))
            else:
                rejected.append(
                    RejectedFrame(i, verdict, f.system_id, f.component_id, f.message_id, f.seq)
                )
        return SampleVerdict(b"".join(kept), len(frames), tuple(rejected))


_SETUP_SIGNING_ID_BYTES = SETUP_SIGNING_ID.to_bytes(3, "little")


def redact_sample(data: bytes) -> bytes:
    """`data` with the secret of every whole SETUP_SIGNING frame in it zeroed (the frames of
    the sample alone: a rotation's request is one whole frame per sample)."""
    if _SETUP_SIGNING_ID_BYTES not in data:  # the common case: nothing to look at
        return data
    buf, frames = WireDecoder().frames(None, data)
    if not any(f.message_id == SETUP_SIGNING_ID for f in frames):
        return data
    out = bytearray(buf)
    for f in frames:
        if f.message_id == SETUP_SIGNING_ID:
            out[f.start : f.end] = redact_setup_signing(buf[f.start : f.end])
    return bytes(out)


def verdict_json(topic: str, t_ns: int, verdict: SampleVerdict) -> bytes:
    """The `cdf/signing/rejected` message of a sample with refused frames."""
    doc = {
        "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
        "topic": topic,
        "frames": verdict.frames,
        "rejected": [r.__dict__ for r in verdict.rejected],
    }
    return json.dumps(doc, separators=(",", ":")).encode()


class RecordedVerdicts:
    """A keyed record's verdicts applied to its raw samples (replay, no key), in file order:
    `on_verdict(data)` for each `cdf/signing/rejected` message, `genuine(topic, data)` for
    each raw vehicle sample (its whole frames minus those the preceding verdict names). A
    verdict that does not parse is counted (`bad_verdicts`) and names nothing."""

    def __init__(self) -> None:
        self._decoder = WireDecoder()
        self._pending: dict[str, frozenset[int]] = {}
        self.bad_verdicts = 0
        self.dropped_frames = 0

    def on_verdict(self, data: bytes) -> None:
        try:
            doc = json.loads(data)
            topic = str(doc["topic"])
            indices = frozenset(int(r["index"]) for r in doc["rejected"])
        except (ValueError, KeyError, TypeError, RecursionError):
            self.bad_verdicts += 1
            return
        self._pending[topic] = indices

    def genuine(self, topic: str, data: bytes) -> bytes:
        if _vehicle_direction(topic) is None:
            return data
        refused = self._pending.pop(topic, frozenset())
        buf, frames = self._decoder.frames(topic, data)
        kept: Sequence[bytes] = [
            bytes(buf[f.start : f.end]) for i, f in enumerate(frames) if i not in refused
        ]
        self.dropped_frames += len(frames) - len(kept)
        return b"".join(kept)
