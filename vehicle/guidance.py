"""Guidance: the desired trajectory a vehicle tracks, as Setpoints (pure, driven by t_s).

Everything here is in the paper's ground frame (x east, y north, z up), metres and seconds,
relative to the home position; the ground is the plane z = 0.

- Leaders (paper Section VI-A, paper notes 6): between consecutive timed waypoints P_c (time
  t_c) and P_n (time t_n) the desired position is r = (1 - beta) P_c + beta P_n with the
  minimum-jerk step beta(s) = 10 s^3 - 15 s^4 + 6 s^5, s = (t - t_c) / (t_n - t_c), so beta
  goes 0 -> 1 and velocity and acceleration vanish at every waypoint (C2 trajectory). This is
  the same law, evaluated with the same floating-point operations, as
  `ground_station.trajectory.LeaderTrajectory` (which this package must not import).
- Followers (paper Section VI-B, eq. of r_i,HT): the desired position, velocity and
  acceleration are the alpha-weighted sums of the three leaders' desired ones; each leader's
  broadcast setpoint is first extrapolated to the follower's time with its own velocity and
  acceleration (second order), since it was sampled a little earlier.
- Take-off, landing and transfers: a straight-line minimum-jerk move between two points whose
  duration is the shortest that keeps the peak horizontal speed, vertical speed and
  acceleration within the limits (peak speed 1.875 L / T, peak acceleration 5.7735 L / T^2
  for a move of length L and duration T). Landing appends a slow constant-speed descent
  below z = 0 after the move so that the vehicle really touches the ground.

Evaluation is hot (50 Hz per vehicle, 18 vehicles, >= 10x real time), so the classes
precompute per-segment constants and use plain floats and `bisect` rather than numpy.

Followers' extrapolation and the braking moves: paper notes 18 and 23.
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from vehicle.airframe import AirframeParams
from vehicle.errors import VehicleConfigError
from vehicle.mission import LeaderMission
from vehicle.setpoint import ZERO3, Setpoint, Vec3

# Peak speed and peak |acceleration| of a minimum-jerk move of length L over T seconds are
# MIN_JERK_PEAK_SPEED * L / T (at s = 1/2) and MIN_JERK_PEAK_ACCEL * L / T^2 (at
# s = 1/2 -+ sqrt(3)/6). Same constants as ground_station.scenario.
MIN_JERK_PEAK_SPEED = 1.875
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def min_jerk(s: float) -> tuple[float, float, float]:
    """Minimum-jerk step beta(s) = 10 s^3 - 15 s^4 + 6 s^5 and its s-derivatives.

    s is the normalised time of a segment; it is clipped to [0, 1] (before: beta = 0, after:
    beta = 1, derivatives 0). Returns (beta, dbeta/ds, d2beta/ds2), dimensionless. The
    operations are those of `ground_station.trajectory.quintic`, so results agree bit for bit.
    """
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    s3 = s2 * s
    return (
        s3 * (10.0 - 15.0 * s + 6.0 * s2),
        30.0 * s2 * (1.0 - 2.0 * s + s2),
        60.0 * s * (1.0 - 3.0 * s + 2.0 * s2),
    )


@dataclass(frozen=True)
class GuidanceLimits:
    """Limits that size take-off, landing and transfer moves.

    max_speed_mps: horizontal speed (m/s); max_climb_mps: vertical speed, up or down (m/s);
    max_accel_mps2: acceleration magnitude along the move (m/s^2). All strictly positive.
    """

    max_speed_mps: float = 5.0
    max_climb_mps: float = 2.0
    max_accel_mps2: float = 3.0

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_climb_mps", "max_accel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise VehicleConfigError(name, value, "must be a finite number > 0")


DEFAULT_MAX_POSITION_M = 1e5
"""Largest |x|, |y| or |z| (m from home) a received position may have (`MotionLimits`): 100 km,
far beyond any motion space of the fleet, well inside what float32 carries to the millimetre
scale the controllers work at."""


@dataclass(frozen=True)
class MotionLimits:
    """What a vehicle checks received motion against: its airframe's limits and a plausible
    distance from home (the receive paths use it, `vehicle.endpoint` and
    `vehicle.mission_protocol`).

    max_speed_mps: horizontal speed (m/s); max_climb_mps: vertical speed, up or down (m/s);
    max_accel_mps2: acceleration magnitude (m/s^2), as `GuidanceLimits` (the airframe's
    max_speed_mps, max_climb_mps and max_accel_mps2: `from_airframe`).
    max_position_m: largest |x|, |y| or |z| of a position (m from home).
    All strictly positive and finite.
    """

    max_speed_mps: float = 5.0
    max_climb_mps: float = 2.0
    max_accel_mps2: float = 3.0
    max_position_m: float = DEFAULT_MAX_POSITION_M

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_climb_mps", "max_accel_mps2", "max_position_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise VehicleConfigError(name, value, "must be a finite number > 0")

    @classmethod
    def from_airframe(
        cls, airframe: AirframeParams, max_position_m: float = DEFAULT_MAX_POSITION_M
    ) -> MotionLimits:
        """The airframe's speed, climb and acceleration limits, and max_position_m (m)."""
        return cls(
            airframe.max_speed_mps,
            airframe.max_climb_mps,
            airframe.max_accel_mps2,
            max_position_m,
        )


