"""The lockstep clock of the simulated world: a pure state machine (no sockets, no wall clock).

It implements the protocol of `fleet_wire.clock` for the world process, which owns it and
feeds it what happens on the bus; every time it needs (the wall clock, for `--realtime` and
the step deadline) is passed in by the caller, so the same inputs always give the same ticks.

- **Participants.** The launcher names every participant the run expects (the vehicle
  hosts); each holds a liveliness token on the bus. `on_joined` / `on_lost` report the token
  appearing and disappearing.
- **Gate.** Nothing is ticked until `start(wall_s)` (a StartRequest arrived) *and* every
  expected participant has joined, so no participant misses step 1.
- **Lockstep.** `next_tick(wall_s)` returns `ClockTick(step=k, t_s=t_k)` for the caller to
  publish only when every participant still in the lockstep has reported step k - 1 with
  `on_done`; in realtime mode also only once the wall clock has caught up:
  wall_s >= w_0 + t_k / X (X = speed factor, w_0 = the wall time at which the gate opened with
  everyone present). The schedule is absolute, so a stall is caught up at full speed.
- **Reports.** `on_done(participant, step)` counts a report of the current step once. Every
  other report is ignored and counted in `rejected` by reason (`REJECT_*`): a duplicate or
  stale step, a step that was never ticked (a StepDone for step 10^9), a name the run does
  not expect, a participant already dropped. Nothing here raises for what the bus brings.
- **Pace.** `limit_pace(k)` (a PaceLimit): no step after k is ticked until a higher limit
  arrives (`NO_PACE_LIMIT` lifts it). It is independent of the gate: waiting on it sends no
  notice, and it neither closes, releases nor replaces a pause. `pace_waits` counts the
  times a tick was due but held by the limit.
- **Stop.** At `stop_step` (the `--max-sim-s` safety limit), or after `request_stop()`, the
  clock waits until every participant has reported the current step and then returns one
  last `ClockTick(step=k, t_s=t_k, stop=True)`, k being the last step every participant
  completed: a stop tick is not a step to simulate, it asks everyone to finish.
  `force_stop()` returns that tick at once, without waiting (signals, failures).
- **Dropping.** A participant that loses its liveliness token before the stop tick, or that
  has not reported the current step `step_deadline_s` wall seconds after it was ticked, is
  dropped from the lockstep: the clock ticks on for the others, so that a dead or hung
  vehicle process does not freeze time (the rest of the fleet flies on and its failsafes
  run). Each drop is recorded in `dropped` (who, the step and simulated time it did not
  finish, the wall seconds waited, why) and makes the run a failure (`failure`: the first).
  Once every participant is dropped there is nothing left to step: the stop tick follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet_wire.clock import DEFAULT_PERIOD_S, NO_PACE_LIMIT, ClockTick, step_time_s
from sim.errors import SimError

DEFAULT_STEP_DEADLINE_S = 60.0
"""Wall seconds a participant may take for one step before it is dropped: generous, since a
vehicle process compiles its numba kernels during its first step (27 s seen on a loaded
machine)."""

# Why a report was ignored (the keys of LockstepClock.rejected).
REJECT_UNKNOWN = "unknown_participant"
"""A StepDone from a name the run does not expect."""
REJECT_DROPPED = "dropped_participant"
"""A StepDone from a participant already dropped from the lockstep."""
REJECT_STALE = "stale_step"
"""A StepDone for a step already reported (duplicate) or before the current one."""
REJECT_FUTURE = "future_step"
"""A StepDone for a step that has not been ticked yet."""
REJECT_PAUSE_BEYOND_END = "pause_beyond_end"
"""A PauseRequest for a step after the run's last step (`stop_step`): it could never hold."""


class ClockError(SimError, ValueError):
    """Base class of the lockstep clock's errors (configuration only: inputs never raise)."""


