"""The onboard log: what never crosses the link, one ULog file per vehicle (vehicle-<sysid>.ulg).

A real autopilot keeps a flight log on its SD card with far more than it streams; the
simulated vehicle keeps its own, in PX4's format (ULog, written by `vehicle.ulog`), so that
PX4's tools open it: PlotJuggler, PX4 Flight Review, pyulog (`ulog_info`, `ulog2csv`).
`OnboardLog` is handed the host after every step and writes, per hosted vehicle, one data
message of each topic below per control step (the guidance period, 50 Hz):

- `vehicle_local_position`: x, y, z (m), vx, vy, vz (m/s), heading (rad), in PX4's local
  NED frame (x north, y east, z down; heading from north towards east);
- `vehicle_attitude`: q[4], PX4's attitude quaternion (w, x, y, z), body FRD to NED;
- `vehicle_local_position_setpoint`: x, y, z, yaw, vx, vy, vz, acceleration[3], NED: the
  desired state the autopilot set for the next period;
- `vehicle_attitude_setpoint`: roll_body, pitch_body, yaw_body (rad), q_d[4], FRD/NED: the
  outer loop's attitude command with the desired yaw;
- `vehicle_status`: nav_state (PX4's NAVIGATION_STATE_*, `NAV_STATE`), arming_state (1
  standby, 2 armed);
- `cdf_state`: the rest of the 14-state in the paper's frame (`vehicle.dynamics`: x east,
  y north, z up; roll, pitch, yaw: ZYX Euler angles of the body FLU frame):
  thrust_per_mass_m_s2, roll_rad, pitch_rad, yaw_rad, thrust_rate_m_s3, roll_rate_rad_s,
  pitch_rate_rad_s, yaw_rate_rad_s, and mode (index in `MODE_NAMES`);
- `cdf_control`: yaw_d_rad (paper frame), the outer loop's command (cmd_thrust_per_mass_m_s2,
  cmd_roll_rad, cmd_pitch_rad) and the inner loop's inputs (u_thrust_m_s3, u_roll_rad_s2,
  u_pitch_rad_s2, u_yaw_rad_s2).

Every value is a double (PX4 logs float32; double keeps the simulation's values exact: the
NED fields are the paper-frame values permuted and negated, so `read_onboard_ulog` gives back
exactly the rows that were logged, `ROW_COLUMNS`). The autopilot's events (mode changes,
mission items reached, rejections, notices, failsafes) are ULog logging messages, "[<kind>]
<text>", at a syslog level (`EVENT_LEVELS`: failsafe CRITICAL, rejected/warning WARNING, the
rest INFO), at their simulated time.

Time base: every timestamp is microseconds of simulated time since the run's start (the
header's start timestamp is 0). Info messages: sys_name "cdflight", ver_sw (the cdflight
version), ver_hw "cdf_sitl", the frames and units (`cdf_frames`, `cdf_modes`,
`cdf_time_base`), and, when the run's UTC epoch is known (`OnboardLogConfig.run_epoch_utc_us`),
`time_ref_utc` (int32 0: ULog's offset of the timestamps' clock from UTC in seconds) with
`cdf_run_epoch_utc_us` (uint64: the UTC time of simulated time 0, microseconds since 1970).
The parameter MAV_SYS_ID is the vehicle's system id.

The commands are the control laws evaluated at the step's state with the setpoint the
autopilot just chose: what the compiled flight core applies at the start of the next period
(at the first Runge-Kutta stage; within the period it re-evaluates the loops at every stage
along the held trajectory, which is not logged). Disarmed vehicles log zero commands.

Files are written as `vehicle-<sysid>.ulg.part`, `rows_per_write` control steps at a time,
flushed to the OS at least once a wall second (ULog has no footer: a killed process leaves a
readable log up to its last flush), and renamed to their final name by `close()`.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from fleet_wire.version import DISTRIBUTION, distribution_version
from vehicle import ulog
from vehicle._jit import kernel
from vehicle.airframe import param_vector
from vehicle.autopilot import FlightMode
from vehicle.control import inner_loop, outer_loop
from vehicle.dynamics import STATE_SIZE

if TYPE_CHECKING:
    from vehicle.autopilot import AutopilotEvent
    from vehicle.host import VehicleHost

STATE_NAMES = (
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "thrust_per_mass_m_s2",
    "roll_rad", "pitch_rad", "yaw_rad", "thrust_rate_m_s3",
    "roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s",
)  # fmt: skip
"""The 14-state, in the order of `vehicle.dynamics` (paper frame: x east, y north, z up)."""
ROW_COLUMNS = (
    "t_s",
    *STATE_NAMES,
    "pos_d_x_m", "pos_d_y_m", "pos_d_z_m",
    "vel_d_x_m_s", "vel_d_y_m_s", "vel_d_z_m_s",
    "acc_d_x_m_s2", "acc_d_y_m_s2", "acc_d_z_m_s2",
    "yaw_d_rad", "armed", "mode",
    "cmd_thrust_per_mass_m_s2", "cmd_roll_rad", "cmd_pitch_rad",
    "u_thrust_m_s3", "u_roll_rad_s2", "u_pitch_rad_s2", "u_yaw_rad_s2",
)  # fmt: skip
"""One logged control step, as `read_onboard_ulog` gives it back (paper frame)."""
ROW_SIZE = len(ROW_COLUMNS)
MODE_NAMES = tuple(m.value for m in FlightMode)
_MODE_INDEX = {m: float(i) for i, m in enumerate(FlightMode)}
_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
_C_DESIRED = 1 + STATE_SIZE
_C_ARMED = _C["armed"]
_C_MODE = _C["mode"]
_C_CMD = _C["cmd_thrust_per_mass_m_s2"]
DEFAULT_ROWS_PER_WRITE = 50
FLUSH_INTERVAL_NS = 1_000_000_000

NAV_STATE = {
    FlightMode.STANDBY: 4,  # NAVIGATION_STATE_AUTO_LOITER (PX4 idles on the ground in Hold)
    FlightMode.TAKEOFF: 17,  # NAVIGATION_STATE_AUTO_TAKEOFF
    FlightMode.HOLD: 4,  # NAVIGATION_STATE_AUTO_LOITER
    FlightMode.MISSION: 3,  # NAVIGATION_STATE_AUTO_MISSION
    FlightMode.LAND: 18,  # NAVIGATION_STATE_AUTO_LAND
    FlightMode.FAILSAFE: 18,  # as its HEARTBEAT by default (cdf_state.mode tells them apart)
}
"""vehicle_status.nav_state of each flight mode (PX4's vehicle_status.msg)."""
ARMING_STATE_STANDBY, ARMING_STATE_ARMED = 1, 2
EVENT_LEVELS = {"failsafe": ulog.CRITICAL, "rejected": ulog.WARNING, "warning": ulog.WARNING}
"""Syslog level of an autopilot event by kind (ulog.INFO for the others)."""

_D = "double"
TOPICS = (
    ulog.Topic("vehicle_local_position", (
        ("uint64_t", "timestamp"), (_D, "x"), (_D, "y"), (_D, "z"),
        (_D, "vx"), (_D, "vy"), (_D, "vz"), (_D, "heading"),
    ), 0),
    ulog.Topic("vehicle_attitude", (("uint64_t", "timestamp"), ("double[4]", "q")), 1),
    ulog.Topic("vehicle_local_position_setpoint", (
        ("uint64_t", "timestamp"), (_D, "x"), (_D, "y"), (_D, "z"), (_D, "yaw"),
        (_D, "vx"), (_D, "vy"), (_D, "vz"), ("double[3]", "acceleration"),
    ), 2),
    ulog.Topic("vehicle_attitude_setpoint", (
        ("uint64_t", "timestamp"), (_D, "roll_body"), (_D, "pitch_body"), (_D, "yaw_body"),
        ("double[4]", "q_d"),
    ), 3),
    ulog.Topic("vehicle_status", (
        ("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("uint8_t", "arming_state"),
    ), 4),
    ulog.Topic("cdf_state", (
        ("uint64_t", "timestamp"),
        *((_D, n) for n in STATE_NAMES[6:]),
        ("uint8_t", "mode"),
    ), 5),
    ulog.Topic("cdf_control", (
        ("uint64_t", "timestamp"),
        *((_D, n) for n in ROW_COLUMNS[_C["yaw_d_rad"] : _C["yaw_d_rad"] + 1]),
        *((_D, n) for n in ROW_COLUMNS[_C_CMD:]),
    ), 6),
)  # fmt: skip
"""The logged topics (see the module docstring), in the order of each step's messages."""

_NAME = re.compile(r"vehicle-(\d+)\.ulg(\.part)?$")


def log_path(log_dir: str | Path, sysid: int) -> Path:
    return Path(log_dir) / f"vehicle-{sysid}.ulg"


def sysid_of_name(name: str) -> int | None:
    """The sysid of a file named vehicle-<sysid>.ulg (or .ulg.part), else None."""
    match = _NAME.search(name)
    return None if match is None else int(match.group(1))


def quaternion_ned(
    roll: NDArray[np.float64], pitch: NDArray[np.float64], yaw: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(..., 4) quaternions (w, x, y, z) of paper-frame ZYX Euler angles (body FLU in the
    ground frame ENU) as PX4 has them: body FRD in NED (roll, -pitch, pi/2 - yaw)."""  # fmt: skip
    r, p, y = 0.5 * roll, -0.5 * pitch, 0.5 * (0.5 * np.pi - yaw)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy),
        axis=-1,
    )  # fmt: skip


def ned_heading(yaw_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """PX4's heading (from north towards east, in [-pi, pi]) of a paper-frame yaw."""
    h = 0.5 * np.pi - yaw_rad
    return np.arctan2(np.sin(h), np.cos(h))


@kernel
def _commands_into(
    states: NDArray[np.float64],
    pos_d: NDArray[np.float64],
    vel_d: NDArray[np.float64],
    acc_d: NDArray[np.float64],
    yaw_d: NDArray[np.float64],
    armed: NDArray[np.bool_],
    p: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:  # pragma: no cover (compiled)
    """out[i] = (F_bar_d, phi_d, theta_d, u_T, u_phi, u_theta, u_psi) of vehicle i."""
    for i in range(states.shape[0]):
        if not armed[i]:
            out[i, :] = 0.0
            continue
        x = states[i]
        f_d, phi_d, theta_d = outer_loop(
            x, pos_d[i, 0], pos_d[i, 1], pos_d[i, 2], vel_d[i, 0], vel_d[i, 1], vel_d[i, 2],
            acc_d[i, 0], acc_d[i, 1], acc_d[i, 2], p,
        )  # fmt: skip
        u = inner_loop(x, f_d, phi_d, theta_d, yaw_d[i], p)
        out[i, 0], out[i, 1], out[i, 2] = f_d, phi_d, theta_d
        out[i, 3], out[i, 4], out[i, 5], out[i, 6] = u[0], u[1], u[2], u[3]


def rows_to_frames(rows: NDArray[np.float64], frames: np.ndarray) -> None:
    """Fill `frames` (shape rows.shape[:-1], `ulog.frame_dtype(TOPICS)`) from rows of
    ROW_COLUMNS: one data message of each topic per row."""
    c = _C
    ts = np.round(np.maximum(rows[..., 0], 0.0) * 1e6).astype(np.uint64)
    for t in TOPICS:
        frames[t.name]["timestamp"] = ts

    def col(name: str) -> NDArray[np.float64]:
        return rows[..., c[name]]

    lp = frames["vehicle_local_position"]
    lp["x"], lp["y"], lp["z"] = col("y_m"), col("x_m"), -col("z_m")
    lp["vx"], lp["vy"], lp["vz"] = col("vy_m_s"), col("vx_m_s"), -col("vz_m_s")
    lp["heading"] = ned_heading(col("yaw_rad"))
    frames["vehicle_attitude"]["q"] = quaternion_ned(
        col("roll_rad"), col("pitch_rad"), col("yaw_rad")
    )
    sp = frames["vehicle_local_position_setpoint"]
    sp["x"], sp["y"], sp["z"] = col("pos_d_y_m"), col("pos_d_x_m"), -col("pos_d_z_m")
    sp["yaw"] = ned_heading(col("yaw_d_rad"))
    sp["vx"], sp["vy"], sp["vz"] = col("vel_d_y_m_s"), col("vel_d_x_m_s"), -col("vel_d_z_m_s")
    sp["acceleration"] = np.stack(
        (col("acc_d_y_m_s2"), col("acc_d_x_m_s2"), -col("acc_d_z_m_s2")), axis=-1
    )
    att = frames["vehicle_attitude_setpoint"]
    att["roll_body"], att["pitch_body"] = col("cmd_roll_rad"), -col("cmd_pitch_rad")
    att["yaw_body"] = ned_heading(col("yaw_d_rad"))
    att["q_d"] = quaternion_ned(col("cmd_roll_rad"), col("cmd_pitch_rad"), col("yaw_d_rad"))
    status = frames["vehicle_status"]
    modes = col("mode").astype(np.intp)
    nav = np.array([NAV_STATE[m] for m in FlightMode], dtype=np.uint8)
    status["nav_state"] = nav[modes]
    status["arming_state"] = np.where(col("armed") != 0.0, ARMING_STATE_ARMED, ARMING_STATE_STANDBY)
    state = frames["cdf_state"]
    for name in STATE_NAMES[6:]:
        state[name] = col(name)
    state["mode"] = modes
    control = frames["cdf_control"]
    for name in ("yaw_d_rad", *ROW_COLUMNS[_C_CMD:]):
        control[name] = col(name)


@dataclass(frozen=True)
class OnboardLogConfig:
    """log_dir: folder of the files; rows_per_write: control steps buffered per file write;
    run_epoch_utc_us: the UTC time (us since 1970) of simulated time 0, when the run has one
    (written as the info messages time_ref_utc and cdf_run_epoch_utc_us)."""

    log_dir: Path
    rows_per_write: int = DEFAULT_ROWS_PER_WRITE
    run_epoch_utc_us: int | None = None

    def __post_init__(self) -> None:
        if self.rows_per_write < 1:
            raise ValueError(f"rows_per_write must be >= 1, got {self.rows_per_write}")


class _VehicleFile:
    """One vehicle's ULog: its definitions and subscriptions written at open."""

    def __init__(self, path: Path, sysid: int, run_epoch_utc_us: int | None) -> None:
        self.path = path
        self.part = path.with_name(path.name + ".part")
        self.stream = open(self.part, "wb")  # noqa: SIM115 (closed by close())
        w = self.writer = ulog.ULogWriter(self.stream, start_timestamp_us=0)
        w.info("sys_name", DISTRIBUTION)
        w.info("ver_sw", distribution_version())
        w.info("ver_hw", "cdf_sitl")
        w.info("cdf_time_base", "timestamp: microseconds of simulated time since the run's start")
        w.info(
            "cdf_frames",
            "vehicle_*: PX4 local NED (x north, y east, z down), body FRD; "
            "cdf_*: the paper's frame (x east, y north, z up), ZYX Euler angles of body FLU",
        )
        w.info("cdf_modes", ",".join(MODE_NAMES))
        if run_epoch_utc_us is not None:
            w.info("time_ref_utc", 0, "int32_t")
            w.info("cdf_run_epoch_utc_us", run_epoch_utc_us, "uint64_t")
        w.parameter("MAV_SYS_ID", sysid)
        for t in TOPICS:
            w.add_format(t)
        for t in TOPICS:
            w.subscribe(t)
        self.stream.flush()  # the definitions: a log from the start

    def close(self) -> None:
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        os.replace(self.part, self.path)


class OnboardLog:
    """Per-vehicle onboard logs of one host (see the module docstring); `after_step` after
    every `host.step`, `close()` at the end."""

    def __init__(self, config: OnboardLogConfig, host: VehicleHost) -> None:
        self.config = config
        self._host = host
        self._sysids: Sequence[int] = host.sysids
        self._params = param_vector(host.airframe, host.gains)
        n = len(self._sysids)
        self._rows = np.zeros((config.rows_per_write, n, ROW_SIZE), dtype=np.float64)
        self._frames = ulog.new_frames(TOPICS, (n, config.rows_per_write))
        self._filled = 0
        self._commands = np.zeros((n, 7), dtype=np.float64)
        self._last_flush_ns = time.time_ns()
        config.log_dir.mkdir(parents=True, exist_ok=True)
        self._files = [
            _VehicleFile(log_path(config.log_dir, s), s, config.run_epoch_utc_us)
            for s in self._sysids
        ]
        host.enable_event_log()
        self.rows_written = 0
        self.events_written = 0
        self.closed = False

    def after_step(self, t_s: float, now_wall_ns: int | None = None) -> None:
        """Log the host's state and commands at t_s (right after `host.step(t_s)`)."""
        host = self._host
        states, pos_d, vel_d, acc_d, yaw_d, armed = host.control_arrays()
        _commands_into(states, pos_d, vel_d, acc_d, yaw_d, armed, self._params, self._commands)
        row = self._rows[self._filled]
        row[:, 0] = t_s
        row[:, 1:_C_DESIRED] = states
        row[:, _C_DESIRED : _C_DESIRED + 3] = pos_d
        row[:, _C_DESIRED + 3 : _C_DESIRED + 6] = vel_d
        row[:, _C_DESIRED + 6 : _C_DESIRED + 9] = acc_d
        row[:, _C_DESIRED + 9] = yaw_d
        row[:, _C_ARMED] = armed
        row[:, _C_MODE] = [_MODE_INDEX[host.autopilot(s).mode] for s in self._sysids]
        row[:, _C_CMD:] = self._commands
        self._filled += 1
        wall_ns = time.time_ns() if now_wall_ns is None else now_wall_ns
        events = self._host.drain_logged_events()
        if events:  # the rows up to this step first: the file stays in time order
            self._write_rows()
            self._write_events(events)
        if self._filled == self.config.rows_per_write:
            self._write_rows()
        if wall_ns - self._last_flush_ns >= FLUSH_INTERVAL_NS:
            self.flush(wall_ns)

    def _write_events(self, events: list[tuple[int, AutopilotEvent]]) -> None:
        index = {s: i for i, s in enumerate(self._sysids)}
        for sysid, event in events:
            level = EVENT_LEVELS.get(event.kind, ulog.INFO)
            self._files[index[sysid]].writer.log_text(
                level, _us(event.t_s), f"[{event.kind}] {event.text}"
            )
            self.events_written += 1

    def _write_rows(self) -> None:
        k = self._filled
        if not k:
            return
        frames = self._frames[:, :k]  # (n, k): each vehicle's steps contiguous
        rows_to_frames(self._rows[:k].transpose(1, 0, 2), frames)
        for i, f in enumerate(self._files):
            f.writer.write_data(frames[i])
        self.rows_written += k
        self._filled = 0

    def flush(self, wall_ns: int | None = None) -> None:
        """Write the rows so far and hand every file's bytes to the OS."""
        self._write_rows()
        for f in self._files:
            f.stream.flush()
        self._last_flush_ns = time.time_ns() if wall_ns is None else wall_ns

    def close(self) -> None:
        """Write what is pending and give the files their final names."""
        if self.closed:
            return
        self.closed = True
        events = self._host.drain_logged_events()
        self._write_rows()
        self._write_events(events)
        for f in self._files:
            f.close()


def _us(t_s: float) -> int:
    return max(0, round(t_s * 1e6))


@dataclass(frozen=True)
class OnboardTable:
    """A vehicle's onboard log read back: rows (n, ROW_SIZE) of ROW_COLUMNS in time order,
    events (t_s, kind, text, ULog level name), the info messages and parameters."""

    sysid: int | None
    rows: NDArray[np.float64]
    events: tuple[tuple[float, str, str, str], ...]
    info: dict[str, object]


_EVENT_TEXT = re.compile(r"\[(\w+)\] (.*)", re.DOTALL)


def read_onboard_ulog(path: str | Path) -> OnboardTable:
    """Read a vehicle's onboard log (or the .part of a killed run, up to its last whole
    message) with pyulog. Raises OSError, and ValueError for a file that is not one."""
    from pyulog import ULog

    try:
        log = ULog(str(path))
    except OSError:
        raise
    except Exception as exc:  # pyulog's ULogException and struct errors
        raise ValueError(f"not a ULog file ({exc})") from exc
    data = {d.name: d.data for d in log.data_list if d.multi_id == 0}
    missing = [t.name for t in TOPICS if t.name not in data]
    if missing:
        raise ValueError(f"not an onboard log: no {', '.join(missing)} data")
    n = min(len(data[t.name]["timestamp"]) for t in TOPICS)
    ts = data[TOPICS[0].name]["timestamp"][:n]
    for t in TOPICS:
        if not np.array_equal(data[t.name]["timestamp"][:n], ts):
            raise ValueError(f"{t.name}: timestamps differ from vehicle_local_position's")
    rows = np.empty((n, ROW_SIZE), dtype=np.float64)

    def put(column: str, values: NDArray[np.float64]) -> None:
        rows[:, _C[column]] = values[:n]

    lp, sp = data["vehicle_local_position"], data["vehicle_local_position_setpoint"]
    put("t_s", ts.astype(np.float64) / 1e6)
    ned = {
        "x_m": lp["y"], "y_m": lp["x"], "z_m": -lp["z"],
        "vx_m_s": lp["vy"], "vy_m_s": lp["vx"], "vz_m_s": -lp["vz"],
        "pos_d_x_m": sp["y"], "pos_d_y_m": sp["x"], "pos_d_z_m": -sp["z"],
        "vel_d_x_m_s": sp["vy"], "vel_d_y_m_s": sp["vx"], "vel_d_z_m_s": -sp["vz"],
        "acc_d_x_m_s2": sp["acceleration[1]"], "acc_d_y_m_s2": sp["acceleration[0]"],
        "acc_d_z_m_s2": -sp["acceleration[2]"],
    }  # fmt: skip
    for column, values in ned.items():
        put(column, values)
    put("armed", data["vehicle_status"]["arming_state"] == ARMING_STATE_ARMED)
    state, control = data["cdf_state"], data["cdf_control"]
    for name in (*STATE_NAMES[6:], "mode"):
        put(name, state[name])
    for name in ("yaw_d_rad", *ROW_COLUMNS[_C_CMD:]):
        put(name, control[name])
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    events: list[tuple[float, str, str, str]] = []
    for m in log.logged_messages:
        match = _EVENT_TEXT.fullmatch(m.message)
        kind, text = (match.group(1), match.group(2)) if match else ("info", m.message)
        events.append((m.timestamp / 1e6, kind, text, m.log_level_str()))
    sysid = log.initial_parameters.get("MAV_SYS_ID")
    info: dict[str, object] = dict(log.msg_info_dict)
    return OnboardTable(None if sysid is None else int(sysid), rows, tuple(events), info)
