"""Simulated time on the bus: the lockstep protocol and its messages.

The world process owns the clock. Step k covers simulated time (t_{k-1}, t_k], with
t_k = k * period_s (t_0 = 0, period_s = 0.1 s by default: the period at which vehicles
exchange state, their 10 Hz POSITION_TARGET_LOCAL_NED broadcast). Inside a step every
vehicle host advances its vehicles at their own guidance period (0.02 s, the fleet file's
period_s), so a tick costs one bus round trip per 0.1 s of flight, not per 0.02 s.

1. **Gate.** The clock sits at step 0 until a `StartRequest` arrives on `cdf/sim/start`
   (the ground station sends it once every mission is uploaded and every vehicle armed and
   commanded), so that how long MAVSDK took to get there in wall time never shows in the
   simulated flight: the same scenario gives the same flight.
2. **Tick.** The world publishes `ClockTick(step=k, t_s=t_k)` on `cdf/sim/clock`.
3. **Step.** Every participant (vehicle host) advances its vehicles from t_{k-1} to t_k (in
   substeps of its guidance period), publishes the frames they sent during the step on
   their `cdf/mav/<sysid>/out` keys (one sample per vehicle per step), then
   `StepDone(step=k)` on `cdf/sim/done/<name>`. Frames it receives between ticks are handled
   at once (MAVLink commands and mission transfers are answered in wall time, stamped with
   the current simulated time), so MAVSDK's wall-time timeouts never wait for the clock.
4. **Lockstep.** The world publishes tick k + 1 only when every participant it expects
   (named by the launcher; each also holds a liveliness token `cdf/sim/participant/<name>`)
   has reported step k. Because a host publishes its frames before its StepDone and the
   router forwards in order, every frame of step k reaches its subscribers before tick k + 1:
   followers step k + 1 with their leaders' setpoints of step k, every run alike.
   With `--realtime [--speed X]` the world also waits until wall time catches up with
   t_k / X before each tick.
5. **Pause.** `PauseRequest(step=k)` on `cdf/sim/pause` closes the gate again once step k
   is done (the world ticks up to k, waits until every participant has reported it, then
   publishes `ClockTick(step=k, paused=True)` and waits for the next StartRequest). The
   ground station uses it to send commands at a simulated time it chose in advance (land at
   the end of the plan), so that commands, like the initial set-up, land at the same
   simulated time in every run, however long MAVSDK takes in wall time.
   `PaceLimit(step=k)` on `cdf/sim/pace` is flow control beside the gate: the world ticks
   no step after k until a higher limit arrives. The ground station keeps it a few steps
   ahead of the telemetry it has read while it supervises the mission, so that what it
   reads is never far behind the clock; it never touches a pause (a second PauseRequest
   would replace the gate's, and a StartRequest would release both).
6. **Stop.** `ClockTick(step=k, t_s=t_k, stop=True)` asks every participant to finish; a
   `StopRequest` (the marker `b"stop"`) on `cdf/sim/stop` asks the world to end the run.
7. **Deadline.** A participant that has not reported step k within the world's step
   deadline (wall seconds since tick k), or that loses its liveliness token, is dropped
   from the lockstep: the world ticks on for the others, and the run is reported failed.

**Nothing on these keys is trusted.** Decoding rejects (ClockMessageError) every payload that
is not a valid message: wrong size, unknown flag bits, a stop that is also a pause notice, a
step beyond MAX_STEP, a time that is not finite or negative, and, when the reader knows the
period, a t_s that is not step_time_s(step, period_s). Then each receiver judges a valid
message against its own state: a participant's `ClockFollower` takes only the tick that
follows the one it has (a repeated, backward or far-future tick is dropped and counted);
the world (`sim.world.clock`) counts and ignores a StepDone for any step but the current one, or
from a name it does not expect. Nothing on the clock plane raises out of a receive path.

Subscribers must keep the arrival order across keys: zenoh-python runs each subscriber's
callback in its own thread by default, so declare them with
`zenoh.handlers.Callback(cb, indirect=False)` (run in the receive thread, in order).

Payloads are fixed little-endian structs (not JSON) so that a tick costs a few bytes and
no parsing.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from fleet_wire.errors import FleetWireError

_TICK = struct.Struct("<QdB")
_DONE = struct.Struct("<Q")
_FLAG_STOP = 1
_FLAG_PAUSED = 2

DEFAULT_PERIOD_S = 0.1
"""Lockstep period (s): one bus exchange per 0.1 s of flight (the 10 Hz broadcast rate);
vehicle hosts substep at their guidance period inside it."""

MAX_STEP = 2**53 - 1
"""The largest step a clock message may carry: beyond it step * period_s is no longer the
same float in every process (a 0.1 s period reaches it after 28 million years)."""

TIME_TOLERANCE_S = 1e-9
"""How far a tick's t_s may be from step_time_s(step, period_s) (the rounding of that
function), when the period is known."""


class ClockMessageError(FleetWireError):
    """A clock payload that is not a valid message: wrong size, unknown flags, a step beyond
    MAX_STEP, a time that is not finite, negative, or (period known) not step x period."""


def check_tick_time(step: int, t_s: float, period_s: float | None = None) -> None:
    """Raise ClockMessageError unless (step, t_s) can be a tick: 0 <= step <= MAX_STEP,
    t_s finite and >= 0 (0 at step 0), and t_s = step_time_s(step, period_s) when the period
    (simulated s per step) is known."""
    if not 0 <= step <= MAX_STEP:
        raise ClockMessageError(f"clock step must be 0..{MAX_STEP}, got {step}")
    if not (math.isfinite(t_s) and t_s >= 0.0):
        raise ClockMessageError(f"clock time must be a finite t_s >= 0, got {t_s!r}")
    if step == 0 and t_s != 0.0:
        raise ClockMessageError(f"clock time at step 0 must be 0, got {t_s!r}")
    if period_s is not None:
        expected_s = step_time_s(step, period_s)
        if abs(t_s - expected_s) > TIME_TOLERANCE_S:
            raise ClockMessageError(
                f"clock time {t_s!r} s at step {step} is not step x {period_s:g} s "
                f"(= {expected_s!r} s)"
            )


def _check_step(what: str, step: int) -> int:
    if not 0 <= step <= MAX_STEP:
        raise ClockMessageError(f"{what} step must be 0..{MAX_STEP}, got {step}")
    return step


def _decode_step(what: str, data: bytes) -> int:
    """The step of a one-step message (StepDone, PauseRequest, PaceLimit: 8 bytes LE)."""
    if len(data) != _DONE.size:
        raise ClockMessageError(f"{what} must be {_DONE.size} bytes, got {len(data)}")
    return _check_step(what, int(_DONE.unpack(data)[0]))


@dataclass(frozen=True)
class ClockTick:
    """Advance to step `step`, simulated time t_s (s since the start of the run).

    stop: the run is over (participants finish). paused: not a new step but a notice that
    every participant has finished step `step` and the gate is closed (a PauseRequest was
    honoured): commands sent now take effect at t_s in every run. A tick is never both.
    Participants accept only the tick that follows the one they have (`ClockFollower`).
    Constructing an invalid tick raises ClockMessageError (as decoding one does).
    """

    step: int
    t_s: float
    stop: bool = False
    paused: bool = False

    def __post_init__(self) -> None:
        check_tick_time(self.step, self.t_s)
        if self.stop and self.paused:
            raise ClockMessageError("a clock tick cannot be both a stop and a pause notice")

    def encode(self) -> bytes:
        flags = (_FLAG_STOP if self.stop else 0) | (_FLAG_PAUSED if self.paused else 0)
        return _TICK.pack(self.step, self.t_s, flags)

    @classmethod
    def decode(cls, data: bytes, period_s: float | None = None) -> ClockTick:
        """The tick in `data`; raises ClockMessageError for any payload that is not a valid
        tick (see the class and `check_tick_time`; with `period_s`, simulated s per step,
        also a t_s that is not step x period_s)."""
        if len(data) != _TICK.size:
            raise ClockMessageError(f"clock tick must be {_TICK.size} bytes, got {len(data)}")
        step, t_s, flags = _TICK.unpack(data)
        if flags & ~(_FLAG_STOP | _FLAG_PAUSED):
            raise ClockMessageError(f"clock tick flags must be 0..3, got {flags}")
        check_tick_time(int(step), float(t_s), period_s)
        return cls(
            step=int(step),
            t_s=float(t_s),
            stop=bool(flags & _FLAG_STOP),
            paused=bool(flags & _FLAG_PAUSED),
        )


@dataclass(frozen=True)
class StepDone:
    """A participant finished step `step` (its frames of that step are published)."""

    step: int

    def encode(self) -> bytes:
        return _DONE.pack(self.step)

    @classmethod
    def decode(cls, data: bytes) -> StepDone:
        return cls(step=_decode_step("step done", data))


@dataclass(frozen=True)
class StartRequest:
    """Open the gate: start advancing simulated time (a fixed marker payload)."""

    MARKER = b"cdf-start"

    def encode(self) -> bytes:
        return self.MARKER

    @classmethod
    def decode(cls, data: bytes) -> StartRequest:
        if data != cls.MARKER:
            raise ClockMessageError(f"start request must be {cls.MARKER!r}, got {data[:16]!r}")
        return cls()


@dataclass(frozen=True)
class StopRequest:
    """End the run at the end of the current step (a fixed marker payload on
    `cdf/sim/stop`; anything else there is not a stop request)."""

    MARKER = b"stop"

    def encode(self) -> bytes:
        return self.MARKER

    @classmethod
    def decode(cls, data: bytes) -> StopRequest:
        if data != cls.MARKER:
            raise ClockMessageError(f"stop request must be {cls.MARKER!r}, got {data[:16]!r}")
        return cls()


@dataclass(frozen=True)
class PauseRequest:
    """Close the gate after step `step` (the world then waits for a StartRequest)."""

    step: int

    def encode(self) -> bytes:
        return _DONE.pack(self.step)

    @classmethod
    def decode(cls, data: bytes) -> PauseRequest:
        return cls(step=_decode_step("pause request", data))


@dataclass(frozen=True)
class PaceLimit:
    """Let the world tick up to step `step` and no further until a higher limit arrives
    (`NO_PACE_LIMIT`: no limit). Flow control, not a gate: it never pauses, releases or
    replaces a PauseRequest, and the world sends no notice when it waits on it."""

    step: int

    def encode(self) -> bytes:
        return _DONE.pack(self.step)

    @classmethod
    def decode(cls, data: bytes) -> PaceLimit:
        return cls(step=_decode_step("pace limit", data))


NO_PACE_LIMIT = MAX_STEP
"""PaceLimit(NO_PACE_LIMIT) lifts the limit (no run reaches this step)."""


# Why a follower drops a tick (the keys of ClockFollower.rejected).
REJECT_MALFORMED = "malformed"
"""The payload is not a valid tick (`ClockTick.decode` raised; period known)."""
REJECT_REPEAT = "repeat"
"""A new step that is not after the current one: a repeated, stale or backward tick."""
REJECT_AHEAD = "ahead"
"""A new step beyond current + 1: a far-future tick (no step is ever skipped)."""
REJECT_NOTICE = "notice"
"""A pause notice or a stop tick for a step other than the current one."""
REJECT_AFTER_STOP = "after_stop"
"""Any tick after the stop tick."""


@dataclass
class ClockFollower:
    """A lockstep participant's (or observer's) view of the world's clock (pure).

    The world ticks 1, 2, 3, ... in order, with t_s = step_time_s(step, period_s), and sends
    pause notices and the stop tick for the step everyone has finished. So the follower,
    at step k (0 before the first tick), accepts exactly:

    - ClockTick(k + 1, t_{k+1}): the next step (to simulate);
    - ClockTick(k, t_k, paused=True): the gate closed after the step it has;
    - ClockTick(k, t_k, stop=True): the end of the run (then nothing more);

    and drops every other tick, counting it by reason in `rejected` (malformed payloads,
    repeated or backward steps, far-future steps, notices for another step, ticks after the
    stop): a tick at t = NaN, t = 1e6 or step 10^9 never moves it. `feed(payload)` decodes
    and judges; it never raises.
    """

    period_s: float = DEFAULT_PERIOD_S
    step: int = 0
    stopped: bool = False
    rejected: dict[str, int] = field(default_factory=dict)
    last_rejection: str = ""
    """Why the last dropped tick was dropped (for a warning line)."""

    @property
    def t_s(self) -> float:
        """Simulated time of the step the follower has (s)."""
        return step_time_s(self.step, self.period_s)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def feed(self, payload: bytes) -> ClockTick | None:
        """The tick in `payload` if it is the one that follows (the state advances to it),
        else None (the tick is dropped and counted)."""
        try:
            tick = ClockTick.decode(payload, self.period_s)
        except ClockMessageError as exc:
            return self._reject(REJECT_MALFORMED, str(exc))
        return self.accept(tick)

    def accept(self, tick: ClockTick) -> ClockTick | None:
        """`tick` if it follows (the state advances), else None (dropped and counted)."""
        try:
            check_tick_time(tick.step, tick.t_s, self.period_s)
        except ClockMessageError as exc:
            return self._reject(REJECT_MALFORMED, str(exc))
        if self.stopped:
            return self._reject(REJECT_AFTER_STOP, f"tick {tick.step} after the stop")
        if tick.stop or tick.paused:
            if tick.step != self.step:
                kind = "stop tick" if tick.stop else "pause notice"
                return self._reject(
                    REJECT_NOTICE, f"{kind} for step {tick.step} at step {self.step}"
                )
            self.stopped = tick.stop
            return tick
        if tick.step <= self.step:
            return self._reject(REJECT_REPEAT, f"tick {tick.step} at step {self.step}")
        if tick.step > self.step + 1:
            return self._reject(REJECT_AHEAD, f"tick {tick.step} at step {self.step}")
        self.step = tick.step
        return tick

    def _reject(self, reason: str, text: str) -> ClockTick | None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_rejection = text
        return None


def step_time_s(step: int, period_s: float = DEFAULT_PERIOD_S) -> float:
    """t_k = k * period_s, computed so that it is the same float in every process."""
    return round(step * period_s, 9)
