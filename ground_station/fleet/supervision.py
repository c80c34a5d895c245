"""Live supervision of the fleet during the mission (pure, driven by the clock's t_s).

Throughout the mission (from the common start command until the ground station itself
commands a hold or the landing) the ground station watches every vehicle and turns what it
sees into at most one `Fault` per vehicle, stamped with the clock time of the first evidence
(`onset_t_s`) and of the confirmation (`detected_t_s`; simulated seconds with a simulation on
the bus, wall seconds without). Four causes:

- **silent** (`CAUSE_SILENT`): no valid frame at all from the vehicle (`on_heard`: its
  telemetry is about 40 frames per second, at least 3 of them at every 10 Hz report instant:
  ATTITUDE, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED) for `silence_s` of clock time;
  checked at every clock tick, so it is detected `silence_s` to `silence_s` + one period
  after the last frame. Absence cannot be forged: no confirmation is needed.
- **deviation** (`CAUSE_DEVIATION`): the vehicle's distance from its desired position (the
  `FleetMonitor`'s deviation of each of its position reports) beyond delta in
  `deviation_reports` consecutive reports (one stray report is not enough).
- **disarmed** (`CAUSE_DISARMED`) and **mode** (`CAUSE_MODE`): a HEARTBEAT says the vehicle
  is disarmed, or in a mode it was not told to fly (anything but MISSION; HOLD is expected
  before the common start, after the plan's end and once its mission is complete), or in
  MAV_STATE_CRITICAL (the vehicle's own failsafe: PX4 AUTO.LOITER + CRITICAL while it
  brakes and holds, AUTO.LAND + CRITICAL once it lands; "FAILSAFE" either way).

A HEARTBEAT is a *claim*, not yet a fault: one status message in a vehicle's name (five
heartbeats with CRITICAL, from anyone on the bus: vehicles do not sign yet) must not abort
the fleet by itself. The claim becomes a fault only when the vehicle's own telemetry on
other streams confirms it, after the claim:

- it descends: LOCAL_POSITION_NED down speed >= `descent_mps` (the formation flies level;
  a disarmed vehicle falls, a failsafe or a landing descends);
- it leaves its desired position: deviation beyond delta in one report;
- its setpoint stream (POSITION_TARGET_LOCAL_NED, 10 Hz) stops for `setpoint_silence_s`
  while it still reports positions (a disarmed autopilot has no setpoint: motors idle), or a
  setpoint leaves the plan: position farther than `setpoint_tolerance_m`, or velocity
  farther than `setpoint_speed_tolerance_mps`, from the plan's desired state at the
  setpoint's own time stamp (a HOLD freezes the setpoint while the plan moves on);
- for a disarm, EXTENDED_SYS_STATE says it is on the ground.

A later HEARTBEAT that contradicts the claim (armed, an expected mode, not CRITICAL) clears
it. A real disarm in flight is confirmed within a few tenths of a second (the fall, the
setpoint gone); a HOLD while the plan stands still is not visible in any stream until the
plan moves (and is harmless until then).

Invalid input never raises: a non-finite field is dropped and counted (`dropped`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

CAUSE_SILENT = "silent"
CAUSE_DEVIATION = "deviation"
CAUSE_DISARMED = "disarmed"
CAUSE_MODE = "mode"
CAUSES = (CAUSE_DISARMED, CAUSE_MODE, CAUSE_SILENT, CAUSE_DEVIATION)

MISSION_MODE = "MISSION"
HOLD_MODE = "HOLD"

Vec3 = tuple[float, float, float]
DesiredState = Callable[[float], tuple[Mapping[int, Vec3], Mapping[int, Vec3]] | None]
"""desired(t_s) -> ({sysid: position_enu_m}, {sysid: velocity_enu_m_s}) of the plan at the
vehicles' time stamp t_s (s), or None outside the mission window."""


