"""The vehicle endpoint core against a scripted MAVSDK-like ground station, in memory."""

from __future__ import annotations

import itertools
import math
import time

import pytest

from fleet_wire.ids import VEHICLE_MAV_AUTOPILOT, VEHICLE_MAV_TYPE
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    MavlinkCodec,
    MavlinkMessage,
    decode_px4_custom_mode,
    encode_start_at,
    mav,
)
from fleet_wire.mission_items import R_ACCEPTED
from tests.contract.test_mission_protocol import (
    FakeAutopilot,
    GcsMissionClient,
    Rig,
    follower_items,
    ground_state,
    leader_items,
    make_endpoint,
    run,
    statustexts,
)
from tests.fresh import mode_of
from vehicle.autopilot import FlightMode
from vehicle.setpoint import KinematicState, Setpoint

pytestmark = pytest.mark.contract

NAN = math.nan


def last_call(ap: FakeAutopilot) -> tuple[str, object]:
    """`ap.calls[-1]`, as declared: mypy keeps it narrowed to an earlier assert's literal."""
    return ap.calls[-1]


def command(cmd: int, *params: float, target: int = 1) -> MavlinkMessage:
    p = [*params, *([NAN] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def acks_of(messages: list[MavlinkMessage]) -> list[tuple[int, int]]:
    return [(int(m.command), int(m.result)) for m in messages if m.get_type() == "COMMAND_ACK"]


def of_type(messages: list[MavlinkMessage], kind: str) -> list[MavlinkMessage]:
    return [m for m in messages if m.get_type() == kind]


def tick_for(rig: Rig, t0_s: float, duration_s: float, dt_s: float = 0.02) -> list[MavlinkMessage]:
    out: list[MavlinkMessage] = []
    n = round(duration_s / dt_s)
    for k in range(n):
        out += rig.step(round(t0_s + k * dt_s, 6))
    return out


def test_heartbeat_at_1_hz_declares_px4_quadrotor() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    out = tick_for(rig, 0.0, 10.0)
    beats = of_type(out, "HEARTBEAT")
    assert len(beats) == 10
    hb = beats[0]
    assert (hb.type, hb.autopilot) == (VEHICLE_MAV_TYPE, VEHICLE_MAV_AUTOPILOT)
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # on the ground: AUTO.LOITER (Hold, as PX4 shows it) with MAV_STATE_STANDBY
    assert decode_px4_custom_mode(hb.custom_mode) == (4, 3)
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    counts = {kind: len(of_type(out, kind)) for kind in ("ATTITUDE", "LOCAL_POSITION_NED")}
    assert counts == {"ATTITUDE": 100, "LOCAL_POSITION_NED": 100}
    assert len(of_type(out, "SYS_STATUS")) == 10
    assert len(of_type(out, "EXTENDED_SYS_STATE")) == 10
    assert of_type(out, "EXTENDED_SYS_STATE")[0].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert of_type(out, "POSITION_TARGET_LOCAL_NED") == []  # no setpoint yet


def test_heartbeat_spacing_is_one_second_of_t_s() -> None:
    endpoint, _ = make_endpoint()
    times = []
    for k in range(1000):
        t = round(k * 0.013, 6)
        if any(m.get_type() == "HEARTBEAT" for m in endpoint.tick(t, ground_state(t), None)):
            times.append(t)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert all(g == pytest.approx(1.0, abs=0.013) for g in gaps) and len(times) == 13


def test_set_message_interval_changes_the_rate() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    msg_id = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 50000.0))
    out = tick_for(rig, 0.0, 5.0)
    assert acks_of(out)[0] == (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_RESULT_ACCEPTED)
    assert len(of_type(out, "LOCAL_POSITION_NED")) == 100  # 20 Hz
    assert endpoint.message_interval_s(msg_id) == pytest.approx(0.05)
    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0))
    assert of_type(tick_for(rig, 5.0, 2.0), "LOCAL_POSITION_NED") == []
    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0.0))  # default again
    assert len(of_type(tick_for(rig, 7.0, 2.0), "LOCAL_POSITION_NED")) == 20
    rig.send(command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id))
    out = tick_for(rig, 9.0, 0.04)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 100000
    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 1000.0))
    assert acks_of(tick_for(rig, 9.1, 0.04))[0][1] == mav.MAV_RESULT_DENIED


