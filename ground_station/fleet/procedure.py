"""The flight procedure: a small state machine driven by observations (pure core + shell).

Phases, in order (each one's wall-time limit in `ProcedureConfig`):

1. DISCOVER: every vehicle of the plan heard (HEARTBEAT), then known to MAVSDK.
2. UPLOAD / VERIFY: every mission uploaded with mission_raw (in parallel threads; the wall
   time is reported), then downloaded back and compared item by item (NaN-equal).
3. ARM, TAKEOFF: Action.arm, Action.set_takeoff_altitude(z) (MIS_TAKEOFF_ALT) and
   Action.takeoff for every vehicle.
4. CLIMB: with the simulation's clock gate (fleet_wire/clock.py): PauseRequest(k1), with t_k1
   a generous take-off allowance, then StartRequest. When the clock reports step k1 (it is
   then held) and every vehicle's HEARTBEAT says HOLD:
5. START: CMD_START_MISSION_AT (start at t_k1 + start margin) to every vehicle, each
   COMMAND_ACK accepted; then PauseRequest(k2) with t_k2 = start + plan duration + hold, and
   StartRequest.
6. MISSION: at step k2 every leader must report its mission complete (MISSION_CURRENT
   mission_state COMPLETE); the final position error is taken there (end of the hold);
   then LAND: Action.land for every vehicle, StartRequest;
7. LANDING: until every vehicle is disarmed and on the ground -> DONE.

Commands are sent only while the clock is held, so they take effect at the same simulated
time in every run, however long MAVSDK takes in wall time (determinism).

**Without a simulation** (no clock tick within `clock_detect_s` of the first StartRequest
and no lockstep participant's liveliness token on the bus: real vehicles) the gate is
skipped and the same order runs on wall-time waits: start when every vehicle holds, at epoch
time + start margin (the fleet clock of real vehicles); land `hold_s` after every leader
reported its mission complete.

**Live supervision** (`ground_station.fleet.supervision`, fed by the link): from the accepted
common start until the ground station commands the landing, a vehicle that disarms, leaves
the mission, stops reporting or deviates beyond delta is a fault, confirmed by the vehicle's
own telemetry (a status message alone is not). On the first fault the procedure holds the
formation: the gate closes at once (the link already asked for it when it confirmed the
fault), HOLD (Action.hold: DO_SET_MODE AUTO.LOITER) goes to every vehicle while the clock is
held, the clock runs `fault_hold_s` simulated seconds, then LAND goes to every vehicle; once
every vehicle still heard is down, the procedure ends FAILED with the vehicle and the cause.
Refusals of the hold or the landing (the faulty vehicle cannot hold) are recorded, not fatal.
Before the mission, a HEARTBEAT saying FAILSAFE counts only with the descent that a real
failsafe landing shows (`SupervisionConfig.descent_mps`).

Any failure ends the procedure in FAILED with a one-line reason: a vehicle not discovered,
lost (no frame for `link_timeout_s` of the clock's time: simulated seconds, which do not pass
while the clock is held; wall seconds without a simulation), in FAILSAFE, a refused command or
upload, a mission that does not complete, a phase over its time limit.

**Timeouts that mean something.** With a simulation, whatever waits for simulated progress
is judged in simulated time: a vehicle is lost after `link_timeout_s` simulated seconds of
silence, the landing must end within `land_timeout_s` simulated seconds. Wall time is only
a stall guard, long enough that CPU load alone never fails a run (numba compiling for 27 s
in the first step of a loaded machine, a run at a fraction of real time): a vehicle silent
for `stall_guard_wall_s` wall seconds (120 s; vehicles send a HEARTBEAT about every wall
second even while the clock is held), or a clock that has not moved for `gate_timeout_s`
wall seconds while the procedure waits for it. Without a simulation the wall-time limits
are as they were (`wall_link_timeout_s`, the phase limits).

The core (`Procedure`) reads `Observation`s and returns `Command`s; a shell executes them and
feeds the outcomes back: `run_procedure` on the MAVSDK `FleetLink` (bus runs), or
`ground_station.fleet.memory_link.MemoryShell` on the in-memory link (`sim run --in-process`);
both run the blocking requests through `execute_blocking` (the `CommandLink` protocol).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any, Protocol

from fleet_wire.clock import DEFAULT_PERIOD_S, step_time_s
from ground_station.fleet.supervision import (
    Fault,
    FaultLog,
    SupervisionConfig,
    SupervisionWindow,
)

if TYPE_CHECKING:
    from fleet_wire.mission_items import MissionItemInt
    from ground_station.fleet.link import CommandOutcome, FleetLink
    from ground_station.fleet.missions import FlightPlan


class Phase(Enum):
    DISCOVER = "discover"
    UPLOAD = "upload"
    VERIFY = "verify"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    START = "start"
    MISSION = "mission"
    HOLD = "hold"
    LAND = "land"
    LANDING = "landing"
    DONE = "done"
    FAILED = "failed"


TAKEOFF_ALLOWANCE_S = 25.0
"""Simulated time (s) from the first start to the mission gate t_k1 (climb and settle)."""
START_MARGIN_S = 1.0
"""The common mission start is this far (s, simulated) after the mission gate t_k1."""
HOLD_AFTER_S = 3.0
"""Hold at the target this long (s, simulated) after the plan's end before the landing gate
t_k2; the final position error is measured at its end."""
FAULT_HOLD_S = 5.0
"""After a fault, the held fleet hovers this long (s of clock time) before it lands."""
LAND_TIMEOUT_S = 120.0
"""A fleet not down this long (s, simulated with the gate) after the landing command fails."""


@dataclass(frozen=True)
class ProcedureConfig:
    """The procedure's settings. Times in s: simulated for gate steps, wall otherwise.

    takeoff_allowance_s: simulated time from the first start to the mission gate (t_k1);
    start_margin_s: mission start after t_k1; hold_s: hold after the plan's end before the
    landing gate; *_timeout_s: wall-time limits of the phases (with the clock gate,
    gate_timeout_s is how long the clock may stand still, in wall seconds, while the
    procedure waits for a gate step, and land_timeout_s is in simulated seconds);
    clock_detect_s: wall time after the first StartRequest without a tick before flying
    without the gate; link_timeout_s: a vehicle not heard this long (clock time) is lost;
    wall_link_timeout_s: ... or, without a simulation, this long in wall time;
    stall_guard_wall_s: ... or, with a simulation, this long in wall time (a stall guard
    only: vehicles send a HEARTBEAT about every wall second while the clock is held, and the
    world drops a hung vehicle process after its step deadline, 60 s, so this only fires
    when a process is gone and the clock is held).
    """

    sysids: tuple[int, ...]
    leader_sysids: tuple[int, ...]
    z_m: float
    duration_s: float
    period_s: float = DEFAULT_PERIOD_S
    takeoff_allowance_s: float = TAKEOFF_ALLOWANCE_S
    start_margin_s: float = START_MARGIN_S
    hold_s: float = HOLD_AFTER_S
    discovery_timeout_s: float = 30.0
    command_timeout_s: float = 60.0
    gate_timeout_s: float = 300.0
    hold_wait_s: float = 10.0
    clock_detect_s: float = 3.0
    link_timeout_s: float = 3.0
    wall_link_timeout_s: float = 10.0
    stall_guard_wall_s: float = 120.0
    land_timeout_s: float = LAND_TIMEOUT_S
    supervise: bool = True
    supervision: SupervisionConfig = field(default_factory=SupervisionConfig)
    fault_hold_s: float = FAULT_HOLD_S
    """After a fault: how long the held fleet hovers before it lands together (clock s:
    simulated with the gate, wall without)."""


@dataclass(frozen=True)
class GateSchedule:
    """The two clock gates: k1 (take-off done, start sent) and k2 (mission held, land)."""

    k1: int
    t_k1_s: float
    start_at_s: float
    mission_end_s: float
    k2: int
    t_k2_s: float


def gate_schedule(config: ProcedureConfig) -> GateSchedule:
    """Steps and times of the gates for a plan (pure)."""
    p = config.period_s
    k1 = max(1, math.ceil(config.takeoff_allowance_s / p - 1e-9))
    t_k1 = step_time_s(k1, p)
    start = round(t_k1 + config.start_margin_s, 9)
    end = round(start + config.duration_s, 9)
    k2 = math.ceil((end + config.hold_s) / p - 1e-9)
    return GateSchedule(k1, t_k1, start, end, k2, step_time_s(k2, p))


# ---- observations and commands -------------------------------------------------------------


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the link sees it now."""

    heard: bool
    link_age_s: float
    mode: str
    armed: bool
    landed: bool
    mission_complete: bool
    wall_age_s: float = 0.0
    """Wall seconds since it was last heard (0 until its first HEARTBEAT)."""
    down_speed_mps: float = math.nan
    """Its last reported down speed (m/s, LOCAL_POSITION_NED vz; NaN: none yet)."""


