"""The fleet in rerun: one pipeline from bus samples to a rerun recording (live and replay).

`RerunFleetView(plan, recording)` is fed `(key, sample bytes, t_s)` exactly as the samples
crossed the bus: live from a zenoh subscriber (`sim.view.live`), or from the raw channels of a run's
MCAP (`sim.record.replay`, with t_s the message's log time). Because both shells feed the same
pipeline the same bytes, a replay rebuilds the recording the live view streamed.

Samples are cut into validated frames per key by `fleet_wire.decoder.WireDecoder` (bad
checksums, unknown ids and garbage are skipped and counted in `ViewStats.wire`). What it
decodes (only these; every other valid frame is stepped over undecoded):

- `cdf/mav/<sysid>/out`: LOCAL_POSITION_NED (positions, stamped with the frame's own
  time_boot_ms: the fleet's simulated clock), HEARTBEAT (mode and arming changes become
  events), STATUSTEXT, COMMAND_ACK and MISSION_ACK rejections (events);
- `cdf/mav/<sysid>/in`: COMMAND_LONG / COMMAND_INT (the ground station's commands; the
  common mission start CMD_START_MISSION_AT opens the deviation window);
- `cdf/sim/world`: the walking person(s); `cdf/sim/clock`: pause and stop notices.

Positions are grouped into fleet samples by `ground_station.fleet_sampling.FleetSampler`, and
the safety figures of each batch of them come from `ground_station.safety.SafetyModel`, the
computation of the ground station's monitor (`ground_station.monitor.FleetMonitor`), of the
recorder's `cdf/fleet/safety` channel and of summary.json: the plots show the figures the
ground station computes (the deviation window here ends with the plan, at t_start + its
duration).

Logging is batched: rows are buffered per entity and sent with `rr.send_columns` (one Arrow
chunk per entity) once `batch_sim_s` of simulated time has passed or `batch_rows` rows are
waiting, on the duration timeline `sim_time` (seconds since the run start). Entity paths
are the topic names of the decoded MCAP channels:

| entity | archetype | content |
|---|---|---|
| `cdf/uav/<sysid>/pose` | Points3D | position (x east, y north, z up, m) |
| `cdf/uav/<sysid>/deviation` | Scalars | distance from the plan's desired position (m) |
| `cdf/fleet/scene/trails` | LineStrips3D | every UAV's last `trail_s` of path (one strip each) |
| `cdf/fleet/scene/triangle` | LineStrips3D | the leaders' actual triangle |
| `cdf/fleet/scene/plan` | LineStrips3D (static) | the leaders' planned waypoints at z |
| `cdf/fleet/scene/no_fly_zones` | LineStrips3D (static) | zone prisms from 0 to z + 5 m |
| `cdf/fleet/scene/person` | Points3D | the walking person(s) of `cdf/sim/world` |
| `cdf/world/presence` | Mesh3D (static) | presence field at t = 0 as a coloured ground mesh |
| `cdf/fleet/safety/{lambda1,lambda2,lambda_min}` | Scalars | deformation eigenvalues, bound |
| `cdf/fleet/safety/{min_separation,two_epsilon}` | Scalars | smallest distance, bound (m) |
| `cdf/fleet/safety/delta` | Scalars | the deviation bound (m) |
| `cdf/events` | TextLog | STATUSTEXT, mode / arming changes, rejections, commands |
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from fleet_wire.bus import CLOCK_KEY, WORLD_KEY, BusKeyError, parse_vehicle_key
from fleet_wire.clock import ClockMessageError, ClockTick
from fleet_wire.decoder import LAYOUTS, DecodeCounts, WireDecoder, fields_dict
from fleet_wire.frames import ned_to_enu, plausible_position_m, plausible_time_s
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    StatustextAssembler,
    decode_px4_custom_mode,
    decode_start_at,
    mav,
)
from sim.errors import SimError

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from ground_station.presence import PresenceField
    from ground_station.scenario import Scenario
    from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]

APPLICATION_ID = "cdflight"
TIMELINE = "sim_time"
"""The duration timeline (seconds of simulated time since the run start)."""
UTC_TIMELINE = "utc_time"
"""With the run's epoch (`ViewOptions.epoch_ns`): the timestamp timeline of the same rows,
epoch + simulated time (the MCAP's log times: real dates, the run's one timeline)."""
EVENTS = "cdf/events"
SCENE = "cdf/fleet/scene"
SAFETY = "cdf/fleet/safety"
PRESENCE = "cdf/world/presence"
ZONE_TOP_ABOVE_Z_M = 5.0
"""No-fly-zone prisms are drawn from the ground to the formation altitude plus this (m)."""

LEADER_RGB = (230, 70, 60)
FOLLOWER_RGB = (60, 120, 230)
PERSON_RGB = (250, 190, 30)
ZONE_RGB = (120, 120, 120)


class ViewInputError(SimError, ValueError):
    """A plan or an option the view cannot use (one line naming the field and value)."""


def uav_pose_path(sysid: int) -> str:
    return f"cdf/uav/{sysid}/pose"


def uav_deviation_path(sysid: int) -> str:
    return f"cdf/uav/{sysid}/deviation"


# ---- the plan -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewPlan:
    """What the view needs from a plan: the scenario, the leaders' trajectory, the weights."""

    scenario: Scenario
    trajectory: LeaderTrajectory
    alphas: FloatArray
    document: dict[str, Any]

    @property
    def sysids(self) -> tuple[int, ...]:
        """Vehicle i (plan order: leaders first) is MAVLink system i + 1."""
        return tuple(range(1, self.alphas.shape[0] + 1))