@dataclass(frozen=True)
class ClockConfig:
    """What the clock is asked to run.

    participants: the names of every expected participant (may be empty: free-running clock);
    period_s: simulated seconds per step; realtime: pace ticks to the wall clock;
    speed: simulated seconds per wall second in realtime mode; stop_step: the last step
    ticked before the stop tick (None: run until a stop request); step_deadline_s: wall
    seconds after a tick within which every participant must report it, else it is dropped
    (None: wait for ever).
    """

    participants: tuple[str, ...]
    period_s: float = DEFAULT_PERIOD_S
    realtime: bool = False
    speed: float = 1.0
    stop_step: int | None = None
    step_deadline_s: float | None = DEFAULT_STEP_DEADLINE_S

    def __post_init__(self) -> None:
        if len(set(self.participants)) != len(self.participants):
            raise ClockError(f"participants: repeated names in {list(self.participants)}")
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ClockError(f"period_s: must be a positive number of seconds, got {self.period_s}")
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ClockError(f"speed: must be a positive factor, got {self.speed}")
        if self.stop_step is not None and self.stop_step < 0:
            raise ClockError(f"stop_step: must be >= 0, got {self.stop_step}")
        deadline = self.step_deadline_s
        if deadline is not None and not (math.isfinite(deadline) and deadline > 0.0):
            raise ClockError(
                f"step_deadline_s: must be a positive number of seconds, got {deadline}"
            )


CAUSE_LEFT = "left the bus (liveliness token lost)"
CAUSE_DEADLINE = "missed the step deadline"


@dataclass(frozen=True)
class ParticipantDropped:
    """`participant` was dropped from the lockstep while the clock was at `step` (t_s
    simulated seconds), `waited_wall_s` wall seconds after that step was ticked (NaN before
    the first tick), because of `cause` (CAUSE_LEFT or CAUSE_DEADLINE)."""

    participant: str
    step: int
    t_s: float
    waited_wall_s: float
    cause: str

    def __str__(self) -> str:
        waited = "" if math.isnan(self.waited_wall_s) else f", {self.waited_wall_s:.1f} s wall"
        return (
            f"participant {self.participant!r} dropped at step {self.step} "
            f"(t = {self.t_s:.3f} s simulated{waited}): {self.cause}"
        )