FALSE_SILENCE = 1e-7
"""The chance per report that a lossy link's losses alone make a vehicle look silent
(`SupervisionConfig.for_link_loss`)."""


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class SupervisionConfig:
    """Thresholds of the live supervision (times in clock seconds: simulated with a
    simulation on the bus, wall without).

    silence_s: a vehicle without any frame this long is silent (at least 3 frames at every
    10 Hz report instant);
    descent_mps: a down speed that confirms a claim (the mission is flown level);
    setpoint_silence_s: a setpoint stream gap that confirms a claim (10 Hz stream);
    setpoint_tolerance_m, setpoint_speed_tolerance_mps: how far a setpoint may be from the
    plan's desired position and velocity before it confirms a claim (a follower's setpoint
    is its leaders' setpoints combined, heard one period late: a few centimetres off);
    deviation_reports: consecutive position reports beyond delta that make a deviation
    fault.
    """

    silence_s: float = 0.5
    descent_mps: float = 0.5
    setpoint_silence_s: float = 0.3
    setpoint_tolerance_m: float = 0.15
    setpoint_speed_tolerance_mps: float = 0.15
    deviation_reports: int = 2

    def __post_init__(self) -> None:
        for name in (
            "silence_s",
            "descent_mps",
            "setpoint_silence_s",
            "setpoint_tolerance_m",
            "setpoint_speed_tolerance_mps",
        ):
            _positive(name, float(getattr(self, name)))
        if self.deviation_reports < 1:
            raise ValueError(f"deviation_reports must be >= 1, got {self.deviation_reports}")

    @classmethod
    def for_link_loss(
        cls,
        loss: float,
        report_period_s: float = 0.1,
        false_alarm: float = FALSE_SILENCE,
        frames_per_report: int = 3,
    ) -> SupervisionConfig:
        """The thresholds for a link that loses a fraction `loss` of the frames (0..1), each
        independently: lost telemetry must not look like a silent vehicle.

        Silence is the loss of every frame of n consecutive report instants
        (`report_period_s` apart, 10 Hz), each with at least `frames_per_report` frames: by
        chance with probability loss**(frames_per_report * n) per instant; n is the smallest
        with that <= false_alarm (1e-7: at 30% loss n = 5, 0.5 s, the clean link's default;
        about one false silence in 10^7 instants, a case1 flight has 5 x 10^4 per vehicle).
        The setpoint silence that confirms a claim watches one stream alone (loss**n: at 30%
        loss n = 14, 1.4 s). A clean link (loss 0) keeps the defaults."""
        base = cls()
        if not (math.isfinite(loss) and 0.0 < loss < 1.0):
            return base

        def instants(frames: int) -> int:
            return math.ceil(math.log(false_alarm) / (frames * math.log(loss)) - 1e-9)

        return cls(
            silence_s=max(base.silence_s, round(instants(frames_per_report) * report_period_s, 9)),
            descent_mps=base.descent_mps,
            setpoint_silence_s=max(
                base.setpoint_silence_s, round(instants(1) * report_period_s, 9)
            ),
            setpoint_tolerance_m=base.setpoint_tolerance_m,
            setpoint_speed_tolerance_mps=base.setpoint_speed_tolerance_mps,
            deviation_reports=base.deviation_reports,
        )


@dataclass(frozen=True)
class SupervisionWindow:
    """The mission being supervised, in clock time (s): before `start_at_s` (the common
    start) and from `mission_end_s` (the plan's end) on, HOLD is an expected mode."""

    start_at_s: float
    mission_end_s: float


