"""PX4 parameters through the vehicle's MAVLink handling (`vehicle.parameters`): listed with
PX4's names and types, set by PARAM_SET, and honoured: where a take-off without altitude
goes, which missions upload, when the link-loss failsafe starts, what the battery failsafe
does, each vehicle's own charge-state thresholds; refused sets answer the unchanged value
with a STATUSTEXT and are counted."""

from __future__ import annotations

import math

import pytest

from fleet_wire.mavlink import MavlinkMessage, mav
from fleet_wire.mission_items import R_ACCEPTED, R_INVALID_PARAM1, encode_leader_mission
from tests.contract.test_vehicle_robustness import Gcs
from tests.fresh import mode_of
from tests.unit.test_mission_limits import Z_M, waypoints
from vehicle.autopilot import AutopilotConfig, FlightMode
from vehicle.battery import CHARGE_LOW, CHARGE_OK, BatteryParams
from vehicle.endpoint import PEER_SETPOINT_TOLERANCE
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.parameters import PARAMETERS, int32_from_wire, int32_to_wire

pytestmark = pytest.mark.contract

FREE = AutopilotConfig(require_mission_to_arm=False, preflight_disarm_timeout_s=None)
"""Arms without a mission, stays armed on the ground."""
INT32 = mav.MAV_PARAM_TYPE_INT32
REAL32 = mav.MAV_PARAM_TYPE_REAL32


def set_param(gcs: Gcs, sysid: int, name: str, value: float) -> tuple[float, list[str]]:
    """PARAM_SET as MAVSDK sends it (an INT32 byte-wise): (the PARAM_VALUE's value, the
    STATUSTEXTs)."""
    integer = any(s.name == name and s.param_type == INT32 for s in PARAMETERS)
    wire = int32_to_wire(int(value)) if integer and math.isfinite(value) else value
    message = mav.MAVLink_param_set_message(
        sysid, 1, name.encode(), wire, INT32 if integer else REAL32
    )
    answers = gcs.send(sysid, message)
    (reply,) = [m for m in answers if m.get_type() == "PARAM_VALUE"]
    assert str(reply.param_id) == name
    got = float(reply.param_value)
    return (float(int32_from_wire(got)) if integer else got), statustexts(answers)


def statustexts(messages: list[MavlinkMessage]) -> list[str]:
    """The STATUSTEXTs' texts, chunks (50 characters each, one id) joined."""
    texts: list[str] = []
    last_id = None
    for m in messages:
        if m.get_type() != "STATUSTEXT":
            continue
        if int(m.id) != 0 and int(m.id) == last_id:
            texts[-1] += str(m.text)
        else:
            texts.append(str(m.text))
        last_id = int(m.id)
    return texts


def take_off(host: VehicleHost, sysid: int, altitude_m: float = 10.0) -> None:
    ap = host.autopilot(sysid)
    assert ap.arm(host.t_s, host.state(sysid)).accepted
    assert ap.takeoff(host.t_s, host.state(sysid), altitude_m).accepted


def test_the_list_has_px4_names_a_stable_order_count_and_index() -> None:
    host = VehicleHost([VehicleConfig(1)])
    gcs = Gcs(host)
    listed = [
        m
        for m in gcs.send(1, mav.MAVLink_param_request_list_message(1, 1))
        if m.get_type() == "PARAM_VALUE"
    ]
    assert [str(m.param_id) for m in listed] == [s.name for s in PARAMETERS]  # every group
    assert [(m.param_index, m.param_count) for m in listed] == [
        (k, len(PARAMETERS)) for k in range(len(PARAMETERS))
    ]
    by_name = {str(m.param_id): m for m in listed}
    assert by_name["MAV_SYS_ID"].param_type == INT32
    assert int32_from_wire(float(by_name["MAV_SYS_ID"].param_value)) == 1
    assert int32_from_wire(float(by_name["COM_DL_LOSS_T"].param_value)) == 5  # the config's
    assert int32_from_wire(float(by_name["COM_LOW_BAT_ACT"].param_value)) == 2
    assert float(by_name["BAT_LOW_THR"].param_value) == pytest.approx(0.15)
    # by index, as QGroundControl re-requests a missing one
    k = [s.name for s in PARAMETERS].index("NAV_ACC_RAD")
    (read,) = gcs.send(1, mav.MAVLink_param_request_read_message(1, 1, b"", k))
    assert (str(read.param_id), read.param_index) == ("NAV_ACC_RAD", k)


