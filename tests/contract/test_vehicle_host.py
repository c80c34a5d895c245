"""VehicleHost in memory: 3 leaders + 1 follower flown by a scripted pymavlink ground station.

The ground station speaks bytes only (a `MavlinkCodec` as 245/190): it uploads each vehicle's
mission with the mission protocol, downloads it back, arms, takes off, starts the missions at
one common time (CMD_START_MISSION_AT), lands, and watches the telemetry the host returns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import pytest

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, MAX_VEHICLES, QGC_SYSTEM_ID
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    MavlinkCodec,
    MavlinkMessage,
    decode_px4_custom_mode,
    encode_start_at,
    mav,
)
from fleet_wire.mission_items import R_ACCEPTED, MissionItemInt
from tests.contract.hosts import LEADERS, SHIFTS_M, Formation
from vehicle.autopilot import AutopilotConfig, FlightMode
from vehicle.host import HostError, VehicleConfig, VehicleHost

pytestmark = pytest.mark.contract

NAN = math.nan
FOLLOWER = 4
ALPHAS = (0.5, 0.25, 0.25)
ALTITUDE_M = 10.0
FORMATION = Formation({FOLLOWER: ALPHAS}, ALTITUDE_M, leaders_hear_leaders=False)
"""3 leaders translating by SHIFTS_M and one follower, on one host (`make_host`)."""
missions = FORMATION.missions
leader_waypoints = FORMATION.leader_waypoints
make_host = FORMATION.host


class Gcs:
    """A scripted ground station on bytes: one parser per vehicle, the latest of each message."""

    def __init__(self, host: VehicleHost) -> None:
        self.host = host
        self.codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in host.sysids}
        self.inbox: dict[int, list[MavlinkMessage]] = {s: [] for s in host.sysids}
        self.latest: dict[tuple[int, str], MavlinkMessage] = {}
        self.modes: dict[int, list[int]] = {s: [] for s in host.sysids}

    def take(self, output: Mapping[int, bytes]) -> None:
        for sysid, data in output.items():
            for m in self.parsers[sysid].decode(data):
                assert m.get_srcSystem() == sysid
                self.inbox[sysid].append(m)
                self.latest[(sysid, m.get_type())] = m
                if m.get_type() == "HEARTBEAT":
                    sub = decode_px4_custom_mode(int(m.custom_mode))[1]
                    if not self.modes[sysid] or self.modes[sysid][-1] != sub:
                        self.modes[sysid].append(sub)

    def send(self, sysid: int, message: MavlinkMessage) -> None:
        answer = self.host.receive(sysid, self.codec.encode(message), self.host.t_s)
        self.take({sysid: answer})

    def command(self, sysid: int, cmd: int, *params: float) -> int:
        p = [*params, *([NAN] * (7 - len(params)))]
        self.inbox[sysid].clear()
        self.send(sysid, mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        acks = [m for m in self.inbox[sysid] if m.get_type() == "COMMAND_ACK"]
        assert acks, f"no COMMAND_ACK from {sysid} for command {cmd}"
        return int(acks[-1].result)

    def step(self) -> None:
        host = self.host
        self.take(host.step(host.t_s + host.period_s))
        if round(host.t_s / host.period_s) % 50 == 0:  # 1 Hz GCS heartbeat
            heartbeat = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
            for sysid in host.sysids:
                self.send(sysid, heartbeat)

    def upload(self, sysid: int, items: list[MissionItemInt]) -> int:
        """Mission upload as MAVSDK does it; returns the MISSION_ACK result."""
        self.inbox[sysid].clear()
        self.send(sysid, mav.MAVLink_mission_count_message(sysid, 1, len(items), 0))
        for _ in range(10 * len(items) + 10):
            for m in list(self.inbox[sysid]):
                self.inbox[sysid].remove(m)
                if m.get_type() == "MISSION_REQUEST_INT":
                    self.send(sysid, items[int(m.seq)].to_message(sysid, 1))
                elif m.get_type() == "MISSION_ACK":
                    return int(m.type)
            self.step()
        raise AssertionError(f"no MISSION_ACK from {sysid}")

    def download(self, sysid: int) -> list[MissionItemInt]:
        self.inbox[sysid].clear()
        self.send(sysid, mav.MAVLink_mission_request_list_message(sysid, 1, 0))
        count = next(int(m.count) for m in self.inbox[sysid] if m.get_type() == "MISSION_COUNT")
        items: list[MissionItemInt] = []
        for seq in range(count):
            self.inbox[sysid].clear()
            self.send(sysid, mav.MAVLink_mission_request_int_message(sysid, 1, seq, 0))
            got = [m for m in self.inbox[sysid] if m.get_type() == "MISSION_ITEM_INT"]
            items.append(MissionItemInt.from_message(got[0]))
        self.send(sysid, mav.MAVLink_mission_ack_message(sysid, 1, R_ACCEPTED, 0))
        return items

    def run_until(self, what: str, predicate: object, timeout_s: float) -> None:
        assert callable(predicate)
        end = self.host.t_s + timeout_s
        while not predicate():
            assert self.host.t_s < end, f"timed out waiting for {what}"
            self.step()


def test_host_flies_three_leaders_and_a_follower() -> None:
    host = make_host()
    gcs = Gcs(host)
    gcs.step()
    for sysid, items in missions().items():
        assert gcs.upload(sysid, items) == R_ACCEPTED
        assert gcs.download(sysid) == items
    for sysid in host.sysids:
        assert gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    gcs.run_until(
        "every vehicle in HOLD",
        lambda: all(host.autopilot(s).mode is FlightMode.HOLD for s in host.sysids),
        timeout_s=20.0,
    )
    for sysid in host.sysids:
        assert abs(host.position_enu_m(sysid)[2] - ALTITUDE_M) < 0.5
    start_at_s = host.t_s + 1.0
    for sysid in host.sysids:
        result = gcs.command(sysid, CMD_START_MISSION_AT, *encode_start_at(start_at_s))
        assert result == mav.MAV_RESULT_ACCEPTED
    worst_m = 0.0
    end = start_at_s + SHIFTS_M[-1][2] + 1.0
    while host.t_s < end:
        gcs.step()
        leaders = [host.position_enu_m(s) for s in LEADERS]
        combo = [sum(a * p[j] for a, p in zip(ALPHAS, leaders, strict=True)) for j in range(3)]
        here = host.position_enu_m(FOLLOWER)
        worst_m = max(worst_m, math.dist(combo, here))
    assert worst_m < 0.3, f"follower deviates {worst_m:.3f} m from its alpha combination"
    for k, sysid in enumerate(LEADERS):
        final = leader_waypoints(k)[-1].position_enu_m
        assert math.dist(host.position_enu_m(sysid), final) < 0.3
    gcs.run_until(
        "every mission complete (HOLD)",
        lambda: all(host.autopilot(s).mode is FlightMode.HOLD for s in host.sysids),
        timeout_s=5.0,
    )
    assert int(gcs.latest[(FOLLOWER, "MISSION_CURRENT")].mission_state) == (
        mav.MISSION_STATE_COMPLETE
    )
    for sysid in host.sysids:
        assert gcs.command(sysid, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    gcs.run_until(
        "every vehicle landed and disarmed",
        lambda: all(not host.autopilot(s).armed for s in host.sysids),
        timeout_s=20.0,
    )
    for sysid in host.sysids:
        assert host.position_enu_m(sysid)[2] < 0.05
        # Hold (on the ground: MAV_STATE_STANDBY) Takeoff Hold Mission Hold Land Hold (landed)
        assert gcs.modes[sysid] == [3, 2, 3, 4, 3, 6, 3]


def test_leader_setpoints_from_another_host_reach_the_follower() -> None:
    # Leader 3 lives on another host; its POSITION_TARGET_LOCAL_NED arrives by receive_peer.
    host = VehicleHost(
        [
            VehicleConfig(1),
            VehicleConfig(2, (8.0, 0.0, 0.0)),
            VehicleConfig(FOLLOWER, FORMATION.start(FOLLOWER), leader_sysids=frozenset(LEADERS)),
        ]
    )
    gcs = Gcs(host)
    gcs.step()
    assert gcs.upload(FOLLOWER, missions()[FOLLOWER]) == R_ACCEPTED
    remote = MavlinkCodec(3, 1)
    frame = remote.encode(
        mav.MAVLink_position_target_local_ned_message(
            0, mav.MAV_FRAME_LOCAL_NED, 0x800, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    host.receive_peer("leader 3", frame[:7], host.t_s)  # split frames are fine
    host.receive_peer("leader 3", frame[7:], host.t_s)
    sp = host.endpoint(FOLLOWER).leader_setpoints[3]
    assert sp.position_enu_m == (2.0, 1.0, 3.0)
    assert 3 not in host.endpoint(1).leader_setpoints  # vehicle 1 follows nobody
    unknown = MavlinkCodec(9, 1).encode(
        mav.MAVLink_position_target_local_ned_message(
            0, mav.MAV_FRAME_LOCAL_NED, 0x800, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    host.receive_peer("vehicle 9", unknown, host.t_s)
    assert 9 not in host.endpoint(FOLLOWER).leader_setpoints  # not one of its leaders


def test_host_rejects_bad_configuration() -> None:
    with pytest.raises(HostError):
        VehicleHost([VehicleConfig(1), VehicleConfig(1)])
    with pytest.raises(HostError):
        VehicleConfig(0)
    VehicleConfig(MAX_VEHICLES)  # the last vehicle id is taken ...
    for ground_station_id in (GCS_SYSTEM_ID, QGC_SYSTEM_ID, MAX_VEHICLES + 1):
        with pytest.raises(HostError, match=f"sysid must be 1..244, got {ground_station_id}"):
            VehicleConfig(ground_station_id)  # ... the ground stations' are refused
    host = VehicleHost([VehicleConfig(1)])
    with pytest.raises(HostError):
        host.receive(2, b"", 0.0)
    host.step(1.0)
    with pytest.raises(HostError):
        host.step(0.5)


def test_eighteen_vehicles_take_off_and_hold_together() -> None:
    """18 hosted vehicles at the default rates climb to 10 m and hold there, apart. (The wall
    time per simulated second is a benchmark: `python -m sim bench host`.)"""
    free = AutopilotConfig(require_mission_to_arm=False)
    configs = [VehicleConfig(s, (2.0 * s, 0.0, 0.0), autopilot=free) for s in range(1, 19)]
    host = VehicleHost(configs)
    for sysid in host.sysids:  # all flying: take-off, then hold
        assert host.autopilot(sysid).arm(0.0, host.state(sysid)).accepted
        assert host.autopilot(sysid).takeoff(0.0, host.state(sysid), 10.0).accepted
    host.run(12.0)
    for sysid in host.sysids:
        x_m, y_m, up_m = host.position_enu_m(sysid)
        assert abs(up_m - 10.0) < 0.3, (sysid, up_m)
        assert math.hypot(x_m - 2.0 * sysid, y_m) < 0.3, (sysid, x_m, y_m)


def test_peer_delivery_follows_mission_changes() -> None:
    """Leaders' messages reach the followers whose mission names them, through an index that
    an accepted mission change rebuilds: cleared, the follower hears nothing more; uploaded
    again, it hears its leaders again."""
    host = VehicleHost(
        [
            VehicleConfig(1),
            VehicleConfig(2, (8.0, 0.0, 0.0)),
            VehicleConfig(FOLLOWER, FORMATION.start(FOLLOWER), leader_sysids=frozenset(LEADERS)),
        ]
    )
    gcs = Gcs(host)
    gcs.step()
    remote = MavlinkCodec(3, 1)

    def leader_3_at(north_m: float) -> None:
        frame = remote.encode(
            mav.MAVLink_position_target_local_ned_message(
                0, mav.MAV_FRAME_LOCAL_NED, 0x800, north_m, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        host.receive_peer("leader 3", frame, host.t_s)

    assert gcs.upload(FOLLOWER, missions()[FOLLOWER]) == R_ACCEPTED
    leader_3_at(1.0)
    assert host.endpoint(FOLLOWER).leader_setpoints[3].position_enu_m == (2.0, 1.0, 3.0)
    assert host.autopilot(FOLLOWER).set_mission(None, host.t_s).accepted
    leader_3_at(5.0)  # no mission: not delivered
    assert host.endpoint(FOLLOWER).leader_setpoints[3].position_enu_m == (2.0, 1.0, 3.0)
    assert gcs.upload(FOLLOWER, missions()[FOLLOWER]) == R_ACCEPTED
    leader_3_at(7.0)
    assert host.endpoint(FOLLOWER).leader_setpoints[3].position_enu_m == (2.0, 7.0, 3.0)