@dataclass(frozen=True)
class Fault:
    """One vehicle's confirmed fault: cause (`CAUSES`), a one-line detail, the clock time
    of the first evidence (onset_t_s) and of the confirmation (detected_t_s), in s."""

    sysid: int
    cause: str
    detail: str
    onset_t_s: float
    detected_t_s: float

    @property
    def latency_s(self) -> float:
        """Clock seconds from the first evidence to the detection."""
        return self.detected_t_s - self.onset_t_s

    @property
    def reason(self) -> str:
        return (
            f"vehicle {self.sysid} {self.detail} (detected at t = {self.detected_t_s:.2f} s, "
            f"{self.latency_s:.2f} s after the first sign)"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "sysid": self.sysid,
            "cause": self.cause,
            "detail": self.detail,
            "onset_t_s": round(self.onset_t_s, 6),
            "detected_t_s": round(self.detected_t_s, 6),
            "latency_s": round(self.latency_s, 6),
        }


@dataclass
class _Claim:
    """What a HEARTBEAT claims and is not confirmed yet."""

    cause: str
    text: str
    onset_t_s: float


@dataclass
class _Watch:
    """One vehicle's supervision state (clock times in s, NaN until known)."""

    heard_t_s: float = math.nan
    position_t_s: float = math.nan
    setpoint_t_s: float = math.nan
    deviation_streak: int = 0
    deviation_onset_t_s: float = math.nan
    claim: _Claim | None = None
    mode: str = "?"
    mission_complete: bool = False