def test_mis_takeoff_alt_is_where_a_takeoff_without_altitude_goes() -> None:
    host = VehicleHost([VehicleConfig(1, autopilot=FREE)])
    gcs = Gcs(host)
    assert set_param(gcs, 1, "MIS_TAKEOFF_ALT", 17.0) == (17.0, [])
    assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(1, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED  # all NaN
    ap = host.autopilot(1)
    gcs.run_until("the take-off", lambda: ap.mode is FlightMode.HOLD, 40.0)
    assert host.position_enu_m(1)[2] == pytest.approx(17.0, abs=0.6)  # not the default 10


def test_a_lower_mpc_xy_vel_max_refuses_a_mission_accepted_before() -> None:
    host = VehicleHost([VehicleConfig(1)])
    gcs = Gcs(host)
    wps = waypoints((0.0, 0.0, 0.0, Z_M), (8.0, 6.0, 0.0, Z_M))  # a 1.4 m/s peak
    items = encode_leader_mission(wps)
    assert gcs.upload(1, items) == (R_ACCEPTED, [])
    assert set_param(gcs, 1, "MPC_XY_VEL_MAX", 1.0) == (1.0, [])
    result, texts = gcs.upload(1, items)
    assert result == R_INVALID_PARAM1
    assert "peak horizontal speed of 1.406 m/s, above the vehicle's limit 1 m/s" in "".join(texts)
    assert host.autopilot(1).config.max_speed_mps == 1.0  # the guidance limits too
    # never above the airframe's limits; the peers' setpoints are still checked against them
    value, texts = set_param(gcs, 1, "MPC_XY_VEL_MAX", 6.0)
    assert value == 1.0 and texts == ["MPC_XY_VEL_MAX 6 refused: must be within [0.1, 5] m/s"]
    endpoint = host.endpoint(1)
    assert endpoint._peer_max_speed_mps == pytest.approx(5.0 * (1.0 + PEER_SETPOINT_TOLERANCE))
    assert set_param(gcs, 1, "MPC_XY_VEL_MAX", 2.0)[0] == 2.0
    assert gcs.upload(1, items)[0] == R_ACCEPTED


def test_com_dl_loss_t_and_nav_dll_act_decide_when_the_link_loss_failsafe_starts() -> None:
    host = VehicleHost([VehicleConfig(s, (3.0 * s, 0.0, 0.0), autopilot=FREE) for s in (1, 2, 3)])
    gcs = Gcs(host)
    assert set_param(gcs, 1, "COM_DL_LOSS_T", 20.0) == (20.0, [])
    assert set_param(gcs, 3, "NAV_DLL_ACT", 0.0) == (0.0, [])  # disabled
    for sysid in (1, 2, 3):
        take_off(host, sysid)
    gcs.run(2.0)  # the ground station's heartbeats: the link-loss clock runs
    silent_from = host.t_s
    host.run(10.0)  # no heartbeats: vehicle 2 (5 s) fails safe, 1 (20 s) and 3 (off) do not
    assert mode_of(host.autopilot(2)) is FlightMode.FAILSAFE
    assert host.autopilot(1).mode is FlightMode.HOLD
    assert host.autopilot(3).mode is FlightMode.HOLD
    host.run(silent_from + 21.0 - host.t_s)
    assert mode_of(host.autopilot(1)) is FlightMode.FAILSAFE
    assert host.autopilot(3).mode is FlightMode.HOLD


def test_com_low_bat_act_0_warns_without_landing() -> None:
    """300 mAh at ~10.5 A: LOW after ~87 s, CRITICAL after ~95 s of flight."""
    host = VehicleHost(
        [VehicleConfig(s, (3.0 * s, 0.0, 0.0), autopilot=FREE) for s in (1, 2)],
        battery=BatteryParams(capacity_mah=300.0),
    )
    gcs = Gcs(host)
    assert set_param(gcs, 1, "COM_LOW_BAT_ACT", 0.0) == (0.0, [])
    value, texts = set_param(gcs, 1, "COM_LOW_BAT_ACT", 3.0)  # return: not implemented
    assert value == 0.0 and texts == ["COM_LOW_BAT_ACT 3 refused: return mode is not implemented"]
    host.enable_event_log()
    take_off(host, 1)
    take_off(host, 2)
    host.run(100.0)
    events = host.drain_logged_events()
    assert mode_of(host.autopilot(2)) is FlightMode.FAILSAFE  # COM_LOW_BAT_ACT 2: lands
    assert host.autopilot(1).mode is FlightMode.HOLD  # 0: only a warning
    texts1 = [e.text for s, e in events if s == 1]
    assert any(t.startswith("Battery critical") and "(no action)" in t for t in texts1)
    assert not any("Failsafe" in t for t in texts1)


def test_a_raised_bat_low_thr_changes_one_vehicle_and_not_its_neighbour() -> None:
    host = VehicleHost(
        [VehicleConfig(s, (3.0 * s, 0.0, 0.0)) for s in (1, 2)],
        battery=BatteryParams(initial_remaining=0.3),
    )
    gcs = Gcs(host)
    host.enable_event_log()
    gcs.step()
    assert [host.batteries.charge_state(k) for k in (0, 1)] == [CHARGE_OK, CHARGE_OK]
    value, texts = set_param(gcs, 1, "BAT_LOW_THR", 0.4)
    assert value == pytest.approx(0.4) and texts == []
    gcs.step()
    assert [host.batteries.charge_state(k) for k in (0, 1)] == [CHARGE_LOW, CHARGE_OK]
    assert host.batteries.thresholds(1) == (0.15, 0.07, 0.05)
    events = host.drain_logged_events()
    assert [s for s, e in events if e.text.startswith("Battery low")] == [1]
    # the order holds per vehicle: the neighbour's critical may not pass its own low
    value, texts = set_param(gcs, 2, "BAT_CRIT_THR", 0.3)
    assert value == pytest.approx(0.07)
    assert texts == ["BAT_CRIT_THR 0.3 refused: must not exceed BAT_LOW_THR 0.15"]
    assert set_param(gcs, 1, "BAT_CRIT_THR", 0.3)[0] == pytest.approx(0.3)


def test_invalid_sets_answer_the_unchanged_value_say_why_and_are_counted() -> None:
    host = VehicleHost([VehicleConfig(1)])
    gcs = Gcs(host)
    cases = [
        ("COM_DL_LOSS_T", 4.0, "COM_DL_LOSS_T 4 refused: must be within [5, 300] s"),
        ("NAV_ACC_RAD", math.nan, "NAV_ACC_RAD nan refused: not a finite number"),
        ("NAV_ACC_RAD", 500.0, "NAV_ACC_RAD 500 refused: must be within [0.05, 200] m"),
        ("NAV_DLL_ACT", 9.0, "NAV_DLL_ACT 9 refused: must be one of 0 disabled, 1 hold"),
        ("MPC_LAND_SPEED", 3.0, "MPC_LAND_SPEED 3 refused: must not exceed MPC_Z_VEL_MAX_UP 2"),
    ]
    before = host.endpoint(1).parameters
    for name, value, why in cases:
        got, texts = set_param(gcs, 1, name, value)
        assert got == pytest.approx(before[name]), name
        assert texts == [why]
    got, texts = set_param(gcs, 1, "MAV_SYS_ID", 7.0)
    assert got == 1.0 and len(texts) == 1 and "MAV_SYS_ID 7 refused" in texts[0]
    assert "reboot" in texts[0]
    # an INT32 sent as a plain float (not byte-wise) that is no whole number
    message = mav.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", 7.5, REAL32)
    assert statustexts(gcs.send(1, message)) == [
        "COM_DL_LOSS_T 7.5 refused: must be a whole number"
    ]
    assert host.endpoint(1).parameters == before
    assert host.autopilot(1).config.gcs_link_timeout_s == 5.0
    assert host.rejected_inputs["param_invalid"] == len(cases) + 2
    assert "param_unknown" not in host.rejected_inputs
