"""The onboard log: one ULog per vehicle with the full state, setpoints, commands and events,
read back with a third-party reader (pyulog)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from fleet_wire.frames import enu_to_ned
from vehicle.airframe import param_vector
from vehicle.autopilot import AutopilotConfig, FlightMode
from vehicle.control import inner_loop, outer_loop
from vehicle.dynamics import thrust_direction
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.onboard_log import (
    MODE_NAMES,
    NAV_STATE,
    ROW_COLUMNS,
    TOPICS,
    OnboardLog,
    OnboardLogConfig,
    log_path,
    read_onboard_ulog,
)

pytestmark = pytest.mark.unit

N_STEPS = 55  # with rows_per_write=20: two full writes and a partial one
EPOCH_US = 1_760_000_000_000_000


def _host() -> VehicleHost:
    free = AutopilotConfig(require_mission_to_arm=False)
    return VehicleHost(
        [
            VehicleConfig(sysid=s, initial_position_enu_m=(2.0 * s, 0.0, 0.0), autopilot=free)
            for s in (1, 2)
        ]
    )


def _fly(log_dir: Path, **config: object) -> tuple[VehicleHost, dict[int, np.ndarray]]:
    """55 control steps of two vehicles, armed and taking off after step 1 is logged
    (vehicle 1 first has a take-off refused); returns the host and, per sysid, the
    (55, ROW_SIZE) rows of what the host held after each step (the commands computed here
    with the control laws)."""
    host = _host()
    log = OnboardLog(OnboardLogConfig(log_dir, **config), host)  # type: ignore[arg-type]
    p = param_vector(host.airframe, host.gains)
    expected: dict[int, list[np.ndarray]] = {s: [] for s in host.sysids}
    for k in range(1, N_STEPS + 1):
        t = round(k * 0.02, 9)
        host.step(t)
        states, pos_d, vel_d, acc_d, yaw_d, armed = host.control_arrays()
        for i, s in enumerate(host.sysids):
            x = states[i].copy()
            if armed[i]:
                (rx, ry, rz), (vx, vy, vz), (ax, ay, az) = pos_d[i], vel_d[i], acc_d[i]
                f_d, phi_d, theta_d = outer_loop(x, rx, ry, rz, vx, vy, vz, ax, ay, az, p)
                u = inner_loop(x, f_d, phi_d, theta_d, yaw_d[i], p)
                cmd = [f_d, phi_d, theta_d, *u]
            else:
                cmd = [0.0] * 7
            mode = list(FlightMode).index(host.autopilot(s).mode)
            expected[s].append(
                np.array([t, *x, *pos_d[i], *vel_d[i], *acc_d[i], yaw_d[i], armed[i], mode, *cmd])
            )
        log.after_step(t)
        if k == 1:
            assert not host.autopilot(1).takeoff(t, host.state(1), 5.0).accepted
            for s in host.sysids:
                assert host.autopilot(s).arm(t, host.state(s)).accepted
                assert host.autopilot(s).takeoff(t, host.state(s), 5.0).accepted
    log.close()
    return host, {s: np.vstack(rows) for s, rows in expected.items()}


def _rotation_enu(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body FLU to ENU: Rz(psi) Ry(theta) Rx(phi), the paper's R (its third column k_b)."""
    c, s = math.cos, math.sin
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    return np.asarray(rz @ ry @ rx)


