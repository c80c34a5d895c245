"""The autopilot: flight modes, arming checks and mission execution (pure, driven by t_s).

The contract between the MAVLink endpoint (`vehicle.endpoint`), the in-process simulator and
this module: commands (set_mission, arm, disarm, takeoff, start_mission, hold, land, plus
gcs_heartbeat and leader_mission_complete) return a CommandResult, and update() is called once
per control period with the vehicle's state and the latest leader setpoints heard on the link;
it returns the Setpoint the controller tracks. Every mode change and every refusal is queued as
an AutopilotEvent (drain_events), which the endpoint sends as STATUSTEXT.

Modes (as PX4, armed is a separate flag):

    STANDBY --arm--> STANDBY(armed) --takeoff--> TAKEOFF --(altitude reached)--> HOLD
    HOLD --start_mission--> MISSION --(last waypoint time)--> HOLD
    TAKEOFF / HOLD / MISSION --land--> LAND --(touchdown)--> STANDBY (disarmed)
    TAKEOFF / HOLD / MISSION --(GCS link lost, leader lost, fence breach)--> FAILSAFE
    FAILSAFE: brake and hold --(failsafe_land_timeout_s)--> land in place --> STANDBY
    FAILSAFE --land--> LAND;  FAILSAFE --hold--> HOLD (the operator takes over)
    TAKEOFF / MISSION / LAND --hold--> HOLD (from TAKEOFF / MISSION it brakes first)

Design choices (see also AutopilotConfig):
- start_mission is accepted only in HOLD (airborne, after a take-off); from the ground it is
  refused ("take off first"), the ground station sequences arm, takeoff, start_mission.
- Mission clock: starts at start_at_s (a common commanded time, so that the whole fleet starts
  together) or, when none is given, now plus the time a leader needs to reach its first
  waypoint. Until then the vehicle is in MISSION but waits: a leader flies a minimum-jerk
  transfer from its hold position to its first waypoint (zero-length when it is already
  within the acceptance radius), a follower holds. A start_mission always starts from item 0.
- Leaders emit "item_reached" for waypoint k when the mission time passes its time (item 0 at
  the start), "mission_complete" after the last, and then HOLD at the last waypoint.
- Followers: formation follow (paper Section VI-B) from the leader setpoints given to
  update(); a leader setpoint missing or older than leader_timeout_s once the mission clock
  runs sends the follower to FAILSAFE (leader lost, below). A follower's mission is complete
  when the endpoint
  has reported all three leaders complete through leader_mission_complete(); without those
  reports it keeps following its (holding) leaders until commanded.
- Yaw: take-off, hold and land keep the yaw the vehicle had when the mode was entered; in
  MISSION every vehicle flies config.mission_yaw_rad (0: not a combination of the leaders').
- A commanded hold is HOLD at once (reported as HOLD, PX4 AUTO.LOITER) and, from MISSION
  or TAKEOFF, first comes to rest with the link-loss failsafe's braking (`_smooth_stop`,
  one code for both): a leader stops ON its trajectory and a take-off on its climb
  (`TimeScaledStop` over failsafe_brake_s, no setpoint step), a follower keeps flying its
  alpha combination of its leaders (commanded HOLD at the same step, they brake the same
  way) until their setpoints are at rest, then holds there; so a formation held by the
  ground station stays an affine image of its leaders and keeps its validated geometry. A
  follower whose leaders are not at rest failsafe_brake_s + leader_timeout_s after the
  command (they were not held), or whose leader setpoints go missing, brakes on its own
  (`BrakeToRest`, a "warning" event). While braking, start_mission and set_mission are
  refused. From LAND (or a landing failsafe) it holds the current desired position at
  once; a hold in HOLD is "Already holding"; in FAILSAFE a stop still braking (or a
  follower still following its braking leaders) goes on and then holds, else it holds the
  current desired position at once.
- Arming needs: STANDBY, finite position and velocity, on the ground (reported contact and
  z <= ground_altitude_tolerance_m), a mission (unless require_mission_to_arm is False) and,
  for a leader, the first waypoint within max_first_waypoint_distance_m horizontally. Disarm
  is refused in the air unless forced; landing and failsafe disarm on touchdown; an armed
  vehicle that does not take off within preflight_disarm_timeout_s disarms.
- FAILSAFE keeps the formation safe: the vehicle first brakes smoothly and holds, and lands
  in place only failsafe_land_timeout_s after the failsafe began (None: holds until
  commanded). In FAILSAFE only hold (-> HOLD: the operator takes over, after the failsafe's
  brake if it is still braking), land (-> LAND) and disarm are accepted; nothing resumes the
  mission by itself.
  Every failsafe entry is an event of kind "failsafe" (STATUSTEXT CRITICAL) naming the cause.
  The causes:
  - Ground-station link lost: once a first gcs_heartbeat() has been received, more than
    gcs_link_timeout_s without one in TAKEOFF, HOLD or MISSION. Every vehicle of the fleet
    hears the same heartbeats, so all of them brake together: a leader stops ON its
    trajectory (`TimeScaledStop`: its mission clock slows to a standstill over
    failsafe_brake_s, so it passes only through planned positions and its setpoint has no
    step), a take-off stops on its climb the same way, a vehicle in HOLD holds, and a
    follower keeps flying its alpha combination of its leaders' setpoints (which now stop),
    so the formation keeps its planned geometry. A heartbeat after the loss is reported
    (event "warning", once) and changes nothing else.
  - Leader lost (a follower in MISSION or following in FAILSAFE): the follower brakes from
    its last desired state (the alpha combination of the leaders' last setpoints,
    `BrakeToRest` over failsafe_brake_s) and holds; the other followers of those leaders
    see the same setpoints age and stop the same way, together.
  - Fence breach (`set_fence`), checked every fence_check_period_s (0.1 s) in TAKEOFF,
    HOLD, MISSION and while a follower follows in FAILSAFE: the desired position predicted
    fence_horizon_s ahead
    (p + v h + a h^2 / 2) inside an exclusion polygon or outside the inclusion polygon, or
    the measured position breaching it (fence_inclusion_tolerance_m of slack outside the
    inclusion polygon), or the measured motion predicted inside an exclusion polygon (the
    desired prediction shifted by the tracking error, position + velocity error x h: a
    vehicle pushed toward a no-fly zone by a gust is caught ahead of the zone): the vehicle
    brakes from its desired state (`BrakeToRest` over min(failsafe_brake_s,
    fence_horizon_s): it comes to rest within half the horizon's travel, before the
    predicted breach; an instant hold at speed v would overshoot by about 0.5 v s) and
    holds there; with fence_horizon_s = 0 it holds at once.
  - The host's fail_safe() (a vehicle whose own guidance failed): lands in place at once.
  - Battery (`battery_state`, told by the host at each change of the pack's charge state,
    `vehicle.battery`): LOW is a warning; CRITICAL or EMERGENCY lands in place at once, as
    PX4 with COM_LOW_BAT_ACT = 2 (land at critical), once per change (the operator may
    take over with hold or land afterwards), or only warns with critical_battery_lands
    False (COM_LOW_BAT_ACT = 0); arming is refused from then on either way.
- Reconfiguration (`reconfigure`, a ground station's PARAM_SET, `vehicle.parameters`): the
  new limits and timeouts apply to what is planned or timed from then on.
- Fence: set_fence() stores it; a leader mission whose straight segments between waypoints
  enter an exclusion polygon or leave the inclusion polygon is refused (set_mission), and so
  is a fence that the stored leader mission would violate (set_fence); followers' paths
  depend on their leaders, so a follower checks only its own desired position in flight.

Flight phases, failsafes and the mission yaw: paper notes 23 and 15.
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from fleet_wire.mission_items import FenceSpec
from vehicle.errors import VehicleConfigError
from vehicle.geofence import Geofence
from vehicle.guidance import (
    BrakeToRest,
    GuidanceLimits,
    LandingProfile,
    LeaderGuidance,
    MinJerkMove,
    TimeScaledStop,
    formation_setpoint,
    hold_setpoint,
    takeoff_move,
)
from vehicle.mission import FollowerMission, LeaderMission, Mission
from vehicle.setpoint import KinematicState, Setpoint, Vec3


class FlightMode(enum.Enum):
    """Flight modes. Armed/disarmed is a separate flag, as in PX4."""

    STANDBY = "standby"  # on the ground, disarmed or armed and idle
    TAKEOFF = "takeoff"  # climbing to the takeoff altitude above the current position
    HOLD = "hold"  # holding the current (or last commanded) position
    MISSION = "mission"  # flying the uploaded mission (leader waypoints or formation follow)
    LAND = "land"  # descending at the current horizontal position, disarms on touchdown
    FAILSAFE = "failsafe"  # link/leader lost, fence: brakes, holds, lands after a timeout


# Modes that the GCS link-loss failsafe (and the fence check) interrupt (a landing lands).
LINK_LOSS_MODES = frozenset({FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.MISSION})


class FailsafeAction(enum.Enum):
    """What a vehicle in FAILSAFE does now (`Autopilot.failsafe_action`)."""

    FOLLOW = "follow"  # a follower keeps flying its alpha combination of its leaders
    STOP = "stop"  # a smooth stop (or a hold) at a fixed end position, then holds there
    LAND = "land"  # lands in place (after the hold timeout, or at once for a guidance fault)


class _Hold:
    """A stop that is already at rest: holds position_enu_m."""

    __slots__ = ("end_enu_m",)

    def __init__(self, position_enu_m: Vec3) -> None:
        self.end_enu_m = position_enu_m

    def finished(self, t_s: float) -> bool:
        """Always at rest."""
        return True

    def setpoint(self, t_s: float, yaw_rad: float = 0.0) -> Setpoint:
        return hold_setpoint(t_s, self.end_enu_m, yaw_rad)


_Stop = TimeScaledStop | BrakeToRest | _Hold
_Trajectory = Callable[[float], tuple[Vec3, Vec3, Vec3]]


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: accepted, or refused with a reason (sent in STATUSTEXT)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class AutopilotEvent:
    """Something the link reports: kind in {"mode", "item_reached", "rejected", "info",
    "warning", "failsafe", "mission_complete"}, a human text, and the mission item index
    where relevant ("failsafe": a failsafe began or changed action, sent as STATUSTEXT
    CRITICAL; "warning": e.g. the ground-station link regained, STATUSTEXT WARNING)."""

    t_s: float
    kind: str
    text: str
    item: int = -1


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise VehicleConfigError(name, value, "must be a finite number > 0")


@dataclass(frozen=True)
class AutopilotConfig:
    """Autopilot parameters (frame: x east, y north, z up; z relative to home, ground z = 0).

    takeoff_altitude_m: default take-off altitude (m); Autopilot's takeoff_altitude_m
        argument overrides it.
    min_altitude_m / max_altitude_m: allowed take-off and waypoint altitudes (m).
    max_speed_mps / max_climb_mps / max_accel_mps2: horizontal speed (m/s), vertical speed
        (m/s) and acceleration (m/s^2) limits of take-off, landing and transfer profiles.
    acceptance_radius_m: distance (m) within which a target counts as reached (take-off
        altitude, first waypoint at mission start).
    max_first_waypoint_distance_m: a leader refuses to arm when its first waypoint is farther
        than this horizontally (m), and to start the mission when farther in 3-D (m).
    ground_altitude_tolerance_m: highest z (m) at which a vehicle reporting on_ground counts
        as on the ground (arming, take-off, disarm checks).
    touchdown_altitude_m / touchdown_speed_mps / touchdown_dwell_s: touchdown is z <=
        touchdown_altitude_m with |v_z| <= touchdown_speed_mps (or a reported ground contact)
        held for touchdown_dwell_s (s) after the descent profile reached z = 0; the profile
        then keeps descending at touchdown_speed_mps (m/s).
    leader_timeout_s: a follower in MISSION fails safe when a leader's setpoint is older
        than this (s); younger setpoints are extrapolated to now.
    gcs_link_timeout_s: failsafe after this long (s) without gcs_heartbeat(), once one has been
        received; None disables the link-loss failsafe.
    failsafe_brake_s: duration (s) of the smooth stop a failsafe begins with (leaders on
        their trajectory, followers from their last desired state); the peak deceleration
        is about 1.875 |v| / failsafe_brake_s, the stop ends about |v| failsafe_brake_s / 2
        further on.
    failsafe_land_timeout_s: a vehicle in FAILSAFE holds this long (s, from the failsafe's
        start) before it lands in place; None: holds until commanded.
    fence_horizon_s: the fence check tests the desired position predicted this far ahead
        (s; 0: the current one).
    fence_inclusion_tolerance_m: the measured position may be this far (m) outside an
        inclusion polygon before it is a breach (the motion space bounds desired
        positions; tracking deviates from them by up to the plan's delta).
    fence_check_period_s: the fence is checked at most once per this period (s; 0: every
        update). 0.1 s (every 5th guidance period) keeps the check's cost in the hot loop
        at a fifth while detecting a predicted breach fence_horizon_s - 0.1 s ahead at
        the latest.
    preflight_disarm_timeout_s: an armed vehicle that does not take off within this time (s)
        disarms (PX4 COM_DISARM_PRFLT); None disables.
    critical_battery_lands: at the battery's CRITICAL (or EMERGENCY) level a flying vehicle
        lands in place (PX4 COM_LOW_BAT_ACT = 2); False: a warning only (COM_LOW_BAT_ACT =
        0). Arming is refused at those levels either way (PX4's pre-arm battery check).
    max_late_start_s: start_mission refuses a start_at_s more than this far in the past (s):
        the setpoint would jump to mid-trajectory.
    mission_yaw_rad: yaw (rad, from east toward north) every vehicle flies in MISSION.
    require_mission_to_arm: refuse to arm without a mission.
    event_queue_length: events kept until drained (oldest dropped first).
    """

    takeoff_altitude_m: float = 10.0
    min_altitude_m: float = 1.0
    max_altitude_m: float = 120.0
    max_speed_mps: float = 5.0
    max_climb_mps: float = 2.0
    max_accel_mps2: float = 3.0
    acceptance_radius_m: float = 0.5
    max_first_waypoint_distance_m: float = 20.0
    ground_altitude_tolerance_m: float = 0.3
    touchdown_altitude_m: float = 0.1
    touchdown_speed_mps: float = 0.3
    touchdown_dwell_s: float = 0.5
    leader_timeout_s: float = 1.0
    gcs_link_timeout_s: float | None = 5.0
    failsafe_brake_s: float = 2.0
    failsafe_land_timeout_s: float | None = 30.0
    fence_horizon_s: float = 1.0
    fence_inclusion_tolerance_m: float = 0.5
    fence_check_period_s: float = 0.1
    preflight_disarm_timeout_s: float | None = 60.0
    critical_battery_lands: bool = True
    max_late_start_s: float = 0.5
    mission_yaw_rad: float = 0.0
    require_mission_to_arm: bool = True
    event_queue_length: int = 256

    def __post_init__(self) -> None:
        for name in (
            "min_altitude_m",
            "max_altitude_m",
            "max_speed_mps",
            "max_climb_mps",
            "max_accel_mps2",
            "acceptance_radius_m",
            "max_first_waypoint_distance_m",
            "ground_altitude_tolerance_m",
            "touchdown_altitude_m",
            "touchdown_speed_mps",
            "leader_timeout_s",
            "failsafe_brake_s",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "touchdown_dwell_s",
            "max_late_start_s",
            "fence_horizon_s",
            "fence_inclusion_tolerance_m",
            "fence_check_period_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise VehicleConfigError(name, value, "must be a finite number >= 0")
        for name in ("gcs_link_timeout_s", "preflight_disarm_timeout_s", "failsafe_land_timeout_s"):
            value = getattr(self, name)
            if value is not None:
                _positive(name, value)
        if self.min_altitude_m >= self.max_altitude_m:
            raise VehicleConfigError(
                "min_altitude_m", self.min_altitude_m, "must be below max_altitude_m"
            )
        if not self.min_altitude_m <= self.takeoff_altitude_m <= self.max_altitude_m:
            raise VehicleConfigError(
                "takeoff_altitude_m",
                self.takeoff_altitude_m,
                f"must be within [{self.min_altitude_m:g}, {self.max_altitude_m:g}] m",
            )
        if self.touchdown_speed_mps > self.max_climb_mps:
            raise VehicleConfigError(
                "touchdown_speed_mps", self.touchdown_speed_mps, "must not exceed max_climb_mps"
            )
        if not math.isfinite(self.mission_yaw_rad):
            raise VehicleConfigError("mission_yaw_rad", self.mission_yaw_rad, "must be finite")
        if self.event_queue_length < 1:
            raise VehicleConfigError("event_queue_length", self.event_queue_length, "must be >= 1")

    @property
    def limits(self) -> GuidanceLimits:
        """The speed and acceleration limits of take-off, landing and transfer profiles."""
        return GuidanceLimits(self.max_speed_mps, self.max_climb_mps, self.max_accel_mps2)


def _finite3(v: Vec3) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def _fmt3(v: Vec3) -> str:
    return f"({v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f})"


def _distance_m(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


class Autopilot:
    """One vehicle's autopilot.

    Calls: set_mission / arm / disarm / takeoff / start_mission / hold / land (from commands),
    then update() once per control period, which returns the setpoint the controller tracks.
    sysid is the vehicle's MAVLink system id (1..255); takeoff_altitude_m the default take-off
    altitude (m, z up above home), overriding config.takeoff_altitude_m.
    """

    def __init__(
        self, sysid: int, takeoff_altitude_m: float, config: AutopilotConfig | None = None
    ) -> None:
        if not 1 <= sysid <= 255:
            raise VehicleConfigError("sysid", sysid, "must be a MAVLink system id 1..255")
        base = config if config is not None else AutopilotConfig()
        self._config = dataclasses.replace(base, takeoff_altitude_m=float(takeoff_altitude_m))
        self._limits = self._config.limits
        # Hot-path copies of configuration values (`reconfigure` refreshes them all).
        self._mission_yaw_rad = self._config.mission_yaw_rad
        self._leader_timeout_s = self._config.leader_timeout_s
        self._link_timeout_s = self._config.gcs_link_timeout_s
        self._sysid = sysid
        self._mode = FlightMode.STANDBY
        self._armed = False
        self._armed_at_s = 0.0
        self._mission: Mission | None = None
        self.on_mission_change: Callable[[], None] | None = None
        """Called after every accepted set_mission (the host re-indexes who follows whom)."""
        self._leader_guidance: LeaderGuidance | None = None
        self._events: deque[AutopilotEvent] = deque(maxlen=self._config.event_queue_length)
        self._current_setpoint: Setpoint | None = None
        # Mode-specific state.
        self._yaw_hold_rad = 0.0
        self._hold_position_enu_m: Vec3 = (0.0, 0.0, 0.0)
        self._takeoff: MinJerkMove | None = None
        self._landing: LandingProfile | None = None
        self._touchdown_since_s: float | None = None
        self._mission_start_s = 0.0
        self._transfer: MinJerkMove | None = None
        self._next_item = 0
        self._next_item_t_s = math.inf  # mission time of the next "item_reached" (s)
        self._mission_current = 0
        self._leaders_complete: set[int] = set()
        self._last_gcs_heartbeat_s: float | None = None
        self._link_lost = False  # the link-loss timeout passed since the last heartbeat
        # Fence and failsafe state.
        self._fence: Geofence | None = None
        self._fence_breached = False  # a breach (or predicted one) stopped the vehicle
        self._fence_horizon_s = self._config.fence_horizon_s
        self._fence_period_s = self._config.fence_check_period_s
        self._fence_next_s = -math.inf  # vehicle time of the next fence check (s)
        self._fs_action = FailsafeAction.LAND
        self._fs_stop: _Stop | None = None
        self._fs_land_at_s: float | None = None
        self._fs_yaw_rad = 0.0
        self._fs_follow_rest_t_s = 0.0  # FOLLOW: when the leaders' stops are at rest (s)
        # A commanded HOLD that is still braking (both None: at rest at the hold position):
        # the stop it flies, or (a follower) the vehicle time (s) from which its leaders,
        # braking too, are at rest; until then it keeps its alpha combination of them.
        self._hold_stop: _Stop | None = None
        self._hold_follow_rest_t_s: float | None = None
        self._battery_critical = False  # arming refused (battery CRITICAL or below)

    def reconfigure(self, config: AutopilotConfig, t_s: float) -> None:
        """Apply a new configuration from now on (a parameter set, `vehicle.parameters`).

        config is validated by its own construction (AutopilotConfig.__post_init__). Every
        copy of a configuration value made at construction is refreshed: the guidance
        limits, the leader-loss and link-loss timeouts, the fence's horizon, check period and
        inclusion tolerance, the mission yaw, the event queue's length. Moves already in
        flight (a take-off climb, a landing, a transfer, a failsafe's stop) keep the profile
        they were planned with; moves planned from now on use the new limits. A timer
        already running keeps its start (the pre-flight disarm counts from the arming, the
        link loss from the last heartbeat, the failsafe's landing time is kept); the next
        update() compares them with the new timeouts.
        """
        old = self._config
        if config == old:
            return
        self._config = config
        self._limits = config.limits
        self._mission_yaw_rad = config.mission_yaw_rad
        self._leader_timeout_s = config.leader_timeout_s
        self._link_timeout_s = config.gcs_link_timeout_s
        self._fence_horizon_s = config.fence_horizon_s
        self._fence_period_s = config.fence_check_period_s
        fence = self._fence
        if fence is not None and config.fence_inclusion_tolerance_m != fence.inclusion_tolerance_m:
            self._fence = Geofence(fence.spec, config.fence_inclusion_tolerance_m)
        if (
            config.fence_check_period_s != old.fence_check_period_s
            or config.fence_horizon_s != old.fence_horizon_s
            or config.fence_inclusion_tolerance_m != old.fence_inclusion_tolerance_m
        ):
            self._fence_next_s = -math.inf  # the changed check runs at the next update
        if config.event_queue_length != old.event_queue_length:
            self._events = deque(self._events, maxlen=config.event_queue_length)
        if config.gcs_link_timeout_s is None:
            self._link_lost = False  # (no link-loss failsafe: nothing to report regained)

    # ----------------------------------------------------------------------------------------
    # Read-only state

    @property
    def sysid(self) -> int:
        """This vehicle's MAVLink system id."""
        return self._sysid

    @property
    def config(self) -> AutopilotConfig:
        """The effective configuration (take-off altitude from the constructor)."""
        return self._config

    @property
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def mission(self) -> Mission | None:
        return self._mission

    @property
    def mission_current(self) -> int:
        """Index of the mission item being flown (MISSION_CURRENT.seq).

        Leaders: the waypoint being flown to (0 before the start, the last one once complete).
        Followers: always 0 (their mission is one formation-follow item).
        """
        return self._mission_current

    @property
    def mission_start_s(self) -> float | None:
        """Vehicle time (s) at which the mission clock starts, None outside MISSION."""
        return self._mission_start_s if self._mode is FlightMode.MISSION else None

    @property
    def fence(self) -> Geofence | None:
        """The stored fence (None: no fence)."""
        return self._fence

    @property
    def fence_breached(self) -> bool:
        """A fence breach, measured or predicted, started a failsafe since the fence was set
        or the vehicle last disarmed (SYS_STATUS reports the geofence unhealthy)."""
        return self._fence_breached

    @property
    def failsafe_action(self) -> FailsafeAction | None:
        """What the vehicle does in FAILSAFE (None in any other mode)."""
        return self._fs_action if self._mode is FlightMode.FAILSAFE else None

    @property
    def current_setpoint(self) -> Setpoint | None:
        """The vehicle's own desired setpoint from the last update() (what a leader broadcasts
        in POSITION_TARGET_LOCAL_NED); None when idle on the ground."""
        return self._current_setpoint

    # ----------------------------------------------------------------------------------------
    # Events

    def drain_events(self) -> list[AutopilotEvent]:
        """The events queued since the last call, oldest first."""
        events = list(self._events)
        self._events.clear()
        return events

    def _emit(self, t_s: float, kind: str, text: str, item: int = -1) -> None:
        self._events.append(AutopilotEvent(t_s, kind, text, item))

    def _refuse(self, t_s: float, reason: str) -> CommandResult:
        self._emit(t_s, "rejected", reason)
        return CommandResult(False, reason)

    def _set_mode(self, t_s: float, mode: FlightMode, why: str) -> None:
        if mode is self._mode:
            return
        text = f"mode {self._mode.value} -> {mode.value}: {why}"
        self._mode = mode
        if mode is not FlightMode.HOLD:  # a braking hold ends with the mode
            self._hold_stop = None
            self._hold_follow_rest_t_s = None
        self._emit(t_s, "mode", text)

    # ----------------------------------------------------------------------------------------
    # Helpers

    def _on_ground(self, state: KinematicState) -> bool:
        """The vehicle reports ground contact and is no higher than the ground tolerance."""
        return (
            state.on_ground and state.position_enu_m[2] <= self._config.ground_altitude_tolerance_m
        )

    def _failsafe_refusal(self, t_s: float) -> CommandResult:
        return self._refuse(t_s, "In failsafe: only hold, land or disarm accepted")

    def _desired_or_measured(self, state: KinematicState) -> Vec3:
        sp = self._current_setpoint
        return sp.position_enu_m if sp is not None else state.position_enu_m

    def _enter_hold(self, t_s: float, position_enu_m: Vec3, yaw_rad: float, why: str) -> None:
        self._hold_position_enu_m = position_enu_m
        self._yaw_hold_rad = yaw_rad
        self._hold_stop = None
        self._hold_follow_rest_t_s = None
        self._set_mode(t_s, FlightMode.HOLD, why)

    def _enter_braking_hold(
        self,
        t_s: float,
        state: KinematicState,
        stop: _Stop | None,
        rest_t_s: float,
        yaw_rad: float,
        why: str,
    ) -> None:
        """HOLD that first comes to rest: flying `stop` (its end is the hold position) or,
        stop None (a follower), keeping its alpha combination of its leaders until they are
        at rest (their setpoints stamped rest_t_s, s, or later at rest), then holding there."""
        if stop is not None:
            self._enter_hold(t_s, stop.end_enu_m, yaw_rad, why)
            if not stop.finished(t_s):
                self._hold_stop = stop
            return
        self._enter_hold(t_s, self._desired_or_measured(state), yaw_rad, why)
        self._hold_follow_rest_t_s = rest_t_s

    def _enter_landing(self, t_s: float, state: KinematicState, mode: FlightMode, why: str) -> None:
        self._landing = LandingProfile(
            t_s, state.position_enu_m, self._limits, self._config.touchdown_speed_mps
        )
        self._touchdown_since_s = None
        self._yaw_hold_rad = state.yaw_rad
        self._set_mode(t_s, mode, why)

    def _do_disarm(self, t_s: float, why: str) -> None:
        self._armed = False
        self._fence_breached = False
        self._takeoff = None
        self._landing = None
        self._transfer = None
        self._current_setpoint = None
        self._set_mode(t_s, FlightMode.STANDBY, why)
        self._emit(t_s, "info", f"Disarmed: {why}")

    def _failsafe(self, t_s: float, state: KinematicState, why: str) -> None:
        """FAILSAFE landing in place at once (the host's guidance-fault failsafe)."""
        self._emit(t_s, "failsafe", f"Failsafe: {why}; landing in place")
        self._fs_action = FailsafeAction.LAND
        self._fs_stop = None
        self._enter_landing(t_s, state, FlightMode.FAILSAFE, why)

    def _failsafe_stop(self, t_s: float, stop: _Stop, yaw_rad: float, why: str) -> Setpoint:
        """FAILSAFE with a stop (then a hold, then landing after the timeout); the stop's
        setpoint at t_s."""
        self._fs_stop = stop
        self._fs_action = FailsafeAction.STOP
        self._fs_yaw_rad = yaw_rad
        self._begin_failsafe(t_s, why, f"stopping at {_fmt3(stop.end_enu_m)}")
        return stop.setpoint(t_s, yaw_rad)

    def _begin_failsafe(self, t_s: float, why: str, action: str) -> None:
        """The failsafe event, the land timer (kept from a failsafe already running) and
        the mode change."""
        timeout = self._config.failsafe_land_timeout_s
        if self._mode is not FlightMode.FAILSAFE:
            self._fs_land_at_s = None if timeout is None else t_s + timeout
        self._transfer = None
        self._takeoff = None
        self._landing = None
        then = (
            ""
            if self._fs_land_at_s is None
            else (f", landing at t = {self._fs_land_at_s:.1f} s unless commanded")
        )
        self._emit(t_s, "failsafe", f"Failsafe: {why}; {action}{then}")
        self._set_mode(t_s, FlightMode.FAILSAFE, why)

    def _link_loss(self, t_s: float, state: KinematicState, silent_s: float) -> None:
        """The link-loss failsafe from TAKEOFF, HOLD or MISSION: every vehicle brakes
        together (a leader on its trajectory, a follower keeps its alpha combination)."""
        why = f"ground station link lost for {silent_s:.1f} s"
        stop, yaw, rest_t_s = self._smooth_stop(t_s, state)
        if stop is None:
            self._fs_action = FailsafeAction.FOLLOW
            self._fs_stop = None
            self._fs_yaw_rad = yaw
            self._fs_follow_rest_t_s = rest_t_s
            self._begin_failsafe(t_s, why, "keeping formation with the leaders")
            return
        self._failsafe_stop(t_s, stop, yaw, why)

    def _smooth_stop(self, t_s: float, state: KinematicState) -> tuple[_Stop | None, float, float]:
        """How this vehicle comes to rest from its current mode, with no setpoint step: the
        one braking of the link-loss failsafe and of a commanded hold. Returns (stop, yaw
        rad, rest time s). Every vehicle of a fleet that brakes at the same t_s keeps the
        formation's planned geometry:

        - a leader in MISSION stops ON its trajectory (`TimeScaledStop` over
          failsafe_brake_s: its mission clock slows to a standstill, so it passes only
          through planned positions), as does a take-off on its climb;
        - a follower whose mission clock runs gets stop None: it keeps flying its alpha
          combination of its leaders' setpoints, which stop the same way; they are at rest
          from the rest time on (t_s + failsafe_brake_s);
        - a follower waiting for the start, or a vehicle in HOLD, holds where it holds (a
          hold that is still braking keeps braking, or following); anything else holds its
          desired (or measured) position (`_Hold`).
        """
        mode = self._mode
        brake_s = self._config.failsafe_brake_s
        if mode is FlightMode.MISSION:
            yaw = self._mission_yaw_rad
            if self._leader_guidance is not None:
                return TimeScaledStop(t_s, self._leader_trajectory(), brake_s), yaw, t_s
            if t_s >= self._mission_start_s:
                return None, yaw, t_s + brake_s
            return _Hold(self._hold_position_enu_m), yaw, t_s
        yaw = self._yaw_hold_rad
        if mode is FlightMode.TAKEOFF and self._takeoff is not None:
            return TimeScaledStop(t_s, self._takeoff.evaluate, brake_s), yaw, t_s
        if mode is FlightMode.HOLD:
            if self._hold_stop is not None:
                return self._hold_stop, yaw, t_s
            if self._hold_follow_rest_t_s is not None:
                return None, yaw, self._hold_follow_rest_t_s
            return _Hold(self._hold_position_enu_m), yaw, t_s
        return _Hold(self._desired_or_measured(state)), yaw, t_s

    def _leader_trajectory(self) -> _Trajectory:
        """The leader's mission trajectory as a function of vehicle time t_s (the transfer
        to the first waypoint before the start), fixed now: a stop flown on it is moved
        neither by dropping the transfer nor by a later set_mission."""
        guidance = self._leader_guidance
        assert guidance is not None
        evaluate = guidance.evaluate
        start_s = self._mission_start_s
        transfer = self._transfer

        def at(t_s: float) -> tuple[Vec3, Vec3, Vec3]:
            t_mission_s = t_s - start_s
            if t_mission_s < 0.0 and transfer is not None:
                return transfer.evaluate(t_s)
            return evaluate(t_mission_s)

        return at

    def _brake_from_desired(self, t_s: float, state: KinematicState) -> _Stop:
        """A stop with no trajectory to stop on: `BrakeToRest` over failsafe_brake_s from the
        last desired state (a hold at the measured position when there is none)."""
        last = self._current_setpoint
        if last is None:
            return _Hold(state.position_enu_m)
        return BrakeToRest(t_s, last, self._config.failsafe_brake_s)

    def _leader_loss(self, t_s: float, state: KinematicState, why: str) -> Setpoint:
        """A follower's leader-loss failsafe: brake from the last desired state, hold."""
        stop = self._brake_from_desired(t_s, state)
        return self._failsafe_stop(t_s, stop, self._mission_yaw_rad, why)

    def _update_failsafe(
        self, t_s: float, state: KinematicState, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint | None:
        land_at = self._fs_land_at_s
        if land_at is not None and t_s >= land_at and self._fs_action is not FailsafeAction.LAND:
            self._fs_action = FailsafeAction.LAND
            self._fs_stop = None
            self._emit(
                t_s,
                "failsafe",
                f"Failsafe: held {self._config.failsafe_land_timeout_s:g} s without a "
                "command; landing in place",
            )
            self._enter_landing(t_s, state, FlightMode.FAILSAFE, "failsafe hold timeout")
        action = self._fs_action
        if action is FailsafeAction.FOLLOW:
            mission = self._mission
            assert isinstance(mission, FollowerMission)
            sp = self._formation(t_s, mission, leader_setpoints)
            if sp is not None:
                return sp
            return self._leader_loss(
                t_s, state, self._leader_problem(t_s, mission, leader_setpoints)
            )
        if action is FailsafeAction.STOP:
            stop = self._fs_stop
            assert stop is not None
            return stop.setpoint(t_s, self._fs_yaw_rad)
        return self._update_landing(t_s, state)

    def _fence_breach(
        self, t_s: float, state: KinematicState, sp: Setpoint, fence: Geofence
    ) -> Setpoint:
        """The fence check of one update (hot): sp, or the failsafe hold on a breach."""
        h = self._fence_horizon_s
        p, v, a = sp.position_enu_m, sp.velocity_enu_m_s, sp.accel_enu_m_s2
        k = 0.5 * h * h
        px = p[0] + v[0] * h + a[0] * k
        py = p[1] + v[1] * h + a[1] * k
        here = state.position_enu_m
        hit = fence.breach(px, py, here[0], here[1])
        if hit < 0:
            # The measured motion's prediction: the desired one shifted by the tracking error
            # (position, and velocity over the horizon). A vehicle pushed off its path (wind)
            # is caught before it is in a zone, not once it is inside; in normal flight the
            # error is within delta and the plan keeps epsilon + delta from every zone.
            vm = state.velocity_enu_m_s
            qx = px + (here[0] - p[0]) + (vm[0] - v[0]) * h
            qy = py + (here[1] - p[1]) + (vm[1] - v[1]) * h
            hit = fence.exclusion_breach(qx, qy)
            if hit < 0:
                return sp
            why = (
                f"fence {fence.describe(hit)} breach predicted: measured motion reaches "
                f"({qx:.2f}, {qy:.2f}) in {h:g} s"
            )
        elif fence.desired_breach(px, py) == hit:
            why = (
                f"fence {fence.describe(hit)} breach predicted: desired position "
                f"({px:.2f}, {py:.2f}) in {h:g} s"
            )
        else:
            why = f"fence {fence.describe(hit)} breached at ({here[0]:.2f}, {here[1]:.2f})"
        # Stop within half the horizon (before the predicted breach), smoothly: an instant
        # hold at speed v overshoots by about 0.5 v s, beyond the plan's delta at 1-2 m/s.
        brake_s = min(self._config.failsafe_brake_s, h)
        stop: _Stop = _Hold(p) if brake_s <= 0.0 else BrakeToRest(t_s, sp, brake_s)
        self._fence_breached = True
        return self._failsafe_stop(t_s, stop, sp.yaw_rad, why)

    # ----------------------------------------------------------------------------------------
    # Commands

    def set_mission(self, mission: Mission | None, t_s: float) -> CommandResult:
        """Replace the mission (None clears it). Refused while flying it or in failsafe."""
        if self._mode is FlightMode.MISSION:
            return self._refuse(t_s, "Mission change refused while flying the mission")
        if self._mode is FlightMode.FAILSAFE:
            return self._failsafe_refusal(t_s)
        if self._hold_stop is not None or self._hold_follow_rest_t_s is not None:
            # (a leader's stop flies the old trajectory, a follower follows its leaders)
            return self._refuse(t_s, "Mission change refused while braking to the hold")
        if mission is None:
            self._mission = None
            self._leader_guidance = None
            self._emit(t_s, "info", "Mission cleared")
            if self.on_mission_change is not None:
                self.on_mission_change()
            return CommandResult(True)
        cfg = self._config
        if isinstance(mission, LeaderMission):
            for k, wp in enumerate(mission.waypoints):
                z = wp.position_enu_m[2]
                if not cfg.min_altitude_m <= z <= cfg.max_altitude_m:
                    return self._refuse(
                        t_s,
                        f"Waypoint {k} altitude {z:g} m outside "
                        f"[{cfg.min_altitude_m:g}, {cfg.max_altitude_m:g}] m",
                    )
            fence = self._fence
            if fence is not None:
                violation = fence.path_violation(
                    [(w.position_enu_m[0], w.position_enu_m[1]) for w in mission.waypoints]
                )
                if violation is not None:
                    return self._refuse(
                        t_s, f"Mission item {violation.segment}: {violation.reason}"
                    )
            self._leader_guidance = LeaderGuidance(mission)
            text = (
                f"Leader mission accepted: {len(mission.waypoints)} waypoints, "
                f"{mission.duration_s:g} s"
            )
        elif isinstance(mission, FollowerMission):
            if self._sysid in mission.leader_sysids:
                return self._refuse(t_s, f"Follower {self._sysid} cannot be its own leader")
            self._leader_guidance = None
            text = f"Follower mission accepted: leaders {mission.leader_sysids}"
        else:  # pragma: no cover - the type says it cannot happen
            return self._refuse(t_s, f"Unknown mission type {type(mission).__name__}")
        self._mission = mission
        self._mission_current = 0
        self._emit(t_s, "info", text)
        if self.on_mission_change is not None:
            self.on_mission_change()
        return CommandResult(True)

    def arm(self, t_s: float, state: KinematicState) -> CommandResult:
        """Arm: on the ground in STANDBY, with a valid mission and a valid position."""
        if self._mode is FlightMode.FAILSAFE:
            return self._failsafe_refusal(t_s)
        if self._mode is not FlightMode.STANDBY:
            return self._refuse(t_s, "Arming refused: already flying")
        if self._armed:
            return CommandResult(True, "Already armed")
        pos = state.position_enu_m
        if not _finite3(pos) or not _finite3(state.velocity_enu_m_s):
            return self._refuse(t_s, "Arming refused: no valid position")
        if not self._on_ground(state):
            return self._refuse(t_s, f"Arming refused: not on the ground (z = {pos[2]:.2f} m)")
        cfg = self._config
        if cfg.require_mission_to_arm and self._mission is None:
            return self._refuse(t_s, "Arming refused: no mission")
        if self._battery_critical:
            return self._refuse(t_s, "Arming refused: battery critical")
        if self._leader_guidance is not None:
            first = self._leader_guidance.positions_enu_m[0]
            d_m = math.hypot(first[0] - pos[0], first[1] - pos[1])
            if d_m > cfg.max_first_waypoint_distance_m:
                return self._refuse(
                    t_s,
                    f"Arming refused: first waypoint {d_m:.1f} m away "
                    f"(limit {cfg.max_first_waypoint_distance_m:g} m)",
                )
        self._armed = True
        self._armed_at_s = t_s
        self._emit(t_s, "info", "Armed")
        return CommandResult(True)

    def disarm(self, t_s: float, state: KinematicState, force: bool = False) -> CommandResult:
        """Disarm: on the ground, or anywhere with force (the motors stop: it falls)."""
        if not self._armed:
            return CommandResult(True, "Already disarmed")
        if self._mode is not FlightMode.STANDBY and not self._on_ground(state) and not force:
            return self._refuse(t_s, "Disarm refused: flying (land first or force)")
        self._do_disarm(t_s, "forced" if force else "commanded")
        return CommandResult(True)

    def takeoff(self, t_s: float, state: KinematicState, altitude_m: float | None) -> CommandResult:
        """Climb vertically to altitude_m (m, z up above home; None: the default)."""
        if self._mode is FlightMode.FAILSAFE:
            return self._failsafe_refusal(t_s)
        if self._mode is not FlightMode.STANDBY:
            return self._refuse(t_s, "Takeoff refused: already flying")
        if not self._armed:
            return self._refuse(t_s, "Takeoff refused: not armed")
        if not self._on_ground(state) or not _finite3(state.position_enu_m):
            return self._refuse(t_s, "Takeoff refused: not on the ground")
        cfg = self._config
        alt = cfg.takeoff_altitude_m if altitude_m is None else float(altitude_m)
        if not (math.isfinite(alt) and cfg.min_altitude_m <= alt <= cfg.max_altitude_m):
            return self._refuse(
                t_s,
                f"Takeoff refused: altitude {alt:g} m outside "
                f"[{cfg.min_altitude_m:g}, {cfg.max_altitude_m:g}] m",
            )
        self._takeoff = takeoff_move(t_s, state.position_enu_m, alt, self._limits)
        self._yaw_hold_rad = state.yaw_rad
        self._set_mode(t_s, FlightMode.TAKEOFF, f"climbing to {alt:g} m")
        return CommandResult(True)

    def start_mission(
        self, t_s: float, state: KinematicState, start_at_s: float | None = None
    ) -> CommandResult:
        """Start the mission from item 0 (only in HOLD, with a mission).

        The mission clock starts at start_at_s (vehicle time, s) if given, else now plus the
        leader's transfer time to its first waypoint; until then the vehicle waits in MISSION.
        """
        if self._mode is FlightMode.FAILSAFE:
            return self._failsafe_refusal(t_s)
        if self._mission is None:
            return self._refuse(t_s, "Mission start refused: no mission")
        if self._mode is FlightMode.MISSION:
            return self._refuse(t_s, "Mission start refused: mission already running")
        if self._mode is not FlightMode.HOLD:
            why = {
                FlightMode.STANDBY: "on the ground, take off first",
                FlightMode.TAKEOFF: "take-off in progress",
                FlightMode.LAND: "landing",
            }.get(self._mode, self._mode.value)
            return self._refuse(t_s, f"Mission start refused: {why}")
        if start_at_s is not None:
            if not math.isfinite(start_at_s):
                return self._refuse(t_s, "Mission start refused: start time not finite")
            late_s = t_s - start_at_s
            if late_s > self._config.max_late_start_s:
                # Starting late would jump the setpoint to mid-trajectory.
                return self._refuse(
                    t_s, f"Mission start refused: start time {late_s:.2f} s in the past"
                )
        if self._hold_stop is not None or self._hold_follow_rest_t_s is not None:
            return self._refuse(t_s, "Mission start refused: still braking to the hold")
        here = self._hold_position_enu_m
        self._transfer = None
        ready_s = t_s
        if self._leader_guidance is not None:
            first = self._leader_guidance.positions_enu_m[0]
            d_m = _distance_m(here, first)
            limit = self._config.max_first_waypoint_distance_m
            if d_m > limit:
                return self._refuse(
                    t_s,
                    f"Mission start refused: first waypoint {d_m:.1f} m away (limit {limit:g} m)",
                )
            if d_m > self._config.acceptance_radius_m:
                self._transfer = MinJerkMove.within_limits(t_s, here, first, self._limits)
                ready_s = self._transfer.end_t_s
        if start_at_s is None:
            self._mission_start_s = ready_s
        else:
            self._mission_start_s = float(start_at_s)
            if ready_s > self._mission_start_s:
                self._emit(
                    t_s,
                    "info",
                    f"First waypoint reached {ready_s - self._mission_start_s:.1f} s after "
                    "the start time",
                )
        self._next_item = 0
        self._next_item_t_s = 0.0
        self._mission_current = 0
        self._leaders_complete.clear()
        self._set_mode(
            t_s, FlightMode.MISSION, f"mission starts at t = {self._mission_start_s:.3f} s"
        )
        return CommandResult(True)

    def hold(self, t_s: float, state: KinematicState) -> CommandResult:
        """HOLD, airborne only, reported as HOLD at once; from MISSION or TAKEOFF it first
        comes to rest smoothly, with the failsafe's braking (`_smooth_stop`): a leader stops
        ON its trajectory, a take-off on its climb (over failsafe_brake_s, no setpoint
        step), and a follower keeps its alpha combination of its leaders (commanded HOLD at
        the same time, they brake the same way) until they are at rest, then holds there.
        From LAND it holds the current desired position at once.

        Accepted in FAILSAFE too: the operator takes over (the land timer is cancelled); a
        failsafe stop still braking (or a follower still following its braking leaders)
        goes on until at rest and holds there, anything else holds the current desired
        position at once.
        """
        mode = self._mode
        if mode is FlightMode.STANDBY:
            return self._refuse(t_s, "Hold refused: not flying")
        if mode is FlightMode.HOLD:
            return CommandResult(True, "Already holding")
        if mode is FlightMode.MISSION or mode is FlightMode.TAKEOFF:
            stop, yaw, rest_t_s = self._smooth_stop(t_s, state)
        elif mode is FlightMode.FAILSAFE and self._fs_action is FailsafeAction.STOP:
            stop = self._fs_stop or _Hold(self._desired_or_measured(state))
            yaw, rest_t_s = self._fs_yaw_rad, t_s
        elif mode is FlightMode.FAILSAFE and self._fs_action is FailsafeAction.FOLLOW:
            stop, yaw, rest_t_s = None, self._fs_yaw_rad, self._fs_follow_rest_t_s
        else:  # LAND, or a failsafe landing: hold the current desired position at once
            stop, yaw, rest_t_s = _Hold(self._desired_or_measured(state)), state.yaw_rad, t_s
        if stop is not None and stop.finished(t_s):  # at rest: hold at the current setpoint
            stop, yaw = _Hold(self._desired_or_measured(state)), state.yaw_rad
        self._transfer = None
        self._takeoff = None
        self._landing = None
        self._fs_stop = None
        if stop is None:
            why = "commanded; keeping formation with the braking leaders"
        elif isinstance(stop, _Hold):
            why = "commanded"
        else:
            why = f"commanded; braking to rest at {_fmt3(stop.end_enu_m)}"
        self._enter_braking_hold(t_s, state, stop, rest_t_s, yaw, why)
        return CommandResult(True)

    def land(self, t_s: float, state: KinematicState) -> CommandResult:
        """Land at the current horizontal position; disarms on touchdown."""
        if self._mode is FlightMode.LAND:
            return CommandResult(True, "Already landing")
        if self._mode is FlightMode.FAILSAFE:
            if self._fs_action is FailsafeAction.LAND and self._landing is not None:
                # Keep the failsafe's descent profile; only the mode name changes.
                self._set_mode(t_s, FlightMode.LAND, "commanded during failsafe")
                return CommandResult(True)
            self._fs_stop = None
            self._enter_landing(t_s, state, FlightMode.LAND, "commanded during failsafe")
            return CommandResult(True)
        if self._mode is FlightMode.STANDBY:
            if self._armed:
                self._do_disarm(t_s, "land on the ground")
            return CommandResult(True, "Already on the ground")
        self._transfer = None
        self._takeoff = None
        self._enter_landing(t_s, state, FlightMode.LAND, "commanded")
        return CommandResult(True)

    def fail_safe(self, t_s: float, state: KinematicState, why: str) -> None:
        """Enter FAILSAFE and land in place at once (from the measured state) because of
        `why`: for the host when a vehicle's own guidance fails (a non-finite setpoint), so
        no desired position can be trusted to hold. Nothing happens on the ground (STANDBY)
        or when already landing; a failsafe that holds (or follows) turns into landing."""
        if self._mode in LINK_LOSS_MODES or (
            self._mode is FlightMode.FAILSAFE and self._fs_action is not FailsafeAction.LAND
        ):
            self._transfer = None
            self._takeoff = None
            self._failsafe(t_s, state, why)

    def battery_state(
        self, t_s: float, state: KinematicState, charge_state: int, remaining: float
    ) -> None:
        """The battery's charge state changed (`vehicle.battery` CHARGE_*: 1 OK, 2 LOW,
        3 CRITICAL, 4 EMERGENCY; remaining 0..1): LOW is a warning, CRITICAL or worse lands
        in place now when flying (`fail_safe`; only a warning without
        config.critical_battery_lands) and refuses arming from then on."""
        pct = 100.0 * remaining
        if charge_state <= 1:
            self._battery_critical = False
            return
        if charge_state == 2:
            self._emit(t_s, "warning", f"Battery low: {pct:.0f} % remaining")
            return
        self._battery_critical = True
        level = "critical" if charge_state == 3 else "emergency"
        if not self._config.critical_battery_lands:  # PX4 COM_LOW_BAT_ACT = 0: warn only
            self._emit(t_s, "warning", f"Battery {level}: {pct:.0f} % remaining (no action)")
        elif self._mode in LINK_LOSS_MODES or (
            self._mode is FlightMode.FAILSAFE and self._fs_action is not FailsafeAction.LAND
        ):
            self.fail_safe(t_s, state, f"battery {level} ({pct:.0f} % remaining)")
        else:
            self._emit(t_s, "warning", f"Battery {level}: {pct:.0f} % remaining")

    def set_fence(self, fence: FenceSpec | None, t_s: float) -> CommandResult:
        """Replace the fence (None or no polygons clears it).

        Refused when a polygon encloses no area, or when the stored leader mission would
        violate the new fence (the reason names the waypoint, the polygon and the point).
        """
        if fence is None or not fence.polygons:
            if self._fence is not None:
                self._emit(t_s, "info", "Fence cleared")
            self._fence = None
            return CommandResult(True)
        try:
            geofence = Geofence(fence, self._config.fence_inclusion_tolerance_m)
        except VehicleConfigError as exc:
            return self._refuse(t_s, f"Fence refused: {exc}")
        if self._leader_guidance is not None:
            violation = geofence.path_violation(
                [(p[0], p[1]) for p in self._leader_guidance.positions_enu_m]
            )
            if violation is not None:
                return self._refuse(
                    t_s,
                    f"Fence refused: the stored mission's item {violation.segment} "
                    f"violates it ({violation.reason})",
                )
        self._fence = geofence
        self._fence_breached = False
        self._fence_next_s = -math.inf
        n_in = len(fence.inclusions)
        self._emit(
            t_s,
            "info",
            f"Fence accepted: {n_in} inclusion, {len(fence.polygons) - n_in} exclusion polygons",
        )
        return CommandResult(True)

    def gcs_heartbeat(self, t_s: float) -> None:
        """Record a heartbeat from the ground station (for the link-loss failsafe); the
        first one after a loss is reported (nothing else changes: a failsafe stays)."""
        if self._link_lost:
            self._link_lost = False
            last = self._last_gcs_heartbeat_s
            silent = "" if last is None else f" after {t_s - last:.1f} s"
            then = (
                "; still in failsafe (command hold or land)"
                if self._mode is FlightMode.FAILSAFE
                else f"; mode {self._mode.value}"
            )
            self._emit(t_s, "warning", f"Ground station link regained{silent}{then}")
        self._last_gcs_heartbeat_s = t_s

    def leader_mission_complete(self, t_s: float, leader_sysid: int) -> None:
        """Record that leader leader_sysid finished its mission (a follower completes its own
        mission at the next update() once all three of its leaders are recorded)."""
        mission = self._mission
        if isinstance(mission, FollowerMission) and leader_sysid in mission.leader_sysids:
            self._leaders_complete.add(leader_sysid)

    # ----------------------------------------------------------------------------------------
    # The periodic step

    def update(
        self, t_s: float, state: KinematicState, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint | None:
        """Advance the mode logic to t_s and return the setpoint to track (None: motors idle).

        t_s: vehicle time (s); state: the measured state at t_s; leader_setpoints: the latest
        setpoint heard from each leader (keyed by sysid, each stamped with its own t_s); only
        a follower in MISSION reads it. Returns None in STANDBY (and on the touchdown tick),
        else the take-off / hold / mission / landing setpoint stamped t_s; the same value is
        kept in current_setpoint. Automatic transitions (altitude reached, waypoint times,
        mission end, touchdown, link or leader loss, pre-flight auto-disarm) happen here.
        """
        mode = self._mode
        if mode is FlightMode.STANDBY:
            timeout = self._config.preflight_disarm_timeout_s
            if self._armed and timeout is not None and t_s - self._armed_at_s > timeout:
                self._do_disarm(t_s, f"no take-off within {timeout:g} s of arming")
            self._current_setpoint = None
            return None
        last = self._last_gcs_heartbeat_s
        link_timeout = self._link_timeout_s
        if last is not None and link_timeout is not None and t_s - last > link_timeout:
            if mode in LINK_LOSS_MODES:
                self._link_lost = True
                self._link_loss(t_s, state, t_s - last)
                mode = self._mode
            elif not self._link_lost:  # landing or in another failsafe: reported once
                self._link_lost = True
                self._emit(t_s, "warning", f"Ground station link lost for {t_s - last:.1f} s")
        if mode is FlightMode.MISSION:
            sp = self._update_mission(t_s, state, leader_setpoints)
        elif mode is FlightMode.HOLD:
            if self._hold_stop is None and self._hold_follow_rest_t_s is None:
                sp = hold_setpoint(t_s, self._hold_position_enu_m, self._yaw_hold_rad)
            else:
                sp = self._update_braking_hold(t_s, state, leader_setpoints)
        elif mode is FlightMode.TAKEOFF:
            sp = self._update_takeoff(t_s, state)
        elif mode is FlightMode.FAILSAFE:
            sp = self._update_failsafe(t_s, state, leader_setpoints)
        else:  # LAND
            sp = self._update_landing(t_s, state)
        fence = self._fence
        if fence is not None and sp is not None and t_s >= self._fence_next_s:
            mode = self._mode  # (identity tests: hashing an enum for `in` is slower)
            if (
                mode is FlightMode.MISSION
                or mode is FlightMode.HOLD
                or mode is FlightMode.TAKEOFF
                or (mode is FlightMode.FAILSAFE and self._fs_action is FailsafeAction.FOLLOW)
            ):
                # (1e-9 s: update times are sums of periods, a hair off the exact grid)
                self._fence_next_s = t_s + self._fence_period_s - 1e-9
                sp = self._fence_breach(t_s, state, sp, fence)
        self._current_setpoint = sp
        return sp

    def _update_braking_hold(
        self, t_s: float, state: KinematicState, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint:
        """A commanded HOLD still coming to rest: its stop, or (a follower) its alpha
        combination of its braking leaders; at rest, the plain hold there.

        A follower whose leaders are not all at rest by rest time + leader_timeout_s (they
        were not commanded HOLD), or whose leader setpoints are missing or stale, brakes on
        its own from its desired state (`BrakeToRest`, a "warning" event) and holds."""
        yaw = self._yaw_hold_rad
        stop = self._hold_stop
        if stop is None:
            rest_t_s = self._hold_follow_rest_t_s
            mission = self._mission
            assert rest_t_s is not None and isinstance(mission, FollowerMission)
            sp = self._formation(t_s, mission, leader_setpoints)
            if sp is not None and self._leaders_at_rest(mission, leader_setpoints, rest_t_s):
                self._hold_follow_rest_t_s = None
                self._hold_position_enu_m = sp.position_enu_m
                return hold_setpoint(t_s, sp.position_enu_m, yaw)
            if sp is not None and t_s <= rest_t_s + self._leader_timeout_s:
                return sp
            if sp is None:
                problem = self._leader_problem(t_s, mission, leader_setpoints)
                stop = self._brake_from_desired(t_s, state)
            else:
                problem = "leaders still moving"
                stop = BrakeToRest(t_s, sp, self._config.failsafe_brake_s)
            self._emit(t_s, "warning", f"Hold: {problem}; braking to {_fmt3(stop.end_enu_m)}")
            self._hold_follow_rest_t_s = None
            self._hold_stop = stop
            self._hold_position_enu_m = stop.end_enu_m
        if stop.finished(t_s):
            self._hold_stop = None
            return hold_setpoint(t_s, self._hold_position_enu_m, yaw)
        return stop.setpoint(t_s, yaw)

    @staticmethod
    def _leaders_at_rest(
        mission: FollowerMission, leader_setpoints: Mapping[int, Setpoint], rest_t_s: float
    ) -> bool:
        """Every leader's setpoint is stamped rest_t_s (s) or later and at rest (zero
        velocity and acceleration: its stop is over; before rest_t_s a leader that passes a
        waypoint is momentarily at rest too)."""
        for sysid in mission.leader_sysids:
            sp = leader_setpoints.get(sysid)
            if (
                sp is None
                or sp.t_s < rest_t_s - 1e-9
                or sp.velocity_enu_m_s != (0.0, 0.0, 0.0)
                or sp.accel_enu_m_s2 != (0.0, 0.0, 0.0)
            ):
                return False
        return True

    def _update_takeoff(self, t_s: float, state: KinematicState) -> Setpoint:
        move = self._takeoff
        assert move is not None
        target = move.end_enu_m
        if (
            move.finished(t_s)
            and abs(state.position_enu_m[2] - target[2]) <= self._config.acceptance_radius_m
        ):
            self._takeoff = None
            self._enter_hold(t_s, target, self._yaw_hold_rad, f"reached {target[2]:g} m")
            return hold_setpoint(t_s, target, self._yaw_hold_rad)
        return move.setpoint(t_s, self._yaw_hold_rad)

    def _update_landing(self, t_s: float, state: KinematicState) -> Setpoint | None:
        landing = self._landing
        assert landing is not None
        cfg = self._config
        z_m = state.position_enu_m[2]
        if (
            t_s >= landing.descent_end_t_s
            and z_m <= cfg.touchdown_altitude_m
            and (state.on_ground or abs(state.velocity_enu_m_s[2]) <= cfg.touchdown_speed_mps * 1.5)
        ):
            if self._touchdown_since_s is None:
                self._touchdown_since_s = t_s
            if t_s - self._touchdown_since_s >= cfg.touchdown_dwell_s:
                self._do_disarm(t_s, "landed")
                return None
        else:
            self._touchdown_since_s = None
        return landing.setpoint(t_s, self._yaw_hold_rad)

    def _update_mission(
        self, t_s: float, state: KinematicState, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint | None:
        t_mission_s = t_s - self._mission_start_s
        guidance = self._leader_guidance
        yaw = self._mission_yaw_rad
        if guidance is not None:
            if t_mission_s >= self._next_item_t_s:
                done = self._leader_items_reached(t_s, t_mission_s, guidance)
                if done is not None:
                    return done
            elif t_mission_s < 0.0 and self._transfer is not None:
                return self._transfer.setpoint(t_s, yaw)
            pos, vel, acc = guidance.evaluate(t_mission_s)
            return Setpoint(t_s, pos, vel, acc, yaw)
        mission = self._mission
        assert isinstance(mission, FollowerMission)
        if len(self._leaders_complete) == 3:
            here = self._desired_or_measured(state)
            self._emit(t_s, "mission_complete", "Mission complete: all leaders done", 0)
            self._enter_hold(t_s, here, yaw, "mission complete")
            return hold_setpoint(t_s, here, yaw)
        if t_mission_s < 0.0:
            return hold_setpoint(t_s, self._hold_position_enu_m, yaw)
        sp = self._formation(t_s, mission, leader_setpoints)
        if sp is not None:
            return sp
        return self._leader_loss(t_s, state, self._leader_problem(t_s, mission, leader_setpoints))

    def _formation(
        self, t_s: float, mission: FollowerMission, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint | None:
        """The formation setpoint (None when a leader's setpoint is missing or stale).

        Paper Section VI-B: r_i = sum_l alpha_i,l r_l, from the leaders' latest broadcasts.
        """
        timeout = self._leader_timeout_s
        get = leader_setpoints.get
        id1, id2, id3 = mission.leader_sysids
        sp1, sp2, sp3 = get(id1), get(id2), get(id3)
        if (
            sp1 is None
            or sp2 is None
            or sp3 is None
            or not -timeout <= t_s - sp1.t_s <= timeout
            or not -timeout <= t_s - sp2.t_s <= timeout
            or not -timeout <= t_s - sp3.t_s <= timeout
        ):
            return None
        return formation_setpoint(t_s, (sp1, sp2, sp3), mission.alphas, self._mission_yaw_rad)

    def _leader_items_reached(
        self, t_s: float, t_mission_s: float, guidance: LeaderGuidance
    ) -> Setpoint | None:
        """Report the waypoints whose time has passed; at the last, complete and HOLD there."""
        times = guidance.times_s
        last = len(times) - 1
        k = self._next_item
        while k <= last and t_mission_s >= times[k]:
            self._emit(t_s, "item_reached", f"Reached waypoint {k}", k)
            k += 1
        self._next_item = k
        self._mission_current = min(k, last)
        self._next_item_t_s = times[k] if k <= last else math.inf
        if k <= last:
            return None
        end = guidance.positions_enu_m[-1]
        yaw = self._mission_yaw_rad
        self._emit(t_s, "mission_complete", "Mission complete", last)
        self._enter_hold(t_s, end, yaw, "mission complete")
        return hold_setpoint(t_s, end, yaw)

    def _leader_problem(
        self, t_s: float, mission: FollowerMission, leader_setpoints: Mapping[int, Setpoint]
    ) -> str:
        """Why the leaders' setpoints cannot be used (the first missing or stale one)."""
        for sysid in mission.leader_sysids:
            sp = leader_setpoints.get(sysid)
            if sp is None:
                return f"no setpoint from leader {sysid}"
            age_s = t_s - sp.t_s
            if abs(age_s) > self._leader_timeout_s:
                return f"leader {sysid} setpoint {age_s:.2f} s old"
        return "leader setpoints unusable"  # pragma: no cover - only called on a problem