@dataclass(frozen=True)
class Observation:
    """A snapshot of the fleet: wall time (monotonic), epoch time, the clock (None before a
    tick) and every vehicle. clock_wall_age_s: wall seconds since the last tick counted
    (NaN before the first); simulated: a simulation is on the bus."""

    wall_s: float
    epoch_s: float
    clock_step: int | None
    clock_t_s: float | None
    vehicles: Mapping[int, VehicleView]
    clock_stopped: bool = False
    simulated: bool = False
    clock_wall_age_s: float = math.nan
    clock_paused: bool = False
    """The world announced that the gate is closed after clock_step (a pause notice)."""
    faults: tuple[Fault, ...] = ()
    """Every fault the live supervision confirmed so far, in order."""


@dataclass(frozen=True)
class Command:
    """Something for the shell to do; `blocking` ones report an outcome (`on_result`)."""

    name: str
    blocking: bool = True
    altitude_m: float = math.nan
    step: int = -1
    start_at_s: float = math.nan
    end_s: float = math.nan


DISCOVER = Command("discover")
UPLOAD = Command("upload")
VERIFY = Command("verify")
ARM = Command("arm")
LAND = Command("land")
START = Command("start", blocking=False)
RECORD_FINAL = Command("record_final", blocking=False)
HOLD_ALL = Command("hold")


