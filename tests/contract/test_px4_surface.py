"""The PX4-shaped MAVLink surface: what a ground station that knows PX4 asks and reads.

TIMESYNC, PROTOCOL_VERSION, REQUEST_MESSAGE for every message the vehicle sends, the added
streams (SYSTEM_TIME, GPS_RAW_INT, VFR_HUD, BATTERY_STATUS) and their rates, SYS_STATUS sensor
and battery fields, AUTOPILOT_VERSION capabilities, PX4 modes that pymavlink names, and the
battery model with its land-at-critical failsafe (README "MAVLink surface" table).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray
from pymavlink import mavutil

from fleet_wire.decoder import WireDecoder
from fleet_wire.mavlink import (
    MavlinkCodec,
    MavlinkMessage,
    decode_px4_custom_mode,
    enu_to_geodetic,
    fleet_mode_name,
    mav,
)
from fleet_wire.protocol_version import MAVLINK_MSG_ID_PROTOCOL_VERSION
from tests.contract.test_endpoint import acks_of, command, of_type, tick_for
from tests.contract.test_mission_protocol import HOME, Rig, make_endpoint
from tests.fresh import mode_of
from vehicle.autopilot import Autopilot, AutopilotConfig, FailsafeAction, FlightMode
from vehicle.battery import (
    CHARGE_CRITICAL,
    CHARGE_LOW,
    CHARGE_OK,
    BatteryBank,
    BatteryParams,
    BatteryView,
)
from vehicle.dynamics import thrust_direction
from vehicle.endpoint import (
    MODE_TO_PX4,
    EndpointConfig,
    VehicleEndpoint,
)
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.onboard_log import quaternion_ned
from vehicle.setpoint import KinematicState

pytestmark = pytest.mark.contract

HOVER_N = 1.5 * 9.81


def battery_endpoint() -> tuple[VehicleEndpoint, Rig, BatteryBank]:
    endpoint, ap = make_endpoint()
    bank = BatteryBank(1, BatteryParams(), HOVER_N, 30.0)
    with_battery = VehicleEndpoint(
        endpoint.config, ap, endpoint._state, battery=BatteryView(bank, 0)
    )
    return with_battery, Rig(with_battery), bank


# --- modes -------------------------------------------------------------------------------------


def _heartbeat(custom_mode: int, status: int) -> MavlinkMessage:
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_PX4,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
        status,
        3,
    )


def test_pymavlink_names_every_mode_the_vehicle_reports() -> None:
    """mavutil.mode_string_v10 (MAVProxy's mode display) names each PX4 mode a vehicle
    shows, failsafe variants included; pymavlink's px4_map can set it back."""
    from fleet_wire.mavlink import encode_px4_custom_mode

    shown = set(MODE_TO_PX4.values()) | {(4, 3)}  # + FAILSAFE braking/holding: AUTO.LOITER
    by_number = {(v[1], v[2]): k for k, v in mavutil.px4_map.items()}
    for main, sub in sorted(shown):
        name = mavutil.mode_string_v10(_heartbeat(encode_px4_custom_mode(main, sub), 3))
        assert name not in ("UNKNOWN", "") and not name.startswith("Mode("), (main, sub)
        assert by_number.get((main, sub)) == name, (main, sub, name)


def test_real_endpoint_heartbeats_are_named_by_pymavlink_and_by_the_fleet() -> None:
    ap = Autopilot(1, 10.0, AutopilotConfig(require_mission_to_arm=False))
    state = KinematicState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, True)
    endpoint = VehicleEndpoint(EndpointConfig(system_id=1, home=HOME), ap, state)
    hb = endpoint.heartbeat()
    assert mavutil.mode_string_v10(hb) == "LOITER"  # on the ground, as PX4: Hold
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert fleet_mode_name(hb.custom_mode, hb.system_status) == "STANDBY"
    ap.arm(0.0, state)
    hb = endpoint.heartbeat()  # armed on the ground is still STANDBY
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert fleet_mode_name(hb.custom_mode, hb.system_status) == "STANDBY"
    ap.takeoff(0.0, state, 10.0)
    hb = endpoint.heartbeat()
    assert mavutil.mode_string_v10(hb) == "TAKEOFF"
    assert fleet_mode_name(hb.custom_mode, hb.system_status) == "TAKEOFF"
    # HOLD in the air: AUTO.LOITER with MAV_STATE_ACTIVE; failsafe: CRITICAL
    custom = (hb.custom_mode & 0x00FFFFFF) | (3 << 24)
    assert fleet_mode_name(custom, mav.MAV_STATE_ACTIVE) == "HOLD"
    assert fleet_mode_name(custom, mav.MAV_STATE_CRITICAL) == "FAILSAFE"
    assert fleet_mode_name(4 << 16 | 1 << 24, mav.MAV_STATE_STANDBY) == "STANDBY"  # old READY
    assert decode_px4_custom_mode(custom) == (4, 3)