class Supervisor:
    """Turns every vehicle's telemetry into faults while `active` (see the module docstring).

    Feed it with on_heartbeat / on_position / on_setpoint / on_landed_state / on_deviation as
    messages arrive and on_clock(t_s) at every tick; each returns the faults it confirmed.
    `faults` holds every fault in order (one per vehicle); `first` is the one that counts.
    """

    def __init__(
        self,
        sysids: Iterable[int],
        delta_m: float,
        config: SupervisionConfig | None = None,
        desired: DesiredState | None = None,
    ) -> None:
        self.config = config if config is not None else SupervisionConfig()
        self.delta_m = float(delta_m)
        self._desired = desired
        self._watch = {int(s): _Watch() for s in sysids}
        self.window: SupervisionWindow | None = None
        self.started_t_s = math.nan
        self.faults: list[Fault] = []
        self.dropped = 0
        """Reports with non-finite fields (dropped, never raised)."""

    @property
    def active(self) -> bool:
        return self.window is not None

    @property
    def first(self) -> Fault | None:
        return self.faults[0] if self.faults else None

    def faulted(self, sysid: int) -> bool:
        return any(f.sysid == sysid for f in self.faults)

    # -- lifecycle ------------------------------------------------------------------------

    def start(self, window: SupervisionWindow, t_s: float) -> None:
        """Supervise from clock time t_s (the common start command was accepted)."""
        self.window = window
        self.started_t_s = float(t_s)
        for w in self._watch.values():
            w.claim = None
            w.deviation_streak = 0

    def stop(self) -> None:
        """No new faults (the ground station itself commands the fleet now)."""
        self.window = None

    # -- evidence -------------------------------------------------------------------------

    def _expected(self, w: _Watch, t_s: float) -> bool:
        if w.mode == MISSION_MODE:
            return True
        if w.mode != HOLD_MODE or self.window is None:
            return False
        return w.mission_complete or not (self.window.start_at_s <= t_s < self.window.mission_end_s)

    def on_heartbeat(
        self, sysid: int, t_s: float, mode: str, armed: bool, critical: bool,
        mission_complete: bool = False,
    ) -> list[Fault]:  # fmt: skip
        """A HEARTBEAT in vehicle `sysid`'s name at clock time t_s: a claim, or its end."""
        w = self._watch.get(sysid)
        if w is None:
            return []
        w.mode = mode
        w.mission_complete = bool(mission_complete)
        if not self.active or self.faulted(sysid):
            return []
        if not armed:
            claim = _Claim(CAUSE_DISARMED, f"disarmed in flight (mode {mode})", t_s)
        elif not self._expected(w, t_s):
            claim = _Claim(CAUSE_MODE, f"left the mission: mode {mode}", t_s)
        elif critical:
            claim = _Claim(CAUSE_MODE, f"reports MAV_STATE_CRITICAL in mode {mode}", t_s)
        else:
            w.claim = None  # the vehicle says it is flying the mission
            return []
        if w.claim is None or w.claim.cause != claim.cause:
            w.claim = claim
        return []

    def on_heard(self, sysid: int, t_s: float) -> None:
        """A valid frame of any kind from vehicle `sysid` arrived at clock time t_s."""
        w = self._watch.get(sysid)
        if w is not None:
            w.heard_t_s = t_s

    def on_position(self, sysid: int, t_s: float, down_speed_mps: float) -> list[Fault]:
        """A LOCAL_POSITION_NED of vehicle `sysid` heard at clock time t_s (vd, m/s down)."""
        w = self._watch.get(sysid)
        if w is None:
            return []
        if not math.isfinite(down_speed_mps):
            self.dropped += 1
            return []
        w.position_t_s = t_s
        if w.claim is not None and down_speed_mps >= self.config.descent_mps:
            return self._confirm(sysid, w, t_s, f"descending at {down_speed_mps:.2f} m/s")
        return []

    def wants_setpoint(self, sysid: int) -> bool:
        """True when a setpoint of vehicle `sysid` would be compared with the plan (a claim
        is open): the link decodes the setpoint stream only then."""
        w = self._watch.get(sysid)
        return w is not None and w.claim is not None

    def on_setpoint_seen(self, sysid: int, t_s: float) -> None:
        """A setpoint of vehicle `sysid` arrived at clock time t_s (not decoded)."""
        w = self._watch.get(sysid)
        if w is not None:
            w.setpoint_t_s = t_s

    def on_setpoint(
        self,
        sysid: int,
        t_s: float,
        stamp_s: float,
        position_enu_m: tuple[float, float, float],
        velocity_enu_m_s: tuple[float, float, float],
    ) -> list[Fault]:
        """A POSITION_TARGET_LOCAL_NED of vehicle `sysid` heard at clock time t_s, stamped
        stamp_s (its time_boot, s): compared with the plan only while a claim is open."""
        w = self._watch.get(sysid)
        if w is None:
            return []
        if not all(math.isfinite(x) for x in (stamp_s, *position_enu_m, *velocity_enu_m_s)):
            self.dropped += 1
            return []
        w.setpoint_t_s = t_s
        if w.claim is None or self._desired is None:
            return []
        desired = self._desired(stamp_s)
        if desired is None or sysid not in desired[0]:
            return []
        d_pos = math.dist(position_enu_m, desired[0][sysid])
        d_vel = math.dist(velocity_enu_m_s, desired[1][sysid])
        cfg = self.config
        if d_pos > cfg.setpoint_tolerance_m:
            return self._confirm(sysid, w, t_s, f"setpoint {d_pos:.2f} m off the plan")
        if d_vel > cfg.setpoint_speed_tolerance_mps:
            return self._confirm(sysid, w, t_s, f"setpoint velocity {d_vel:.2f} m/s off the plan")
        return []

    def on_landed_state(self, sysid: int, t_s: float, on_ground: bool) -> list[Fault]:
        """EXTENDED_SYS_STATE: on the ground confirms a disarm claim."""
        w = self._watch.get(sysid)
        if w is None or w.claim is None or not on_ground:
            return []
        if w.claim.cause != CAUSE_DISARMED:
            return []
        return self._confirm(sysid, w, t_s, "on the ground")

    def on_deviation(self, t_s: float, deviation_m: Mapping[int, float]) -> list[Fault]:
        """Deviations (m) of one or more vehicles' position reports at clock time t_s."""
        out: list[Fault] = []
        for sysid, dev in deviation_m.items():
            w = self._watch.get(sysid)
            if w is None:
                continue
            if not math.isfinite(dev):
                self.dropped += 1
                continue
            if dev <= self.delta_m:
                w.deviation_streak = 0
                continue
            if w.deviation_streak == 0:
                w.deviation_onset_t_s = t_s
            w.deviation_streak += 1
            if not self.active or self.faulted(sysid):
                continue
            if w.claim is not None:
                out += self._confirm(sysid, w, t_s, f"{dev:.2f} m from its desired position")
            elif w.deviation_streak >= self.config.deviation_reports:
                out += self._add(
                    Fault(
                        sysid,
                        CAUSE_DEVIATION,
                        f"deviates {dev:.2f} m from its desired position (delta "
                        f"{self.delta_m:g} m, {w.deviation_streak} reports)",
                        w.deviation_onset_t_s,
                        t_s,
                    )
                )
        return out

    def on_clock(self, t_s: float) -> list[Fault]:
        """Clock time t_s (every tick): silent vehicles, setpoint streams gone quiet."""
        if not self.active or not math.isfinite(t_s):
            return []
        cfg = self.config
        out: list[Fault] = []
        for sysid, w in self._watch.items():
            if self.faulted(sysid):
                continue
            last = w.position_t_s if math.isfinite(w.position_t_s) else -math.inf
            heard = max(last, w.heard_t_s if math.isfinite(w.heard_t_s) else -math.inf)
            since = max(heard, self.started_t_s)
            if t_s - since > cfg.silence_s:
                when = "ever" if math.isinf(heard) else f"since t = {heard:.2f} s"
                out += self._add(
                    Fault(
                        sysid,
                        CAUSE_SILENT,
                        f"stopped reporting (no frame {when}, {t_s - since:.2f} s of clock time)",
                        since,
                        t_s,
                    )
                )
                continue
            if w.claim is None:
                continue
            sp = w.setpoint_t_s if math.isfinite(w.setpoint_t_s) else -math.inf
            gap_from = max(sp, self.started_t_s)
            if t_s - gap_from >= cfg.setpoint_silence_s and t_s - last < cfg.setpoint_silence_s:
                out += self._confirm(
                    sysid, w, t_s, f"no setpoint for {t_s - gap_from:.2f} s (motors idle)"
                )
        return out

    # -- faults ---------------------------------------------------------------------------

    def _confirm(self, sysid: int, w: _Watch, t_s: float, evidence: str) -> list[Fault]:
        claim = w.claim
        if claim is None or not self.active or self.faulted(sysid):
            return []
        w.claim = None
        return self._add(
            Fault(sysid, claim.cause, f"{claim.text}, confirmed: {evidence}", claim.onset_t_s, t_s)
        )

    def _add(self, fault: Fault) -> list[Fault]:
        self.faults.append(fault)
        return [fault]


@dataclass
class FaultLog:
    """What the ground station did about the first fault (for ground_station.json)."""

    fault: Fault
    hold_t_s: float = math.nan
    land_t_s: float = math.nan
    refused: dict[str, dict[int, str]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.fault.as_dict(),
            "hold_t_s": None if math.isnan(self.hold_t_s) else self.hold_t_s,
            "land_t_s": None if math.isnan(self.land_t_s) else self.land_t_s,
            "refused": {k: {str(s): r for s, r in v.items()} for k, v in self.refused.items()},
        }


def fleet_desired(
    sysids: Iterable[int], sample: Callable[[float], tuple[FloatArray, FloatArray] | None]
) -> DesiredState:
    """A DesiredState from a sampler returning (N, 3) positions and velocities in the
    order of `sysids` (the FleetMonitor's `desired_state`)."""
    ids = tuple(sysids)

    def desired(t_s: float) -> Any:
        got = sample(t_s)
        if got is None:
            return None
        pos, vel = got
        return (
            {s: (float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])) for i, s in enumerate(ids)},
            {s: (float(vel[i, 0]), float(vel[i, 1]), float(vel[i, 2])) for i, s in enumerate(ids)},
        )

    return desired