def load_view_plan(path: str | Path) -> ViewPlan:
    """A plan.json on disk (ground_station.plan_io.load_plan; PlanFileError if bad).

    The view only draws the plan (live or from a recording, maybe of a plan that was refused
    or of an older version): its pre-flight verification is not run here."""
    from ground_station.plan_io import load_plan

    scenario, trajectory, doc = load_plan(path, verify=False)
    return ViewPlan(scenario, trajectory, np.asarray(doc["alphas"], dtype=np.float64), doc)


def view_plan_from_bytes(data: bytes, source: str = "plan.json") -> ViewPlan:
    """A plan document held in memory (an MCAP attachment), checked by load_plan.

    load_plan reads files, so the bytes go through a temporary file named like the source.
    """
    with tempfile.TemporaryDirectory(prefix="cdf-plan-") as tmp:
        path = Path(tmp) / Path(source).name
        path.write_bytes(data)
        return load_view_plan(path)


_WANTED_OUT = frozenset(
    {
        mav.MAVLINK_MSG_ID_HEARTBEAT,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_STATUSTEXT,
        mav.MAVLINK_MSG_ID_COMMAND_ACK,
        mav.MAVLINK_MSG_ID_MISSION_ACK,
    }
)
_WANTED_IN = frozenset({mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT})


# ---- names for events -----------------------------------------------------------------------

_PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND"}
_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}


def px4_mode_name(custom_mode: int) -> str:
    """PX4 flight mode of a HEARTBEAT.custom_mode (AUTO sub modes by name)."""
    main, sub = decode_px4_custom_mode(custom_mode)
    if main == 4:
        return _PX4_AUTO_SUB.get(sub, f"AUTO.{sub}")
    return _PX4_MAIN.get(main, f"mode {main}.{sub}")


def _enum_name(enum: str, value: int) -> str:
    entry = mav.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


def _severity_level(severity: int) -> str:
    if severity <= mav.MAV_SEVERITY_CRITICAL:
        return "CRITICAL"
    if severity == mav.MAV_SEVERITY_ERROR:
        return "ERROR"
    if severity == mav.MAV_SEVERITY_WARNING:
        return "WARN"
    if severity == mav.MAV_SEVERITY_DEBUG:
        return "DEBUG"
    return "INFO"


# ---- the pipeline ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewOptions:
    """Batching and drawing options.

    batch_sim_s / batch_rows: send the buffered rows once this much simulated time has passed
    since the last send, or this many rows are waiting (a shell may also call `send()` on its
    own schedule: the content does not depend on where batches are cut); trail_s: length of
    the trails (s of path); trail_step_s: spacing of trail points; trail_period_s: simulated
    time between two trail rows; presence_cell_m: heat-map mesh cell (m); epoch_ns: the
    run's epoch (UTC ns): every row also on the UTC_TIMELINE at epoch + its simulated time
    (None: the simulated timeline only).
    """

    batch_sim_s: float = 0.5
    batch_rows: int = 20000
    trail_s: float = 30.0
    trail_step_s: float = 0.5
    trail_period_s: float = 1.0
    presence_cell_m: float = 1.0
    epoch_ns: int | None = None


@dataclass
class _VehicleState:
    heard: bool = False
    custom_mode: int = -1
    armed: bool = False
    system_status: int = -1


@dataclass
class ViewStats:
    """What the pipeline has seen and sent (for the shells' final line and the tests)."""

    samples: int = 0
    positions: int = 0
    fleet_samples: int = 0
    events: int = 0
    batches: int = 0
    rows_sent: int = 0
    first_t_s: float = math.nan
    last_t_s: float = math.nan
    invalid_values: int = 0
    """Valid frames with values that are not (a non-finite or far-off position, a bad world
    message): dropped and counted."""
    wire: DecodeCounts = field(default_factory=DecodeCounts)
    """The decoder's counts (valid frames, invalid ones by cause, skipped bytes)."""


