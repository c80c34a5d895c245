"""Failsafes that keep the formation safe (issue 10, point 6), vehicle side, on VehicleHosts.

A scripted pymavlink ground station speaks bytes to in-memory hosts (as
tests/contract/test_vehicle_host.py does): 3 leaders and 3 followers (alphas inside the
leaders' triangle) take off, start their missions at one time and translate; then a fault:

- the ground station falls silent (no GCS HEARTBEAT): after gcs_link_timeout_s every vehicle
  brakes together (leaders stop on their trajectory, followers keep their alpha combination),
  holds, reports the regained link without resuming, and lands after the failsafe timeout;
- a leader's host dies (its setpoints stop): the followers hold on their last consistent
  desired positions, report it, and land after the same timeout;
- a follower is disarmed mid-formation: it falls straight down, the others fly on.

Each asserts the minimum separation of the vehicles (3-D, centre to centre) >= 2 epsilon
throughout and after, the modes (HEARTBEAT) and the STATUSTEXTs (severity and text).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    PX4_AUTO_LOITER,
    MavlinkCodec,
    MavlinkMessage,
    StatustextAssembler,
    encode_start_at,
    fleet_mode_name,
    mav,
)
from fleet_wire.mission_items import R_ACCEPTED, MissionItemInt
from tests.contract.hosts import LEADERS, Formation, combination
from vehicle.autopilot import AutopilotConfig, FailsafeAction, FlightMode
from vehicle.host import VehicleHost

pytestmark = pytest.mark.contract

NAN = math.nan
EPSILON_M = 0.35
"""Body radius of the scenarios (m): separations must stay >= 2 epsilon."""
ALTITUDE_M = 10.0
FOLLOWERS = (4, 5, 6)
ALPHAS = {4: (0.5, 0.25, 0.25), 5: (0.25, 0.5, 0.25), 6: (0.25, 0.25, 0.5)}
# The leaders translate 12 m east in 12 s, then 6 m north in 8 s (mission time).
SHIFTS_M = ((0.0, 0.0, 0.0), (12.0, 0.0, 12.0), (12.0, 6.0, 20.0))
FORMATION = Formation(ALPHAS, ALTITUDE_M, SHIFTS_M)
missions = FORMATION.missions
leader_waypoints = FORMATION.leader_waypoints
LINK_TIMEOUT_S = 5.0
LAND_TIMEOUT_S = 30.0
BRAKE_S = 2.0


def planned_leader_position(k: int, t_mission_s: float) -> tuple[float, float, float]:
    """The leader's planned position at mission time t (the quintic law of its segment)."""
    wps = leader_waypoints(k)
    for a, b in itertools.pairwise(wps):
        if t_mission_s <= b.t_s:
            s = max(0.0, (t_mission_s - a.t_s) / (b.t_s - a.t_s))
            beta = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
            pa, pb = a.position_enu_m, b.position_enu_m
            return (
                pa[0] + beta * (pb[0] - pa[0]),
                pa[1] + beta * (pb[1] - pa[1]),
                pa[2] + beta * (pb[2] - pa[2]),
            )
    return wps[-1].position_enu_m


AUTOPILOT = AutopilotConfig(
    gcs_link_timeout_s=LINK_TIMEOUT_S,
    failsafe_land_timeout_s=LAND_TIMEOUT_S,
    failsafe_brake_s=BRAKE_S,
)


@dataclass
class Statustext:
    t_s: float
    sysid: int
    severity: int
    text: str


