"""The onboard log: one MCAP per vehicle with the full state, setpoints, commands and events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from vehicle.airframe import param_vector
from vehicle.autopilot import AutopilotConfig
from vehicle.control import inner_loop, outer_loop
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.onboard_log import (
    MODE_NAMES,
    ROW_COLUMNS,
    ROW_SIZE,
    OnboardLog,
    OnboardLogConfig,
    decode_rows,
    events_topic,
    log_path,
    state_topic,
)

pytestmark = pytest.mark.unit


def _host() -> VehicleHost:
    free = AutopilotConfig(require_mission_to_arm=False)
    return VehicleHost(
        [
            VehicleConfig(sysid=s, initial_position_enu_m=(2.0 * s, 0.0, 0.0), autopilot=free)
            for s in (1, 2)
        ]
    )


def _read(path: Path) -> tuple[list[np.ndarray], list[dict[str, object]], list[int]]:
    rows: list[np.ndarray] = []
    events: list[dict[str, object]] = []
    log_ns: list[int] = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "cdf.rows.f64":
                assert schema is not None and schema.name == "cdf.OnboardStateRows"
                cols = json.loads(schema.data)["columns"]
                assert [c["name"] for c in cols] == list(ROW_COLUMNS)
                rows.append(decode_rows(message.data))
                log_ns.append(message.log_time)
            else:
                assert channel.message_encoding == "json"
                events.append(json.loads(message.data))
    return rows, events, log_ns


def test_every_step_is_logged_with_commands_and_events(tmp_path: Path) -> None:
    host = _host()
    log = OnboardLog(OnboardLogConfig(tmp_path, rows_per_message=20), host)
    host.step(0.02)
    log.after_step(0.02)
    for s in host.sysids:
        assert host.autopilot(s).arm(0.02, host.state(s)).accepted
        assert host.autopilot(s).takeoff(0.02, host.state(s), 5.0).accepted
    states_at: dict[int, np.ndarray] = {}
    for k in range(2, 56):  # 55 steps: two full messages and a partial one
        t = round(k * 0.02, 9)
        host.step(t)
        log.after_step(t)
        if k == 30:
            states_at[k] = host.states()
            cmd_check = host.control_arrays()
            p = param_vector(host.airframe, host.gains)
            x = cmd_check[0][1].copy()
            pd, vd, ad = cmd_check[1][1], cmd_check[2][1], cmd_check[3][1]
            f_d, phi_d, theta_d = outer_loop(
                x, pd[0], pd[1], pd[2], vd[0], vd[1], vd[2], ad[0], ad[1], ad[2], p
            )
            u = inner_loop(x, f_d, phi_d, theta_d, cmd_check[4][1], p)
            expected_cmd = np.array([f_d, phi_d, theta_d, *u])
    log.close()
    for s in (1, 2):
        assert not log_path(tmp_path, s).with_suffix(".mcap.part").exists()
    rows1, events1, log_ns = _read(log_path(tmp_path, 1))
    rows2, events2, _ = _read(log_path(tmp_path, 2))
    table2 = np.vstack(rows2)
    # batches of at most 20 rows (a flush, once a wall second, may cut one short)
    assert all(1 <= len(r) <= 20 for r in rows2) and table2.shape == (55, ROW_SIZE)
    assert np.allclose(table2[:, 0], np.round(np.arange(1, 56) * 0.02, 9))
    assert log_ns == [round(r[0, 0] * 1e9) for r in rows1]
    i = 29  # step 30
    assert np.array_equal(table2[i, 1:15], states_at[30][1])
    assert table2[i, ROW_COLUMNS.index("armed")] == 1.0
    assert MODE_NAMES[int(table2[i, ROW_COLUMNS.index("mode")])] == "takeoff"
    assert MODE_NAMES[int(table2[0, ROW_COLUMNS.index("mode")])] == "standby"
    cmd = table2[i, ROW_COLUMNS.index("cmd_thrust_per_mass_m_s2") :]
    assert cmd == pytest.approx(expected_cmd, rel=1e-12)
    assert cmd[0] > 5.0  # about g while climbing
    assert table2[0, ROW_COLUMNS.index("cmd_thrust_per_mass_m_s2")] == 0.0  # disarmed
    # the take-off's mode change is an event in the vehicle's own file, at its sim time
    assert any(e["kind"] == "mode" and "takeoff" in str(e["text"]) for e in events2)
    assert events1 and all(isinstance(e["t_s"], float) for e in events1)
    with open(log_path(tmp_path, 1), "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}  # type: ignore[union-attr]
    assert topics == {state_topic(1), events_topic(1)}


def test_a_killed_vehicles_log_is_readable_up_to_its_last_flush(tmp_path: Path) -> None:
    from sim.record.mcap_io import read_messages

    host = _host()
    log = OnboardLog(OnboardLogConfig(tmp_path, rows_per_message=10), host)
    for k in range(1, 31):
        host.step(round(k * 0.02, 9))
        log.after_step(round(k * 0.02, 9))
    log.flush()
    part = log_path(tmp_path, 2).with_name("vehicle-2.mcap.part")
    got = [m for m in read_messages(part) if m.topic == state_topic(2)]
    assert sum(len(decode_rows(m.data)) for m in got) == 30
    log.close()


def test_bad_rows_per_message() -> None:
    with pytest.raises(ValueError, match="rows_per_message"):
        OnboardLogConfig(Path("."), rows_per_message=0)