def test_stream_phase_does_not_depend_on_when_a_request_arrives() -> None:
    """A ground station's SET_MESSAGE_INTERVAL arrives at a wall-time-dependent moment: the
    same interval again leaves the schedule alone, a new one starts on its grid from boot."""
    msg_id = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED

    def emission_ms(requests: list[tuple[float, float]]) -> list[int]:
        endpoint, _ = make_endpoint()
        rig = Rig(endpoint)
        out: list[MavlinkMessage] = []
        for k in range(1, 151):  # 3 s at 50 Hz
            t = round(k * 0.02, 6)
            for at_s, interval_us in requests:
                if abs(at_s - t) < 1e-9:
                    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us))
            out += rig.step(t)
        return [m.time_boot_ms for m in of_type(out, "LOCAL_POSITION_NED")]

    plain = emission_ms([])
    assert emission_ms([(0.34, 100000.0)]) == plain  # the default 10 Hz again, off the grid
    faster = emission_ms([(1.02, 40000.0)])
    assert faster[: plain.index(1000) + 1] == plain[: plain.index(1000) + 1]
    assert [t for t in faster if t > 1000][:4] == [1040, 1080, 1120, 1160]  # on the 40 ms grid


def test_mavsdk_connection_sequence() -> None:
    """What MAVSDK sends when it discovers a PX4 system (see the report for sources)."""
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    rig.send(command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6))
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION))
    rig.send(command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0))
    rig.send(mav.MAVLink_ping_message(123456, 7, 0, 0))
    out = rig.step(0.5)
    assert endpoint.last_gcs_heartbeat_t_s == 0.5
    assert [r for _, r in acks_of(out)] == [mav.MAV_RESULT_ACCEPTED] * 4
    for ack in of_type(out, "COMMAND_ACK"):
        assert (ack.target_system, ack.target_component) == (245, 190)
    versions = of_type(out, "AUTOPILOT_VERSION")
    assert len(versions) == 2
    assert versions[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert versions[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    home = of_type(out, "HOME_POSITION")[0]  # requested (and the 0.2 Hz stream)
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    (ping,) = of_type(out, "PING")
    assert (ping.seq, ping.time_usec, ping.target_system, ping.target_component) == (
        7,
        123456,
        245,
        190,
    )
    rig.send(mav.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    rig.send(mav.MAVLink_param_request_list_message(1, 1))
    rig.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 15.0, 9))
    params = of_type(rig.step(0.6), "PARAM_VALUE")
    assert [p.param_id for p in params][:1] == ["MIS_TAKEOFF_ALT"]
    listed = params[1:-1]  # a fake autopilot: the endpoint's and the identity parameters
    assert [p.param_id for p in listed] == list(endpoint._params.names)
    assert [(p.param_index, p.param_count) for p in listed] == [(k, 6) for k in range(6)]
    assert params[-1].param_value == 15.0
    rig.send(command(mav.MAV_CMD_DO_FLIGHTTERMINATION, 1.0))
    assert acks_of(rig.step(0.7)) == [
        (mav.MAV_CMD_DO_FLIGHTTERMINATION, mav.MAV_RESULT_UNSUPPORTED)
    ]


def test_commands_modes_and_statustext() -> None:
    heard: list[float] = []
    endpoint, ap = make_endpoint(takeoff_altitude_m=12.0)
    endpoint._on_gcs_heartbeat = heard.append  # the shell passes Autopilot.gcs_heartbeat
    rig = Rig(endpoint)
    rig.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    rig.send(command(mav.MAV_CMD_NAV_TAKEOFF))  # not armed: refused by the autopilot
    out = rig.step(0.1)
    assert heard == [0.1]
    assert acks_of(out) == [(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_RESULT_TEMPORARILY_REJECTED)]
    assert statustexts(out) == ["Takeoff refused: not armed"]
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    out = rig.step(0.2)
    assert acks_of(out) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED)]
    (hb,) = of_type(out, "HEARTBEAT")  # an extra heartbeat on the arming change
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    rig.send(command(mav.MAV_CMD_NAV_TAKEOFF))  # MAVSDK (PX4): all params NaN
    out = rig.step(0.3)
    assert ap.calls[-1] == ("takeoff", 12.0)
    assert "Mode takeoff" in statustexts(out)
    assert decode_px4_custom_mode(of_type(out, "HEARTBEAT")[0].custom_mode) == (4, 2)
    rig.send(command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 488.0 + 20.0))
    rig.step(0.35)
    assert ap.calls[-1] == ("takeoff", 20.0)  # param7 is AMSL, as in PX4
    # MAVSDK hold / start mission: DO_SET_MODE with PX4 main/sub modes.
    base = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED)
    rig.send(command(mav.MAV_CMD_DO_SET_MODE, base, 4.0, 3.0))
    out = rig.step(0.4)
    assert acks_of(out) == [(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED)]
    assert ap.mode is FlightMode.HOLD
    rig.send(command(mav.MAV_CMD_DO_SET_MODE, base, 4.0, 4.0))  # no mission: refused
    out = rig.step(0.5)
    assert acks_of(out)[0][1] == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert "no mission" in statustexts(out)[0]
    rig.send(command(mav.MAV_CMD_DO_SET_MODE, base, 6.0, 0.0))  # OFFBOARD: not supported
    out = rig.step(0.6)
    assert acks_of(out)[0][1] == mav.MAV_RESULT_DENIED and statustexts(out)
    client = GcsMissionClient(rig, 1)
    client.upload(leader_items(3), 0.6)
    t = run(rig, client, 0.6)
    rig.send(command(CMD_START_MISSION_AT, *encode_start_at(1_700_000_123.25)))
    out = rig.step(t + 0.1)
    assert acks_of(out) == [(CMD_START_MISSION_AT, mav.MAV_RESULT_ACCEPTED)]
    assert last_call(ap)[0] == "start_mission"
    assert last_call(ap)[1] == pytest.approx(1_700_000_123.25, abs=1e-6)
    assert of_type(out, "HEARTBEAT") and mode_of(ap) is FlightMode.MISSION
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0))
    rig.step(t + 0.2)
    assert ap.calls[-1] == ("disarm", True)
    rig.send(command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN))
    out = rig.step(t + 0.3)
    assert acks_of(out) == [(mav.MAV_CMD_NAV_LAND, mav.MAV_RESULT_ACCEPTED)]