def min_jerk_peaks(
    start_enu_m: Vec3, end_enu_m: Vec3, duration_s: float
) -> tuple[float, float, float]:
    """Peak (horizontal speed m/s, vertical speed m/s, |acceleration| m/s^2) of the
    minimum-jerk move from start_enu_m to end_enu_m (m) in duration_s (s, > 0).

    The quintic law of leader segments and transfers: 1.875 L_xy / T, 1.875 |L_z| / T and
    5.7735 L / T^2 for a move of horizontal length L_xy, vertical |L_z| and length L.
    A non-positive or non-finite duration gives infinite peaks (unless the move is empty).
    """
    dx = end_enu_m[0] - start_enu_m[0]
    dy = end_enu_m[1] - start_enu_m[1]
    dz = end_enu_m[2] - start_enu_m[2]
    horizontal_m = math.hypot(dx, dy)
    length_m = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length_m == 0.0:
        return 0.0, 0.0, 0.0
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        return math.inf, math.inf, math.inf
    return (
        MIN_JERK_PEAK_SPEED * horizontal_m / duration_s,
        MIN_JERK_PEAK_SPEED * abs(dz) / duration_s,
        MIN_JERK_PEAK_ACCEL * length_m / (duration_s * duration_s),
    )


def hold_setpoint(t_s: float, position_enu_m: Vec3, yaw_rad: float = 0.0) -> Setpoint:
    """Hold position_enu_m (m) at t_s: zero velocity and acceleration."""
    return Setpoint(t_s, position_enu_m, ZERO3, ZERO3, yaw_rad)