class RerunFleetView:
    """Bus samples in, rerun entities out (see the module docstring for the entity table).

    The recording must already have its sink (file, viewer) attached: the constructor logs
    the static scene and sends the blueprint at once. Positions are grouped into fleet
    samples (`FleetSampler`), on which the safety figures (`SafetyModel`), the triangle and
    the trails are computed.
    """

    def __init__(
        self,
        plan: ViewPlan,
        recording: rr.RecordingStream,
        options: ViewOptions | None = None,
    ) -> None:
        from ground_station.fleet.missions import monitor_config
        from ground_station.fleet_sampling import FleetSampler
        from ground_station.safety import SafetyModel

        self.plan = plan
        self.options = options or ViewOptions()
        self.recording = recording
        self.stats = ViewStats()
        self._config = cfg = monitor_config(plan.scenario, plan.alphas)
        self._safety = SafetyModel(
            plan.trajectory, plan.alphas, cfg.initial_leaders_xy_m, cfg.zones_xy_m, cfg.z_m
        )
        self._sysids = plan.sysids
        self._index = {s: i for i, s in enumerate(self._sysids)}
        self._leaders = set(self._sysids[:3])
        self._decoder = WireDecoder()  # validated frames per key
        self.stats.wire = self._decoder.counts
        self._keys: dict[str, tuple[int, str] | None] = {}
        self._vehicles = {s: _VehicleState() for s in self._sysids}
        self._statustexts = StatustextAssembler()  # long texts come in 50-character chunks
        self._mission_start_s = math.nan
        self._mission_end_s = math.nan
        self._now_s = 0.0
        self._last_send_s = math.nan
        self._pending_rows = 0
        self._sampler = FleetSampler(self._sysids)
        # buffers (plain lists; turned into arrays once per batch)
        self._pose: dict[int, list[float]] = {s: [] for s in self._sysids}  # t, x, y, z, ...
        self._fleet_t: list[float] = []
        self._fleet_p: list[FloatArray] = []
        self._trail_points: deque[tuple[float, FloatArray]] = deque()
        self._next_trail_s = -math.inf
        self._trail_t: list[float] = []
        self._trail: list[FloatArray] = []  # (N, K, 3) per row
        self._person_t: list[float] = []
        self._person: list[list[tuple[float, float, float]]] = []
        self._event_t: list[float] = []
        self._event_text: list[str] = []
        self._event_level: list[str] = []
        self._enabled = rr_enabled(recording)
        if self._enabled:
            self._log_static()

    # -- input ------------------------------------------------------------------------------

    def feed(self, key: str, data: bytes, t_s: float) -> None:
        """One bus sample of `key` (any split of frames), received at simulated time t_s."""
        st = self.stats
        st.samples += 1
        if st.samples == 1:
            st.first_t_s = t_s
        if t_s > self._now_s:
            self._now_s = t_s
        st.last_t_s = self._now_s
        if key == CLOCK_KEY:
            self._on_clock(data)
        elif key == WORLD_KEY:
            self._on_world(data)
        else:
            if key not in self._keys:
                try:
                    self._keys[key] = parse_vehicle_key(key)
                except BusKeyError:
                    self._keys[key] = None
            parsed = self._keys[key]
            if parsed is None:
                return
            sysid, direction = parsed
            out = direction == "out"
            _, frames = self._decoder.frames(key, data, _WANTED_OUT if out else _WANTED_IN)
            for f in frames:
                if f.fields is None:
                    continue
                m = fields_dict(LAYOUTS[f.message_id], f.fields)
                if out:
                    self._on_vehicle(sysid, f.message_id, m, t_s)
                else:
                    self._on_command(sysid, m, t_s)
        if (
            self._now_s - self._last_send_s >= self.options.batch_sim_s
            or self._pending_rows >= self.options.batch_rows
        ):
            self.send()
        elif self._last_send_s != self._last_send_s:  # NaN: the first sample
            self._last_send_s = self._now_s

    def close(self) -> None:
        """Send every buffered row (call before the recording is flushed or disconnected)."""
        self.send()

    # -- message handlers -------------------------------------------------------------------

    def _on_vehicle(self, sysid: int, msgid: int, m: dict[str, Any], t_s: float) -> None:
        v = self._vehicles.get(sysid)
        if v is None:
            return
        if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self._on_position(sysid, m)
        elif msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self._on_heartbeat(sysid, v, m, t_s)
        elif msgid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            level = _severity_level(int(m["severity"]))
            for text in self._statustexts.feed(sysid, m["text"], m["id"], m["chunk_seq"]):
                self._event(t_s, f"uav {sysid}: {text}", level)
        elif msgid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            result = int(m["result"])
            if result not in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS):
                self._event(
                    t_s,
                    f"uav {sysid}: {_enum_name('MAV_CMD', m['command'])} rejected "
                    f"({_enum_name('MAV_RESULT', result)})",
                    "WARN",
                )
        elif msgid == mav.MAVLINK_MSG_ID_MISSION_ACK and int(m["type"]) != 0:
            self._event(
                t_s,
                f"uav {sysid}: mission rejected ({_enum_name('MAV_MISSION_RESULT', m['type'])})",
                "WARN",
            )

    def _on_position(self, sysid: int, m: dict[str, Any]) -> None:
        x, y, z = m["x"], m["y"], m["z"]
        if not plausible_position_m(x, y, z):
            self.stats.invalid_values += 1  # non-finite or far off: not a position
            return
        t_ms = int(m["time_boot_ms"])
        p = ned_to_enu(x, y, z)
        self.stats.positions += 1
        self._pose[sysid].extend((t_ms / 1000.0, *p))
        self._pending_rows += 1
        sample = self._sampler.add(sysid, t_ms / 1000.0, p)
        if sample is not None:
            self._on_fleet_sample(sample.t_s, sample.positions_enu_m)

    def _on_fleet_sample(self, t: float, positions: FloatArray) -> None:
        self.stats.fleet_samples += 1
        self._fleet_t.append(t)
        self._fleet_p.append(positions)
        self._pending_rows += 1
        opt = self.options
        trail = self._trail_points
        if not trail or t - trail[-1][0] >= opt.trail_step_s - 1e-9:
            trail.append((t, positions))
            while trail[0][0] < t - opt.trail_s:
                trail.popleft()
        if t >= self._next_trail_s and len(trail) >= 2:
            self._next_trail_s = t + opt.trail_period_s
            self._trail_t.append(t)
            self._trail.append(np.stack([p for _, p in trail], axis=1))

    def _on_heartbeat(self, sysid: int, v: _VehicleState, m: dict[str, Any], t_s: float) -> None:
        mode = int(m["custom_mode"])
        armed = bool(m["base_mode"] & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        status = int(m["system_status"])
        if not v.heard:
            v.heard = True
            self._event(
                t_s,
                f"uav {sysid}: heard, mode {px4_mode_name(mode)}, "
                f"{'armed' if armed else 'disarmed'}",
                "DEBUG",
            )
        else:
            if mode != v.custom_mode:
                self._event(
                    t_s,
                    f"uav {sysid}: mode {px4_mode_name(v.custom_mode)} -> {px4_mode_name(mode)}",
                    "INFO",
                )
            if armed != v.armed:
                self._event(t_s, f"uav {sysid}: {'armed' if armed else 'disarmed'}", "INFO")
        if status != v.system_status and status == mav.MAV_STATE_CRITICAL:
            self._event(t_s, f"uav {sysid}: system status CRITICAL (failsafe)", "CRITICAL")
        v.custom_mode, v.armed, v.system_status = mode, armed, status

    def _on_command(self, sysid: int, m: dict[str, Any], t_s: float) -> None:
        command = int(m["command"])
        if command == CMD_START_MISSION_AT:
            try:
                start = decode_start_at(m["param1"], m["param2"], m["param3"])
            except ValueError:
                return
            if math.isnan(self._mission_start_s):
                self._mission_start_s = start
                self._mission_end_s = start + self.plan.trajectory.duration_s
                self._event(t_s, f"ground station: common mission start at {start:.2f} s", "INFO")
            return
        self._event(
            t_s, f"ground station -> uav {sysid}: {_enum_name('MAV_CMD', command)}", "DEBUG"
        )

    def _on_world(self, data: bytes) -> None:
        try:
            doc = json.loads(data)
            t = float(doc["t_s"])
            people = [(float(p["x_m"]), float(p["y_m"]), 0.9) for p in doc.get("people", [])]
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError):
            self.stats.invalid_values += 1
            return
        if not (math.isfinite(t) and all(plausible_position_m(x, y, 0.0) for x, y, _ in people)):
            self.stats.invalid_values += 1
            return
        self._person_t.append(t)
        self._person.append(people)
        self._pending_rows += 1

    def _on_clock(self, data: bytes) -> None:
        try:
            tick = ClockTick.decode(data)
        except ClockMessageError:
            self.stats.invalid_values += 1
            return
        if not plausible_time_s(tick.t_s):  # NaN, negative, beyond the timeline
            self.stats.invalid_values += 1
            return
        if tick.stop:
            self._event(tick.t_s, f"simulation stopped at step {tick.step}", "INFO")
        elif tick.paused:
            self._event(tick.t_s, f"simulation paused after step {tick.step}", "DEBUG")

    def _event(self, t_s: float, text: str, level: str) -> None:
        self.stats.events += 1
        self._event_t.append(t_s)
        self._event_text.append(text)
        self._event_level.append(level)
        self._pending_rows += 1

    # -- output -----------------------------------------------------------------------------

    def send(self) -> None:
        """Send the buffered rows: one `rr.send_columns` per entity."""
        self._last_send_s = self._now_s
        if self._pending_rows == 0:
            return
        self.stats.batches += 1
        if self._enabled:
            self._send_columns()
        self._pending_rows = 0
        for s in self._sysids:
            self._pose[s].clear()
        for buf in (self._fleet_t, self._fleet_p, self._trail_t, self._trail, self._person_t,
                    self._person, self._event_t, self._event_text, self._event_level):  # fmt: skip
            buf.clear()

    def _send_columns(self) -> None:
        import rerun as rr

        rec = self.recording
        time_columns: dict[bytes, list[rr.TimeColumn]] = {}
        epoch_ns = self.options.epoch_ns

        def send(path: str, t: FloatArray, columns: Any) -> None:
            ns = np.round(t * 1e9).astype("timedelta64[ns]")
            indexes = time_columns.get(ns.tobytes())  # the vehicles share their time stamps
            if indexes is None:
                indexes = [rr.TimeColumn(TIMELINE, duration=ns)]
                if epoch_ns is not None:
                    utc = np.datetime64(epoch_ns, "ns") + ns
                    indexes.append(rr.TimeColumn(UTC_TIMELINE, timestamp=utc))
                time_columns[ns.tobytes()] = indexes
            rr.send_columns(path, indexes=indexes, columns=columns, recording=rec)
            self.stats.rows_sent += len(t)

        for s, flat in self._pose.items():
            if flat:
                rows = np.asarray(flat, dtype=np.float64).reshape(-1, 4)
                send(uav_pose_path(s), rows[:, 0], rr.Points3D.columns(positions=rows[:, 1:]))
        if self._fleet_t:
            t = np.asarray(self._fleet_t)
            p = np.stack(self._fleet_p)
            safety = self._safety.evaluate(t, p, (self._mission_start_s, self._mission_end_s))
            cfg = self._config
            for name, values in (
                ("lambda1", safety.lambda1),
                ("lambda2", safety.lambda2),
                ("lambda_min", np.full(len(t), cfg.lambda_min)),
                ("min_separation", safety.min_separation_m),
                ("two_epsilon", np.full(len(t), 2.0 * cfg.epsilon_m)),
                ("delta", np.full(len(t), cfg.delta_m)),
            ):
                send(f"{SAFETY}/{name}", t, rr.Scalars.columns(scalars=values))
            inside = safety.in_mission
            if inside.any():
                for i, s in enumerate(self._sysids):
                    send(
                        uav_deviation_path(s),
                        t[inside],
                        rr.Scalars.columns(scalars=safety.deviation_m[inside, i]),
                    )
            tri: Any = p[:, [0, 1, 2, 0], :]  # (T, 4, 3): one closed strip per row
            send(f"{SCENE}/triangle", t, rr.LineStrips3D.columns(strips=tri))
        if self._trail_t:
            shapes = {a.shape for a in self._trail}
            if len(shapes) == 1:  # the usual case: one (rows * N, K, 3) array
                strips: Any = np.concatenate(self._trail)
            else:
                strips = [strip for row in self._trail for strip in row]
            send(
                f"{SCENE}/trails",
                np.asarray(self._trail_t),
                rr.LineStrips3D.columns(strips=strips).partition([len(r) for r in self._trail]),
            )
        if self._person_t:
            points = np.asarray([p for row in self._person for p in row], dtype=np.float64)
            send(
                f"{SCENE}/person",
                np.asarray(self._person_t),
                rr.Points3D.columns(positions=points.reshape(-1, 3)).partition(
                    [len(r) for r in self._person]
                ),
            )
        if self._event_t:
            send(
                EVENTS,
                np.asarray(self._event_t),
                rr.TextLog.columns(text=self._event_text, level=self._event_level),
            )

    def _log_static(self) -> None:
        import rerun as rr

        rec = self.recording
        scenario = self.plan.scenario
        z = float(scenario.z_m)
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for s in self._sysids:
            leader = s in self._leaders
            rec.log(
                uav_pose_path(s),
                rr.Points3D.from_fields(
                    radii=[float(scenario.epsilon_m)],
                    colors=[LEADER_RGB if leader else FOLLOWER_RGB],
                    labels=[f"{'L' if leader else 'F'}{s}"],
                ),
                static=True,
            )
            rec.log(uav_deviation_path(s), rr.SeriesLines(names=[f"uav {s}"]), static=True)
        rec.log(
            f"{SCENE}/trails",
            rr.LineStrips3D.from_fields(radii=[0.05], colors=[(150, 150, 200)]),
            static=True,
        )
        rec.log(
            f"{SCENE}/triangle",
            rr.LineStrips3D.from_fields(radii=[0.08], colors=[LEADER_RGB]),
            static=True,
        )
        rec.log(
            f"{SCENE}/person",
            rr.Points3D.from_fields(radii=[0.6], colors=[PERSON_RGB], labels=["person"]),
            static=True,
        )
        wp = self.plan.trajectory.waypoints_xy_m
        rec.log(
            f"{SCENE}/plan",
            rr.LineStrips3D(
                [[(float(p[k, 0]), float(p[k, 1]), z) for p in wp] for k in range(3)],
                radii=0.04,
                colors=[(230, 150, 140)],
            ),
            static=True,
        )
        if scenario.zones:
            rec.log(
                f"{SCENE}/no_fly_zones",
                rr.LineStrips3D(zone_prism_strips(scenario.zones, z + ZONE_TOP_ABOVE_Z_M),
                                radii=0.08, colors=[ZONE_RGB]),
                static=True,
            )  # fmt: skip
        vertices, triangles, colors = presence_mesh(scenario, self.options.presence_cell_m)
        rec.log(
            PRESENCE,
            rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, vertex_colors=colors),
            static=True,
        )
        for name, rgb, label in (
            ("lambda1", (40, 130, 220), "lambda_1"),
            ("lambda2", (240, 140, 30), "lambda_2"),
            ("lambda_min", (200, 30, 30), "lambda_min"),
            ("min_separation", (40, 160, 80), "min separation (m)"),
            ("two_epsilon", (200, 30, 30), "2 epsilon (m)"),
            ("delta", (200, 30, 30), "delta (m)"),
        ):
            rec.log(f"{SAFETY}/{name}", rr.SeriesLines(colors=[rgb], names=[label]), static=True)
        rec.send_blueprint(fleet_blueprint(self.plan))


