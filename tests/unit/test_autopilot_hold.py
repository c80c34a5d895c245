"""A commanded HOLD brakes smoothly (vehicle.autopilot): the failsafe's stop, reported as HOLD.

Pure cores, no sockets: three leader autopilots and their followers are stepped together at
the guidance period with perfect tracking (each vehicle is where its setpoint says); the
followers hear the leaders' setpoints `delay_steps` periods late (a link). Every vehicle is
commanded HOLD at the same step of the mission (as the ground station's supervision does
while the lockstep clock is paused). The properties:

1. no setpoint step: each vehicle's desired position and velocity are continuous and its
   desired acceleration stays within the failsafe's bound (the trajectory's own peak plus
   1.875 |v|_max / failsafe_brake_s) and the airframe limit (max_accel_mps2);
2. a leader stops ON its trajectory: every braking position lies on its planned path,
   between the planned positions of mission times t_h and t_h + failsafe_brake_s / 2,
   moving forward only, and it rests at the latter;
3. the formation stays an affine image of the leaders: every follower at its alpha
   combination of the leaders' desired positions, minimum separation >= 2 epsilon;
4. every vehicle reports HOLD (PX4 AUTO.LOITER) from the command on, no failsafe.
"""

from __future__ import annotations

import copy
import functools
import itertools
import math
from collections import deque

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fleet_wire.mavlink import PX4_AUTO_LOITER, PX4_MAIN_MODE_AUTO
from tests.fresh import mode_of
from vehicle.autopilot import Autopilot, AutopilotConfig, FailsafeAction, FlightMode
from vehicle.endpoint import px4_mode
from vehicle.guidance import LeaderGuidance
from vehicle.mission import FollowerMission, LeaderMission, TimedWaypoint
from vehicle.setpoint import KinematicState, Setpoint, Vec3

pytestmark = pytest.mark.unit

DT_S = 0.02
ALTITUDE_M = 10.0
EPSILON_M = 0.35
"""Body radius (m): separations must stay >= 2 epsilon."""
LEADERS = (1, 2, 3)
LEADER_START_ENU_M = ((0.0, 0.0), (8.0, 0.0), (4.0, 6.0))
SHIFTS_M = ((0.0, 0.0, 0.0), (12.0, 0.0, 12.0), (12.0, 6.0, 20.0))
"""(east, north, mission time s): 12 m east in 12 s, then 6 m north in 8 s."""
MISSION_S = SHIFTS_M[-1][2]
FOLLOWER_ALPHAS = {4: (0.5, 0.25, 0.25), 5: (0.25, 0.5, 0.25), 6: (0.25, 0.25, 0.5)}
ZERO3 = (0.0, 0.0, 0.0)

Alphas = tuple[float, float, float]


def leader_mission(k: int) -> LeaderMission:
    x0, y0 = LEADER_START_ENU_M[k]
    return LeaderMission(
        tuple(TimedWaypoint(t, (x0 + dx, y0 + dy, ALTITUDE_M)) for dx, dy, t in SHIFTS_M)
    )


def combination(alphas: Alphas, points: list[Vec3]) -> Vec3:
    x, y, z = (sum(a * p[j] for a, p in zip(alphas, points, strict=True)) for j in range(3))
    return (x, y, z)


def trajectory_peaks() -> tuple[float, float]:
    """(peak speed m/s, peak acceleration m/s^2) of the leaders' plan (min-jerk segments)."""
    v_max = a_max = 0.0
    for a, b in itertools.pairwise(SHIFTS_M):
        length_m = math.hypot(b[0] - a[0], b[1] - a[1])
        dur_s = b[2] - a[2]
        v_max = max(v_max, 1.875 * length_m / dur_s)
        a_max = max(a_max, 10.0 / math.sqrt(3.0) * length_m / dur_s**2)
    return v_max, a_max


def brake_bound_mps2(brake_s: float) -> float:
    """The failsafe's bound on a stop's acceleration: the trajectory's own peak plus the
    time scaling's 1.875 |v|_max / brake_s (`TimeScaledStop`)."""
    v_max, a_max = trajectory_peaks()
    return a_max + 1.875 * v_max / brake_s