# --- TIMESYNC and PROTOCOL_VERSION -------------------------------------------------------------


def test_timesync_request_is_answered_with_own_time_and_the_echo() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.step(0.0)
    rig.send(mav.MAVLink_timesync_message(0, 123456789))
    (reply,) = of_type(rig.step(2.5, tick=False), "TIMESYNC")
    assert reply.tc1 == 2_500_000_000 and reply.ts1 == 123456789  # ns since boot
    rig.send(mav.MAVLink_timesync_message(5, 99))  # a reply, not a request: no answer
    assert of_type(rig.step(2.6, tick=False), "TIMESYNC") == []


def _protocol_version_frames(out: list[MavlinkMessage]) -> list[MavlinkMessage]:
    return [m for m in out if m.get_msgId() == MAVLINK_MSG_ID_PROTOCOL_VERSION]


def test_protocol_version_by_command_and_by_request_message() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.send(command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0))
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, MAVLINK_MSG_ID_PROTOCOL_VERSION))
    out = rig.step(0.1, tick=False)
    assert [r for _, r in acks_of(out)] == [mav.MAV_RESULT_ACCEPTED] * 2
    versions = _protocol_version_frames(out)
    assert len(versions) == 2
    for v in versions:
        assert (v.version, v.min_version, v.max_version) == (200, 100, 200)
    # every reader of the bus decodes it (the dialect registers message 300)
    frame = MavlinkCodec(1, 1).encode(versions[0])
    _, (decoded,) = WireDecoder().frames("k", frame)
    assert decoded.message_id == MAVLINK_MSG_ID_PROTOCOL_VERSION


# --- REQUEST_MESSAGE ---------------------------------------------------------------------------

SENT = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    mav.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
    mav.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mav.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    MAVLINK_MSG_ID_PROTOCOL_VERSION: "PROTOCOL_VERSION",
}


def test_request_message_answers_every_message_the_vehicle_sends() -> None:
    _, rig, _ = battery_endpoint()
    rig.step(0.0)
    for k, (message_id, name) in enumerate(SENT.items()):
        rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, message_id))
        out = rig.step(0.01 * (k + 1), tick=False)
        assert acks_of(out) == [(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_RESULT_ACCEPTED)], name
        assert [m.get_type() for m in out if m.get_type() != "COMMAND_ACK"] == [name]
    # POSITION_TARGET_LOCAL_NED is sent while there is a setpoint only: denied without one
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED))
    assert acks_of(rig.step(0.5, tick=False))[0][1] == mav.MAV_RESULT_DENIED
    # a message it never sends is denied
    for never in (mav.MAVLINK_MSG_ID_SCALED_IMU, mav.MAVLINK_MSG_ID_RC_CHANNELS, 77777):
        rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, never))
        assert acks_of(rig.step(0.6, tick=False))[0][1] == mav.MAV_RESULT_DENIED


