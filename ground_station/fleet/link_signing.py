"""MAVLink 2 signing in the ground station's link layer (issue 11): MAVSDK does not sign.

With the fleet key (`python -m ground_station fly --key-file PATH`) the link layer
(`ground_station.fleet.link.FleetLink`) stands between MAVSDK's one `raw://` connection and
the bus, on the bus rule of `fleet_wire.signing` (`SignatureVerifier.verify_on_key`):

- **uplink** (`UplinkSigner`): every frame MAVSDK sends is signed for the key it is published
  on: the copy for `cdf/mav/<k>/in` gets link id k (a broadcast's copies are each signed
  anew), the moment it is routed, just before it is published. Timestamps come from the wall
  clock and grow strictly across *all* destinations (one signer, the link id set per
  frame), so each (245/190, k) stream is strictly increasing and a broadcast's copies all
  carry distinct timestamps. MAVSDK's own retries re-send unsigned bytes, which are signed
  anew like any frame: old signed bytes are never sent again by the link layer.
- **downlink** (`DownlinkVerifier`): every frame read on `cdf/mav/<s>/out` is judged with
  `verify_on_key(frame, s, "out")` before anything else sees it. Only `OK` frames go on, with
  their signature stripped (`strip_signature`: MAVSDK's parser has no key), to MAVSDK, the
  monitor, the supervision and the status; the others are dropped, counted by verdict and by
  source (the vehicle key they were read on) and named on stderr once per (source, verdict).

**With a lossy link** (`--link-loss`, `ground_station.fleet.link_loss`): the `LossyChannel`
is the radio, so it sits where a radio would be, between the signing and the verifying
ends. Uplink: frames are signed *before* the channel, so a duplicated frame is the exact same
signed bytes twice (a duplicate on a radio is a replay, which the vehicle must refuse) and a
frame held back for reordering arrives with its original timestamp (after a newer frame of
the same stream it is refused as replayed, as MAVLink signing does). Downlink: the channel
acts on the signed frames as read off the bus, and each frame keeps the vehicle key it was
read on through it; the verifier judges what comes out (a radio's duplicate: `replayed`).

The key itself is never logged, counted or written: only its `key_id` fingerprint.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from fleet_wire.bus import parse_vehicle_key
from fleet_wire.decoder import DecodedFrame
from fleet_wire.signing import (
    OK,
    FrameSigner,
    SignatureVerifier,
    SigningError,
    SigningKey,
    strip_signature,
)

__all__ = ["DownlinkVerifier", "UplinkSigner"]


class UplinkSigner:
    """Signs MAVSDK's routed frames for their destination keys (link id = the key's system
    id) with one `FrameSigner`, so timestamps grow strictly across all of them. Not
    thread-safe: the link calls it under its uplink lock."""

    def __init__(self, key: SigningKey, clock: Callable[[], float] = time.time) -> None:
        self._signer = FrameSigner(key, clock=clock)
        self._link_ids: dict[str, int] = {}
        self.signed = 0
        """Frames signed (each key's copy of a broadcast counts once)."""
        self.unsignable = 0
        """Frames MAVSDK sent that cannot be signed (MAVLink 1, unknown id): not sent."""

    def _link_id(self, key: str) -> int:
        link_id = self._link_ids.get(key)
        if link_id is None:
            link_id = self._link_ids[key] = parse_vehicle_key(key)[0]
        return link_id

    def sign(self, key: str, frame: bytes) -> bytes | None:
        """`frame` signed for bus key `key` (`cdf/mav/<k>/in`); None if it cannot be."""
        try:
            signed = self._signer.sign(frame, self._link_id(key))
        except SigningError:
            self.unsignable += 1
            return None
        self.signed += 1
        return signed

    def sign_routed(self, routed: Sequence[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
        """Every (key, frame) of `OutgoingRouter.feed`, signed for its key, in order."""
        out: list[tuple[str, bytes]] = []
        for key, frame in routed:
            signed = self.sign(key, frame)
            if signed is not None:
                out.append((key, signed))
        return out


def _stderr_line(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class DownlinkVerifier:
    """Judges the frames read on the vehicles' `out` keys (the link's feeder thread only).

    `filter(buf, frames, sources)` keeps the `OK` frames, stripped of their signature, in a
    new buffer; `sources` is the system id of the key each frame was read on (one int: all
    of them). Dropped frames are counted (`dropped_by_verdict`, `dropped_by_source`) and the
    first of each (source, verdict) is reported through `log` (one line, no frame bytes)."""

    def __init__(
        self,
        key: SigningKey,
        clock: Callable[[], float] = time.time,
        log: Callable[[str], None] = _stderr_line,
    ) -> None:
        self.key_id = key.key_id
        self.verifier = SignatureVerifier(key, clock)
        self._log = log
        self.dropped_by_source: dict[int, dict[str, int]] = {}

    @property
    def accepted(self) -> int:
        """Frames passed on (the verifier's own count of OK verdicts)."""
        return self.verifier.counts.by_verdict[OK]

    @property
    def dropped_by_verdict(self) -> dict[str, int]:
        """Frames dropped, by verdict (every verdict but OK, zeros included)."""
        return {v: n for v, n in self.verifier.counts.by_verdict.items() if v != OK}

    @property
    def dropped(self) -> int:
        return self.verifier.counts.rejected

    def _drop(self, source: int, verdict: str, system_id: int) -> None:
        per = self.dropped_by_source.get(source)
        if per is None:
            per = self.dropped_by_source[source] = {}
        n = per.get(verdict, 0)
        per[verdict] = n + 1
        if n == 0:
            self._log(
                f"fly: dropping {verdict} frames read on cdf/mav/{source}/out (this one from "
                f"system {system_id}); they are counted in ground_station.json"
            )

    def filter(
        self,
        buf: bytes | bytearray | memoryview,
        frames: Sequence[DecodedFrame],
        sources: int | Sequence[int],
    ) -> tuple[bytes, list[DecodedFrame]]:
        verify = self.verifier.verify_on_key
        origins = [sources] * len(frames) if isinstance(sources, int) else sources
        parts: list[bytes] = []
        out: list[DecodedFrame] = []
        at = 0
        for f, source in zip(frames, origins, strict=True):
            data = buf[f.start : f.end]
            verdict = verify(data, source, "out")
            if verdict != OK:
                self._drop(source, verdict, f.system_id)
                continue
            stripped = strip_signature(data)
            parts.append(stripped)
            n = len(stripped)
            out.append(  # the constructor: about twice as fast as f._replace
                DecodedFrame(
                    at, at + n, f.version, f.seq, f.system_id, f.component_id, f.message_id,
                    False, f.fields,
                )
            )  # fmt: skip
            at += n
        return b"".join(parts), out

    def counts(self) -> dict[str, Any]:
        """For ground_station.json: accepted, dropped by verdict and by source."""
        return {
            "downlink_accepted": self.accepted,
            "downlink_dropped": self.dropped,
            "dropped_by_verdict": self.dropped_by_verdict,
            "dropped_by_source": {
                str(s): dict(v) for s, v in sorted(self.dropped_by_source.items())
            },
        }