def _rotation_of_quaternion(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def _assert_px4_attitude(q: np.ndarray, phi: float, theta: float, psi: float) -> None:
    """q is PX4's body FRD -> NED rotation of the paper-frame attitude (phi, theta, psi)."""
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    r_ned = _rotation_of_quaternion(q)
    assert r_ned == pytest.approx(ENU_TO_NED @ _rotation_enu(phi, theta, psi) @ FLU_TO_FRD,
                                  abs=1e-12)  # fmt: skip
    # the thrust points along -z of FRD: the paper's k_b, in NED
    k_b = enu_to_ned(*thrust_direction(phi, theta, psi))
    assert r_ned @ np.array([0.0, 0.0, -1.0]) == pytest.approx(k_b, abs=1e-12)


def _heading(yaw_enu: np.ndarray) -> np.ndarray:
    return np.array([math.remainder(math.pi / 2 - y, 2 * math.pi) for y in yaw_enu])


def test_every_field_read_back_with_pyulog_is_the_logged_state(tmp_path: Path) -> None:
    host, expected = _fly(tmp_path, rows_per_write=20)
    for s in (1, 2):
        assert log_path(tmp_path, s).name == f"vehicle-{s}.ulg"
        assert not log_path(tmp_path, s).with_name(f"vehicle-{s}.ulg.part").exists()
    col = {name: i for i, name in enumerate(ROW_COLUMNS)}
    for s in (1, 2):
        rows = expected[s]
        ulog = ULog(str(log_path(tmp_path, s)))
        assert not ulog.file_corruption and ulog.start_timestamp == 0
        data = {d.name: d.data for d in ulog.data_list}
        assert set(data) == {t.name for t in TOPICS}
        checked: dict[str, set[str]] = {name: {"timestamp"} for name in data}

        def field(topic: str, name: str) -> np.ndarray:
            checked[topic].add(name)  # noqa: B023 (used within the iteration)
            return np.asarray(data[topic][name])  # noqa: B023

        def c(name: str) -> np.ndarray:
            return rows[:, col[name]]  # noqa: B023

        # one message of every topic per control step, at its simulated time in us
        us = np.arange(1, N_STEPS + 1, dtype=np.uint64) * 20_000
        for name, d in data.items():
            assert np.array_equal(d["timestamp"], us), name
        # PX4's frames: NED position, velocity and setpoint (exact: permuted and negated)
        lp, sp = "vehicle_local_position", "vehicle_local_position_setpoint"
        for ned, enu in (("x", "y_m"), ("y", "x_m"), ("vx", "vy_m_s"), ("vy", "vx_m_s")):
            assert np.array_equal(field(lp, ned), c(enu))
        assert np.array_equal(field(lp, "z"), -c("z_m"))
        assert np.array_equal(field(lp, "vz"), -c("vz_m_s"))
        assert field(lp, "heading") == pytest.approx(_heading(c("yaw_rad")), abs=1e-12)
        for ned, enu in (("x", "pos_d_y_m"), ("y", "pos_d_x_m"), ("vx", "vel_d_y_m_s"),
                         ("vy", "vel_d_x_m_s"), ("acceleration[0]", "acc_d_y_m_s2"),
                         ("acceleration[1]", "acc_d_x_m_s2")):  # fmt: skip
            assert np.array_equal(field(sp, ned), c(enu)), ned
        assert np.array_equal(field(sp, "z"), -c("pos_d_z_m"))
        assert np.array_equal(field(sp, "vz"), -c("vel_d_z_m_s"))
        assert np.array_equal(field(sp, "acceleration[2]"), -c("acc_d_z_m_s2"))
        assert field(sp, "yaw") == pytest.approx(_heading(c("yaw_d_rad")), abs=1e-12)
        # attitude and the outer loop's command as PX4 quaternions (body FRD -> NED)
        att, att_sp = "vehicle_attitude", "vehicle_attitude_setpoint"
        q = np.column_stack([field(att, f"q[{j}]") for j in range(4)])
        q_d = np.column_stack([field(att_sp, f"q_d[{j}]") for j in range(4)])
        for k in range(N_STEPS):
            _assert_px4_attitude(q[k], c("roll_rad")[k], c("pitch_rad")[k], c("yaw_rad")[k])
            _assert_px4_attitude(
                q_d[k], c("cmd_roll_rad")[k], c("cmd_pitch_rad")[k], c("yaw_d_rad")[k]
            )
        assert np.array_equal(field(att_sp, "roll_body"), c("cmd_roll_rad"))
        assert np.array_equal(field(att_sp, "pitch_body"), -c("cmd_pitch_rad"))
        assert field(att_sp, "yaw_body") == pytest.approx(_heading(c("yaw_d_rad")), abs=1e-12)
        # status: PX4's navigation and arming states
        modes = [list(FlightMode)[int(m)] for m in c("mode")]
        assert list(field("vehicle_status", "nav_state")) == [NAV_STATE[m] for m in modes]
        assert list(field("vehicle_status", "arming_state")) == [2 if a else 1 for a in c("armed")]
        # the rest in the paper's frame, exact
        for name in data["cdf_state"]:
            if name != "timestamp":
                assert np.array_equal(field("cdf_state", name), c(name)), name
        for name in data["cdf_control"]:
            if name != "timestamp":
                assert np.array_equal(field("cdf_control", name), c(name)), name
        assert checked == {name: set(d) for name, d in data.items()}  # every field checked
        # the flight as the tests before the ULog saw it
        assert c("armed")[0] == 0.0 and MODE_NAMES[int(c("mode")[0])] == "standby"
        assert c("cmd_thrust_per_mass_m_s2")[0] == 0.0  # disarmed
        assert c("armed")[29] == 1.0 and MODE_NAMES[int(c("mode")[29])] == "takeoff"
        assert c("cmd_thrust_per_mass_m_s2")[29] > 5.0  # about g while climbing
        # the info messages and the system id
        info = ulog.msg_info_dict
        assert info["sys_name"] == "cdflight" and info["ver_sw"]
        assert info["cdf_modes"] == ",".join(MODE_NAMES)
        assert "time_ref_utc" not in info and "cdf_run_epoch_utc_us" not in info  # no epoch
        assert ulog.initial_parameters["MAV_SYS_ID"] == s
        # events: logging messages at their level and simulated time
        events = [(m.timestamp, m.log_level_str(), m.message) for m in ulog.logged_messages]
        assert (20_000, "INFO", "[info] Armed") in events
        assert any(e[2].startswith("[mode] mode standby -> takeoff") for e in events)
        assert ((20_000, "WARNING", "[rejected] Takeoff refused: not armed") in events) == (s == 1)
        # the project's reader gives back exactly the rows that were logged
        table = read_onboard_ulog(log_path(tmp_path, s))
        assert table.sysid == s and np.array_equal(table.rows, rows)
        assert [(e[0], e[1], e[3]) for e in table.events[:1]] == [
            (0.02, "rejected" if s == 1 else "info", "WARNING" if s == 1 else "INFO")
        ]
    del host


def test_the_run_epoch_is_written_when_known(tmp_path: Path) -> None:
    _fly(tmp_path, run_epoch_utc_us=EPOCH_US)
    info = ULog(str(log_path(tmp_path, 1))).msg_info_dict
    assert info["time_ref_utc"] == 0 and info["cdf_run_epoch_utc_us"] == EPOCH_US


def test_a_killed_vehicles_log_is_readable_up_to_its_last_flush(tmp_path: Path) -> None:
    from sim.record.onboard import read_onboard_log

    host = _host()
    log = OnboardLog(OnboardLogConfig(tmp_path, rows_per_write=10), host)
    part = log_path(tmp_path, 2).with_name("vehicle-2.ulg.part")
    assert len(ULog(str(part)).message_formats) == len(TOPICS)  # definitions at open
    for k in range(1, 31):
        host.step(round(k * 0.02, 9))
        log.after_step(round(k * 0.02, 9))
    log.flush()
    got = read_onboard_log(part)
    assert got.truncated and len(got.rows) == 30 and got.sysid == 2
    # a cut inside the last step's messages: the whole steps before it
    cut = tmp_path / "cut" / "vehicle-2.ulg.part"
    cut.parent.mkdir()
    cut.write_bytes(part.read_bytes()[:-7])
    assert len(read_onboard_ulog(cut).rows) == 29
    log.close()
    assert len(read_onboard_ulog(log_path(tmp_path, 2)).rows) == 30


def test_bad_rows_per_write() -> None:
    with pytest.raises(ValueError, match="rows_per_write"):
        OnboardLogConfig(Path("."), rows_per_write=0)


def test_the_ulog_writer_refuses_what_the_format_cannot_hold(tmp_path: Path) -> None:
    import io

    from vehicle import ulog

    with pytest.raises(ulog.ULogError, match="uint64_t timestamp"):
        ulog.Topic("t", (("double", "x"),), 0)
    with pytest.raises(ulog.ULogError, match="unknown ULog type"):
        ulog.Topic("t", (("uint64_t", "timestamp"), ("complex", "z")), 0)
    topic = ulog.Topic("t", (("uint64_t", "timestamp"), ("float[2]", "v")), 0)
    w = ulog.ULogWriter(io.BytesIO())
    with pytest.raises(ulog.ULogError, match="before any subscription"):
        w.write_data(topic.new_messages(1))
    w.add_format(topic)
    w.subscribe(topic)
    with pytest.raises(ulog.ULogError, match="after the data section"):
        w.info("late", "x")