def test_command_int_and_retransmission() -> None:
    endpoint, ap = make_endpoint()
    rig = Rig(endpoint)
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    rig.step(0.0)
    rig.send(
        mav.MAVLink_command_int_message(
            1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_TAKEOFF, 0, 0,
            NAN, NAN, NAN, NAN, 0, 0, 8.0,
        )
    )  # fmt: skip
    assert acks_of(rig.step(0.1))[0][1] == mav.MAV_RESULT_ACCEPTED
    assert ap.calls[-1] == ("takeoff", 8.0)
    n_calls = len(ap.calls)
    retransmit = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_LAND, 1, *[NAN] * 7)
    rig.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_LAND, 0, *[NAN] * 7))
    rig.send(retransmit)
    out = rig.step(0.2)
    assert len(acks_of(out)) == 2 and len(ap.calls) == n_calls + 1  # acted once, acked twice
    rig.send(command(mav.MAV_CMD_NAV_LAND, target=2))  # another vehicle's command
    assert acks_of(rig.step(0.3)) == []


def test_setpoint_broadcast_reaches_followers_in_paper_frame() -> None:
    leader, _ = make_endpoint(sysid=1)
    follower, _ = make_endpoint(sysid=7, leader_sysids=frozenset({1, 2, 3}))
    leader_codec, follower_codec = MavlinkCodec(1, 1), MavlinkCodec(7, 1)
    setpoint = Setpoint(2.0, (3.0, 4.0, 10.0), (1.0, -0.5, 0.2), (0.1, 0.2, -0.3), 0.3)
    state = KinematicState(2.0, (3.1, 4.0, 9.9), (1.0, -0.5, 0.2), on_ground=False)
    frames = [leader_codec.encode(m) for m in leader.tick(2.0, state, setpoint)]
    targets = []
    for frame in frames:
        for message in follower_codec.decode(frame):
            if message.get_type() == "POSITION_TARGET_LOCAL_NED":
                targets.append(message)
            follower.handle(message, 2.01)
    (target,) = targets
    assert (target.x, target.y, target.z) == pytest.approx((4.0, 3.0, -10.0))
    assert target.type_mask == mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    got = follower.leader_setpoints[1]
    assert got.position_enu_m == pytest.approx(setpoint.position_enu_m, abs=1e-5)
    assert got.velocity_enu_m_s == pytest.approx(setpoint.velocity_enu_m_s, abs=1e-5)
    assert got.accel_enu_m_s2 == pytest.approx(setpoint.accel_enu_m_s2, abs=1e-5)
    assert got.yaw_rad == pytest.approx(0.3, abs=1e-6) and got.t_s == 2.01
    (gpi,) = of_type(
        [m for f in frames for m in MavlinkCodec(9, 9).decode(f)], "GLOBAL_POSITION_INT"
    )
    assert gpi.relative_alt == 9900
    assert (gpi.lat - 473977420) * 1e-7 * 111_200 == pytest.approx(4.0, abs=0.05)


