"""The lockstep clock of the simulated world: a pure state machine (no sockets, no wall clock).

It implements the protocol of `fleet_wire.clock` for the world process, which owns it and
feeds it what happens on the bus; every time it needs (the wall clock, for `--realtime`) is
passed in by the caller, so the same inputs always give the same ticks.

- **Participants.** The launcher names every participant the run expects (vehicle hosts,
  ground station); each holds a liveliness token on the bus. `on_joined` / `on_lost` report
  the token appearing and disappearing.
- **Gate.** Nothing is ticked until `start(wall_s)` (a StartRequest arrived) *and* every
  expected participant has joined, so no participant misses step 1.
- **Lockstep.** `next_tick(wall_s)` returns `ClockTick(step=k, t_s=t_k)` for the caller to
  publish only when every expected participant has reported step k - 1 with `on_done`; in
  realtime mode also only once the wall clock has caught up: wall_s >= w_0 + t_k / X
  (X = speed factor, w_0 = the wall time at which the gate opened with everyone present).
  The schedule is absolute, so a stall is caught up at full speed.
- **Reports.** `on_done(participant, step)` ignores stale and duplicate reports (a step
  already counted), raises `ClockProtocolError` for a step that was never ticked and
  `UnknownParticipantError` for a name the run does not expect.
- **Stop.** At `stop_step` (the `--max-sim-s` safety limit), or after `request_stop()`, the
  clock waits until every participant has reported the current step and then returns one
  last `ClockTick(step=k, t_s=t_k, stop=True)`, k being the last step every participant
  completed: a stop tick is not a step to simulate, it asks everyone to finish.
  `force_stop()` returns that tick at once, without waiting (signals, failures).
- **Failure.** A participant that loses its liveliness token before the stop tick is a run
  failure: `failure` says who and at which step, and the clock never ticks again (the world
  then publishes `force_stop()` and ends the run with an error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet_wire.clock import DEFAULT_PERIOD_S, ClockTick, step_time_s


class ClockError(Exception):
    """Base class of the lockstep clock's errors."""


class ClockProtocolError(ClockError):
    """A participant broke the protocol (e.g. reported a step that was never ticked)."""


class UnknownParticipantError(ClockError):
    """A report from a participant the run does not expect."""


@dataclass(frozen=True)
class ClockConfig:
    """What the clock is asked to run.

    participants: the names of every expected participant (may be empty: free-running clock);
    period_s: simulated seconds per step; realtime: pace ticks to the wall clock;
    speed: simulated seconds per wall second in realtime mode; stop_step: the last step
    ticked before the stop tick (None: run until a stop request).
    """

    participants: tuple[str, ...]
    period_s: float = DEFAULT_PERIOD_S
    realtime: bool = False
    speed: float = 1.0
    stop_step: int | None = None

    def __post_init__(self) -> None:
        if len(set(self.participants)) != len(self.participants):
            raise ValueError(f"participants: repeated names in {list(self.participants)}")
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s: must be a positive number of seconds, got {self.period_s}")
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ValueError(f"speed: must be a positive factor, got {self.speed}")
        if self.stop_step is not None and self.stop_step < 0:
            raise ValueError(f"stop_step: must be >= 0, got {self.stop_step}")


@dataclass(frozen=True)
class ParticipantLost:
    """Why the run failed: `participant` lost its liveliness token at step `step`."""

    participant: str
    step: int

    def __str__(self) -> str:
        return (
            f"participant {self.participant!r} left the bus at step {self.step} "
            "(liveliness token lost)"
        )