class LeaderGuidance:
    """A leader's piecewise minimum-jerk trajectory through its timed waypoints.

    Times are seconds after the mission start (t_mission_s); the first waypoint is at 0.
    Before 0 the leader holds the first waypoint, after the last time the last waypoint, with
    zero velocity and acceleration. Segment k joins waypoint k to waypoint k + 1.
    """

    __slots__ = ("_last", "_positions", "_segments", "_times")

    def __init__(self, mission: LeaderMission) -> None:
        wps = mission.waypoints
        self._times: tuple[float, ...] = tuple(float(w.t_s) for w in wps)
        self._positions: tuple[Vec3, ...] = tuple(
            (float(w.position_enu_m[0]), float(w.position_enu_m[1]), float(w.position_enu_m[2]))
            for w in wps
        )
        # Per segment k: (t_k, T_k, T_k^2, P_k (3), P_k+1 - P_k (3)), unpacked in one go.
        segments: list[tuple[float, float, float, float, float, float, float, float, float]] = []
        for k in range(len(wps) - 1):
            p, q = self._positions[k], self._positions[k + 1]
            dur = self._times[k + 1] - self._times[k]
            segments.append(
                (self._times[k], dur, dur * dur, *p, q[0] - p[0], q[1] - p[1], q[2] - p[2])
            )
        self._segments = tuple(segments)
        self._last = len(wps) - 1

    @property
    def times_s(self) -> tuple[float, ...]:
        """Waypoint times after the mission start (s)."""
        return self._times

    @property
    def positions_enu_m(self) -> tuple[Vec3, ...]:
        """Waypoint positions (m)."""
        return self._positions

    @property
    def duration_s(self) -> float:
        """Time of the last waypoint after the mission start (s)."""
        return self._times[-1]

    def segment_index(self, t_mission_s: float) -> int:
        """Index k of the segment flown at t_mission_s (k joins waypoints k and k + 1).

        Clipped to [0, n_segments - 1] as in ground_station (searchsorted side="right" - 1); a
        mission of one waypoint has no segment and returns 0.
        """
        k = bisect_right(self._times, t_mission_s) - 1
        last_seg = self._last - 1
        if k > last_seg:
            k = last_seg
        return k if k > 0 else 0

    def evaluate(self, t_mission_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Desired position (m), velocity (m/s), acceleration (m/s^2) at t_mission_s."""
        times = self._times
        if t_mission_s >= times[-1]:
            return self._positions[-1], ZERO3, ZERO3
        k = bisect_right(times, t_mission_s) - 1
        if k < 0:
            return self._positions[0], ZERO3, ZERO3
        t0, dur, dur2, px, py, pz, dx, dy, dz = self._segments[k]
        # min_jerk() inlined (hot path); 0 <= sc < 1 here. Same operations as ground_station.
        sc = (t_mission_s - t0) / dur
        s2 = sc * sc
        beta = s2 * sc * (10.0 - 15.0 * sc + 6.0 * s2)
        vs = 30.0 * s2 * (1.0 - 2.0 * sc + s2) / dur
        acs = 60.0 * sc * (1.0 - 3.0 * sc + 2.0 * s2) / dur2
        return (
            (px + beta * dx, py + beta * dy, pz + beta * dz),
            (vs * dx, vs * dy, vs * dz),
            (acs * dx, acs * dy, acs * dz),
        )

    def setpoint(self, t_s: float, t_mission_s: float, yaw_rad: float = 0.0) -> Setpoint:
        """The Setpoint stamped t_s (vehicle clock) for mission time t_mission_s."""
        pos, vel, acc = self.evaluate(t_mission_s)
        return Setpoint(t_s, pos, vel, acc, yaw_rad)


def extrapolate(setpoint: Setpoint, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
    """A setpoint carried to t_s at constant acceleration: (position, velocity, acceleration).

    p + v dt + a dt^2 / 2, v + a dt, a, with dt = t_s - setpoint.t_s (s).
    """
    dt = t_s - setpoint.t_s
    p, v, a = setpoint.position_enu_m, setpoint.velocity_enu_m_s, setpoint.accel_enu_m_s2
    h = 0.5 * dt * dt
    return (
        (p[0] + v[0] * dt + a[0] * h, p[1] + v[1] * dt + a[1] * h, p[2] + v[2] * dt + a[2] * h),
        (v[0] + a[0] * dt, v[1] + a[1] * dt, v[2] + a[2] * dt),
        a,
    )


def formation_state(
    t_s: float, leader_setpoints: Sequence[Setpoint], alphas: Sequence[float]
) -> tuple[Vec3, Vec3, Vec3]:
    """A follower's desired (position m, velocity m/s, acceleration m/s^2) at t_s.

    Paper Section VI-B: r_i = sum_l alpha_i,l r_l (and the same for the derivatives, the
    alphas being constant); each leader setpoint is extrapolated to t_s first (extrapolate()),
    which for leader l is r_l + v_l dt_l + a_l dt_l^2 / 2, so the sum is
    sum_l alpha_l r_l + (alpha_l dt_l) v_l + (alpha_l dt_l^2 / 2) a_l. The alphas sum to 1, so
    the follower's altitude is the leaders' common z_HT. Unrolled for three leaders (hot path).
    """
    if len(leader_setpoints) != 3 or len(alphas) != 3:
        raise ValueError(
            f"need 3 leader setpoints and 3 alphas, got {len(leader_setpoints)} and {len(alphas)}"
        )
    s1, s2, s3 = leader_setpoints
    w1, w2, w3 = alphas
    d1, d2, d3 = t_s - s1.t_s, t_s - s2.t_s, t_s - s3.t_s
    c1, c2, c3 = w1 * d1, w2 * d2, w3 * d3  # weights of the velocities in the position
    h1, h2, h3 = 0.5 * c1 * d1, 0.5 * c2 * d2, 0.5 * c3 * d3  # of the accelerations
    px1, py1, pz1 = s1.position_enu_m
    px2, py2, pz2 = s2.position_enu_m
    px3, py3, pz3 = s3.position_enu_m
    vx1, vy1, vz1 = s1.velocity_enu_m_s
    vx2, vy2, vz2 = s2.velocity_enu_m_s
    vx3, vy3, vz3 = s3.velocity_enu_m_s
    ax1, ay1, az1 = s1.accel_enu_m_s2
    ax2, ay2, az2 = s2.accel_enu_m_s2
    ax3, ay3, az3 = s3.accel_enu_m_s2
    vx = w1 * vx1 + w2 * vx2 + w3 * vx3
    vy = w1 * vy1 + w2 * vy2 + w3 * vy3
    vz = w1 * vz1 + w2 * vz2 + w3 * vz3
    ax = w1 * ax1 + w2 * ax2 + w3 * ax3
    ay = w1 * ay1 + w2 * ay2 + w3 * ay3
    az = w1 * az1 + w2 * az2 + w3 * az3
    x = w1 * px1 + w2 * px2 + w3 * px3 + c1 * vx1 + c2 * vx2 + c3 * vx3
    y = w1 * py1 + w2 * py2 + w3 * py3 + c1 * vy1 + c2 * vy2 + c3 * vy3
    z = w1 * pz1 + w2 * pz2 + w3 * pz3 + c1 * vz1 + c2 * vz2 + c3 * vz3
    return (
        (
            x + h1 * ax1 + h2 * ax2 + h3 * ax3,
            y + h1 * ay1 + h2 * ay2 + h3 * ay3,
            z + h1 * az1 + h2 * az2 + h3 * az3,
        ),
        (
            vx + c1 * ax1 + c2 * ax2 + c3 * ax3,
            vy + c1 * ay1 + c2 * ay2 + c3 * ay3,
            vz + c1 * az1 + c2 * az2 + c3 * az3,
        ),
        (ax, ay, az),
    )


def formation_setpoint(
    t_s: float,
    leader_setpoints: Sequence[Setpoint],
    alphas: Sequence[float],
    yaw_rad: float = 0.0,
) -> Setpoint:
    """formation_state() as a Setpoint stamped t_s, with yaw yaw_rad (rad).

    The yaw is not combined from the leaders' (an average of angles is ill-defined across the
    +-pi wrap); every vehicle of the formation flies the mission yaw (0 by default).
    """
    pos, vel, acc = formation_state(t_s, leader_setpoints, alphas)
    return Setpoint(t_s, pos, vel, acc, yaw_rad)


def move_duration_s(start_enu_m: Vec3, end_enu_m: Vec3, limits: GuidanceLimits) -> float:
    """Shortest duration (s) of a minimum-jerk move that respects the limits.

    Peak horizontal speed 1.875 L_xy / T <= max_speed, peak vertical speed 1.875 |L_z| / T <=
    max_climb, peak acceleration 5.7735 L / T^2 <= max_accel. 0 for a zero-length move.
    """
    dx = end_enu_m[0] - start_enu_m[0]
    dy = end_enu_m[1] - start_enu_m[1]
    dz = end_enu_m[2] - start_enu_m[2]
    horizontal_m = math.hypot(dx, dy)
    length_m = math.sqrt(dx * dx + dy * dy + dz * dz)
    return max(
        MIN_JERK_PEAK_SPEED * horizontal_m / limits.max_speed_mps,
        MIN_JERK_PEAK_SPEED * abs(dz) / limits.max_climb_mps,
        math.sqrt(MIN_JERK_PEAK_ACCEL * length_m / limits.max_accel_mps2),
    )


class MinJerkMove:
    """A straight minimum-jerk move from start_enu_m (at start_t_s) to end_enu_m (m).

    r(t) = start + beta(s) (end - start), s = (t - start_t_s) / duration_s; before the start it
    holds the start, after the end the end. duration_s = 0 is a jump to the end.
    """

    __slots__ = ("_delta", "duration_s", "end_enu_m", "start_enu_m", "start_t_s")

    def __init__(
        self, start_t_s: float, start_enu_m: Vec3, end_enu_m: Vec3, duration_s: float
    ) -> None:
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"move duration must be finite and >= 0 s, got {duration_s}")
        self.start_t_s = float(start_t_s)
        self.start_enu_m: Vec3 = start_enu_m
        self.end_enu_m: Vec3 = end_enu_m
        self.duration_s = float(duration_s)
        self._delta: Vec3 = (
            end_enu_m[0] - start_enu_m[0],
            end_enu_m[1] - start_enu_m[1],
            end_enu_m[2] - start_enu_m[2],
        )

    @classmethod
    def within_limits(
        cls, start_t_s: float, start_enu_m: Vec3, end_enu_m: Vec3, limits: GuidanceLimits
    ) -> MinJerkMove:
        """The fastest move from start to end that respects the limits (move_duration_s)."""
        return cls(
            start_t_s, start_enu_m, end_enu_m, move_duration_s(start_enu_m, end_enu_m, limits)
        )

    @property
    def end_t_s(self) -> float:
        """Time the move ends (s)."""
        return self.start_t_s + self.duration_s

    def finished(self, t_s: float) -> bool:
        """Whether the move has ended at t_s."""
        return t_s >= self.start_t_s + self.duration_s

    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (m), velocity (m/s), acceleration (m/s^2) at t_s."""
        dur = self.duration_s
        tau = t_s - self.start_t_s
        if tau >= dur:
            return self.end_enu_m, ZERO3, ZERO3
        if tau <= 0.0:
            return self.start_enu_m, ZERO3, ZERO3
        beta, dbeta, d2beta = min_jerk(tau / dur)
        p, d = self.start_enu_m, self._delta
        vs = dbeta / dur
        acs = d2beta / (dur * dur)
        return (
            (p[0] + beta * d[0], p[1] + beta * d[1], p[2] + beta * d[2]),
            (vs * d[0], vs * d[1], vs * d[2]),
            (acs * d[0], acs * d[1], acs * d[2]),
        )

    def setpoint(self, t_s: float, yaw_rad: float = 0.0) -> Setpoint:
        """The move's Setpoint at t_s with yaw yaw_rad (rad)."""
        pos, vel, acc = self.evaluate(t_s)
        return Setpoint(t_s, pos, vel, acc, yaw_rad)


