"""Simulated disturbances (`vehicle.disturbance`): a push the host applies, unknown to the
autopilot, and the `--disturbance` option of `python -m vehicle` and `python -m sim run`."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vehicle.autopilot import AutopilotConfig, FlightMode
from vehicle.disturbance import Disturbance, format_disturbance, parse_disturbance
from vehicle.errors import VehicleConfigError
from vehicle.host import HostError, VehicleConfig, VehicleHost

pytestmark = pytest.mark.contract

REPO = Path(__file__).resolve().parents[2]
AUTOPILOT = AutopilotConfig(require_mission_to_arm=False, gcs_link_timeout_s=None)
PUSH_AT_S = 12.0


def _hovering_host(disturbances: tuple[Disturbance, ...] = ()) -> VehicleHost:
    """Vehicle 1 taken off to 10 m and holding (HOLD) by PUSH_AT_S; vehicle 2 stays on the
    ground at (5, 0)."""
    host = VehicleHost(
        [
            VehicleConfig(1, (0.0, 0.0, 0.0), autopilot=AUTOPILOT),
            VehicleConfig(2, (5.0, 0.0, 0.0), autopilot=AUTOPILOT),
        ],
        disturbances=disturbances,
    )
    ap = host.autopilot(1)
    assert ap.arm(0.0, host.state(1)).accepted
    assert ap.takeoff(0.0, host.state(1), 10.0).accepted
    _run_to(host, PUSH_AT_S)
    assert ap.mode is FlightMode.HOLD
    return host


def _run_to(host: VehicleHost, t_end_s: float) -> list[tuple[float, np.ndarray]]:
    rows = []
    t = host.t_s
    while t < t_end_s - 1e-9:
        t = round(t + host.period_s, 9)
        host.step(t)
        rows.append((t, host.states()))
    return rows


def test_a_push_moves_the_vehicle_the_autopilot_brings_it_back() -> None:
    push = Disturbance(1, PUSH_AT_S, 1.0, (2.0, 0.0, 0.0))
    host = _hovering_host((push,))
    quiet = _hovering_host()
    assert np.array_equal(host.states(), quiet.states())  # nothing before the window
    held = host.autopilot(1).current_setpoint
    assert held is not None
    rows = _run_to(host, PUSH_AT_S + 8.0)
    east = np.array([r[1][0, 0] - held.position_enu_m[0] for r in rows])
    assert 0.4 < east.max() < 0.8  # pushed east, the position loop resists
    assert abs(east[-1]) < 0.02  # and back on its hold once the push is over
    # the autopilot never knew: it held the same setpoint throughout
    sp = host.autopilot(1).current_setpoint
    assert sp is not None and sp.position_enu_m == held.position_enu_m
    assert host.autopilot(1).mode is FlightMode.HOLD
    # the vehicle on the ground was not pushed (friction), and the list is spent
    assert host.position_enu_m(2) == (5.0, 0.0, 0.0)
    assert host._disturbances == []


def test_the_push_acts_only_inside_its_window_on_its_vehicle() -> None:
    push = Disturbance(2, PUSH_AT_S + 0.01, 0.02, (0.0, 3.0, 0.0))
    assert math.isclose(push.overlap_s(PUSH_AT_S, PUSH_AT_S + 0.02), 0.01)
    assert push.overlap_s(PUSH_AT_S + 0.03, PUSH_AT_S + 0.05) == 0.0
    host = _hovering_host((Disturbance(1, PUSH_AT_S + 0.01, 0.02, (0.0, 3.0, 0.0)),))
    quiet = _hovering_host()
    host.step(round(PUSH_AT_S + 0.02, 9))
    quiet.step(round(PUSH_AT_S + 0.02, 9))
    dv = host.state(1).velocity_enu_m_s[1] - quiet.state(1).velocity_enu_m_s[1]
    assert math.isclose(dv, 3.0 * 0.01, rel_tol=1e-9)  # half of the step was in the window
    assert host.position_enu_m(2) == quiet.position_enu_m(2)


def test_a_disturbance_of_a_vehicle_not_hosted_is_refused() -> None:
    with pytest.raises(HostError, match="disturbance of vehicle 3"):
        VehicleHost([VehicleConfig(1)], disturbances=(Disturbance(3, 0.0, 1.0, (1.0, 0, 0)),))


def test_parse_and_format() -> None:
    d = parse_disturbance("5:31.5:1.0:0,-2.5,1e-1")
    assert d == Disturbance(5, 31.5, 1.0, (0.0, -2.5, 0.1))
    assert parse_disturbance(format_disturbance(d)) == d
    assert d.as_dict() == {
        "sysid": 5, "start_t_s": 31.5, "duration_s": 1.0, "accel_enu_m_s2": [0.0, -2.5, 0.1]
    }  # fmt: skip


@pytest.mark.parametrize(
    ("text", "field", "value"),
    [
        ("5:31.5:1.0", "--disturbance", "5:31.5:1.0"),
        ("x:31.5:1.0:0,0,1", "--disturbance sysid", "x"),
        ("0:31.5:1.0:0,0,1", "--disturbance sysid", 0),
        ("5:soon:1.0:0,0,1", "--disturbance start time", "soon"),
        ("5:-1:1.0:0,0,1", "--disturbance start time", -1.0),
        ("5:1:0:0,0,1", "--disturbance duration", 0.0),
        ("5:1:inf:0,0,1", "--disturbance duration", "inf"),
        ("5:1:1:0,1", "--disturbance acceleration", "0,1"),
        ("5:1:1:0,nan,1", "--disturbance acceleration", "nan"),
        ("5:1:1:0,60,1", "--disturbance acceleration", (0.0, 60.0, 1.0)),
    ],
)
def test_bad_fields_are_named(text: str, field: str, value: object) -> None:
    with pytest.raises(VehicleConfigError) as info:
        parse_disturbance(text)
    assert (info.value.field, info.value.value) == (field, value)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["-m", "vehicle", "--config", "fleet.json", "--sysids", "1", "--disturbance", "1:2"],
         "error: --disturbance: expected SYSID:T_S:DURATION_S:AE,AN,AU (got '1:2')"),
        (["-m", "sim", "run", "no.toml", "--log-dir", "out", "--disturbance", "4:30:1:0,x,0"],
         "error: --disturbance acceleration: expected a number (got 'x')"),
        (["-m", "sim", "run", "no.toml", "--log-dir", "out", "--in-process",
          "--disturbance", "4:30:1:0,1,0"],
         "error: --disturbance: only on the bus (not with --in-process)"),
    ],
)  # fmt: skip
def test_command_lines_refuse_bad_values_in_one_line(
    tmp_path: Path, argv: list[str], message: str
) -> None:
    done = subprocess.run(
        [sys.executable, *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done
    assert done.stderr.strip() == message
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_vehicle_command_line_refuses_a_vehicle_it_does_not_host(tmp_path: Path) -> None:
    import json

    from sim.run.files import fleet_file
    from tests.scenarios_small import small_scenario

    (tmp_path / "fleet.json").write_text(json.dumps(fleet_file(small_scenario())))
    done = subprocess.run(
        [sys.executable, "-m", "vehicle", "--config", "fleet.json", "--sysids", "1-3",
         "--disturbance", "5:30:1:0,1,0"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done
    assert done.stderr.strip() == (
        "error: --disturbance: vehicle 5 is not hosted here (--sysids 1,2,3)"
    )


def _fenced_hover(push: tuple[Disturbance, ...]) -> VehicleHost:
    from fleet_wire.mission_items import FencePolygon, FenceSpec

    host = _hovering_host(push)
    zone = FencePolygon(((-2.0, 1.2), (2.0, 1.2), (2.0, 3.0), (-2.0, 3.0)), inclusion=False)
    assert host.autopilot(1).set_fence(FenceSpec((zone,)), host.t_s).accepted
    return host


def test_the_fence_predicts_a_breach_from_the_measured_motion_of_a_pushed_vehicle() -> None:
    """Holding 1.2 m south of a no-fly zone, pushed north: the fence's prediction (the
    desired position 1 s ahead shifted by the tracking error) enters the zone while the
    vehicle is still well outside it; it brakes and holds (FAILSAFE). Unpushed, it holds on."""
    quiet = _fenced_hover(())
    _run_to(quiet, PUSH_AT_S + 3.0)
    assert quiet.autopilot(1).mode is FlightMode.HOLD
    host = _fenced_hover((Disturbance(1, PUSH_AT_S, 0.6, (0.0, 3.0, 0.0)),))
    host.enable_event_log()  # (the endpoints drain the autopilots' events for STATUSTEXT)
    rows = _run_to(host, PUSH_AT_S + 3.0)
    assert host.autopilot(1).mode is FlightMode.FAILSAFE
    events = [e for s, e in host.drain_logged_events() if s == 1 and e.kind == "failsafe"]
    assert "breach predicted: measured motion reaches" in events[0].text, events
    entered = next(t for t, states in rows if states[0, 1] > 0.3)  # deviation beyond delta
    assert events[0].t_s < entered
    assert max(states[0, 1] for _, states in rows) < 1.2 - 0.3  # epsilon clear of the zone


def _heartbeat(host: VehicleHost) -> tuple[tuple[int, int], int, str]:
    from fleet_wire.mavlink import decode_px4_custom_mode, fleet_mode_name

    hb = host.endpoint(1).heartbeat()
    return (
        decode_px4_custom_mode(int(hb.custom_mode)),
        int(hb.system_status),
        fleet_mode_name(int(hb.custom_mode), int(hb.system_status)),
    )


def _set_mode(host: VehicleHost, sub_mode: int) -> None:
    from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
    from fleet_wire.mavlink import PX4_MAIN_MODE_AUTO, MavlinkCodec, mav

    gcs = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    command = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_DO_SET_MODE, 0,
        float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_MAIN_MODE_AUTO),
        float(sub_mode), 0, 0, 0, 0,
    )  # fmt: skip
    host.receive(1, gcs.encode(command), host.t_s)


def test_a_holding_failsafe_shows_loiter_critical_a_landing_one_land() -> None:
    """PX4 shows a failsafe as the mode of its action: AUTO.LOITER + CRITICAL while it brakes
    and holds, AUTO.LAND + CRITICAL once it lands (both FAILSAFE to a ground station)."""
    from fleet_wire.mavlink import PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_MAIN_MODE_AUTO, mav

    host = _fenced_hover((Disturbance(1, PUSH_AT_S, 0.6, (0.0, 3.0, 0.0)),))
    _run_to(host, PUSH_AT_S + 1.0)
    ap = host.autopilot(1)
    assert ap.mode is FlightMode.FAILSAFE
    critical = int(mav.MAV_STATE_CRITICAL)
    assert _heartbeat(host) == ((PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER), critical, "FAILSAFE")
    ap.fail_safe(host.t_s, host.state(1), "test: land in place")  # a failsafe that lands
    assert _heartbeat(host) == ((PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND), critical, "FAILSAFE")


@pytest.mark.parametrize(("sub_mode", "after"), [("loiter", FlightMode.HOLD),
                                                  ("land", FlightMode.LAND)])  # fmt: skip
def test_hold_or_land_commanded_in_a_failsafe_is_obeyed(sub_mode: str, after: FlightMode) -> None:
    """The operator takes over a vehicle in FAILSAFE with a hold or a land even when it
    already shows that PX4 mode (it used to be acknowledged and ignored: a LAND to a
    holding failsafe shown as AUTO.LAND went on holding until the failsafe's land timeout)."""
    from fleet_wire.mavlink import PX4_AUTO_LAND, PX4_AUTO_LOITER

    host = _fenced_hover((Disturbance(1, PUSH_AT_S, 0.6, (0.0, 3.0, 0.0)),))
    _run_to(host, PUSH_AT_S + 1.0)
    assert host.autopilot(1).mode is FlightMode.FAILSAFE
    _set_mode(host, PX4_AUTO_LOITER if sub_mode == "loiter" else PX4_AUTO_LAND)
    assert host.autopilot(1).mode is after
