"""The onboard log: what never crosses the link, one MCAP file per vehicle (vehicle-<sysid>.mcap).

A real autopilot keeps a flight log on its SD card with far more than it streams; the
simulated vehicle keeps its own. `OnboardLog` is handed the host after every step and writes,
per hosted vehicle:

- `cdf/uav/<sysid>/onboard/state` (message_encoding `cdf.rows.f64`): batches of rows, one row
  per control step (the guidance period, 50 Hz), each row `ROW_COLUMNS` float64 little-endian
  values (`ROW_SIZE` of them, no padding): the time, the full 14-state (layout of
  `vehicle.dynamics`), the desired position, velocity and acceleration and yaw the autopilot
  set for the next period, whether the motors run, the flight mode (index in
  `MODE_NAMES`), the outer loop's command (thrust per mass F_bar_d, roll phi_d, pitch theta_d)
  and the inner loop's inputs (u_T, u_phi, u_theta, u_psi). The schema (name
  `cdf.OnboardStateRows`, encoding `cdf.columns`) is a JSON document listing the columns with
  their units. A message holds `rows_per_message` rows (1 s of simulated time by default);
  its log_time is its first row's time. Decode with `decode_rows`.
- `cdf/uav/<sysid>/onboard/events` (`json`, schema `cdf.AutopilotEvent`): every autopilot
  event (mode changes, mission items reached, rejections, notices), as it happened.

Time base: log_time = simulated time in ns since the run's start, as the recorder's. The
commands are the control laws evaluated at the step's state with the setpoint the autopilot
just chose: what the compiled flight core applies at the start of the next period (at the
first Runge-Kutta stage; within the period it re-evaluates the loops at every stage along the
held trajectory, which is not logged). Disarmed vehicles log zero commands (motors off).

Files are written as `vehicle-<sysid>.mcap.part` in complete chunks, flushed at least once a
wall second, and renamed to their final name by `close()` after the summary is written.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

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
ROW_SIZE = len(ROW_COLUMNS)
MODE_NAMES = tuple(m.value for m in FlightMode)
_MODE_INDEX = {m: float(i) for i, m in enumerate(FlightMode)}
_C_DESIRED = 1 + STATE_SIZE
_C_ARMED = _C_DESIRED + 10
_C_MODE = _C_ARMED + 1
_C_CMD = _C_MODE + 1
STATE_ENCODING = "cdf.rows.f64"
EVENTS_ENCODING = "json"
DEFAULT_ROWS_PER_MESSAGE = 50
FLUSH_INTERVAL_NS = 1_000_000_000
CHUNK_SIZE_BYTES = 256 * 1024

_EVENT_SCHEMA = {
    "title": "cdf.AutopilotEvent",
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "kind": {"type": "string", "enum": ["mode", "item_reached", "rejected", "info",
                                            "mission_complete"]},
        "text": {"type": "string"},
        "item": {"type": "integer"},
    },
}  # fmt: skip


def state_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/onboard/state"


def events_topic(sysid: int) -> str:
    return f"cdf/uav/{sysid}/onboard/events"


def log_path(log_dir: str | Path, sysid: int) -> Path:
    return Path(log_dir) / f"vehicle-{sysid}.mcap"


def decode_rows(data: bytes) -> NDArray[np.float64]:
    """(rows, ROW_SIZE) float64 array of one state message."""
    if len(data) % (8 * ROW_SIZE):
        raise ValueError(f"state message of {len(data)} bytes is not whole rows")
    return np.frombuffer(data, dtype="<f8").reshape(-1, ROW_SIZE)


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


@dataclass(frozen=True)
class OnboardLogConfig:
    """log_dir: folder of the files; rows_per_message: control steps per state message."""

    log_dir: Path
    rows_per_message: int = DEFAULT_ROWS_PER_MESSAGE

    def __post_init__(self) -> None:
        if self.rows_per_message < 1:
            raise ValueError(f"rows_per_message must be >= 1, got {self.rows_per_message}")


class _VehicleFile:
    """One vehicle's MCAP writer and its channel ids."""

    def __init__(self, path: Path, sysid: int) -> None:
        self.path = path
        self.part = path.with_name(path.name + ".part")
        self.stream = open(self.part, "wb")  # noqa: SIM115 (closed by close())
        self.writer = Writer(
            self.stream, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD
        )
        self.writer.start(profile="cdf", library="cdflight vehicle.onboard_log")
        columns = [{"name": n, "type": "float64"} for n in ROW_COLUMNS]
        schema = json.dumps(
            {"columns": columns, "modes": list(MODE_NAMES), "byte_order": "little"}
        ).encode()
        sid = self.writer.register_schema("cdf.OnboardStateRows", "cdf.columns", schema)
        self.state_id = self.writer.register_channel(state_topic(sysid), STATE_ENCODING, sid)
        eid = self.writer.register_schema(
            "cdf.AutopilotEvent", "jsonschema", json.dumps(_EVENT_SCHEMA).encode()
        )
        self.events_id = self.writer.register_channel(events_topic(sysid), EVENTS_ENCODING, eid)
        self.writer.add_metadata("vehicle", {"sysid": str(sysid), "rows": ",".join(ROW_COLUMNS)})
        self.state_seq = 0
        self.event_seq = 0

    def close(self) -> None:
        self.writer.finish()  # type: ignore[no-untyped-call]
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
        self._rows = np.zeros((config.rows_per_message, n, ROW_SIZE), dtype=np.float64)
        self._filled = 0
        self._commands = np.zeros((n, 7), dtype=np.float64)
        self._last_flush_ns = time.time_ns()
        config.log_dir.mkdir(parents=True, exist_ok=True)
        self._files = [_VehicleFile(log_path(config.log_dir, s), s) for s in self._sysids]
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
        self._write_events(wall_ns)
        if self._filled == self.config.rows_per_message:
            self._write_rows(wall_ns)
        if wall_ns - self._last_flush_ns >= FLUSH_INTERVAL_NS:
            self.flush(wall_ns)

    def _write_events(self, wall_ns: int) -> None:
        index = {s: i for i, s in enumerate(self._sysids)}
        for sysid, event in self._host.drain_logged_events():
            f = self._files[index[sysid]]
            f.event_seq += 1
            f.writer.add_message(
                f.events_id, _ns(event.t_s), _event_json(event), wall_ns, sequence=f.event_seq
            )
            self.events_written += 1

    def _write_rows(self, wall_ns: int) -> None:
        k = self._filled
        if not k:
            return
        for i, f in enumerate(self._files):
            block = np.ascontiguousarray(self._rows[:k, i, :])
            f.state_seq += 1
            f.writer.add_message(
                f.state_id, _ns(float(block[0, 0])), block.astype("<f8").tobytes(), wall_ns,
                sequence=f.state_seq,
            )  # fmt: skip
        self.rows_written += k
        self._filled = 0

    def flush(self, wall_ns: int | None = None) -> None:
        """Write the rows so far and close every file's chunk (complete chunks on disk)."""
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        self._write_rows(wall_ns)
        for f in self._files:
            f.writer.flush()  # type: ignore[no-untyped-call]
        self._last_flush_ns = wall_ns

    def close(self) -> None:
        """Write what is pending, the summaries, and give the files their final names."""
        if self.closed:
            return
        self.closed = True
        wall_ns = time.time_ns()
        self._write_events(wall_ns)
        self._write_rows(wall_ns)
        for f in self._files:
            f.close()


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _event_json(event: AutopilotEvent) -> bytes:
    doc: dict[str, Any] = {"t_s": event.t_s, "kind": event.kind, "text": event.text,
                           "item": event.item}  # fmt: skip
    return json.dumps(doc, separators=(",", ":")).encode()