class PureFleet:
    """Leaders 1-3 and followers (sysid -> alphas), perfect tracking, stepped at DT_S; the
    followers hear the leaders' setpoints delay_steps periods late."""

    def __init__(self, alphas: dict[int, Alphas], config: AutopilotConfig) -> None:
        self.alphas = dict(alphas)
        self.aps = {s: Autopilot(s, ALTITUDE_M, config) for s in (*LEADERS, *alphas)}
        self.setpoints: dict[int, Setpoint | None] = {s: None for s in self.aps}
        self.positions: dict[int, Vec3] = {}
        for k, s in enumerate(LEADERS):
            self.positions[s] = (*LEADER_START_ENU_M[k], 0.0)
            assert self.aps[s].set_mission(leader_mission(k), 0.0).accepted
        for f, a in alphas.items():
            xy = combination(a, [(*p, 0.0) for p in LEADER_START_ENU_M])
            self.positions[f] = (xy[0], xy[1], 0.0)
            assert self.aps[f].set_mission(FollowerMission(LEADERS, a), 0.0).accepted
        self.k = 0
        self.delay_steps = 0
        self._heard: deque[dict[int, Setpoint]] = deque()

    @property
    def t_s(self) -> float:
        return round(self.k * DT_S, 9)

    def state(self, sysid: int) -> KinematicState:
        sp = self.setpoints[sysid]
        p = self.positions[sysid]
        v = ZERO3 if sp is None else sp.velocity_enu_m_s
        return KinematicState(self.t_s, p, v, on_ground=p[2] <= 1e-9)

    def step(self) -> None:
        self.k += 1
        t = self.t_s
        now: dict[int, Setpoint] = {}
        for s in LEADERS:
            sp = self.aps[s].update(t, self.state(s), {})
            self._track(s, sp)
            if sp is not None:
                now[s] = sp
        self._heard.append(now)
        while len(self._heard) > self.delay_steps + 1:
            self._heard.popleft()
        heard = self._heard[0]
        for f in self.alphas:
            self._track(f, self.aps[f].update(t, self.state(f), heard))

    def _track(self, sysid: int, sp: Setpoint | None) -> None:
        self.setpoints[sysid] = sp
        if sp is not None:
            p = sp.position_enu_m
            self.positions[sysid] = (p[0], p[1], max(0.0, p[2]))

    def hold_all(self) -> None:
        for s, ap in self.aps.items():
            assert ap.hold(self.t_s, self.state(s)).accepted


@functools.cache
def _airborne(alphas: tuple[tuple[int, Alphas], ...], brake_s: float) -> tuple[PureFleet, float]:
    """A fleet in MISSION waiting for its common start (built once per alphas and brake)."""
    fleet = PureFleet(dict(alphas), AutopilotConfig(failsafe_brake_s=brake_s))
    for s, ap in fleet.aps.items():
        assert ap.arm(0.0, fleet.state(s)).accepted
        assert ap.takeoff(0.0, fleet.state(s), None).accepted
    while not all(ap.mode is FlightMode.HOLD for ap in fleet.aps.values()):
        fleet.step()
        assert fleet.t_s < 30.0
    start_at_s = round(fleet.t_s + 1.0, 6)
    for s, ap in fleet.aps.items():
        assert ap.start_mission(fleet.t_s, fleet.state(s), start_at_s).accepted
    return fleet, start_at_s


def airborne(alphas: dict[int, Alphas], brake_s: float) -> tuple[PureFleet, float]:
    """A fresh copy of the fleet waiting for its start, and the start time (s)."""
    fleet, start_at_s = _airborne(tuple(sorted(alphas.items())), brake_s)
    fleet = copy.deepcopy(fleet)
    for ap in fleet.aps.values():
        ap.drain_events()
    return fleet, start_at_s


def planned_leader(k: int, t_mission_s: float) -> Vec3:
    pos, _, _ = LeaderGuidance(leader_mission(k)).evaluate(t_mission_s)
    return pos


def path_arc_m(k: int, p: Vec3) -> tuple[float, float]:
    """(distance m of p from leader k's planned path, arc length m along it of p's foot)."""
    wps = [w.position_enu_m for w in leader_mission(k).waypoints]
    best = (math.inf, 0.0)
    done_m = 0.0
    for a, b in itertools.pairwise(wps):
        seg = [b[j] - a[j] for j in range(3)]
        length_m = math.sqrt(sum(c * c for c in seg))
        u = sum((p[j] - a[j]) * seg[j] for j in range(3)) / (length_m * length_m)
        u = min(1.0, max(0.0, u))
        foot = [a[j] + u * seg[j] for j in range(3)]
        d_m = math.dist(p, foot)
        if d_m < best[0]:
            best = (d_m, done_m + u * length_m)
        done_m += length_m
    return best


def _alphas_strategy() -> st.SearchStrategy[Alphas]:
    """Alpha-weights of a follower inside the leaders' triangle (>= 0, summing to 1)."""
    w = st.floats(0.0, 1.0, allow_nan=False)
    return st.tuples(w, w).map(
        lambda ab: (ab[0], (1.0 - ab[0]) * ab[1], (1.0 - ab[0]) * (1.0 - ab[1]))
    )


