"""Rotating the fleet's signing key over the signed link (issue 11, point 1): SETUP_SIGNING.

`python -m ground_station rotate-key --key-file OLD --new-key-file NEW --sysids 1-18` sends
every vehicle a SETUP_SIGNING (id 256) carrying the new key, from the ground station's
system id (245/190), addressed to that vehicle and signed with the key in use on the link
the vehicle obeys (`cdf/mav/<k>/in`, link id k: `fleet_wire.signing`'s bus rule). A vehicle
acts on it only so (`vehicle.signed_input`): every vehicle of its process switches at once,
and then signs what it sends with the new key. That is the confirmation the rotation waits
for: a frame on `cdf/mav/<k>/out` that verifies with the new key. Until then the request is
sent again every `resend_s`; after `timeout_s` the vehicles not confirmed are reported
(exit 1). The old key's file is left as it is: replacing it is the operator's step, once
every vehicle is confirmed.

Between flights only: a ground station flying meanwhile (`fly`) still signs with the old
key, which the vehicles refuse once they have switched.

**The new key travels in clear** (SETUP_SIGNING's payload is the secret itself, as MAVLink
defines it for a trusted link): every subscriber of the vehicles' in keys receives it. On
the authenticated bus (`sim run --bus-auth`) those are the fleet's own roles only; the
recorder blanks the secret of every SETUP_SIGNING before it writes the frame
(`sim.bus.verdicts.redact_setup_signing`), so the key never reaches an MCAP.

`RotationCore` is the pure part (frames out, verdicts in, wall time passed in); `rotate_keys`
is the shell over one zenoh client session.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from fleet_wire.bus import VEHICLE_OUT_ALL, BusKeyError, parse_vehicle_key, vehicle_in_key
from fleet_wire.decoder import WireDecoder
from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import mav
from fleet_wire.signing import (
    MAX_TIMESTAMP,
    OK,
    FrameSigner,
    SignatureVerifier,
    SigningKey,
    signing_timestamp,
)
from ground_station.fleet.errors import FleetError

TARGET_COMPONENT = 1


class KeyRotationError(FleetError):
    """A rotation that cannot start (same key twice, no vehicle)."""


@dataclass(frozen=True)
class RotationConfig:
    """sysids: the vehicles to rotate; resend_s / timeout_s: wall seconds between requests
    to an unconfirmed vehicle, and before giving up on it."""

    sysids: tuple[int, ...]
    resend_s: float = 0.5
    timeout_s: float = 15.0

    def __post_init__(self) -> None:
        if not self.sysids:
            raise KeyRotationError("--sysids: no vehicle to rotate")
        for name in ("resend_s", "timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise KeyRotationError(f"{name}: must be a positive number of seconds")


@dataclass
class RotationCore:
    """Who still has to switch, what to send now, and what a vehicle's frame confirms.
    `clock`: the wall clock of the signatures' timestamps (Unix s)."""

    old: SigningKey
    new: SigningKey
    config: RotationConfig
    clock: Callable[[], float] = time.time
    pending: set[int] = field(init=False)
    confirmed: dict[int, float] = field(default_factory=dict)
    """sysid -> wall s when its first frame signed with the new key arrived."""
    sent: int = 0

    def __post_init__(self) -> None:
        if self.old.secret == self.new.secret:
            raise KeyRotationError("--new-key-file: the same key as --key-file")
        self.pending = set(self.config.sysids)
        self._signer = FrameSigner(self.old, clock=self.clock)
        self._verifier = SignatureVerifier(self.new, self.clock)
        self._codec = mav.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
        self._decoder = WireDecoder()
        self._last_sent: dict[int, float] = {}

    def requests(self, wall_s: float) -> list[tuple[str, bytes]]:
        """(key, SETUP_SIGNING frame) due now: to each unconfirmed vehicle, every resend_s."""
        out: list[tuple[str, bytes]] = []
        for sysid in sorted(self.pending):
            last = self._last_sent.get(sysid)
            if last is not None and wall_s - last < self.config.resend_s:
                continue
            initial = min(signing_timestamp(self.clock()), MAX_TIMESTAMP)
            msg = mav.MAVLink_setup_signing_message(
                sysid, TARGET_COMPONENT, list(self.new.secret), initial
            )
            frame = bytes(msg.pack(self._codec))
            out.append((vehicle_in_key(sysid), self._signer.sign(frame, sysid)))
            self._last_sent[sysid] = wall_s
            self.sent += 1
        return out

    def on_sample(self, key: str, data: bytes, wall_s: float) -> None:
        """A sample on a vehicle's out key: a frame verified with the new key confirms it."""
        try:
            sysid, direction = parse_vehicle_key(key)
        except BusKeyError:
            return
        if direction != "out" or sysid not in self.pending:
            return
        buf, frames = self._decoder.frames(key, data)
        for f in frames:
            if self._verifier.verify_on_key(buf[f.start : f.end], sysid, "out") == OK:
                self.pending.discard(sysid)
                self.confirmed[sysid] = wall_s
                return

    def done(self) -> bool:
        return not self.pending


@dataclass(frozen=True)
class RotationResult:
    confirmed: tuple[int, ...]
    missing: tuple[int, ...]
    requests_sent: int
    wall_s: float


def rotate_keys(
    core: RotationCore,
    connect: Sequence[str],
    credentials: object | None = None,
    *,
    namespace: str | None = None,
) -> RotationResult:
    """Run the rotation on the bus until every vehicle confirmed or the timeout (namespace:
    the fleet's bus key prefix, `fleet_wire.bus`; None: none)."""
    import zenoh

    from fleet_wire.bus import MAVLINK_ENCODING, session_config

    config = session_config(mode="client", connect=tuple(connect), namespace=namespace)
    if credentials is not None:
        from fleet_wire.bus_access import BusCredentials, client_auth_config, insert_config

        assert isinstance(credentials, BusCredentials)
        insert_config(config, client_auth_config(credentials))
    samples: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    t0 = time.monotonic()
    session = zenoh.open(config)
    try:

        def on_sample(sample: zenoh.Sample) -> None:
            samples.put((str(sample.key_expr), sample.payload.to_bytes()))

        sub = session.declare_subscriber(
            VEHICLE_OUT_ALL, zenoh.handlers.Callback(on_sample, indirect=False)
        )
        try:
            while not core.done() and time.monotonic() - t0 < core.config.timeout_s:
                for key, frame in core.requests(time.monotonic()):
                    session.put(key, frame, encoding=zenoh.Encoding(MAVLINK_ENCODING))
                try:
                    key, data = samples.get(timeout=0.05)
                except queue.Empty:
                    continue
                core.on_sample(key, data, time.monotonic())
                while not samples.empty() and not core.done():
                    key, data = samples.get_nowait()
                    core.on_sample(key, data, time.monotonic())
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return RotationResult(
        tuple(sorted(core.confirmed)),
        tuple(sorted(core.pending)),
        core.sent,
        time.monotonic() - t0,
    )