def takeoff_command(altitude_m: float) -> Command:
    return Command("takeoff", altitude_m=altitude_m)


def pause_command(step: int) -> Command:
    return Command("pause", blocking=False, step=step)


def start_at_command(start_at_s: float) -> Command:
    return Command("start_at", start_at_s=start_at_s)


def window_command(start_s: float, end_s: float) -> Command:
    return Command("mission_window", blocking=False, start_at_s=start_s, end_s=end_s)


_REFUSED = {
    "discover": "discovery failed",
    "upload": "mission or fence upload refused",
    "verify": "mission or fence download check failed",
    "arm": "arm refused",
    "takeoff": "take-off refused",
    "start_at": "start-at command refused",
    "land": "land refused",
    "hold": "hold refused",
}
FLYING_PHASES = frozenset(
    {Phase.CLIMB, Phase.START, Phase.MISSION, Phase.HOLD, Phase.LAND, Phase.LANDING}
)
"""The phases in which the fleet is in the air (after the take-off was acknowledged)."""


@dataclass
class Procedure:
    """The state machine. `update(obs)` -> commands; `on_result(command, failures)`.

    failures maps a system id (0: the fleet) to the reason its request failed; empty = ok.
    `phase`, `failure`, `gate` (True: clock gate, False: wall-time mode, None: not known yet),
    `gate_honoured` (False once the clock was seen past a gate step: the world did not hold
    it, so the command times are not deterministic) and `timeline` (phase entries with wall
    and clock time) describe the run.
    """

    config: ProcedureConfig
    phase: Phase = Phase.DISCOVER
    failure: str | None = None
    gate: bool | None = None
    gate_honoured: bool = True
    schedule: GateSchedule = field(init=False)
    timeline: list[dict[str, Any]] = field(default_factory=list)
    start_at_s: float = math.nan
    mission_complete: bool = False
    fault: FaultLog | None = None
    """The first fault the supervision confirmed and what was done about it (None: none)."""
    failed_airborne: bool = False
    """The procedure failed while the fleet was in the air (it must be landed)."""
    _awaiting: Command | None = None
    _held: bool = False
    _k_land: int = -1
    _phase_wall_s: float = math.nan
    _phase_t_s: float | None = None
    _wall0_s: float = math.nan
    _mark_wall_s: float = math.nan
    _last: Observation | None = None

    def __post_init__(self) -> None:
        self.schedule = gate_schedule(self.config)

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    @property
    def flying(self) -> bool:
        """True once take-off was commanded and until the fleet is down."""
        return self.phase in FLYING_PHASES or (
            self.phase is Phase.TAKEOFF and self._awaiting is None
        )

    @property
    def supervised(self) -> bool:
        """The mission is supervised now (faults make the ground station act)."""
        return self.config.supervise and self.phase is Phase.MISSION and self.fault is None

    # -- transitions ------------------------------------------------------------------------

    def _enter(self, phase: Phase, obs: Observation) -> None:
        self.phase = phase
        self._phase_wall_s = obs.wall_s
        self._phase_t_s = obs.clock_t_s
        self._mark_wall_s = math.nan
        self.timeline.append(
            {
                "phase": phase.value,
                "wall_s": round(obs.wall_s - self._wall0_s, 3),
                "t_s": obs.clock_t_s,
            }
        )

    def fail(self, reason: str, obs: Observation | None = None) -> None:
        """End in FAILED with a one-line reason (the first failure wins)."""
        if self.finished:
            return
        self.failed_airborne = self.flying and self.phase is not Phase.LANDING
        self.failure = " ".join(reason.split())
        where = obs if obs is not None else self._last
        if where is not None:
            self._enter(Phase.FAILED, where)
        else:
            self.phase = Phase.FAILED

    def _ask(self, command: Command) -> list[Command]:
        self._awaiting = command
        return [command]

    def update(self, obs: Observation) -> list[Command]:
        """Advance on a new observation; returns what the shell must do now, in order."""
        if math.isnan(self._wall0_s):
            self._wall0_s = obs.wall_s
            self._enter(Phase.DISCOVER, obs)
        self._last = obs
        if self.finished or self._awaiting is not None:
            return []
        cfg = self.config
        waited_s = obs.wall_s - self._phase_wall_s
        views = obs.vehicles
        simulated = obs.simulated or obs.clock_step is not None
        wall_limit_s = cfg.stall_guard_wall_s if simulated else cfg.wall_link_timeout_s
        if self.supervised and obs.faults:
            return self._begin_fault(obs.faults[0], obs)
        if self.fault is not None:
            return self._fault_flow(obs, waited_s)
        if self.phase is not Phase.DISCOVER:
            for sid in cfg.sysids:
                v = views[sid]
                if v.link_age_s > cfg.link_timeout_s:
                    age = "ever" if math.isinf(v.link_age_s) else f"{v.link_age_s:.1f} s"
                    self.fail(f"vehicle {sid} lost: no frame for {age}", obs)
                    return []
                if v.wall_age_s > wall_limit_s:
                    self.fail(
                        f"vehicle {sid} lost: no frame for {v.wall_age_s:.1f} s of wall time", obs
                    )
                    return []
                # A HEARTBEAT alone is a claim (anyone can send one in its name): in the
                # supervised mission the supervision confirms it; before, its descent does.
                if (
                    v.mode == "FAILSAFE"
                    and self.phase is not Phase.LANDING
                    and not self.supervised
                    and v.down_speed_mps >= cfg.supervision.descent_mps
                ):
                    self.fail(f"vehicle {sid} in FAILSAFE during {self.phase.value}", obs)
                    return []
        if obs.clock_stopped:
            self.fail(f"the simulation stopped at t = {obs.clock_t_s:g} s", obs)
            return []
        phase = self.phase
        if phase is Phase.DISCOVER:
            if all(views[s].heard for s in cfg.sysids):
                return self._ask(DISCOVER)
            if waited_s > cfg.discovery_timeout_s:
                missing = [s for s in cfg.sysids if not views[s].heard]
                self.fail(
                    f"vehicles {_ids(missing)} not heard within {cfg.discovery_timeout_s:g} s",
                    obs,
                )
            return []
        if phase is Phase.CLIMB:
            return self._climb(obs, waited_s)
        if phase is Phase.MISSION:
            return self._mission(obs, waited_s)
        if phase is Phase.LANDING:
            if all(not views[s].armed and views[s].landed for s in cfg.sysids):
                self._enter(Phase.DONE, obs)
                self.mission_complete = True
                return []
            up = [s for s in cfg.sysids if views[s].armed or not views[s].landed]
            if not self.gate:
                if waited_s > cfg.land_timeout_s:
                    self.fail(
                        f"vehicles {_ids(up)} not landed and disarmed within "
                        f"{cfg.land_timeout_s:g} s",
                        obs,
                    )
            elif self._landing_sim_s(obs) > cfg.land_timeout_s:
                self.fail(
                    f"vehicles {_ids(up)} not landed and disarmed within "
                    f"{cfg.land_timeout_s:g} s of simulated time",
                    obs,
                )
            elif self._clock_stall_s(obs, waited_s) > cfg.gate_timeout_s:
                self.fail(
                    f"vehicles {_ids(up)} not landed and disarmed: the clock stood still at "
                    f"t = {obs.clock_t_s:g} s for {cfg.gate_timeout_s:g} s of wall time",
                    obs,
                )
        return []

    # -- after a fault: hold the formation, then land it together -----------------------------

    def _begin_fault(self, fault: Fault, obs: Observation) -> list[Command]:
        """The supervision confirmed `fault`: stop measuring the mission, close the gate
        now (with the clock) and hold every vehicle once it is closed."""
        self.fault = FaultLog(fault)
        self._held = False
        self._enter(Phase.HOLD, obs)
        cmds = [window_command(self.start_at_s, fault.detected_t_s)]
        if self.gate:
            step = obs.clock_step if obs.clock_step is not None else 0
            return [*cmds, pause_command(step)]
        return [*cmds, *self._ask(HOLD_ALL)]

    def _down(self, obs: Observation) -> tuple[list[int], list[int]]:
        """(vehicles still up, vehicles lost) while the fleet lands after a fault: a lost
        (silent) vehicle cannot report its landing and is not waited for."""
        cfg = self.config
        up: list[int] = []
        lost: list[int] = []
        for s in cfg.sysids:
            v = obs.vehicles[s]
            if v.link_age_s > cfg.link_timeout_s or v.wall_age_s > cfg.stall_guard_wall_s:
                lost.append(s)
            elif v.armed or not v.landed:
                up.append(s)
        return up, lost

    def _fault_flow(self, obs: Observation, waited_s: float) -> list[Command]:
        cfg = self.config
        log = self.fault
        assert log is not None
        if obs.clock_stopped:
            self.fail(f"{log.fault.reason}; the simulation stopped at t = {obs.clock_t_s:g} s")
            return []
        t_s = obs.clock_t_s if obs.clock_t_s is not None else obs.wall_s
        if self.phase is Phase.HOLD:
            if not self._held:  # waiting for the gate to close (gate mode only)
                if obs.clock_paused:
                    return self._ask(HOLD_ALL)
                if self._clock_stall_s(obs, waited_s) > cfg.gate_timeout_s:
                    self.fail(f"{log.fault.reason}; the clock never held for the hold", obs)
                return []
            if self.gate:
                step = obs.clock_step if obs.clock_step is not None else 0
                if step < self._k_land:
                    if self._clock_stall_s(obs, waited_s) > cfg.gate_timeout_s:
                        self.fail(f"{log.fault.reason}; the clock stood still in the hold", obs)
                    return []
            elif obs.wall_s - self._mark_wall_s < cfg.fault_hold_s:
                return []
            log.land_t_s = t_s
            self._enter(Phase.LAND, obs)
            return self._ask(LAND)
        if self.phase is Phase.LANDING:
            up, lost = self._down(obs)
            if not up:
                note = f"; vehicles {_ids(lost)} lost" if lost else ""
                self.fail(f"{log.fault.reason}; fleet held and landed{note}", obs)
                return []
            if (self._landing_sim_s(obs) if self.gate else waited_s) > cfg.land_timeout_s:
                self.fail(
                    f"{log.fault.reason}; vehicles {_ids(up)} not landed and disarmed within "
                    f"{cfg.land_timeout_s:g} s",
                    obs,
                )
        return []

    def _fault_result(self, command: Command, failures: Mapping[int, str]) -> list[Command]:
        """The outcome of the hold or the landing after a fault: refusals are recorded (a
        disarmed or silent vehicle cannot hold), never a reason to stop landing the rest."""
        log = self.fault
        obs = self._last
        assert log is not None and obs is not None
        if failures:
            log.refused[command.name] = {int(s): r for s, r in failures.items()}
        t_s = obs.clock_t_s if obs.clock_t_s is not None else obs.wall_s
        if command.name == "hold":
            self._held = True
            log.hold_t_s = t_s
            self._mark_wall_s = obs.wall_s
            if self.gate:
                step = obs.clock_step if obs.clock_step is not None else 0
                p = self.config.period_s
                self._k_land = step + max(1, math.ceil(self.config.fault_hold_s / p - 1e-9))
                return [pause_command(self._k_land), START]
            return []
        if command.name == "land":
            self._enter(Phase.LANDING, obs)
            return [START] if self.gate else []
        return []

    def _landing_sim_s(self, obs: Observation) -> float:
        """Simulated seconds since the landing began (0 without a clock)."""
        if obs.clock_t_s is None:
            return 0.0
        return obs.clock_t_s - (self._phase_t_s if self._phase_t_s is not None else 0.0)

    @staticmethod
    def _clock_stall_s(obs: Observation, waited_s: float) -> float:
        """Wall seconds the clock has stood still while this phase waited for it: since the
        last tick, or since the phase began if that was later (or no tick came yet)."""
        if math.isnan(obs.clock_wall_age_s):
            return waited_s
        return min(waited_s, obs.clock_wall_age_s)

    def _climb(self, obs: Observation, waited_s: float) -> list[Command]:
        cfg = self.config
        views = obs.vehicles
        if self.gate is None:
            if obs.clock_step is not None or obs.simulated:
                self.gate = True
            elif waited_s > cfg.clock_detect_s:
                self.gate = False  # no simulation on the bus: wall-time waits
                self._mark_wall_s = obs.wall_s
        if self.gate is None:
            return []
        holding = all(views[s].mode == "HOLD" for s in cfg.sysids)
        if self.gate:
            step = obs.clock_step if obs.clock_step is not None else 0
            t_s = obs.clock_t_s if obs.clock_t_s is not None else 0.0
            if step < self.schedule.k1:
                if self._clock_stall_s(obs, waited_s) > cfg.gate_timeout_s:
                    self.fail(
                        f"the clock did not reach step {self.schedule.k1}: it stood still "
                        f"at step {step} for {cfg.gate_timeout_s:g} s of wall time",
                        obs,
                    )
                return []
            if math.isnan(self._mark_wall_s):
                self._mark_wall_s = obs.wall_s
            if not holding:
                if obs.wall_s - self._mark_wall_s > cfg.hold_wait_s:
                    modes = ", ".join(
                        f"{s} {views[s].mode}" for s in cfg.sysids if views[s].mode != "HOLD"
                    )
                    self.fail(f"not every vehicle in HOLD at t = {t_s:g} s ({modes})", obs)
                return []
            if step == self.schedule.k1:
                start_at = self.schedule.start_at_s
            else:  # the world did not hold at k1: start soon after now (not deterministic)
                self.gate_honoured = False
                start_at = round(t_s + 10.0 * cfg.start_margin_s, 9)
        else:
            if not holding:
                if obs.wall_s - self._mark_wall_s > cfg.takeoff_allowance_s + cfg.hold_wait_s:
                    modes = ", ".join(
                        f"{s} {views[s].mode}" for s in cfg.sysids if views[s].mode != "HOLD"
                    )
                    self.fail(f"not every vehicle in HOLD after take-off ({modes})", obs)
                return []
            start_at = round(obs.epoch_s + cfg.start_margin_s, 3)
        self.start_at_s = start_at
        self._enter(Phase.START, obs)
        return self._ask(start_at_command(start_at))

    def _mission(self, obs: Observation, waited_s: float) -> list[Command]:
        cfg = self.config
        views = obs.vehicles
        leaders_done = all(views[s].mission_complete for s in cfg.leader_sysids)
        if self.gate:
            step = obs.clock_step if obs.clock_step is not None else 0
            if step < self.schedule.k2:
                if self._clock_stall_s(obs, waited_s) > cfg.gate_timeout_s:
                    self.fail(
                        f"the clock did not reach step {self.schedule.k2}: it stood still "
                        f"at step {step} for {cfg.gate_timeout_s:g} s of wall time",
                        obs,
                    )
                return []
            if math.isnan(self._mark_wall_s):
                self._mark_wall_s = obs.wall_s
                if step > self.schedule.k2:
                    self.gate_honoured = False  # the world did not hold the clock at k2
            if not leaders_done:
                if obs.wall_s - self._mark_wall_s > cfg.hold_wait_s:
                    late = [s for s in cfg.leader_sysids if not views[s].mission_complete]
                    self.fail(
                        f"leaders {_ids(late)} did not complete the mission by "
                        f"t = {obs.clock_t_s:g} s",
                        obs,
                    )
                return []
        else:
            limit_s = cfg.start_margin_s + cfg.duration_s + cfg.hold_s + cfg.gate_timeout_s
            if not leaders_done:
                if waited_s > limit_s:
                    late = [s for s in cfg.leader_sysids if not views[s].mission_complete]
                    self.fail(f"leaders {_ids(late)} did not complete the mission", obs)
                return []
            if math.isnan(self._mark_wall_s):
                self._mark_wall_s = obs.wall_s
            if obs.wall_s - self._mark_wall_s < cfg.hold_s:
                return []
        self._enter(Phase.LAND, obs)
        return [RECORD_FINAL, *self._ask(LAND)]

    def on_result(self, command: Command, failures: Mapping[int, str]) -> list[Command]:
        """The outcome of a blocking command; returns the next commands."""
        if self._awaiting is None or command != self._awaiting:
            return []
        self._awaiting = None
        obs = self._last
        if obs is None or self.finished:
            return []
        if self.fault is not None:
            return self._fault_result(command, failures)
        if failures:
            parts = [f"vehicle {s}: {r}" if s else r for s, r in sorted(failures.items())]
            self.fail(f"{_REFUSED.get(command.name, command.name)}: {'; '.join(parts)}", obs)
            return []
        name = command.name
        if name == "discover":
            self._enter(Phase.UPLOAD, obs)
            return self._ask(UPLOAD)
        if name == "upload":
            self._enter(Phase.VERIFY, obs)
            return self._ask(VERIFY)
        if name == "verify":
            self._enter(Phase.ARM, obs)
            return self._ask(ARM)
        if name == "arm":
            self._enter(Phase.TAKEOFF, obs)
            return self._ask(takeoff_command(self.config.z_m))
        if name == "takeoff":
            self._enter(Phase.CLIMB, obs)
            return [pause_command(self.schedule.k1), START]
        if name == "start_at":
            if self.gate and obs.clock_step is not None and obs.clock_step > self.schedule.k1:
                self.gate_honoured = False  # the clock moved on while the command was sent
            self._enter(Phase.MISSION, obs)
            end = self.start_at_s + self.config.duration_s
            cmds = [window_command(self.start_at_s, end)]
            if self.gate:
                k2 = self.schedule.k2
                if not self.gate_honoured:
                    k2 = max(k2, math.ceil((end + self.config.hold_s) / self.config.period_s))
                self.schedule = GateSchedule(
                    self.schedule.k1,
                    self.schedule.t_k1_s,
                    self.start_at_s,
                    end,
                    k2,
                    step_time_s(k2, self.config.period_s),
                )
                cmds += [pause_command(k2), START]
            return cmds
        if name == "land":
            if self.gate and obs.clock_step is not None and obs.clock_step > self.schedule.k2:
                self.gate_honoured = False
            self._enter(Phase.LANDING, obs)
            return [START] if self.gate else []
        return []