def takeoff_move(
    t_s: float, ground_enu_m: Vec3, altitude_m: float, limits: GuidanceLimits
) -> MinJerkMove:
    """Vertical minimum-jerk climb from ground_enu_m to altitude_m (z up, m) at the same xy.

    Duration from the climb-rate and acceleration limits (move_duration_s).
    """
    target: Vec3 = (ground_enu_m[0], ground_enu_m[1], float(altitude_m))
    return MinJerkMove.within_limits(t_s, ground_enu_m, target, limits)


class LandingProfile:
    """Descent at the current xy to the ground, then a slow push into it until touchdown.

    A vertical minimum-jerk move from start_enu_m to z = 0 (duration from the climb-rate and
    acceleration limits), followed by a constant descent at touchdown_speed_mps (m/s, below
    the climb limit) below z = 0, so that ground contact happens even with an altitude offset;
    the autopilot detects touchdown and disarms. The velocity steps from 0 to
    -touchdown_speed_mps where the move ends (a small, deliberate step).
    """

    __slots__ = ("move", "touchdown_speed_mps")

    def __init__(
        self,
        t_s: float,
        start_enu_m: Vec3,
        limits: GuidanceLimits,
        touchdown_speed_mps: float,
    ) -> None:
        ground: Vec3 = (start_enu_m[0], start_enu_m[1], 0.0)
        start: Vec3 = (start_enu_m[0], start_enu_m[1], max(start_enu_m[2], 0.0))
        self.move = MinJerkMove.within_limits(t_s, start, ground, limits)
        self.touchdown_speed_mps = float(touchdown_speed_mps)

    @property
    def descent_end_t_s(self) -> float:
        """Time the minimum-jerk part reaches z = 0 (s)."""
        return self.move.end_t_s

    def setpoint(self, t_s: float, yaw_rad: float = 0.0) -> Setpoint:
        """The landing Setpoint at t_s with yaw yaw_rad (rad)."""
        move = self.move
        tail_s = t_s - move.start_t_s - move.duration_s
        if tail_s <= 0.0:
            return move.setpoint(t_s, yaw_rad)
        x, y, _ = move.end_enu_m
        v = self.touchdown_speed_mps
        return Setpoint(t_s, (x, y, -v * tail_s), (0.0, 0.0, -v), ZERO3, yaw_rad)