def test_battery_status_is_denied_without_a_battery() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_BATTERY_STATUS))
    assert acks_of(rig.step(0.1, tick=False))[0][1] == mav.MAV_RESULT_DENIED


# --- streams -----------------------------------------------------------------------------------


def test_added_streams_and_their_default_rates() -> None:
    _, rig, _ = battery_endpoint()
    out = tick_for(rig, 0.0, 10.0)
    counts = {
        kind: len(of_type(out, kind))
        for kind in ("SYSTEM_TIME", "GPS_RAW_INT", "VFR_HUD", "BATTERY_STATUS", "SYS_STATUS")
    }
    assert counts == {
        "SYSTEM_TIME": 10,
        "GPS_RAW_INT": 10,
        "VFR_HUD": 40,
        "BATTERY_STATUS": 5,
        "SYS_STATUS": 10,
    }
    st = of_type(out, "SYSTEM_TIME")[-1]
    assert st.time_unix_usec == 0 and st.time_boot_ms == 9000  # no known epoch: 0


def test_system_time_with_a_known_epoch() -> None:
    endpoint, _ = make_endpoint(unix_epoch_us=1_700_000_000_000_000)
    rig = Rig(endpoint)
    st = of_type(rig.step(0.0), "SYSTEM_TIME")[0]
    assert st.time_unix_usec == 1_700_000_000_000_000
    # integer microseconds: every epoch exactly (a float sum (t_s + epoch_s) * 1e6 rounds
    # some epochs off by 1 us, so two runs' SYSTEM_TIME minus their epochs differed)
    for epoch_us in (1_766_700_336_781_679, 1_766_400_987_654_321, 1_766_399_999_999_999):
        endpoint, _ = make_endpoint(unix_epoch_us=epoch_us)
        rig = Rig(endpoint)
        times = [round(0.1 * k, 1) for k in range(0, 80)]
        sent = [(t, m) for t in times for m in of_type(rig.step(t), "SYSTEM_TIME")]
        assert len(sent) >= 7
        for t, m in sent:
            assert m.time_unix_usec - epoch_us == round(t * 1e6)