class LockstepClock:
    """The world's clock: decides when the next tick may be published (see the module doc)."""

    def __init__(self, config: ClockConfig) -> None:
        self.config = config
        self._expected = frozenset(config.participants)
        self._active: set[str] = set(config.participants)
        self._joined: set[str] = set()
        self._done: dict[str, int] = dict.fromkeys(config.participants, 0)
        self._step = 0
        self._start_wall_s: float | None = None
        self._anchor_wall_s: float | None = None
        self._ticked_wall_s = math.nan
        self._stop_requested = False
        self._stopped = False
        self._dropped: list[ParticipantDropped] = []
        self._pause_after: int | None = None
        self._paused_notice_due = False
        self._pace_limit = NO_PACE_LIMIT
        self._pace_held = False
        self.pace_waits = 0
        """How many times a tick was due but held by the pace limit (`limit_pace`)."""
        self.rejected: dict[str, int] = {}
        """Ignored inputs by reason (`REJECT_*`): the world reports them when it stops."""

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
    def failure(self) -> ParticipantDropped | None:
        """The first participant dropped from the lockstep (the run failed), if any."""
        return self._dropped[0] if self._dropped else None

    @property
    def dropped(self) -> tuple[ParticipantDropped, ...]:
        """Every participant dropped from the lockstep, in order."""
        return tuple(self._dropped)

    @property
    def active(self) -> tuple[str, ...]:
        """Expected participants still in the lockstep (not dropped; sorted)."""
        return tuple(sorted(self._active))

    @property
    def joined(self) -> tuple[str, ...]:
        """Expected participants whose liveliness token is present (sorted)."""
        return tuple(sorted(self._joined))

    @property
    def missing(self) -> tuple[str, ...]:
        """Participants in the lockstep that have not joined yet (sorted)."""
        return tuple(sorted(self._active - self._joined))

    @property
    def waiting_for(self) -> tuple[str, ...]:
        """Participants in the lockstep that have not reported the current step (sorted)."""
        return tuple(sorted(p for p in self._active if self._done[p] < self._step))

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def last_done(self, participant: str) -> int:
        """The last step `participant` reported (0 if none, or not expected)."""
        return self._done.get(participant, 0)

    # ---- inputs -------------------------------------------------------------------------

    @property
    def paused(self) -> bool:
        """True while a PauseRequest holds the gate closed after the current step."""
        return self._pause_after is not None and self._step >= self._pause_after

    @property
    def pace_limit(self) -> int:
        """The last step the pace limit lets the clock tick (`NO_PACE_LIMIT`: none)."""
        return self._pace_limit

    def limit_pace(self, step: int) -> None:
        """A PaceLimit: tick no step after `step` until a higher limit (see the module doc).
        Nothing else of the clock changes."""
        self._pace_limit = int(step)
        self._pace_held = False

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

    def release(self, wall_s: float = 0.0) -> bool:
        """The party that pauses the clock (the ground station) is gone: drop any pause, in
        force or pending, and go on (a started clock only: the gate at t = 0 stays closed).
        True if a pause was dropped. Nobody else would ever reopen the gate: without this a
        ground station killed while the clock was held froze simulated time, and with it the
        fleet's own failsafes (they count simulated time)."""
        self._pace_limit = NO_PACE_LIMIT  # nobody would raise it again either
        if self._start_wall_s is None or self._pause_after is None:
            return False
        was_paused = self.paused
        self._pause_after = None
        self._paused_notice_due = False
        if was_paused and self.config.realtime and self._anchor_wall_s is not None:
            self._anchor_wall_s = float(wall_s) - self.t_s / self.config.speed
        return True

    def request_pause(self, step: int) -> bool:
        """Close the gate once step `step` is done (now, if it is already past); False (and
        counted) for a step after the run's last one, which could never hold the gate."""
        stop_step = self.config.stop_step
        if stop_step is not None and step > stop_step:
            self._reject(REJECT_PAUSE_BEYOND_END)
            return False
        self._pause_after = max(int(step), self._step)
        self._paused_notice_due = True
        return True

    def on_joined(self, participant: str) -> None:
        """`participant`'s liveliness token appeared; names not in the lockstep are ignored."""
        if participant in self._active:
            self._joined.add(participant)

    def on_lost(self, participant: str, wall_s: float = math.nan) -> None:
        """`participant`'s liveliness token disappeared: dropped unless the run has stopped."""
        if participant not in self._active:
            return
        self._joined.discard(participant)
        if not self._stopped:
            self._drop(participant, wall_s, CAUSE_LEFT)

    def on_done(self, participant: str, step: int) -> bool:
        """`participant` reported step `step`; True if this report counted. False (and
        counted in `rejected`) for any other report: see the module docstring."""
        if participant not in self._expected:
            return self._reject(REJECT_UNKNOWN)
        if participant not in self._active:
            return self._reject(REJECT_DROPPED)
        if step > self._step:
            return self._reject(REJECT_FUTURE)
        if step != self._step or step <= self._done[participant]:
            return self._reject(REJECT_STALE)
        self._done[participant] = step
        return True

    def request_stop(self) -> None:
        """Stop once every participant has reported the current step."""
        self._stop_requested = True

    def check_deadline(self, wall_s: float) -> tuple[ParticipantDropped, ...]:
        """Drop every participant that has not reported the current step within the step
        deadline (wall seconds since it was ticked); the drops made now."""
        deadline = self.config.step_deadline_s
        if deadline is None or self._stopped or math.isnan(self._ticked_wall_s):
            return ()
        if wall_s - self._ticked_wall_s < deadline:
            return ()
        late = self.waiting_for
        for name in late:
            self._drop(name, wall_s, f"{CAUSE_DEADLINE} ({deadline:g} s wall)")
        return tuple(self._dropped[len(self._dropped) - len(late) :])

    def deadline_in_s(self, wall_s: float) -> float | None:
        """Wall seconds until the step deadline drops someone (None: no deadline pending)."""
        deadline = self.config.step_deadline_s
        if deadline is None or self._stopped or math.isnan(self._ticked_wall_s):
            return None
        if not self.waiting_for:
            return None
        return max(0.0, self._ticked_wall_s + deadline - wall_s)

    # ---- outputs ------------------------------------------------------------------------

    def next_tick(self, wall_s: float = 0.0) -> ClockTick | None:
        """The tick to publish now, or None if it is not time yet (the state advances).

        Checks the step deadline first (at `wall_s`), so a hung participant is dropped here.
        """
        if self._stopped:
            return None
        self.check_deadline(wall_s)
        if self._expected and not self._active:  # everyone dropped: nothing left to step
            return self.force_stop()
        complete = all(self._done[p] >= self._step for p in self._active)
        if self._stop_requested and complete:
            return self.force_stop()
        if self._start_wall_s is None or self._joined != self._active or not complete:
            return None
        if self.paused:
            if self._paused_notice_due:
                self._paused_notice_due = False
                return ClockTick(step=self._step, t_s=self.t_s, paused=True)
            return None
        if self.config.stop_step is not None and self._step >= self.config.stop_step:
            return self.force_stop()
        if self._step >= self._pace_limit:
            if not self._pace_held:
                self._pace_held = True
                self.pace_waits += 1
            return None
        if self.config.realtime and self._anchor_wall_s is None:
            self._anchor_wall_s = float(wall_s)
        if self.wait_s(wall_s) != 0.0:
            return None
        self._step += 1
        self._ticked_wall_s = float(wall_s)
        return ClockTick(step=self._step, t_s=self.t_s)

    def force_stop(self) -> ClockTick:
        """The stop tick, at once: the clock never ticks again (returned again if repeated)."""
        self._stopped = True
        return ClockTick(step=self._step, t_s=self.t_s, stop=True)

    def wait_s(self, wall_s: float) -> float | None:
        """Wall seconds until the next tick is due by the pacing alone.

        0.0 when the pacing allows it now (always, outside realtime mode); None while the
        clock waits for events only (before start, or before every participant has joined).
        The caller waits for bus events for at most this long (and at most until
        `deadline_in_s`).
        """
        if self._start_wall_s is None or (self.paused and not self._paused_notice_due):
            return None
        if not self.paused and self._step >= self._pace_limit:
            return None  # waits for a higher limit (an event)
        if not self.config.realtime or self.paused:
            return 0.0
        if self._anchor_wall_s is None:
            return None
        due_wall_s = self._anchor_wall_s + step_time_s(self._step + 1, self.config.period_s) / (
            self.config.speed
        )
        return max(0.0, due_wall_s - wall_s)

    def _drop(self, participant: str, wall_s: float, cause: str) -> None:
        self._active.discard(participant)
        self._joined.discard(participant)
        waited_s = wall_s - self._ticked_wall_s if math.isfinite(wall_s) else math.nan
        self._dropped.append(ParticipantDropped(participant, self._step, self.t_s, waited_s, cause))

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return False


def stop_step_for(max_sim_s: float, period_s: float) -> int:
    """The last step of a run limited to `max_sim_s` simulated seconds (floor, with slack)."""
    if not (math.isfinite(max_sim_s) and max_sim_s >= 0.0):
        raise ClockError(f"max_sim_s: must be >= 0 seconds, got {max_sim_s}")
    return math.floor(max_sim_s / period_s + 1e-9)