class TimeScaledStop:
    """A smooth stop ON a trajectory: its clock slows from full speed to a standstill.

    The trajectory's own time tau runs at the rate s(t) = 1 - beta(u), u = (t - start_t_s) /
    duration_s, with the minimum-jerk step beta (s goes 1 -> 0 with zero slope at both ends),
    so tau = start_t_s + (t - start_t_s) - duration_s * B(u), B(u) = 2.5 u^4 - 3 u^5 + u^6 the
    integral of beta. The setpoint is the trajectory's at tau, its velocity scaled by s and
    its acceleration a(tau) s^2 + v(tau) ds/dt: position, velocity and acceleration are
    continuous at the start (no step for the controller) and the vehicle comes to rest at
    the trajectory's point tau = start_t_s + duration_s / 2, having passed only through the
    trajectory's own positions. The peak deceleration is about 1.875 |v| / duration_s on top
    of the trajectory's own acceleration. Every vehicle of a formation that stops this way at
    the same time with the same duration passes through the formation's planned
    configurations only (each at the same tau), so a formation's geometry is kept.

    trajectory(t) -> (position m, velocity m/s, acceleration m/s^2) at trajectory time t (s).
    """

    __slots__ = ("_trajectory", "duration_s", "end_enu_m", "start_t_s")

    def __init__(
        self,
        start_t_s: float,
        trajectory: Callable[[float], tuple[Vec3, Vec3, Vec3]],
        duration_s: float,
    ) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"stop duration must be finite and > 0 s, got {duration_s}")
        self.start_t_s = float(start_t_s)
        self.duration_s = float(duration_s)
        self._trajectory = trajectory
        self.end_enu_m: Vec3 = trajectory(self.start_t_s + 0.5 * self.duration_s)[0]

    def finished(self, t_s: float) -> bool:
        """True from the time (s) the stop is at rest at end_enu_m (as evaluate decides)."""
        return (t_s - self.start_t_s) / self.duration_s >= 1.0

    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (m), velocity (m/s), acceleration (m/s^2) at t_s."""
        dur = self.duration_s
        u = (t_s - self.start_t_s) / dur
        if u >= 1.0:
            return self.end_enu_m, ZERO3, ZERO3
        if u <= 0.0:
            return self._trajectory(t_s)
        u2 = u * u
        u4 = u2 * u2
        beta, dbeta, _ = min_jerk(u)
        s = 1.0 - beta
        ds_dt = -dbeta / dur
        tau = t_s - dur * (2.5 * u4 - 3.0 * u4 * u + u4 * u2)
        p, v, a = self._trajectory(tau)
        s2 = s * s
        return (
            p,
            (v[0] * s, v[1] * s, v[2] * s),
            (a[0] * s2 + v[0] * ds_dt, a[1] * s2 + v[1] * ds_dt, a[2] * s2 + v[2] * ds_dt),
        )

    def setpoint(self, t_s: float, yaw_rad: float = 0.0) -> Setpoint:
        """The stop's Setpoint at t_s with yaw yaw_rad (rad)."""
        pos, vel, acc = self.evaluate(t_s)
        return Setpoint(t_s, pos, vel, acc, yaw_rad)