def _planned_min_separation_m(alphas: dict[int, Alphas]) -> float:
    """The plan translates every vehicle by the same shift: separations are the starts'."""
    starts = [(*p, 0.0) for p in LEADER_START_ENU_M]
    points = [*starts, *(combination(a, starts) for a in alphas.values())]
    return min(math.dist(a, b) for a, b in itertools.combinations(points, 2))


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(
    hold_at_mission_s=st.floats(0.2, MISSION_S - 0.2),
    brake_s=st.sampled_from([1.5, 2.0, 3.0]),
    delay_steps=st.integers(0, 5),
    extra=st.one_of(st.none(), _alphas_strategy()),
)
def test_a_formation_commanded_hold_together_brakes_on_plan_and_keeps_its_geometry(
    hold_at_mission_s: float, brake_s: float, delay_steps: int, extra: Alphas | None
) -> None:
    alphas = dict(FOLLOWER_ALPHAS)
    if extra is not None:
        alphas[7] = extra
    assume(_planned_min_separation_m(alphas) >= 2.0 * EPSILON_M + 0.05)
    fleet, start_at_s = airborne(alphas, brake_s)
    fleet.delay_steps = delay_steps
    hold_step = round((start_at_s + hold_at_mission_s) / DT_S)
    while fleet.k < hold_step:
        fleet.step()
    assert all(ap.mode is FlightMode.MISSION for ap in fleet.aps.values())
    t_h = fleet.t_s
    before = {s: fleet.setpoints[s] for s in fleet.aps}
    for ap in fleet.aps.values():
        ap.drain_events()
    fleet.hold_all()
    # (4) HOLD from the command on (what the HEARTBEAT shows), nothing else
    for ap in fleet.aps.values():
        assert ap.mode is FlightMode.HOLD
        assert px4_mode(ap) == (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
        events = ap.drain_events()
        assert [e.kind for e in events] == ["mode"]
        assert "mission -> hold: commanded" in events[0].text
    bound = brake_bound_mps2(brake_s)
    assert bound <= AutopilotConfig().max_accel_mps2  # the airframe limit holds the bound
    last = dict(before)
    arc = {s: path_arc_m(k, fleet.positions[s])[1] for k, s in enumerate(LEADERS)}
    while fleet.t_s < t_h + brake_s + 1.0:
        fleet.step()
        for s, ap in fleet.aps.items():
            assert ap.mode is FlightMode.HOLD
            assert px4_mode(ap) == (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
            assert ap.drain_events() == []  # no failsafe, no warning
            sp, prev = fleet.setpoints[s], last[s]
            assert sp is not None and prev is not None
            # (1) no step: velocity changes by at most bound x dt, position by the mean
            # velocity x dt (a second-order step), acceleration within the bound
            weight = 1.0 if s in LEADERS else sum(abs(a) for a in fleet.alphas[s])
            slack = 0.0 if s in LEADERS and delay_steps == 0 else 1e-3
            a_bound = weight * bound
            dv = math.dist(sp.velocity_enu_m_s, prev.velocity_enu_m_s)
            assert dv <= a_bound * DT_S * (1.0 + 1e-9) + slack, (s, dv)
            v, u = sp.velocity_enu_m_s, prev.velocity_enu_m_s
            p, q = sp.position_enu_m, prev.position_enu_m
            drift = [p[j] - q[j] - 0.5 * (v[j] + u[j]) * DT_S for j in (0, 1, 2)]
            assert math.hypot(*drift) <= a_bound * DT_S * DT_S + slack * DT_S, (s, drift)
            assert math.hypot(*sp.accel_enu_m_s2) <= a_bound * (1.0 + 1e-9) + slack / DT_S
            last[s] = sp
        # (2) the leaders on their planned paths, forward only
        for k, s in enumerate(LEADERS):
            d_m, s_m = path_arc_m(k, fleet.positions[s])
            assert d_m <= 1e-6 and s_m >= arc[s] - 1e-9, (s, d_m, s_m, arc[s])
            arc[s] = s_m
        # (3) followers at their alpha combination; 2 epsilon
        leaders_p = [fleet.positions[s] for s in LEADERS]
        tolerance_m = 1e-9 if delay_steps == 0 else 0.01
        for f, a in fleet.alphas.items():
            assert math.dist(fleet.positions[f], combination(a, leaders_p)) <= tolerance_m
        points = list(fleet.positions.values())
        separation_m = min(math.dist(p, q) for p, q in itertools.combinations(points, 2))
        assert separation_m >= 2.0 * EPSILON_M
    # at rest: leaders at their planned positions of t_h + brake / 2, followers held at the
    # combination of those (exactly: they held once the leaders' rest was heard)
    tau_s = t_h - start_at_s + brake_s / 2.0
    rest = []
    for k, s in enumerate(LEADERS):
        sp = fleet.setpoints[s]
        assert sp is not None and sp.velocity_enu_m_s == ZERO3 and sp.accel_enu_m_s2 == ZERO3
        assert math.dist(sp.position_enu_m, planned_leader(k, tau_s)) <= 1e-9
        rest.append(sp.position_enu_m)
    for f, a in fleet.alphas.items():
        sp = fleet.setpoints[f]
        assert sp is not None and sp.velocity_enu_m_s == ZERO3
        assert math.dist(sp.position_enu_m, combination(a, rest)) <= 1e-9


def _leader_in_mission(brake_s: float = 2.0, at_s: float = 5.0) -> tuple[PureFleet, float]:
    fleet, start_at_s = airborne({}, brake_s)
    while fleet.t_s < start_at_s + at_s - 1e-9:
        fleet.step()
    return fleet, start_at_s


def test_a_leader_braking_to_a_hold_refuses_mission_changes_until_at_rest() -> None:
    fleet, start_at_s = _leader_in_mission()
    ap = fleet.aps[1]
    t_h = fleet.t_s
    assert ap.hold(t_h, fleet.state(1)).accepted
    assert ap.hold(t_h, fleet.state(1)).reason == "Already holding"
    ap.drain_events()
    # braking: mission start and mission change wait for the rest
    assert not ap.start_mission(t_h, fleet.state(1)).accepted
    assert not ap.set_mission(leader_mission(0), t_h).accepted
    fleet.step()
    sp = fleet.setpoints[1]
    assert sp is not None and math.hypot(*sp.velocity_enu_m_s) > 1.0  # still moving
    while fleet.t_s < t_h + 2.0 + DT_S:
        fleet.step()
    sp = fleet.setpoints[1]
    assert sp is not None and sp.velocity_enu_m_s == ZERO3
    assert sp.position_enu_m == pytest.approx(planned_leader(0, t_h - start_at_s + 1.0))
    ap.drain_events()
    assert ap.start_mission(fleet.t_s, fleet.state(1)).accepted  # at rest: as before


def test_a_take_off_commanded_hold_stops_on_its_climb() -> None:
    ap = Autopilot(1, ALTITUDE_M, AutopilotConfig(failsafe_brake_s=2.0))
    assert ap.set_mission(leader_mission(0), 0.0).accepted
    ground = KinematicState(0.0, (0.0, 0.0, 0.0), ZERO3, on_ground=True)
    assert ap.arm(0.0, ground).accepted and ap.takeoff(0.0, ground, None).accepted
    t, sp = 0.0, None
    for _ in range(150):
        t = round(t + DT_S, 9)
        sp = ap.update(t, ground, {})
        assert sp is not None
        ground = KinematicState(t, sp.position_enu_m, sp.velocity_enu_m_s, on_ground=False)
    assert ap.mode is FlightMode.TAKEOFF and sp is not None
    climb_mps = sp.velocity_enu_m_s[2]
    assert climb_mps > 1.0
    assert ap.hold(t, ground).accepted and mode_of(ap) is FlightMode.HOLD
    last = sp
    for _ in range(150):
        t = round(t + DT_S, 9)
        sp = ap.update(t, ground, {})
        assert sp is not None and mode_of(ap) is FlightMode.HOLD
        assert sp.position_enu_m[:2] == (0.0, 0.0)  # on the climb
        assert abs(sp.velocity_enu_m_s[2] - last.velocity_enu_m_s[2]) < 0.1  # no step
        assert sp.position_enu_m[2] >= last.position_enu_m[2] - 1e-12  # up only
        last = sp
    assert sp is not None and sp.velocity_enu_m_s == ZERO3
    assert sp.position_enu_m[2] < ALTITUDE_M  # it stopped part-way, as commanded


def _lose_link(fleet: PureFleet) -> None:
    for ap in fleet.aps.values():
        ap.gcs_heartbeat(fleet.t_s)
    timeout_s = AutopilotConfig().gcs_link_timeout_s
    assert timeout_s is not None
    while not all(ap.mode is FlightMode.FAILSAFE for ap in fleet.aps.values()):
        fleet.step()


def test_a_hold_during_a_braking_failsafe_keeps_braking_then_holds_without_landing() -> None:
    alphas = {4: FOLLOWER_ALPHAS[4]}
    fleet, start_at_s = airborne(alphas, 2.0)
    while fleet.t_s < start_at_s + 1.0:  # the link goes 5 s before mission time 6 s
        fleet.step()
    _lose_link(fleet)
    assert fleet.aps[4].failsafe_action is FailsafeAction.FOLLOW
    fleet.step()
    twin = copy.deepcopy(fleet)  # stays in the failsafe (a regained link does not resume)
    for f in (fleet, twin):
        for ap in f.aps.values():
            ap.gcs_heartbeat(f.t_s)
    fleet.hold_all()  # the operator takes over, 0.04 s into the failsafe's brake
    for _ in range(round(2.5 / DT_S)):
        for f in (fleet, twin):
            f.step()
            for ap in f.aps.values():
                ap.gcs_heartbeat(f.t_s)
        for s in fleet.aps:
            assert fleet.aps[s].mode is FlightMode.HOLD
            a, b = fleet.setpoints[s], twin.setpoints[s]
            assert a is not None and b is not None
            assert a.position_enu_m == b.position_enu_m  # the same stop
            assert a.velocity_enu_m_s == b.velocity_enu_m_s
    held = {s: fleet.setpoints[s] for s in fleet.aps}
    rest = [p.position_enu_m for s in LEADERS if (p := held[s]) is not None]
    follower = held[4]
    assert follower is not None and follower.velocity_enu_m_s == ZERO3
    assert math.dist(follower.position_enu_m, combination(FOLLOWER_ALPHAS[4], rest)) < 1e-9
    for _ in range(round(35.0 / DT_S)):  # past the failsafe's land timeout: nothing lands
        fleet.step()
        for ap in fleet.aps.values():
            ap.gcs_heartbeat(fleet.t_s)
    for s, ap in fleet.aps.items():
        assert ap.mode is FlightMode.HOLD
        sp, was = fleet.setpoints[s], held[s]
        assert sp is not None and was is not None and sp.position_enu_m == was.position_enu_m


def test_a_hold_in_a_failsafe_at_rest_holds_the_current_setpoint_at_once() -> None:
    fleet, _ = _leader_in_mission()
    _lose_link(fleet)
    for _ in range(round(3.0 / DT_S)):
        fleet.step()
    ap = fleet.aps[1]
    here = fleet.setpoints[1]
    assert here is not None and here.velocity_enu_m_s == ZERO3
    assert ap.hold(fleet.t_s, fleet.state(1)).accepted
    assert "braking" not in ap.drain_events()[-1].text  # the stop is over: held at once
    fleet.step()
    sp = fleet.setpoints[1]
    assert sp is not None and sp.position_enu_m == here.position_enu_m


def test_a_lone_follower_hold_brakes_on_its_own_when_its_leaders_fly_on() -> None:
    fleet, start_at_s = airborne({4: FOLLOWER_ALPHAS[4]}, 2.0)
    while fleet.t_s < start_at_s + 3.0:
        fleet.step()
    ap = fleet.aps[4]
    t_h = fleet.t_s
    assert ap.hold(t_h, fleet.state(4)).accepted
    last = fleet.setpoints[4]
    warnings = []
    while fleet.t_s < t_h + 2.0 + 1.0 + 2.0 + 0.5:
        fleet.step()
        sp = fleet.setpoints[4]
        assert sp is not None and last is not None and ap.mode is FlightMode.HOLD
        assert math.dist(sp.velocity_enu_m_s, last.velocity_enu_m_s) < 0.06  # no step
        last = sp
        warnings += [e.text for e in ap.drain_events() if e.kind == "warning"]
    assert len(warnings) == 1 and "leaders still moving" in warnings[0]
    assert last is not None and last.velocity_enu_m_s == ZERO3
    assert all(fleet.aps[s].mode is FlightMode.MISSION for s in LEADERS)


def test_a_link_loss_while_braking_to_a_hold_goes_on_with_the_same_stop() -> None:
    fleet, _ = _leader_in_mission()
    ap = fleet.aps[1]
    ap.gcs_heartbeat(fleet.t_s - 4.9)  # the link times out 0.1 s into the brake
    twin = copy.deepcopy(fleet)
    twin.aps[1].gcs_heartbeat(fleet.t_s)
    for f in (fleet, twin):
        f.hold_all()
    for _ in range(round(3.0 / DT_S)):
        fleet.step()
        twin.step()
        a, b = fleet.setpoints[1], twin.setpoints[1]
        assert a is not None and b is not None and a.position_enu_m == b.position_enu_m
    assert ap.mode is FlightMode.FAILSAFE and ap.failsafe_action is FailsafeAction.STOP
    assert twin.aps[1].mode is FlightMode.HOLD