# ---- static geometry ------------------------------------------------------------------------


def zone_prism_strips(
    zones: tuple[FloatArray, ...], top_m: float
) -> list[list[tuple[float, float, float]]]:
    """Line strips of every zone's prism: bottom and top loops and the vertical edges."""
    strips: list[list[tuple[float, float, float]]] = []
    for zone in zones:
        xy = [(float(x), float(y)) for x, y in zone]
        loop = [*xy, xy[0]]
        strips.append([(x, y, 0.0) for x, y in loop])
        strips.append([(x, y, top_m) for x, y in loop])
        strips.extend([[(x, y, 0.0), (x, y, top_m)] for x, y in xy])
    return strips


def _presence_rgb(p: FloatArray) -> npt.NDArray[np.uint8]:
    """Pale ground (no presence) to red (Pr = 1)."""
    low = np.array([225.0, 230.0, 225.0])
    high = np.array([215.0, 30.0, 40.0])
    q = np.clip(p, 0.0, 1.0)[:, None] ** 0.7
    return np.asarray(np.round(low + (high - low) * q), dtype=np.uint8)


def presence_at_t0(field: PresenceField, x_m: FloatArray, y_m: FloatArray) -> FloatArray:
    """Pr(Human | r, t = 0) at points, in numpy: the formula of `ground_station.presence`
    (sum of compact Gaussian bumps, clipped to 1) without its compiled kernel, whose first
    call would cost the live view about a second of CPU (numba loading its cache)."""
    total = np.zeros(np.shape(x_m))
    for bump in field.bumps:
        cx, cy = bump.centre_at(0.0)
        s2 = ((x_m - cx) ** 2 + (y_m - cy) ** 2) / (bump.sigma_m * bump.sigma_m)
        sc2 = bump.cutoff_sigmas**2
        floor = math.exp(-0.5 * sc2)
        inside = s2 < sc2
        total[inside] += bump.peak * (np.exp(-0.5 * s2[inside]) - floor) / (1.0 - floor)
    return np.minimum(total, 1.0)