class BrakeToRest:
    """A smooth stop from a desired state (p0, v0, a0) with no trajectory to stop on.

    The minimum-jerk motion with a free end position that reaches zero velocity and zero
    acceleration after duration_s T: per axis the quartic
    p(t) = p0 + v0 t + a0 t^2 / 2 + c3 t^3 + c4 t^4, c4 = (v0 + a0 T / 2) / (2 T^3),
    c3 = -v0 / T^2 - 2 a0 / (3 T) (the free end makes the quintic term vanish). It comes to
    rest at p0 + v0 T / 2 + a0 T^2 / 12, along the direction of v0 and a0; position,
    velocity and acceleration are continuous at the start. Linear in (p0, v0, a0): followers
    that all brake this way at the same time, each from its alpha combination of the same
    leader states, stay the alpha combinations of the leaders braked the same way.
    """

    __slots__ = ("_a0", "_c3", "_c4", "_p0", "_v0", "duration_s", "end_enu_m", "start_t_s")

    def __init__(self, start_t_s: float, setpoint: Setpoint, duration_s: float) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"brake duration must be finite and > 0 s, got {duration_s}")
        T = float(duration_s)
        self.start_t_s = float(start_t_s)
        self.duration_s = T
        p0, v0, a0 = extrapolate(setpoint, start_t_s)
        self._p0, self._v0, self._a0 = p0, v0, a0
        self._c3: Vec3 = (
            -v0[0] / T**2 - 2.0 * a0[0] / (3.0 * T),
            -v0[1] / T**2 - 2.0 * a0[1] / (3.0 * T),
            -v0[2] / T**2 - 2.0 * a0[2] / (3.0 * T),
        )
        self._c4: Vec3 = (
            (v0[0] + 0.5 * a0[0] * T) / (2.0 * T**3),
            (v0[1] + 0.5 * a0[1] * T) / (2.0 * T**3),
            (v0[2] + 0.5 * a0[2] * T) / (2.0 * T**3),
        )
        self.end_enu_m: Vec3 = (
            p0[0] + 0.5 * v0[0] * T + a0[0] * T * T / 12.0,
            p0[1] + 0.5 * v0[1] * T + a0[1] * T * T / 12.0,
            p0[2] + 0.5 * v0[2] * T + a0[2] * T * T / 12.0,
        )

    def finished(self, t_s: float) -> bool:
        """True from the time (s) the brake is at rest at end_enu_m (as evaluate decides)."""
        return t_s - self.start_t_s >= self.duration_s

    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (m), velocity (m/s), acceleration (m/s^2) at t_s."""
        t = t_s - self.start_t_s
        if t >= self.duration_s:
            return self.end_enu_m, ZERO3, ZERO3
        if t < 0.0:
            t = 0.0
        p0, v0, a0, c3, c4 = self._p0, self._v0, self._a0, self._c3, self._c4
        t2 = t * t
        t3 = t2 * t
        pos = tuple(
            p0[i] + v0[i] * t + 0.5 * a0[i] * t2 + c3[i] * t3 + c4[i] * t3 * t for i in range(3)
        )
        vel = tuple(v0[i] + a0[i] * t + 3.0 * c3[i] * t2 + 4.0 * c4[i] * t3 for i in range(3))
        acc = tuple(a0[i] + 6.0 * c3[i] * t + 12.0 * c4[i] * t2 for i in range(3))
        return (
            (pos[0], pos[1], pos[2]),
            (vel[0], vel[1], vel[2]),
            (acc[0], acc[1], acc[2]),
        )

    def setpoint(self, t_s: float, yaw_rad: float = 0.0) -> Setpoint:
        """The brake's Setpoint at t_s with yaw yaw_rad (rad)."""
        pos, vel, acc = self.evaluate(t_s)
        return Setpoint(t_s, pos, vel, acc, yaw_rad)