def _ids(ids: Sequence[int]) -> str:
    return ",".join(str(i) for i in ids) if ids else "none"


# ---- the shell ------------------------------------------------------------------------------


@dataclass
class FlightRecord:
    """What the shell measured besides the procedure's own state."""

    upload_wall_time_s: float = math.nan
    verify_wall_time_s: float = math.nan
    fence_upload_wall_time_s: float = math.nan
    fence_verify_wall_time_s: float = math.nan
    discovery_wall_time_s: float = math.nan
    final_position_error_m: float = math.nan
    final_positions_enu_m: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    command_wall_s: dict[str, float] = field(default_factory=dict)


def observe(link: FleetLink) -> Observation:
    """A snapshot of the link's telemetry (takes the telemetry lock)."""
    now = time.monotonic()
    with link.changed:
        state = link.state
        if not state.simulated:
            state.supervise(now)  # with a clock, every tick runs the supervision's check
        views = {
            s: VehicleView(
                heard=v.heartbeat,
                link_age_s=state.link_age_s(s, now),
                mode=v.mode,
                armed=v.armed,
                landed=v.landed,
                mission_complete=v.mission_complete,
                wall_age_s=state.wall_age_s(s, now) if v.heartbeat else 0.0,
                down_speed_mps=v.down_speed_mps,
            )
            for s, v in state.vehicles.items()
        }
        clock = state.clock
        return Observation(
            wall_s=now,
            epoch_s=time.time(),
            clock_step=None if clock is None else clock.step,
            clock_t_s=None if clock is None else clock.t_s,
            vehicles=views,
            clock_stopped=clock is not None and clock.stop,
            simulated=state.simulated,
            clock_wall_age_s=math.nan if clock is None else max(0.0, now - clock.wall_s),
            clock_paused=clock is not None and clock.paused,
            faults=() if state.supervisor is None else tuple(state.supervisor.faults),
        )