def presence_mesh(
    scenario: Scenario, cell_m: float, margin_m: float = 5.0, max_cells: int = 200
) -> tuple[FloatArray, npt.NDArray[np.uint32], npt.NDArray[np.uint8]]:
    """(vertices (V, 3), triangles (T, 3), colours (V, 3)) of a ground grid coloured by the
    presence field at t = 0 over the planner's bounds (plus a margin)."""
    b = scenario.bounds
    x0, x1 = b.x_min_m - margin_m, b.x_max_m + margin_m
    y0, y1 = b.y_min_m - margin_m, b.y_max_m + margin_m
    nx = int(min(max_cells, max(2, math.ceil((x1 - x0) / cell_m))))
    ny = int(min(max_cells, max(2, math.ceil((y1 - y0) / cell_m))))
    xs, ys = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1))
    pr = presence_at_t0(scenario.presence, xs.ravel(), ys.ravel())
    vertices = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, -0.02)])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b_, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    triangles = np.concatenate(
        [np.stack([a, b_, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    ).astype(np.uint32)
    return vertices, triangles, _presence_rgb(pr)


# ---- blueprint ------------------------------------------------------------------------------


def scene_contents(sysids: tuple[int, ...]) -> list[str]:
    """The entities of the spatial views."""
    return [
        *(f"+ /{uav_pose_path(s)}" for s in sysids),
        f"+ /{SCENE}/**",
        f"+ /{PRESENCE}",
    ]


def fleet_blueprint(plan: ViewPlan) -> rrb.Blueprint:
    """Top-down and 3-D views of the world, the safety plots and the event log."""
    import rerun.blueprint as rrb

    b = plan.scenario.bounds
    cx, cy = (b.x_min_m + b.x_max_m) / 2.0, (b.y_min_m + b.y_max_m) / 2.0
    span = max(b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m, 10.0)
    z = float(plan.scenario.z_m)
    contents = scene_contents(plan.sysids)
    top = rrb.Spatial3DView(
        name="top-down",
        origin="/",
        contents=contents,
        eye_controls=rrb.EyeControls3D(
            position=(cx, cy - 0.01 * span, 1.05 * span), look_target=(cx, cy, 0.0),
            eye_up=(0.0, 0.0, 1.0),
        ),
    )  # fmt: skip
    world = rrb.Spatial3DView(
        name="world 3-D",
        origin="/",
        contents=contents,
        eye_controls=rrb.EyeControls3D(
            position=(cx - 0.6 * span, cy - 0.9 * span, z + 0.6 * span),
            look_target=(cx, cy, z / 2.0), eye_up=(0.0, 0.0, 1.0),
        ),
    )  # fmt: skip
    lam = rrb.TimeSeriesView(
        name="lambda (deformation)",
        origin=f"/{SAFETY}",
        contents=[f"+ $origin/{n}" for n in ("lambda1", "lambda2", "lambda_min")],
    )
    dev = rrb.TimeSeriesView(
        name="deviation (m)",
        origin="/",
        contents=[*(f"+ /{uav_deviation_path(s)}" for s in plan.sysids), f"+ /{SAFETY}/delta"],
    )
    sep = rrb.TimeSeriesView(
        name="min separation (m)",
        origin=f"/{SAFETY}",
        contents=["+ $origin/min_separation", "+ $origin/two_epsilon"],
    )
    log = rrb.TextLogView(name="events", origin=f"/{EVENTS}")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(top, world),
            rrb.Vertical(lam, dev, sep, log),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


# ---- recordings and sinks -------------------------------------------------------------------


@dataclass(frozen=True)
class RerunSink:
    """Where a recording goes: spawn a viewer, connect to one (URL), save a file, or off."""

    mode: str
    target: str | None = None


def parse_rerun_sink(words: list[str], option: str = "--rerun") -> RerunSink:
    """`spawn`, `connect [URL]`, `save FILE` or `off`; ViewInputError naming the option."""
    if not words:
        raise ViewInputError(f"{option}: expected spawn, connect [URL], save FILE or off")
    mode, rest = words[0], words[1:]
    if mode in ("spawn", "off") and not rest:
        return RerunSink(mode)
    if mode == "connect" and len(rest) <= 1:
        return RerunSink(mode, rest[0] if rest else None)
    if mode == "save" and len(rest) == 1:
        return RerunSink(mode, rest[0])
    raise ViewInputError(
        f"{option}: expected spawn, connect [URL], save FILE or off (got {' '.join(words)!r})"
    )


RERUN_MODES = ("spawn", "connect", "save", "off")
"""The words of `--rerun MODE`; connect's URL and save's FILE are `--rerun-target`."""


def add_rerun_arguments(parser: Any, default: str | None, what: str) -> None:
    """`--rerun MODE` (one word, so that it never swallows a positional argument) and
    `--rerun-target URL|FILE`, of `sim run`, `sim record` and `sim view`."""
    parser.add_argument("--rerun", choices=RERUN_MODES, default=default, metavar="MODE",
                        help=f"{what}: spawn | connect | save | off")  # fmt: skip
    parser.add_argument("--rerun-target", metavar="URL|FILE",
                        help="with --rerun connect: the viewer's URL (default: rerun's "
                        "local one); with --rerun save: the .rrd file")  # fmt: skip


def rerun_words(
    mode: str | None, target: str | None, *, save_needs_target: bool = True
) -> list[str] | None:
    """The sink words (`parse_rerun_sink`) of `--rerun MODE --rerun-target X`; None without
    a mode. ViewInputError for a target the mode does not take, or save without its file
    (unless save_needs_target is False: `sim run` saves DIR/run.rrd)."""
    if target is not None and mode not in ("connect", "save"):
        raise ViewInputError(
            f"--rerun-target: only with --rerun connect or save (got --rerun {mode or 'unset'} "
            f"--rerun-target {target})"
        )
    if mode == "save" and target is None and save_needs_target:
        raise ViewInputError("--rerun save: needs --rerun-target FILE.rrd (got none)")
    if mode is None:
        return None
    return [mode] if target is None else [mode, target]


def rerun_argv(words: Sequence[str]) -> list[str]:
    """The `--rerun MODE [--rerun-target X]` options of sink words (for a child process)."""
    return ["--rerun", words[0], *(["--rerun-target", words[1]] if len(words) > 1 else [])]


def run_folder_sink(words: Sequence[str], run_dir: Path) -> tuple[str, ...] | None:
    """`sim run --rerun` words for a run folder: `save` alone saves run_dir/run.rrd, `off` (or
    nothing) is None, anything else is passed on as given."""
    resolved = list(words)
    if resolved == ["save"]:
        resolved = ["save", str(run_dir / "run.rrd")]
    if not resolved or resolved[0] == "off":
        return None
    return tuple(resolved)


class RerunSpawnError(ViewInputError):
    """`--rerun spawn` where no viewer can be spawned (no display, no rerun executable)."""


HEADLESS_RECIPE = (
    "run `rerun --web-viewer` (it prints the URL to open in a browser) and use --rerun "
    "connect, or --rerun save --rerun-target FILE.rrd"
)


def has_display(environ: Mapping[str, str] | None = None) -> bool:
    """Whether a native viewer window can open: on Linux and the other X11/Wayland systems,
    DISPLAY or WAYLAND_DISPLAY set; macOS and Windows always have one."""
    if sys.platform == "darwin" or sys.platform.startswith("win"):
        return True
    env = os.environ if environ is None else environ
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def rerun_executable() -> Path | None:
    """The rerun viewer beside the running interpreter (Path(sys.executable).with_name:
    the venv's own, so that an unactivated venv works), else the first on PATH; None."""
    beside = Path(sys.executable).with_name("rerun.exe" if os.name == "nt" else "rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("rerun")
    return None if found is None else Path(found)


def check_spawn(option: str = "--rerun spawn") -> Path:
    """The rerun executable a spawn would start; RerunSpawnError (one line: the cause and the
    web-viewer recipe; exit 2) on a headless host or without one."""
    if not has_display():
        raise RerunSpawnError(
            f"{option}: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are "
            f"unset); on a headless host {HEADLESS_RECIPE}"
        )
    exe = rerun_executable()
    if exe is None:
        raise RerunSpawnError(
            f"{option}: no rerun executable beside {sys.executable} nor on PATH (install "
            f"rerun-sdk), or {HEADLESS_RECIPE}"
        )
    return exe


def open_recording(sink: RerunSink, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream with its sink attached (before anything is logged); `spawn` starts
    the viewer beside the interpreter (`check_spawn`: RerunSpawnError where none can)."""
    import rerun as rr

    exe = check_spawn() if sink.mode == "spawn" else None

    rec = rr.RecordingStream(
        APPLICATION_ID, recording_id=recording_id, default_enabled=sink.mode != "off"
    )
    if sink.mode == "save":
        assert sink.target is not None
        rec.save(sink.target)
    elif sink.mode == "connect":
        rec.connect_grpc(sink.target)
    elif sink.mode == "spawn":
        rr.spawn(executable_path=str(exe), recording=rec)
    return rec


def rr_enabled(rec: rr.RecordingStream) -> bool:
    """Whether the recording logs anything (`--rerun off` makes a disabled one)."""
    import rerun as rr

    return bool(rr.is_enabled(rec))


def close_recording(rec: rr.RecordingStream) -> None:
    """Flush everything to the sink and detach it (a saved file is then complete)."""
    if rr_enabled(rec):
        rec.flush()
        rec.disconnect()
