"""What the ground station does when MAVLink's own retries did not get a request through.

MAVLink recovers lost frames inside each transfer: MAVSDK re-sends a command
(COMMAND_LONG, confirmation counting up) when its COMMAND_ACK does not come within its
timeout, re-sends MISSION_COUNT / MISSION_REQUEST_LIST / MISSION_REQUEST_INT, and the
vehicle re-requests a mission item it did not get. Each has a bounded number of tries
(MAVSDK: 3 sends of a command, 5 of a mission message), so at 30% loss each way (a round trip
gets through about half the time) some transfers still end in MAVSDK's TIMEOUT. A ground
station then does what an operator would: it asks again, a few times within a wall-time
budget, and only for requests that are safe to repeat:

- a mission or fence upload is sent again whole (the vehicle replaces what it has with the
  same items); a TIMEOUT after the last item may only mean that the vehicle's MISSION_ACK was
  lost, so the ground station first downloads what the vehicle holds and takes an equal list
  as done;
- a download is asked again whole;
- arm, take-off, the common start (the same start time), land and hold are idempotent or
  visible: a repeated arm is accepted ("already armed"), a repeated land or hold too, and a
  take-off or start the vehicle refuses because it already acts on it ("already flying",
  "mission already running") counts as done when its telemetry shows the effect (the mode
  its HEARTBEAT reports).

A refusal (DENIED, a vehicle's verdict on a mission) is never retried: only TIMEOUT is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ground_station.fleet.link_loss import LinkLossConfig

__all__ = [
    "LOSSY_ATTEMPTS",
    "MAVSDK_DEFAULT_TIMEOUT_S",
    "SPEC_TIMEOUT_S",
    "RetryPolicy",
    "is_timeout",
]

MAVSDK_DEFAULT_TIMEOUT_S = 0.5
"""MAVSDK's own default timeout (s) per request message (Mavsdk::DEFAULT_TIMEOUT_S)."""

SPEC_TIMEOUT_S = 1.5
"""The MAVLink mission protocol's recommended default timeout (s) before a request is sent
again (mavlink.io, mission protocol, "Timeouts and Retries"); MAVSDK's default is 0.5 s."""

LOSSY_ATTEMPTS = 32
"""Tries of one request on a lossy link (within the 300 s budget). A whole download must
get every item through MAVSDK's 5 tries each: at 30% loss each way a round trip passes
with p = 0.49, an item is lost 0.51**5 = 3.5% of the time, and a download of a leader's
mission (about 40 items) succeeds only about one time in four. 8 tries failed one
download in 20 seeds (seed 7: vehicle 2 TIMEOUT 8 times); 32 leave 0.75**32 = 1e-4 per
vehicle and request."""


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how long the ground station asks again (per vehicle and request).

    attempts: tries of one request to one vehicle (1: never again); budget_wall_s: wall
    seconds after which no new try starts; effect_wait_s: wall seconds to wait for the
    telemetry that shows a refused take-off or start was in fact done (vehicles send a
    HEARTBEAT about once a wall second while the clock is held); upload_timeout_s: MAVSDK's
    own timeout per message while missions and fences are uploaded (s;
    `Mavsdk.set_timeout_s`, the one setting MAVSDK 4.1's C API has for its retries; None
    keeps MAVSDK's 0.5 s).

    Why only the uploads: in an upload MAVSDK does not send an item again on its timeout, it
    waits for the vehicle to request it again, and each timeout without a request uses up
    one of its 5 tries; the spec's 1.5 s gives the vehicle's re-requests time to arrive. In
    a download or a command MAVSDK itself sends again on its timeout, and the vehicle
    answers at once: a longer timeout would only slow the recovery, the chance that every
    try is lost being the same.
    """

    attempts: int = 4
    budget_wall_s: float = 120.0
    effect_wait_s: float = 1.0
    upload_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {self.attempts}")
        for name in ("budget_wall_s", "effect_wait_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        t = self.upload_timeout_s
        if t is not None and not (math.isfinite(t) and t > 0.0):
            raise ValueError(f"upload_timeout_s must be positive, got {t!r}")

    @classmethod
    def for_link(cls, loss: LinkLossConfig | None) -> RetryPolicy:
        """The policy for a link: the defaults on a clean one; on a lossy one (`--link-loss`)
        the spec's 1.5 s timeout for uploads, more tries and a longer wait for the
        telemetry."""
        if loss is None or not loss.active:
            return cls()
        return cls(
            attempts=LOSSY_ATTEMPTS,
            budget_wall_s=300.0,
            effect_wait_s=5.0,
            upload_timeout_s=SPEC_TIMEOUT_S,
        )


def is_timeout(exc: BaseException, also: frozenset[str] = frozenset()) -> bool:
    """Whether a MAVSDK error is a TIMEOUT (its `result` named so: ActionResult,
    MissionRawResult, MavlinkDirectResult), or one of the result names `also`, i.e. worth
    asking again (Action.set_takeoff_altitude reports a parameter set that timed out as
    PARAMETER_ERROR)."""
    result = getattr(exc, "result", None)
    name = getattr(result, "name", None)
    if not isinstance(name, str):
        name = str(exc).split(";", 1)[0].strip()
    return name == "TIMEOUT" or name in also