class CommandLink(Protocol):
    """What executes the procedure's blocking commands: the MAVSDK `FleetLink` (bus runs)
    and the in-memory `ground_station.fleet.memory_link.MemoryLink` (the in-process run).
    Each request goes to every vehicle and returns one outcome per vehicle."""

    def discover(self, timeout_s: float) -> float: ...

    def upload_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]: ...

    def verify_missions(
        self, missions: Mapping[int, Sequence[MissionItemInt]]
    ) -> list[CommandOutcome]: ...

    def upload_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]: ...

    def verify_fences(self, fence: Sequence[MissionItemInt]) -> list[CommandOutcome]: ...

    def arm(self) -> list[CommandOutcome]: ...

    def takeoff(self, altitude_m: float) -> list[CommandOutcome]: ...

    def start_mission_at(self, start_at_s: float) -> list[CommandOutcome]: ...

    def land(self) -> list[CommandOutcome]: ...

    def hold(self) -> list[CommandOutcome]: ...


def execute_blocking(
    link: CommandLink,
    cmd: Command,
    missions: Mapping[int, Sequence[MissionItemInt]],
    fence: Sequence[MissionItemInt],
    config: ProcedureConfig,
    record: FlightRecord,
) -> dict[int, str]:
    """Execute a blocking command on `link`; the failures by system id (0: the fleet), for
    `Procedure.on_result`. The upload is the missions, then (if they all went) the fence
    (none if empty); the check is the same order (the wall times go into `record`)."""
    t0 = time.monotonic()
    failures: dict[int, str] = {}
    name = cmd.name
    outcomes: list[CommandOutcome] = []
    try:
        if name == "discover":
            record.discovery_wall_time_s = link.discover(config.discovery_timeout_s)
        elif name == "upload":  # the missions, then (if they all went) the fences
            outcomes = link.upload_missions(missions)
            record.upload_wall_time_s = time.monotonic() - t0
            if fence and all(o.ok for o in outcomes):
                t1 = time.monotonic()
                outcomes = link.upload_fences(fence)
                record.fence_upload_wall_time_s = time.monotonic() - t1
        elif name == "verify":
            outcomes = link.verify_missions(missions)
            record.verify_wall_time_s = time.monotonic() - t0
            if fence and all(o.ok for o in outcomes):
                t1 = time.monotonic()
                outcomes = link.verify_fences(fence)
                record.fence_verify_wall_time_s = time.monotonic() - t1
        elif name == "arm":
            outcomes = link.arm()
        elif name == "takeoff":
            outcomes = link.takeoff(cmd.altitude_m)
        elif name == "start_at":
            outcomes = link.start_mission_at(cmd.start_at_s)
        elif name == "land":
            outcomes = link.land()
        elif name == "hold":
            outcomes = link.hold()
    except Exception as exc:
        failures[0] = " ".join(str(exc).split()) or type(exc).__name__
        outcomes = []
    for o in outcomes:
        if not o.ok:
            failures[o.sysid] = o.reason
    return failures