class LockstepClock:
    """The world's clock: decides when the next tick may be published (see the module doc)."""

    def __init__(self, config: ClockConfig) -> None:
        self.config = config
        self._expected = frozenset(config.participants)
        self._joined: set[str] = set()
        self._done: dict[str, int] = dict.fromkeys(config.participants, 0)
        self._step = 0
        self._start_wall_s: float | None = None
        self._anchor_wall_s: float | None = None
        self._stop_requested = False
        self._stopped = False
        self._failure: ParticipantLost | None = None
        self._pause_after: int | None = None
        self._paused_notice_due = False

    # ---- state --------------------------------------------------------------------------

    @property
    def step(self) -> int:
        """The last step ticked (0 before the first tick)."""
        return self._step

    @property
    def t_s(self) -> float:
        """Simulated time of the last step ticked (s)."""
        return step_time_s(self._step, self.config.period_s)

    @property
    def started(self) -> bool:
        """True once start() was called (the gate may still wait for participants)."""
        return self._start_wall_s is not None

    @property
    def start_wall_s(self) -> float | None:
        """The wall time passed to start(), None before."""
        return self._start_wall_s

    @property
    def stopped(self) -> bool:
        """True once the stop tick was returned: the clock never ticks again."""
        return self._stopped

    @property
    def failure(self) -> ParticipantLost | None:
        """The participant whose loss ended the run, if any."""
        return self._failure

    @property
    def joined(self) -> tuple[str, ...]:
        """Expected participants whose liveliness token is present (sorted)."""
        return tuple(sorted(self._joined))

    @property
    def missing(self) -> tuple[str, ...]:
        """Expected participants that have not joined yet (sorted)."""
        return tuple(sorted(self._expected - self._joined))

    @property
    def waiting_for(self) -> tuple[str, ...]:
        """Participants that have not reported the current step yet (sorted)."""
        return tuple(sorted(p for p, k in self._done.items() if k < self._step))

    def last_done(self, participant: str) -> int:
        """The last step `participant` reported (0 if none)."""
        return self._done[self._known(participant)]

    # ---- inputs -------------------------------------------------------------------------

    @property
    def paused(self) -> bool:
        """True while a PauseRequest holds the gate closed after the current step."""
        return self._pause_after is not None and self._step >= self._pause_after

    def start(self, wall_s: float = 0.0) -> None:
        """Open the gate (a StartRequest), or reopen it after a pause; else ignored."""
        if self._start_wall_s is None:
            self._start_wall_s = float(wall_s)
        elif self.paused:
            self._pause_after = None
            self._paused_notice_due = False
            if self.config.realtime and self._anchor_wall_s is not None:
                # keep pacing from now: simulated time did not pass while paused
                self._anchor_wall_s = float(wall_s) - self.t_s / self.config.speed

    def request_pause(self, step: int) -> None:
        """Close the gate once step `step` is done (now, if it is already past)."""
        self._pause_after = max(int(step), self._step)
        self._paused_notice_due = True

    def on_joined(self, participant: str) -> None:
        """`participant`'s liveliness token appeared; names not expected are ignored."""
        if participant in self._expected:
            self._joined.add(participant)

    def on_lost(self, participant: str) -> None:
        """`participant`'s liveliness token disappeared: a failure unless the run has stopped."""
        if participant not in self._expected:
            return
        self._joined.discard(participant)
        if not self._stopped and self._failure is None:
            self._failure = ParticipantLost(participant, self._step)

    def on_done(self, participant: str, step: int) -> bool:
        """`participant` reported step `step`; True if this report counted, False if stale.

        Raises UnknownParticipantError for a name not expected, ClockProtocolError for a
        step that has not been ticked yet.
        """
        name = self._known(participant)
        if step > self._step:
            raise ClockProtocolError(
                f"participant {name!r} reported step {step}, but the clock is at step {self._step}"
            )
        if step <= self._done[name]:
            return False
        self._done[name] = step
        return True

    def request_stop(self) -> None:
        """Stop once every participant has reported the current step."""
        self._stop_requested = True

    # ---- outputs ------------------------------------------------------------------------

    def next_tick(self, wall_s: float = 0.0) -> ClockTick | None:
        """The tick to publish now, or None if it is not time yet (the state advances)."""
        if self._stopped or self._failure is not None:
            return None
        complete = all(k >= self._step for k in self._done.values())
        if self._stop_requested and complete:
            return self.force_stop()
        if self._start_wall_s is None or self._joined != self._expected or not complete:
            return None
        if self.paused:
            if self._paused_notice_due:
                self._paused_notice_due = False
                return ClockTick(step=self._step, t_s=self.t_s, paused=True)
            return None
        if self.config.stop_step is not None and self._step >= self.config.stop_step:
            return self.force_stop()
        if self.config.realtime and self._anchor_wall_s is None:
            self._anchor_wall_s = float(wall_s)
        if self.wait_s(wall_s) != 0.0:
            return None
        self._step += 1
        return ClockTick(step=self._step, t_s=self.t_s)

    def force_stop(self) -> ClockTick:
        """The stop tick, at once: the clock never ticks again (returned again if repeated)."""
        self._stopped = True
        return ClockTick(step=self._step, t_s=self.t_s, stop=True)

    def wait_s(self, wall_s: float) -> float | None:
        """Wall seconds until the next tick is due by the pacing alone.

        0.0 when the pacing allows it now (always, outside realtime mode); None while the
        clock waits for events only (before start, or before every participant has joined).
        The caller waits for bus events for at most this long.
        """
        if self._start_wall_s is None or (self.paused and not self._paused_notice_due):
            return None
        if not self.config.realtime or self.paused:
            return 0.0
        if self._anchor_wall_s is None:
            return None
        due_wall_s = self._anchor_wall_s + step_time_s(self._step + 1, self.config.period_s) / (
            self.config.speed
        )
        return max(0.0, due_wall_s - wall_s)

    def _known(self, participant: str) -> str:
        if participant not in self._expected:
            raise UnknownParticipantError(
                f"participant {participant!r} is not expected (expected: "
                f"{', '.join(sorted(self._expected)) or 'none'})"
            )
        return participant


def stop_step_for(max_sim_s: float, period_s: float) -> int:
    """The last step of a run limited to `max_sim_s` simulated seconds (floor, with slack)."""
    if not (math.isfinite(max_sim_s) and max_sim_s >= 0.0):
        raise ValueError(f"max_sim_s: must be >= 0 seconds, got {max_sim_s}")
    return math.floor(max_sim_s / period_s + 1e-9)