def test_gps_raw_int_is_a_3d_fix_at_the_true_position() -> None:
    endpoint, _ = make_endpoint()
    pos, vel = (30.0, -40.0, 12.0), (3.0, 4.0, -1.0)
    state = KinematicState(1.0, pos, vel, 0.0, 0.0, math.pi / 2, False)
    endpoint.tick(0.0, KinematicState(0.0, pos, vel, 0.0, 0.0, 0.0, False), None)
    out = endpoint.tick(1.0, state, None)
    (gps,) = of_type(out, "GPS_RAW_INT")
    (gpi,) = of_type(out, "GLOBAL_POSITION_INT")
    lat, lon, alt = enu_to_geodetic(HOME, pos)
    assert (gps.lat, gps.lon, gps.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
    assert (gps.lat, gps.lon) == (gpi.lat, gpi.lon)
    assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible == 12
    assert gps.vel == 500 and gps.cog == round(math.degrees(math.atan2(3.0, 4.0)) * 100)
    assert gps.time_usec == 1_000_000 and 0 < gps.eph < 200 and 0 < gps.epv < 200
    (hud,) = of_type(endpoint.tick(1.25, state, None), "VFR_HUD")
    assert hud.groundspeed == pytest.approx(5.0) and hud.airspeed == hud.groundspeed
    assert hud.heading == 0  # yaw pi/2 (paper frame: north) is heading 0
    assert hud.alt == pytest.approx(488.0 + 12.0) and hud.climb == pytest.approx(-1.0)


def test_sys_status_sensor_bits_and_battery_fields() -> None:
    _, rig, bank = battery_endpoint()
    first = rig.step(0.0)
    (ss,) = of_type(first, "SYS_STATUS")
    for bit in (mav.MAV_SYS_STATUS_SENSOR_GPS, mav.MAV_SYS_STATUS_SENSOR_BATTERY):
        assert ss.onboard_control_sensors_present & bit
        assert ss.onboard_control_sensors_enabled & bit
        assert ss.onboard_control_sensors_health & bit
    # disarmed: the motors and loops are present but not enabled
    motors = mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert ss.onboard_control_sensors_present & motors
    assert not ss.onboard_control_sensors_enabled & motors
    assert ss.voltage_battery == round(bank.reading(0).voltage_v * 1000)
    assert ss.battery_remaining == 100 and ss.current_battery == 50  # 0.5 A idle
    (bs,) = of_type(first, "BATTERY_STATUS")
    assert bs.voltages[:4] == [round(bank.reading(0).cell_voltage_v * 1000)] * 4
    assert bs.voltages[4] == 0xFFFF and bs.battery_remaining == 100
    assert bs.charge_state == mav.MAV_BATTERY_CHARGE_STATE_OK
    bare, _ = make_endpoint()
    (ss,) = of_type(Rig(bare).step(0.0), "SYS_STATUS")
    assert not ss.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_BATTERY
    assert (ss.voltage_battery, ss.current_battery, ss.battery_remaining) == (0xFFFF, -1, -1)


def test_autopilot_version_declares_only_what_is_true() -> None:
    endpoint, _ = make_endpoint()  # the fake autopilot stores no fences
    rig = Rig(endpoint)
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    (v,) = of_type(rig.step(0.1, tick=False), "AUTOPILOT_VERSION")
    caps = v.capabilities
    for bit in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "PARAM_ENCODE_BYTEWISE"):
        assert caps & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    for bit in ("SET_POSITION_TARGET_LOCAL_NED", "MISSION_FLOAT", "FTP", "MISSION_FENCE"):
        assert not caps & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    assert (v.vendor_id, v.product_id) == (0x1209, 0x0001)
    ap = Autopilot(1, 10.0)
    state = KinematicState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, True)
    real = VehicleEndpoint(EndpointConfig(system_id=1, home=HOME), ap, state)
    assert real._autopilot_version().capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE


# --- the battery model and its failsafe -----------------------------------------------------


def test_battery_drains_with_thrust_and_changes_state() -> None:
    bank = BatteryBank(3, BatteryParams(capacity_mah=100.0), HOVER_N, 30.0)
    thrust = np.array([0.0, HOVER_N, 2.0 * HOVER_N])
    changed: list[int] = []
    for _ in range(50 * 30):  # 30 s
        changed += bank.update(0.02, thrust).tolist()
    r = [bank.reading(k) for k in range(3)]
    assert r[0].consumed_mah == pytest.approx(0.5 * 30 / 3.6)
    assert r[1].consumed_mah == pytest.approx(10.5 * 30 / 3.6)
    assert r[2].current_a == pytest.approx(0.5 + 10.0 * 2**1.5)
    assert r[0].remaining > r[1].remaining > r[2].remaining
    assert r[0].voltage_v > r[1].voltage_v > r[2].voltage_v
    assert r[2].charge_state > CHARGE_OK and 2 in changed and 0 not in changed
    assert r[1].throttle == pytest.approx(HOVER_N / 30.0)
    assert r[1].energy_j == pytest.approx(r[1].consumed_mah * 3.6 * r[1].cells * 4.0, rel=0.05)


