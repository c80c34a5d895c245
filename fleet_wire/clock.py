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
6. **Stop.** `ClockTick(step=k, t_s=t_k, stop=True)` asks every participant to finish.

Subscribers must keep the arrival order across keys: zenoh-python runs each subscriber's
callback in its own thread by default, so declare them with
`zenoh.handlers.Callback(cb, indirect=False)` (run in the receive thread, in order).

Payloads are fixed little-endian structs (not JSON) so that a tick costs a few bytes and
no parsing.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

_TICK = struct.Struct("<QdB")
_DONE = struct.Struct("<Q")

DEFAULT_PERIOD_S = 0.1
"""Lockstep period (s): one bus exchange per 0.1 s of flight (the 10 Hz broadcast rate);
vehicle hosts substep at their guidance period inside it."""


class ClockMessageError(ValueError):
    """A clock payload of the wrong size."""


@dataclass(frozen=True)
class ClockTick:
    """Advance to step `step`, simulated time t_s (s since the start of the run).

    stop: the run is over (participants finish). paused: not a new step but a notice that
    every participant has finished step `step` and the gate is closed (a PauseRequest was
    honoured): commands sent now take effect at t_s in every run. Participants ignore a
    tick whose step they have already done.
    """

    step: int
    t_s: float
    stop: bool = False
    paused: bool = False

    def encode(self) -> bytes:
        return _TICK.pack(self.step, self.t_s, (1 if self.stop else 0) | (2 if self.paused else 0))

    @classmethod
    def decode(cls, data: bytes) -> ClockTick:
        if len(data) != _TICK.size:
            raise ClockMessageError(f"clock tick must be {_TICK.size} bytes, got {len(data)}")
        step, t_s, flags = _TICK.unpack(data)
        return cls(step=int(step), t_s=float(t_s), stop=bool(flags & 1), paused=bool(flags & 2))


@dataclass(frozen=True)
class StepDone:
    """A participant finished step `step` (its frames of that step are published)."""

    step: int

    def encode(self) -> bytes:
        return _DONE.pack(self.step)

    @classmethod
    def decode(cls, data: bytes) -> StepDone:
        if len(data) != _DONE.size:
            raise ClockMessageError(f"step done must be {_DONE.size} bytes, got {len(data)}")
        return cls(step=int(_DONE.unpack(data)[0]))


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
class PauseRequest:
    """Close the gate after step `step` (the world then waits for a StartRequest)."""

    step: int

    def encode(self) -> bytes:
        return _DONE.pack(self.step)

    @classmethod
    def decode(cls, data: bytes) -> PauseRequest:
        if len(data) != _DONE.size:
            raise ClockMessageError(f"pause request must be {_DONE.size} bytes, got {len(data)}")
        return cls(step=int(_DONE.unpack(data)[0]))


def step_time_s(step: int, period_s: float = DEFAULT_PERIOD_S) -> float:
    """t_k = k * period_s, computed so that it is the same float in every process."""
    return round(step * period_s, 9)