@dataclass
class Ground:
    """A scripted ground station over bytes for one or more hosts stepped in lockstep.

    Vehicles on different hosts hear each other through `receive_peer` (a bus); a host can
    be killed (it stops stepping and sending, as a dead process). Tracks the minimum
    separation of `watched` vehicles every step.
    """

    hosts: list[VehicleHost]
    heartbeats_on: bool = True
    watched: set[int] = field(default_factory=set)
    on_step: Callable[[], None] | None = None

    def __post_init__(self) -> None:
        self.codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.by_sysid = {s: h for h in self.hosts for s in h.sysids}
        self.parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in self.by_sysid}
        self.inbox: dict[int, list[MavlinkMessage]] = {s: [] for s in self.by_sysid}
        self.statustexts: list[Statustext] = []
        self._assembler = StatustextAssembler()
        self.modes: dict[int, list[str]] = {s: [] for s in self.by_sysid}
        self.dead: set[int] = set()  # indices of killed hosts
        self.min_separation_m = math.inf
        self.watched = set(self.by_sysid) if not self.watched else self.watched
        self.velocity_steps: dict[int, float] = {s: 0.0 for s in self.by_sysid}
        self._last_v: dict[int, tuple[float, float, float]] = {}

    @property
    def t_s(self) -> float:
        return self.hosts[0].t_s

    def take(self, output: dict[int, bytes]) -> None:
        for sysid, data in output.items():
            for m in self.parsers[sysid].decode(data):
                self.inbox[sysid].append(m)
                kind = m.get_type()
                if kind == "HEARTBEAT":
                    name = fleet_mode_name(int(m.custom_mode), int(m.system_status))
                    if not self.modes[sysid] or self.modes[sysid][-1] != name:
                        self.modes[sysid].append(name)
                elif kind == "STATUSTEXT":
                    for text in self._assembler.feed(sysid, m.text, int(m.id), int(m.chunk_seq)):
                        self.statustexts.append(Statustext(self.t_s, sysid, int(m.severity), text))

    def send(self, sysid: int, message: MavlinkMessage) -> None:
        host = self.by_sysid[sysid]
        self.take({sysid: host.receive(sysid, self.codec.encode(message), host.t_s)})

    def command(self, sysid: int, cmd: int, *params: float) -> int:
        p = [*params, *([NAN] * (7 - len(params)))]
        self.inbox[sysid].clear()
        self.send(sysid, mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        acks = [m for m in self.inbox[sysid] if m.get_type() == "COMMAND_ACK"]
        assert acks, f"no COMMAND_ACK from {sysid} for command {cmd}"
        return int(acks[-1].result)

    def kill(self, host: VehicleHost) -> None:
        self.dead.add(self.hosts.index(host))

    def step(self) -> None:
        alive = [h for k, h in enumerate(self.hosts) if k not in self.dead]
        t = self.t_s + self.hosts[0].period_s
        outputs = [(k, h.step(t)) for k, h in enumerate(self.hosts) if k not in self.dead]
        for k, out in outputs:
            self.take(out)
            data = b"".join(out.values())
            for j, other in enumerate(self.hosts):
                if j != k and j not in self.dead and data:
                    other.receive_peer(("host", k), data, t)
        if self.heartbeats_on and round(t / self.hosts[0].period_s) % 50 == 0:
            heartbeat = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
            for h in alive:
                for sysid in h.sysids:
                    self.send(sysid, heartbeat)
        self._measure()
        if self.on_step is not None:
            self.on_step()

    def _measure(self) -> None:
        points = [self.position(s) for s in sorted(self.watched)]
        for a, b in itertools.combinations(points, 2):
            self.min_separation_m = min(self.min_separation_m, math.dist(a, b))
        for s in self.watched:
            host = self.by_sysid[s]
            sp = host.autopilot(s).current_setpoint
            if sp is None:
                self._last_v.pop(s, None)
                continue
            v = sp.velocity_enu_m_s
            last = self._last_v.get(s)
            if last is not None:
                self.velocity_steps[s] = max(self.velocity_steps[s], math.dist(v, last))
            self._last_v[s] = v

    def position(self, sysid: int) -> tuple[float, float, float]:
        return self.by_sysid[sysid].position_enu_m(sysid)

    def mode(self, sysid: int) -> FlightMode:
        return self.by_sysid[sysid].autopilot(sysid).mode

    def upload(self, sysid: int, items: list[MissionItemInt], mission_type: int = 0) -> int:
        """Mission-protocol upload as MAVSDK does it; returns the MISSION_ACK result."""
        self.inbox[sysid].clear()
        self.send(sysid, mav.MAVLink_mission_count_message(sysid, 1, len(items), mission_type))
        for _ in range(10 * len(items) + 10):
            for m in list(self.inbox[sysid]):
                self.inbox[sysid].remove(m)
                if m.get_type() == "MISSION_REQUEST_INT":
                    self.send(sysid, items[int(m.seq)].to_message(sysid, 1))
                elif m.get_type() == "MISSION_ACK":
                    return int(m.type)
            self.step()
        raise AssertionError(f"no MISSION_ACK from {sysid}")

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s / self.hosts[0].period_s)):
            self.step()

    def run_until(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        end = self.t_s + timeout_s
        while not predicate():
            assert self.t_s < end, f"timed out waiting for {what}"
            self.step()

    def texts(self, sysid: int, severity: int | None = None) -> list[str]:
        return [
            s.text
            for s in self.statustexts
            if s.sysid == sysid and (severity is None or s.severity == severity)
        ]


def fly_into_formation(ground: Ground, sysids: tuple[int, ...]) -> float:
    """Upload, arm, take off, start every mission at one time; returns the start time."""
    ground.step()
    items = missions()
    for s in sysids:
        assert ground.upload(s, items[s]) == R_ACCEPTED
        assert ground.command(s, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
        assert ground.command(s, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    ground.run_until(
        "every vehicle in HOLD",
        lambda: all(ground.mode(s) is FlightMode.HOLD for s in sysids),
        timeout_s=20.0,
    )
    start_at_s = round(ground.t_s + 1.0, 6)
    for s in sysids:
        result = ground.command(s, CMD_START_MISSION_AT, *encode_start_at(start_at_s))
        assert result == mav.MAV_RESULT_ACCEPTED
    return start_at_s


def make_fleet(autopilot: AutopilotConfig = AUTOPILOT) -> tuple[VehicleHost, Ground]:
    host = FORMATION.host(autopilot=autopilot)
    return host, Ground([host])


@pytest.mark.slow
def test_gcs_link_lost_every_vehicle_brakes_together_holds_and_lands_after_the_timeout() -> None:
    host, ground = make_fleet()
    sysids = host.sysids
    start_at_s = fly_into_formation(ground, sysids)
    ground.run_until("mid first segment", lambda: ground.t_s >= start_at_s + 5.0, 10.0)
    normal_steps = dict(ground.velocity_steps)
    ground.heartbeats_on = False
    t_silent = ground.t_s
    ground.run_until(
        "a failsafe",
        lambda: any(ground.mode(s) is FlightMode.FAILSAFE for s in sysids),
        timeout_s=LINK_TIMEOUT_S + 1.5,
    )
    t_fs = ground.t_s
    # Together: every vehicle in the same step, 5 s after the last heartbeat (< 1 s ago).
    assert all(ground.mode(s) is FlightMode.FAILSAFE for s in sysids)
    assert LINK_TIMEOUT_S < t_fs - t_silent + 1.0 <= LINK_TIMEOUT_S + 1.0 + 1e-6
    for s in LEADERS:
        assert host.autopilot(s).failsafe_action is FailsafeAction.STOP
    for f in FOLLOWERS:
        assert host.autopilot(f).failsafe_action is FailsafeAction.FOLLOW
    ground.run(0.2)
    for s in sysids:
        critical = ground.texts(s, mav.MAV_SEVERITY_CRITICAL)
        assert any("ground station link lost" in t for t in critical), (s, critical)
        assert ground.modes[s][-1] == "FAILSAFE"  # HEARTBEAT: MAV_STATE_CRITICAL
    # Braking: the followers keep the alpha combination of the leaders' desired positions.
    worst_m = 0.0
    while ground.t_s < t_fs + BRAKE_S + 1.0:
        ground.step()
        leaders_d = [host.autopilot(s).current_setpoint for s in LEADERS]
        assert all(sp is not None for sp in leaders_d)
        points = [sp.position_enu_m for sp in leaders_d if sp is not None]
        for f in FOLLOWERS:
            sp = host.autopilot(f).current_setpoint
            assert sp is not None
            worst_m = max(worst_m, math.dist(sp.position_enu_m, combination(ALPHAS[f], points)))
    assert worst_m < 0.02, f"followers {worst_m:.3f} m off their alpha combination"
    # Smooth: no setpoint velocity step beyond the mission's own (per 0.02 s step).
    for s in sysids:
        assert ground.velocity_steps[s] <= max(0.03, 2.0 * normal_steps[s]), s
    # Leaders stopped ON their trajectory: at the planned position of mission time
    # t_fs - start + brake / 2 (the time-scaled stop).
    tau = t_fs - start_at_s + BRAKE_S / 2.0
    held = {s: host.autopilot(s).current_setpoint for s in sysids}
    for k, s in enumerate(LEADERS):
        sp = held[s]
        assert sp is not None and sp.velocity_enu_m_s == (0.0, 0.0, 0.0)
        assert math.dist(sp.position_enu_m, planned_leader_position(k, tau)) < 0.05
    # Held: nothing moves for the rest of the hold, the regained link is reported only.
    ground.run(5.0)
    here = {s: ground.position(s) for s in sysids}
    ground.heartbeats_on = True
    ground.run(2.0)
    for s in sysids:
        warnings = ground.texts(s, mav.MAV_SEVERITY_WARNING)
        assert any("link regained" in t and "still in failsafe" in t for t in warnings), s
        assert ground.mode(s) is FlightMode.FAILSAFE  # no resumption without a command
        assert math.dist(ground.position(s), here[s]) < 0.02
    # Then every vehicle lands in place at the timeout, together.
    ground.run_until(
        "the failsafe landing",
        lambda: any(host.autopilot(s).failsafe_action is FailsafeAction.LAND for s in sysids),
        timeout_s=LAND_TIMEOUT_S,
    )
    assert ground.t_s - t_fs == pytest.approx(LAND_TIMEOUT_S, abs=0.05)
    assert all(host.autopilot(s).failsafe_action is FailsafeAction.LAND for s in sysids)
    ground.run_until(
        "every vehicle landed and disarmed",
        lambda: all(not host.autopilot(s).armed for s in sysids),
        timeout_s=20.0,
    )
    ground.run(1.0)
    for s in sysids:
        assert any("landing in place" in t for t in ground.texts(s, mav.MAV_SEVERITY_CRITICAL))
        pos = ground.position(s)
        assert pos[2] < 0.05 and math.dist(pos[:2], here[s][:2]) < 0.1
        assert ground.modes[s][-3:] == ["MISSION", "FAILSAFE", "STANDBY"]
    assert ground.min_separation_m >= 2.0 * EPSILON_M
    assert host.rejected_inputs == {}


@pytest.mark.slow
def test_after_a_regained_link_a_hold_command_takes_over_and_nothing_lands() -> None:
    host, ground = make_fleet()
    sysids = host.sysids
    start_at_s = fly_into_formation(ground, sysids)
    ground.run_until("mid first segment", lambda: ground.t_s >= start_at_s + 4.0, 10.0)
    ground.heartbeats_on = False
    ground.run(LINK_TIMEOUT_S + 2.0)
    assert all(ground.mode(s) is FlightMode.FAILSAFE for s in sysids)
    ground.heartbeats_on = True
    ground.run(1.0)
    for s in sysids:  # DO_SET_MODE AUTO/LOITER: the operator takes over
        result = ground.command(s, mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, float(PX4_AUTO_LOITER))
        assert result == mav.MAV_RESULT_ACCEPTED
    here = {s: ground.position(s) for s in sysids}
    ground.run(LAND_TIMEOUT_S + 2.0)
    for s in sysids:
        assert ground.mode(s) is FlightMode.HOLD
        assert math.dist(ground.position(s), here[s]) < 0.05
    assert ground.min_separation_m >= 2.0 * EPSILON_M


@pytest.mark.slow
def test_a_lost_leader_followers_hold_report_and_land_after_the_timeout() -> None:
    # Leader 2 flies on its own host (its own process); the host dies mid-formation.
    main = FORMATION.host((1, 3, *FOLLOWERS), autopilot=AUTOPILOT)
    remote = FORMATION.host((2,), autopilot=AUTOPILOT)
    ground = Ground([main, remote], watched={1, 3, *FOLLOWERS})
    sysids = (*LEADERS, *FOLLOWERS)
    start_at_s = fly_into_formation(ground, sysids)
    ground.run_until("mid first segment", lambda: ground.t_s >= start_at_s + 5.0, 10.0)
    before = {f: ground.position(f) for f in FOLLOWERS}
    offsets = {
        (a, b): [before[a][j] - before[b][j] for j in range(3)]
        for a, b in itertools.combinations(FOLLOWERS, 2)
    }
    held_leaders: list[int] = []

    def supervise() -> None:
        # What the fleet's ground station does when told: hold the rest of the fleet.
        if held_leaders:
            return
        if any(
            "leader 2" in t.text and t.severity == mav.MAV_SEVERITY_CRITICAL
            for t in ground.statustexts
        ):
            for s in (1, 3):
                result = ground.command(
                    s, mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, float(PX4_AUTO_LOITER)
                )
                assert result == mav.MAV_RESULT_ACCEPTED
                held_leaders.append(s)

    ground.on_step = supervise
    ground.kill(remote)
    t_kill = ground.t_s
    ground.run_until(
        "the followers' leader-loss failsafe",
        lambda: all(ground.mode(f) is FlightMode.FAILSAFE for f in FOLLOWERS),
        timeout_s=2.0,
    )
    t_fs = ground.t_s
    assert 0.85 <= t_fs - t_kill <= 1.1  # the leader timeout, not at once
    ground.run(0.1)
    assert held_leaders == [1, 3]
    for f in FOLLOWERS:
        assert host_of(ground, f).autopilot(f).failsafe_action is FailsafeAction.STOP
        critical = ground.texts(f, mav.MAV_SEVERITY_CRITICAL)
        assert any("leader 2" in t and "stopping at" in t for t in critical), critical
    ground.run(BRAKE_S + 1.0)
    # Held, the formation's shape kept (a rigid translation: the followers' offsets).
    for (a, b), offset in offsets.items():
        now = [ground.position(a)[j] - ground.position(b)[j] for j in range(3)]
        assert math.dist(now, offset) < 0.1
    ground.run(3.0)  # the vehicles settle on their held setpoints
    here = {f: ground.position(f) for f in FOLLOWERS}
    desired = {f: host_of(ground, f).autopilot(f).current_setpoint for f in FOLLOWERS}
    ground.run(7.0)
    for f in FOLLOWERS:
        assert ground.mode(f) is FlightMode.FAILSAFE
        sp, held = host_of(ground, f).autopilot(f).current_setpoint, desired[f]
        assert sp is not None and held is not None
        assert sp.position_enu_m == held.position_enu_m  # the hold setpoint does not move
        assert math.dist(ground.position(f), here[f]) < 0.02
    ground.run_until(
        "the followers landed",
        lambda: all(not host_of(ground, f).autopilot(f).armed for f in FOLLOWERS),
        timeout_s=LAND_TIMEOUT_S + 10.0,
    )
    for f in FOLLOWERS:
        pos = ground.position(f)
        assert pos[2] < 0.05 and math.dist(pos[:2], here[f][:2]) < 0.1
        assert ground.modes[f][-3:] == ["MISSION", "FAILSAFE", "STANDBY"]
    for s in (1, 3):
        assert ground.mode(s) is FlightMode.HOLD
    assert ground.min_separation_m >= 2.0 * EPSILON_M


def host_of(ground: Ground, sysid: int) -> VehicleHost:
    return ground.by_sysid[sysid]


@pytest.mark.slow
def test_a_follower_disarmed_mid_formation_falls_straight_down_the_others_fly_on() -> None:
    host, ground = make_fleet()
    sysids = host.sysids
    start_at_s = fly_into_formation(ground, sysids)
    ground.run_until("mid first segment", lambda: ground.t_s >= start_at_s + 6.0, 10.0)
    fallen = 5
    xy_at_disarm = ground.position(fallen)[:2]
    speed = math.hypot(*host.state(fallen).velocity_enu_m_s[:2])
    result = ground.command(fallen, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
    assert result == mav.MAV_RESULT_ACCEPTED
    t_disarm = ground.t_s
    ground.run_until("it is on the ground", lambda: ground.position(fallen)[2] <= 0.0, 5.0)
    fall_s = ground.t_s - t_disarm
    assert fall_s == pytest.approx(math.sqrt(2.0 * ALTITUDE_M / 9.81), abs=0.15)
    # Motors off: no thrust, it keeps only the horizontal speed it had (a ballistic drop).
    drift_m = math.dist(ground.position(fallen)[:2], xy_at_disarm)
    assert drift_m <= speed * fall_s + 0.05
    others = [s for s in sysids if s != fallen]
    ground.run_until(
        "the others complete the mission",
        lambda: all(ground.mode(s) is FlightMode.HOLD for s in others),
        timeout_s=SHIFTS_M[-1][2] + 3.0,
    )
    for s in others:
        assert ground.modes[s][-2:] == ["MISSION", "HOLD"]
    for k, s in enumerate(LEADERS):
        final = leader_waypoints(k)[-1].position_enu_m
        assert math.dist(ground.position(s), final) < 0.3
    assert ground.position(fallen)[2] <= 0.05
    assert not host.autopilot(fallen).armed
    assert ground.min_separation_m >= 2.0 * EPSILON_M