def test_leader_completion_is_reported_to_followers() -> None:
    completed: list[tuple[float, int]] = []
    follower, _ = make_endpoint(sysid=7)
    follower._on_leader_mission_complete = lambda t, s: completed.append((t, s))
    codec = MavlinkCodec(2, 1)
    for t, state in ((1.0, mav.MISSION_STATE_ACTIVE), (2.0, 5), (3.0, 5)):
        (m,) = MavlinkCodec(7, 1).decode(
            codec.encode(mav.MAVLink_mission_current_message(29, 30, state, 1))
        )
        follower.handle(m, t)
    assert completed == [(2.0, 2)]


def test_real_autopilot_accepts_the_protocol() -> None:
    """The endpoint with the real `vehicle.autopilot.Autopilot` behind it."""
    from vehicle.autopilot import Autopilot

    endpoint, _ = make_endpoint(sysid=7, autopilot=Autopilot(7, 10.0))  # type: ignore[arg-type]
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 7)
    client.upload(follower_items(), 0.0)
    t = run(rig, client)
    assert client.result == R_ACCEPTED
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=7))
    out = rig.step(t + 0.1)
    assert acks_of(out) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED)]


def test_measure_fleet_upload_wall_time(capsys: pytest.CaptureFixture[str]) -> None:
    """18 vehicles (3 leaders x 30 waypoints, 15 followers x 1 item) through the protocol.

    A measurement, not a timed assertion: the wall time is printed (run with -s).
    """
    start = time.perf_counter()
    for sysid in range(1, 19):
        endpoint, _ = make_endpoint(sysid=sysid, leader_sysids=frozenset({1, 2, 3}))
        rig = Rig(endpoint)
        client = GcsMissionClient(rig, sysid)
        client.upload(leader_items(30) if sysid <= 3 else follower_items(), 0.0)
        # Exchange messages without telemetry ticks: the time is the protocol's own.
        t = 0.0
        while not client.done:
            t += 0.001
            client.on_messages(rig.step(t, tick=False), t)
        assert client.result == R_ACCEPTED
    elapsed_s = time.perf_counter() - start
    with capsys.disabled():
        print(f"\n[measurement] 18-vehicle mission upload, in-memory MAVLink 2: {elapsed_s:.3f} s")


def test_a_change_heartbeat_is_repeated_at_the_next_three_telemetry_instants() -> None:
    """On a lossy radio one HEARTBEAT of a change is lost as often as any frame (30%): the
    vehicle sends it again 0.1, 0.2 and 0.3 s later (all four lost: < 1% at 30% loss), then
    keeps its 1 Hz schedule; a new change restarts the repeats."""
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    tick_for(rig, 0.0, 0.5)
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    beats: list[tuple[float, bool]] = []
    for k in range(25, 100):  # 0.5 .. 2 s, 0.02 s steps
        t_s = round(k * 0.02, 6)
        for m in of_type(rig.step(t_s), "HEARTBEAT"):
            beats.append((t_s, bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)))
    # the change at 0.5 s, its repeats, and the 1 Hz schedule (due at 1.0 s) untouched
    assert [t for t, _ in beats] == pytest.approx([0.5, 0.6, 0.7, 0.8, 1.0])
    assert all(armed for _, armed in beats)
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0))  # a new change at 2.0 s
    again: list[float] = []
    for k in range(100, 120):
        t_s = round(k * 0.02, 6)
        again += [t_s for _ in of_type(rig.step(t_s), "HEARTBEAT")]
    # (the 1 Hz schedule's own, due at 2.0 s too, goes out beside the change's)
    assert again == pytest.approx([2.0, 2.0, 2.1, 2.2, 2.3])