def test_critical_battery_lands_the_vehicle_and_refuses_arming() -> None:
    """A hovering vehicle whose pack reaches the critical level lands in place (PX4
    COM_LOW_BAT_ACT = 2), after a low-battery warning; it cannot arm again."""
    # 300 mAh at ~10.5 A: LOW after ~87 s, CRITICAL after ~95 s of flight
    free = AutopilotConfig(require_mission_to_arm=False, preflight_disarm_timeout_s=None)
    host = VehicleHost(
        [VehicleConfig(1, autopilot=free)], battery=BatteryParams(capacity_mah=300.0)
    )
    host.enable_event_log()
    ap = host.autopilot(1)
    assert ap.arm(0.0, host.state(1)).accepted
    assert ap.takeoff(0.0, host.state(1), 10.0).accepted
    host.run(80.0)
    assert ap.mode is FlightMode.HOLD and host.batteries.charge_state(0) == CHARGE_OK
    host.run(20.0)
    assert host.batteries.charge_state(0) >= CHARGE_CRITICAL
    assert mode_of(ap) is FlightMode.FAILSAFE and ap.failsafe_action is FailsafeAction.LAND
    texts = [e.text for _, e in host.drain_logged_events()]
    assert any(t.startswith("Battery low") for t in texts)
    assert any("battery critical" in t for t in texts)
    host.run(20.0)
    assert not ap.armed and host.position_enu_m(1)[2] < 0.05
    assert not ap.arm(host.t_s, host.state(1)).accepted  # "battery critical"
    status = host.endpoint(1)._sys_status()
    assert not status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_BATTERY
    assert not status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert status.battery_remaining < 7
    assert CHARGE_LOW < CHARGE_CRITICAL


def _zyx_quaternion_wxyz(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
    ])  # fmt: skip


@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-math.pi + 1e-3, math.pi - 1e-3))
def test_attitude_is_px4s_body_frd_in_ned(roll: float, pitch: float, yaw: float) -> None:
    """ATTITUDE's Euler angles are of body FRD in NED, as PX4's (and the ULog's
    vehicle_attitude.q, `quaternion_ned`): the paper's angles are of body FLU in ENU, so the
    pitch changes sign (nose up positive) and the yaw is taken from north."""
    endpoint, _ = make_endpoint()
    state = KinematicState(1.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), roll, pitch, yaw, False)
    (att,) = of_type(endpoint.tick(1.0, state, None), "ATTITUDE")
    got = _zyx_quaternion_wxyz(att.roll, att.pitch, att.yaw)
    want = quaternion_ned(np.array(roll), np.array(pitch), np.array(yaw))
    assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-6  # float32 angles


def test_a_vehicle_accelerating_forward_pitches_nose_down_in_attitude() -> None:
    """Thrust tilted towards +x (east) at yaw 0 (facing east) is the paper's pitch > 0: the
    nose is down, which MAVLink (FRD, nose up positive) reports as a negative pitch."""
    pitch = 0.2
    assert thrust_direction(0.0, pitch, 0.0)[0] > 0.0  # the thrust pushes forward
    endpoint, _ = make_endpoint()
    state = KinematicState(1.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), 0.0, pitch, 0.0, False)
    (att,) = of_type(endpoint.tick(1.0, state, None), "ATTITUDE")
    assert att.pitch == pytest.approx(-pitch, abs=1e-6)
    assert att.yaw == pytest.approx(math.pi / 2, abs=1e-6)  # facing east: heading 90 deg


@pytest.mark.parametrize("sub_us_ns", [0, 499, 500, 999])
def test_a_host_system_time_is_the_epoch_plus_simulated_time_exactly(sub_us_ns: int) -> None:
    """SYSTEM_TIME = epoch_ns // 1000 + simulated us, whatever the epoch's sub-microsecond
    part (a float sum rounded it up half the time, so two runs' SYSTEM_TIME minus their
    epochs differed by 1 us and the deterministic-record test failed on fresh clones)."""
    epoch_ns = 1_766_400_123_456_789_000 + sub_us_ns
    host = VehicleHost([VehicleConfig(1)], epoch_ns=epoch_ns)
    for _ in range(30):
        host.run(0.1)
        st = host.endpoint(1)._system_time()
        assert st.time_unix_usec - epoch_ns // 1000 == round(host.t_s * 1e6)