def run_procedure(
    link: FleetLink,
    plan: FlightPlan,
    procedure: Procedure,
    *,
    deadline_s: float,
    on_tick: Callable[[Procedure, Observation], None] | None = None,
    poll_s: float = 0.1,
    min_interval_s: float = 0.02,
) -> FlightRecord:
    """Drive `procedure` on `link` until it ends or the wall-clock deadline (monotonic)."""
    from ground_station.monitor import final_position_error_m

    record = FlightRecord()

    def execute(cmd: Command) -> list[Command]:
        t0 = time.monotonic()
        name = cmd.name
        if name == "pause":
            link.publish_pause(cmd.step)
            return []
        if name == "start":
            link.publish_start()
            return []
        if name == "mission_window":
            with link.changed:
                if link.state.monitor is not None:
                    link.state.monitor.set_mission_window(cmd.start_at_s, cmd.end_s)
            return []

        if name == "record_final":
            with link.changed:
                positions = {
                    s: v.position_enu_m
                    for s, v in link.state.vehicles.items()
                    if v.position_enu_m is not None
                }
            record.final_positions_enu_m = dict(positions)
            record.final_position_error_m = final_position_error_m(positions, plan.targets_enu_m)
            return []
        failures = execute_blocking(link, cmd, plan.missions, plan.fence, procedure.config, record)
        record.command_wall_s[name] = round(time.monotonic() - t0, 3)
        procedure.update(observe(link))  # the latest state before the result
        follow = procedure.on_result(cmd, failures)
        sync_supervision(link, procedure)
        return follow

    pending: list[Command] = []
    while not procedure.finished:
        if time.monotonic() > deadline_s:
            procedure.fail(f"timed out in phase {procedure.phase.value} (--timeout-s)")
            break
        obs = observe(link)
        pending += procedure.update(obs)
        while pending:
            pending = execute(pending[0]) + pending[1:]
        sync_supervision(link, procedure)
        if on_tick is not None:
            on_tick(procedure, obs)
        if not procedure.finished:
            with link.changed:  # woken by new telemetry or a tick, at most poll_s later
                link.changed.wait(poll_s)
            pause_s = min_interval_s - (time.monotonic() - obs.wall_s)
            if pause_s > 0.0:
                with link.changed:
                    link.changed.wait(pause_s)
    if on_tick is not None:
        on_tick(procedure, observe(link))
    return record


def sync_supervision(link: FleetLink, procedure: Procedure) -> None:
    """Make the link's supervision follow the procedure: active exactly while the mission
    is supervised (`Procedure.supervised`: from the accepted common start until the ground
    station commands the landing or a hold), closing the gate at once on a fault when the
    clock gate is in use."""
    with link.changed:
        state = link.state
        sup = state.supervisor
        if sup is None:
            return
        if procedure.supervised and not sup.active:
            now = time.monotonic()
            start_s = procedure.start_at_s
            if not procedure.gate:  # start_at_s is epoch time; the supervision's is monotonic
                start_s += now - time.time()
            end_s = start_s + procedure.config.duration_s
            sup.start(SupervisionWindow(start_s, end_s), state.now_s(now))
            state.pause_on_fault = bool(procedure.gate)
            state.gate_pause_step = procedure.schedule.k2 if procedure.gate else None
        elif not procedure.supervised and sup.active:
            sup.stop()
            state.pause_on_fault = False


def abort_flight(link: FleetLink, procedure: Procedure) -> None:
    """After a failure in the air: command every vehicle to land and let the clock run
    (best effort; outcomes are not waited for beyond MAVSDK's own command timeout)."""
    if procedure.gate is not False:
        link.publish_start()
    link.land()
