"""MAVLink 2 signing in a vehicle process (pure core, no sockets): what the bus shell lets in
and how it signs what it sends (issue 11, the vehicle side).

Once keyed, a vehicle process acts only on frames that are signed with the fleet key, on
the bus key they belong to, and newer than their stream's last (`fleet_wire.signing`, with
`SignatureVerifier.verify_on_key` and the bus rule: on `cdf/mav/<k>/in` signed with link id
k, on `cdf/mav/<s>/out` by system s with link id `OUT_LINK_ID`). That covers everything
that reaches an endpoint from the bus: commands, the mission and fence protocols,
parameters, SET_MESSAGE_INTERVAL, the GCS HEARTBEATs that refresh the link-loss clock, and
the leaders' setpoints the followers track (read on the leaders' out keys). The vehicles
hosted in one process hand each other their messages in memory (`vehicle.host`): that
never crosses the bus and is not judged.

`SignedInput.accept(key_sysid, direction, data)` takes the bytes of one zenoh sample read on
`cdf/mav/<key_sysid>/<direction>` (several frames, or pieces of frames: each key has its
stream in one `WireDecoder`), judges every whole frame ONCE with the process's single
`SignatureVerifier`, and returns the accepted frames, joined, for the host (`receive` or
`receive_peer`, which hands a leader's frames to every follower it has: judging once per
follower would take the second one for a replay). Every frame refused is

- counted by verdict (`dropped`) and by source system id (`dropped_by_source`);
- logged on stderr once per (source sysid, verdict): its verdict, source and bus key, never
  any key material (`SigningKey` itself prints only its `key_id`);
- reported once per source system id as a STATUSTEXT (MAV_SEVERITY_WARNING) by the vehicle
  concerned: the one whose in key carried the first refused frame from that source, or,
  for a frame on a peer's out key (which the process reads for all of its vehicles), every
  hosted vehicle. The text names the first verdict seen, e.g. "unsigned frames from system
  77 dropped" (`NOTICE_TEXT`). `take_notices()` hands them to the shell. A flood sends one
  STATUSTEXT per source at most: the sets are bounded by 256 system ids.

Bytes that are no frame at all (garbage, a bad CRC: the decoder's invalid candidates) have
no source: they are counted under "not_a_frame" only.

**Signing.** `sign(sysid, frame)` signs what hosted vehicle `sysid` sends, with link id
`OUT_LINK_ID` and wall-clock timestamps (`FrameSigner`). One signer per hosted vehicle:
each vehicle is its own stream (sysid, component 1, link 0), so each has its own strictly
increasing timestamps, as a real autopilot would, and a process of 18 vehicles does not run
one counter 18 times as fast (a counter that outruns the wall clock by more than a minute
would make receivers take new streams for stale ones).

**Key rotation (SETUP_SIGNING, id 256).** Acted on only in an accepted frame on the in key
of a hosted vehicle, sent by the ground station (`GCS_SYSTEM_ID`) and addressed to that
vehicle (target_system = the key's sysid). It applies **process-wide, at once**: the fleet
has one key, so the process switches its verifier and every hosted vehicle's signer to the
new key (signers keep their timestamps, and start no lower than the message's
initial_timestamp). A ground station rotating a fleet sends SETUP_SIGNING to every vehicle
(each signed with the old key), so the copies addressed to the process's other vehicles
arrive signed with the key just replaced: a SETUP_SIGNING that fails the current key but
passes the previous one and carries the current key is a repeat, consumed without a word
(`setup_signing_repeats`); any other frame signed with the previous key is refused
(bad_signature). A SETUP_SIGNING that is refused (unsigned, forged...) is dropped like any
other frame; one that is genuine but from another system, on a peer's key, or addressed to
another vehicle is dropped and counted (`setup_signing_refused`). SETUP_SIGNING never
reaches an endpoint. The new key is never logged: the log line names its `key_id`.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence

from fleet_wire.decoder import WireDecoder
from fleet_wire.ids import GCS_SYSTEM_ID
from fleet_wire.signing import (
    BAD_SIGNATURE,
    MAX_TIMESTAMP,
    NOT_A_FRAME,
    OK,
    OUT_LINK_ID,
    FrameSigner,
    SignatureVerifier,
    SigningKey,
)

__all__ = ["NOTICE_TEXT", "SETUP_SIGNING_ID", "SignedInput"]

SETUP_SIGNING_ID = 256
"""MAVLink message id of SETUP_SIGNING."""

NOTICE_TEXT = {
    "unsigned": "unsigned frames from system {} dropped",
    "bad_signature": "badly signed frames from system {} dropped",
    "replayed": "replayed frames from system {} dropped",
    "stale_stream": "stale signed frames from system {} dropped",
    "not_a_frame": "malformed frames from system {} dropped",
    "misplaced": "misplaced frames from system {} dropped",
}
"""The STATUSTEXT sent once per source system id, by the first verdict (at most 50 chars)."""

_WANTED = frozenset({SETUP_SIGNING_ID})
_GCS_ONLY_REFUSED = "setup_signing_refused"
_REPEATS = "setup_signing_repeats"


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class SignedInput:
    """The signing state of one vehicle process (see the module docstring).

    key: the fleet key; hosted: the process's vehicles' system ids; name: the process's
    name in log lines; clock: wall time (Unix s) for the verifier and signers; log: where the
    one-line warnings go (stderr).
    """

    def __init__(
        self,
        key: SigningKey,
        hosted: Sequence[int],
        *,
        name: str = "vehicles",
        clock: Callable[[], float] = time.time,
        log: Callable[[str], None] = _stderr,
    ) -> None:
        self._hosted = tuple(hosted)
        self._name = name
        self._clock = clock
        self._log = log
        self._wire = WireDecoder()
        self._key = key
        self._verifier = SignatureVerifier(key, clock)
        self._previous: SignatureVerifier | None = None
        self._signers = {s: FrameSigner(key, OUT_LINK_ID, clock) for s in self._hosted}
        self.dropped: Counter[str] = Counter()
        """Frames refused, by verdict (`fleet_wire.signing.VERDICTS`), and SETUP_SIGNING
        refused or repeated ("setup_signing_refused", "setup_signing_repeats")."""
        self.dropped_by_source: Counter[int] = Counter()
        """Frames refused (signature verdicts), by source system id."""
        self.accepted = 0
        """Frames accepted: handed on to the host, or a SETUP_SIGNING acted on."""
        self.key_rotations = 0
        self._logged: set[tuple[int, str]] = set()
        self._reported: set[int] = set()
        self._notices: list[tuple[int, str]] = []

    @property
    def key_id(self) -> str:
        """The current key's fingerprint (what logs may name)."""
        return self._key.key_id

    @property
    def signed(self) -> int:
        """Frames signed so far, every hosted vehicle together."""
        return sum(s.signed for s in self._signers.values())

    # --- outgoing ----------------------------------------------------------------------------

    def sign(self, sysid: int, frame: bytes) -> bytes:
        """Hosted vehicle `sysid`'s frame, signed (link id OUT_LINK_ID)."""
        return self._signers[sysid].sign(frame)

    # --- incoming ----------------------------------------------------------------------------

    def accept(self, key_sysid: int, direction: str, data: bytes) -> bytes:
        """The accepted whole frames of a sample read on `cdf/mav/<key_sysid>/<direction>`
        ("in" or "out"), joined; the rest is dropped, counted, logged and noticed."""
        wire = self._wire
        invalid = wire.counts.invalid
        buffer, frames = wire.frames((key_sysid, direction), data, _WANTED)
        bad = wire.counts.invalid - invalid
        if bad:
            self.dropped[NOT_A_FRAME] += bad
        out: list[bytes] = []
        for f in frames:
            frame = buffer[f.start : f.end]
            verdict = self._verifier.verify_on_key(frame, key_sysid, direction)
            if f.message_id == SETUP_SIGNING_ID:
                self._setup_signing(frame, f.system_id, f.fields, key_sysid, direction, verdict)
            elif verdict == OK:
                self.accepted += 1
                out.append(frame)
            else:
                self._drop(f.system_id, verdict, key_sysid, direction)
        return b"".join(out)

    def take_notices(self) -> list[tuple[int, str]]:
        """(hosted sysid, text) of the STATUSTEXTs due since the last call (severity
        WARNING), each to be sent by that vehicle."""
        notices, self._notices = self._notices, []
        return notices

    def _drop(self, source: int, verdict: str, key_sysid: int, direction: str) -> None:
        self.dropped[verdict] += 1
        self.dropped_by_source[source] += 1
        if (source, verdict) not in self._logged:
            self._logged.add((source, verdict))
            self._log(
                f"warning: {self._name}: dropped {verdict} frames from system {source} "
                f"on cdf/mav/{key_sysid}/{direction} (the first; all are counted)"
            )
        if source not in self._reported:
            self._reported.add(source)
            concerned = [key_sysid] if direction == "in" else list(self._hosted)
            text = NOTICE_TEXT[verdict].format(source)
            self._notices += [(s, text) for s in concerned if s in self._signers]

    def _setup_signing(
        self,
        frame: bytes,
        source: int,
        fields: tuple[object, ...] | None,
        key_sysid: int,
        direction: str,
        verdict: str,
    ) -> None:
        assert fields is not None  # asked for (_WANTED)
        initial_timestamp, target_system, _target_component, secret = fields
        assert isinstance(secret, tuple) and isinstance(initial_timestamp, int)
        previous = self._previous
        if (
            verdict == BAD_SIGNATURE
            and previous is not None
            and bytes(secret) == self._key.secret
            and previous.verify_on_key(frame, key_sysid, direction) == OK
        ):
            self.dropped[_REPEATS] += 1  # the rotation already made, for another vehicle
            return
        if verdict != OK:
            self._drop(source, verdict, key_sysid, direction)
            return
        if (
            direction != "in"
            or source != GCS_SYSTEM_ID
            or target_system != key_sysid
            or key_sysid not in self._signers
        ):
            self.dropped[_GCS_ONLY_REFUSED] += 1
            if (source, _GCS_ONLY_REFUSED) not in self._logged:
                self._logged.add((source, _GCS_ONLY_REFUSED))
                self._log(
                    f"warning: {self._name}: ignored a signed SETUP_SIGNING from system "
                    f"{source} on cdf/mav/{key_sysid}/{direction} (only the ground station's, "
                    "addressed to the vehicle of its key, is acted on)"
                )
            return
        self.accepted += 1
        self._rotate(SigningKey(bytes(secret)), initial_timestamp, key_sysid)

    def _rotate(self, key: SigningKey, initial_timestamp: int, by_sysid: int) -> None:
        if key.secret == self._key.secret:
            return  # already in use: nothing to change (the stream states stay)
        old = self._key.key_id
        self._previous = self._verifier
        self._key = key
        self._verifier = SignatureVerifier(key, self._clock)
        for sysid, signer in list(self._signers.items()):
            new = FrameSigner(key, OUT_LINK_ID, self._clock)
            new.last_timestamp = max(signer.last_timestamp, min(initial_timestamp, MAX_TIMESTAMP))
            new.signed = signer.signed
            self._signers[sysid] = new
        self.key_rotations += 1
        self._log(
            f"info: {self._name}: signing key {old} replaced by {key.key_id} "
            f"(SETUP_SIGNING for vehicle {by_sysid}, every hosted vehicle switched)"
        )
