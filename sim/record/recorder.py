"""The recorder (`python -m sim record`): every bus sample into one MCAP, raw and decoded.

    python -m sim record --connect EP --out FILE.mcap [--plan plan.json] [--scenario S.toml]
        [--epoch-ns NS]

It subscribes `cdf/**` on the fleet's router and writes

- every sample **raw**, on a channel named by its key (`sim.record.topics`: MAVLink bytes unchanged,
  clock ticks, world JSON; the lockstep control keys `cdf/sim/done/*`, start, pause, stop are
  kept too, encoding `cdf.clock`), log_time = the run's epoch + the simulated time (ns) the
  vehicle attached to its sample (`fleet_wire.bus`), or that of the last clock tick seen for
  samples without one, publish_time = wall time at arrival (ns since the Unix epoch);
- the **decoded** channels of `sim.record.topics` (poses, attitudes, setpoints, STATUSTEXT events
  from the vehicles' frames; with a plan also deviations, fleet safety, the scene and the
  presence grid), computed here from the frames with the wire-layout decoder (the message id
  read from the MAVLink 2 header, only the wanted payloads unpacked with `struct`): pymavlink's
  Python parser per frame would not keep up with 18 vehicles at 10x real time;
- attachments `plan.json` and `scenario.toml` (when given) and a metadata record `run`
  (with `epoch_ns`, the run's epoch: `sim.record.mcap_io`, "Time base");
- with the fleet key (`--key-file`), every vehicle-key frame judged on the signing bus rule
  (`sim.bus.verdicts`): the raw channels keep every sample, the refused frames are named on
  `cdf/signing/rejected` just before their sample, and the decoded channels and the live
  view see the vehicles' and the ground station's own frames only.

The epoch (UTC wall ns at the start of the run) is decided once per run, by `sim run` (the
launcher, for every record segment) or the in-process run, and given with `--epoch-ns`; a
recorder started by hand without it takes its own start time. Every log time is epoch +
simulated ns, so viewers show real dates and the files of a run share one timeline; a reader
subtracts the recorded epoch to get simulated time back.

While it runs the file is `FILE.mcap.part`, flushed in complete chunks at least once a wall
second (`sim.record.mcap_io`; a killed recorder's `.part` file is read back by
`sim.record.mcap_io.read_messages`). It ends after the world's stop tick, once nothing has arrived
for half a second (`--keep-running`: only on a signal), or on SIGTERM/SIGINT: it closes its
subscriptions, drains what had arrived, writes the summary and renames the file to FILE.mcap
(exit 0). Unless `--keep-running`, it holds an observer token on the bus while it runs: the
world (the router) waits for it to leave, so that what is still queued for it is not lost.
It prints one `record ready: ...` line once subscribed and one line of counts at the end.
With `--bus-auth-stdin` it logs in with the observer credentials it reads on stdin
(`fleet_wire.bus_access`) and its token is `cdf/sim/observer/<user name>`.

`FlightRecorder` is the pure core (samples in, MCAP messages out; no sockets, no clock of its
own); `run_recorder` is the shell.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import foxglove.messages as fm

from fleet_wire.bus import RECORDER_ROLE, decode_sent_time_ns, observer_key
from fleet_wire.bus_access import (
    OBSERVER,
    BusAccessError,
    BusCredentials,
    client_auth_config,
    read_role_credentials,
)
from fleet_wire.clock import ClockMessageError, ClockTick
from fleet_wire.decoder import DecodeCounts, WireDecoder
from fleet_wire.frames import ned_to_enu, plausible_position_m, plausible_time_s
from fleet_wire.mavlink import CMD_START_MISSION_AT, StatustextAssembler, decode_start_at
from fleet_wire.readiness import ready_line
from ground_station.fleet.missions import LEADER_SYSIDS
from ground_station.fleet_sampling import FleetSampler
from sim.bus.session import StopDrain
from sim.bus.verdicts import (
    VERDICT_SCHEMA,
    VERDICT_TOPIC,
    SampleVerifier,
    redact_sample,
    verdict_json,
)
from sim.errors import SimError
from sim.record import topics as tp
from sim.record.mcap_io import EPOCH_KEY, RecordWriter, WriterConfig

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from fleet_wire.signing import SigningKey, VerifierCounts
    from ground_station.monitor import FleetMonitor, MonitorConfig
    from ground_station.scenario import Scenario
    from ground_station.trajectory import LeaderTrajectory

SUBSCRIBE_KEY = "cdf/**"
SCENE_PERIOD_S = 0.1
PRESENCE_PERIOD_S = 1.0
MAX_GRID_CELLS_PER_SIDE = 100
_NS = 1_000_000_000

# ---- decoded messages (fleet_wire.decoder: the dialect's wire layouts, fields in wire order) ---

_ID_ATTITUDE = 30
_ID_LOCAL_POSITION_NED = 32
_ID_GLOBAL_POSITION_INT = 33
_ID_POSITION_TARGET_LOCAL_NED = 85
_ID_STATUSTEXT = 253
_ID_COMMAND_LONG = 76
_ID_COMMAND_INT = 75
_WANTED_OUT = frozenset(
    {
        _ID_ATTITUDE,
        _ID_LOCAL_POSITION_NED,
        _ID_POSITION_TARGET_LOCAL_NED,
        _ID_STATUSTEXT,
        _ID_GLOBAL_POSITION_INT,
    }
)
"""GLOBAL_POSITION_INT is not decoded into a channel: its time_boot_ms only updates the
vehicle's last known time (what STATUSTEXT, which has none, is stamped with)."""
_WANTED_IN = frozenset({_ID_COMMAND_LONG, _ID_COMMAND_INT})
_LOG_LEVEL = {0: fm.LogLevel.Fatal, 1: fm.LogLevel.Fatal, 2: fm.LogLevel.Fatal,
              3: fm.LogLevel.Error, 4: fm.LogLevel.Warning, 5: fm.LogLevel.Info,
              6: fm.LogLevel.Info, 7: fm.LogLevel.Debug}  # fmt: skip
"""MAV_SEVERITY -> foxglove.Log level (EMERGENCY..CRITICAL: FATAL, ERROR, WARNING, NOTICE and
INFO: INFO, DEBUG)."""


class RecordError(SimError):
    """A recorder set-up that cannot run (bad plan, unwritable output...)."""


@dataclass(frozen=True)
class RunContext:
    """What the recorder knows about the run besides the bus: the plan and its scenario.

    monitor: the safety monitor's configuration (sysids leaders first, alphas, zones, bounds);
    plan_json / scenario_toml: the files' bytes, attached verbatim.
    """

    scenario: Scenario
    trajectory: LeaderTrajectory
    monitor: MonitorConfig
    plan_json: bytes
    scenario_toml: bytes | None = None


def load_context(plan_path: str | None, scenario_path: str | None) -> RunContext | None:
    """The run context of a plan file (and the scenario TOML text, attached if given)."""
    toml = None
    if scenario_path is not None:
        try:
            toml = Path(scenario_path).read_bytes()
        except OSError as exc:
            raise RecordError(f"--scenario {scenario_path}: {exc.strerror or exc}") from exc
    if plan_path is None:
        if toml is not None:
            raise RecordError(f"--scenario {scenario_path}: needs --plan (the plan it flies)")
        return None
    from ground_station.errors import GroundStationError
    from ground_station.fleet.missions import monitor_config
    from ground_station.plan_io import load_plan, plan_alphas

    try:
        scenario, trajectory, _ = load_plan(plan_path)
        data = Path(plan_path).read_bytes()
    except (GroundStationError, OSError) as exc:
        raise RecordError(f"--plan {plan_path}: {' '.join(str(exc).split())}") from exc
    return RunContext(
        scenario=scenario,
        trajectory=trajectory,
        monitor=monitor_config(scenario, plan_alphas(scenario)),
        plan_json=data,
        scenario_toml=toml,
    )


# ---- the pure core -------------------------------------------------------------------------


@dataclass
class StreamStats:
    """Frames of one MAVLink sender (direction, sysid, compid) and the sequence numbers it
    skipped. A sender numbers its frames in one sequence whatever key they travel on (a ground
    station's frames to 18 vehicles share one), so streams are keyed by sender, not by key."""

    frames: int = 0
    last_seq: int = -1
    gaps: int = 0


@dataclass
class RecorderCounts:
    samples: int = 0
    bytes: int = 0
    frames: int = 0
    decoded: int = 0
    sequence_gaps: int = 0
    invalid_fields: int = 0
    """Valid frames whose values were not (a non-finite or far-off position or attitude):
    kept raw, not decoded."""
    streams: dict[tuple[bool, int, int], StreamStats] = field(default_factory=dict)
    """(sent by a vehicle: out key, sysid, compid) -> stats."""

    wire: DecodeCounts = field(default_factory=DecodeCounts)
    """The decoder's counts (valid frames, invalid candidates by cause, skipped bytes)."""
    invalid_ticks: int = 0
    """Samples on the clock key that are not a valid tick."""
    internal_errors: int = 0
    """Samples whose processing raised (a bug: the first traceback is printed)."""
    signing: VerifierCounts | None = None
    """With the fleet key: the vehicle-key frames judged, by verdict (None: no key)."""

    @property
    def refused_by_signing(self) -> int:
        return 0 if self.signing is None else self.signing.rejected

    @property
    def dropped(self) -> int:
        """Inputs dropped as invalid, every cause: bad frames, bad values, bad ticks."""
        return self.wire.invalid + self.invalid_fields + self.invalid_ticks

    def line(self) -> str:
        return (
            f"{self.samples} samples ({self.bytes} bytes), {self.frames} MAVLink frames in "
            f"{len(self.streams)} streams ({self.sequence_gaps} sequence gaps), "
            f"{self.decoded} decoded messages; dropped {self.dropped} invalid inputs "
            f"({self.wire.invalid} frames, {self.wire.skipped_bytes} bytes skipped, "
            f"{self.invalid_fields} values, {self.invalid_ticks} ticks), "
            f"{self.internal_errors} internal errors"
            + (
                ""
                if self.signing is None
                else f"; signing: {self.signing.by_verdict['ok']} frames verified, "
                f"{self.signing.rejected} refused (kept raw only)"
            )
        )


def _utc_text(epoch_ns: int) -> str:
    """ISO 8601 UTC text of ns since the Unix epoch (the `epoch_utc` metadata, for people)."""
    import datetime as dt

    t = dt.datetime.fromtimestamp(epoch_ns // _NS, dt.UTC)
    return f"{t:%Y-%m-%dT%H:%M:%S}.{epoch_ns % _NS:09d}Z"


def _stamp(t_ms: int) -> dict[str, int]:
    return {"sec": t_ms // 1000, "nsec": (t_ms % 1000) * 1_000_000}


def _stamp_s(t_s: float) -> dict[str, int]:
    ns = round(t_s * _NS)
    return {"sec": ns // _NS, "nsec": ns % _NS}


def _timestamp_s(t_s: float) -> fm.Timestamp:
    ns = round(t_s * _NS)
    return fm.Timestamp(ns // _NS, ns % _NS)


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _enu_yaw(yaw_ned_rad: float) -> float:
    heading = math.pi / 2.0 - yaw_ned_rad
    return math.atan2(math.sin(heading), math.cos(heading))


def quaternion_xyzw(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, ...]:
    """(x, y, z, w) of the rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _pose_pb(t_ms: int, p: Sequence[float], q: Sequence[float]) -> bytes:
    """foxglove.PoseInFrame, protobuf (the recorder's hottest path)."""
    x, y, z = p
    qx, qy, qz, qw = q
    return fm.PoseInFrame(
        timestamp=fm.Timestamp(t_ms // 1000, (t_ms % 1000) * 1_000_000),
        frame_id=tp.WORLD_FRAME,
        pose=fm.Pose(
            position=fm.Vector3(x=x, y=y, z=z),
            orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw),
        ),
    ).encode()


def _dumps(doc: Any) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def _point(x: float, y: float, z: float) -> fm.Point3:
    return fm.Point3(x=x, y=y, z=z)


def _color(r: float, g: float, b: float, a: float) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def _at(x: float, y: float, z: float) -> fm.Pose:
    """The pose at (x, y, z) with the identity orientation."""
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(w=1.0))


_IDENTITY_POSE = _at(0.0, 0.0, 0.0)
_LEADERS_RGBA = (0.1, 0.4, 1.0, 1.0)
_NFZ_RGBA = (1.0, 0.1, 0.1, 1.0)
_NFZ_FILL = _color(1.0, 0.1, 0.1, 0.3)
_PERSON_COLOR = _color(1.0, 0.8, 0.0, 0.8)


def _line(points: list[fm.Point3], rgba: tuple[float, float, float, float]) -> fm.LinePrimitive:
    return fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineLoop,
        pose=_IDENTITY_POSE,
        thickness=0.1,
        points=points,
        color=_color(*rgba),
    )


class FlightRecorder:
    """Bus samples in, raw and decoded MCAP messages out (see the module docstring).

    `on_sample(key, data, wall_ns)` for every sample in arrival order; `idle(wall_ns)` when
    nothing arrives (keeps the once-a-second flush); `finish()` at the end.
    """

    def __init__(
        self,
        writer: RecordWriter,
        context: RunContext | None = None,
        key: SigningKey | None = None,
        epoch_ns: int = 0,
    ) -> None:
        if epoch_ns < 0:
            raise RecordError(f"epoch_ns: must be >= 0 ns since the Unix epoch (got {epoch_ns})")
        self.writer = writer
        self.epoch_ns = epoch_ns
        """The run's epoch (UTC ns): every log_time is epoch_ns + simulated ns (0: simulated
        time alone, the pure core's default)."""
        self.context = context
        self.counts = RecorderCounts()
        self.verifier = None if key is None else SampleVerifier(key)
        """With the fleet key: judges each vehicle-key sample (`sim.bus.verdicts`)."""
        if self.verifier is not None:
            self.counts.signing = self.verifier.counts
        self.view_data = b""
        """What the live view is fed of the last sample: the sample itself, or with a key
        (vehicle keys) its accepted whole frames."""
        self.t_ns = 0
        self.t_s = 0.0
        self.stop_seen = False
        self._decoder = WireDecoder()  # per key: validated frames, partial ones held
        self.counts.wire = self._decoder.counts
        self._statustexts = StatustextAssembler()
        self._attitude: dict[int, tuple[float, float, float]] = {}
        self._positions: dict[int, tuple[float, float, float]] = {}
        self._people: list[tuple[float, float]] = []
        self._vehicle_t_ms: dict[int, int] = {}
        self._leader_sampler = FleetSampler(LEADER_SYSIDS)
        self._scene_from_leaders = False
        self._next_scene_s = 0.0
        self._next_presence_s = 0.0
        self._presence_done = False
        self._mission_start_s = math.nan
        self._monitor: FleetMonitor | None = None
        self._leaders: tuple[int, ...] = LEADER_SYSIDS
        self._bump_sizes_m: list[float] = []
        self._zones: list[tuple[str, dict[str, Any]]] | None = None
        if context is not None:
            from ground_station.monitor import FleetMonitor

            self._monitor = FleetMonitor(context.monitor, context.trajectory)
            self._leaders = context.monitor.sysids[:3]
            self._leader_sampler = FleetSampler(self._leaders)
            self._bump_sizes_m = [
                2.0 * b.sigma_m for b in context.scenario.presence.bumps if b.moving
            ]

    # ---- set-up ----------------------------------------------------------------------------

    def write_header(self, wall_ns: int) -> None:
        """Attachments and the `run` metadata record (call once, first)."""
        ctx = self.context
        meta = {
            "clock": f"log_time: {EPOCH_KEY} + simulated ns since the run's start (a vehicle "
            "sample's attached send time, else the last cdf/sim/clock tick); "
            "publish_time: wall ns since the Unix epoch at arrival",
            EPOCH_KEY: str(self.epoch_ns),
            "epoch_utc": _utc_text(self.epoch_ns),
            "frame": "world: x east, y north, z up (m from the fleet's home)",
        }
        if self.verifier is not None:
            meta["signing"] = f"key {self.verifier.key_id}: refused frames on {VERDICT_TOPIC}"
        if ctx is not None:
            sc = ctx.scenario
            self.writer.attach("plan.json", "application/json", ctx.plan_json, 0, wall_ns)
            if ctx.scenario_toml is not None:
                self.writer.attach(
                    "scenario.toml", "application/toml", ctx.scenario_toml, 0, wall_ns
                )
            meta |= {
                "scenario": sc.name,
                "sysids": ",".join(str(s) for s in ctx.monitor.sysids),
                "epsilon_m": repr(sc.epsilon_m),
                "delta_m": repr(sc.delta_m),
                "lambda_min": repr(ctx.monitor.lambda_min),
                "z_m": repr(sc.z_m),
            }
        self.writer.metadata("run", meta)

    def _emit(self, topic: str, data: bytes, wall_ns: int, log_time_ns: int | None = None) -> None:
        w = self.writer
        if not w.has_channel(topic):
            w.declare(tp.decoded_channel(topic))
        sim_ns = self.t_ns if log_time_ns is None else log_time_ns
        w.write(topic, self.epoch_ns + sim_ns, wall_ns, data)
        self.counts.decoded += 1

    # ---- samples ---------------------------------------------------------------------------

    def idle(self, wall_ns: int) -> None:
        self.writer.maybe_flush(wall_ns)

    def on_sample(self, key: str, data: bytes, wall_ns: int, sent_t_ns: int | None = None) -> int:
        """One bus sample (any key under cdf/), in arrival order; returns its simulated time
        (ns; its log_time is epoch_ns + that).

        sent_t_ns: the simulated time (ns) at which the sender sent it (a vehicle sample's
        attachment, `fleet_wire.bus.decode_sent_time_ns`); the raw channel's log_time. Without
        one (ground station, clock, world) the sample is stamped with the last tick's time.
        `stop_seen` turns True with the world's stop tick.
        """
        c = self.counts
        c.samples += 1
        c.bytes += len(data)
        is_clock = key == tp.CLOCK_TOPIC
        if is_clock:
            try:
                tick = ClockTick.decode(data)
            except ClockMessageError:
                tick = None
            if tick is not None and not plausible_time_s(tick.t_s):
                tick = None  # NaN, negative or beyond what an MCAP log time holds
            if tick is None:
                c.invalid_ticks += 1
            else:
                self.t_s = tick.t_s
                self.t_ns = round(tick.t_s * _NS)
                self.stop_seen = self.stop_seen or tick.stop
        w = self.writer
        if not w.has_channel(key):
            spec = tp.raw_channel(key)
            if spec.message_encoding == tp.RAW_ENCODING and not key.startswith("cdf/mav/"):
                spec = tp.ChannelSpec(key, tp.CLOCK_ENCODING)
            w.declare(spec)
        log_ns = self.t_ns if sent_t_ns is None else sent_t_ns  # simulated
        log_time = self.epoch_ns + log_ns
        self.view_data = data
        verdict = None if self.verifier is None else self.verifier.judge(key, data)
        if verdict is not None:
            if verdict.rejected:  # named just before the sample it judges
                if not w.has_channel(VERDICT_TOPIC):
                    w.declare(
                        tp.ChannelSpec(
                            VERDICT_TOPIC, tp.JSON_ENCODING, "cdf.SigningVerdict", VERDICT_SCHEMA
                        )
                    )
                w.write(VERDICT_TOPIC, log_time, wall_ns, verdict_json(key, log_ns, verdict))
            self.view_data = verdict.genuine
        is_mav = key.startswith("cdf/mav/")
        if is_mav and key.endswith("/in"):  # the ground station's SETUP_SIGNING goes in only:
            # judged as it came; written (and shown) without a rotation's new key
            data = redact_sample(data)
            self.view_data = redact_sample(self.view_data)
        w.write(key, log_time, wall_ns, data)
        if is_mav:
            self._on_frames(key, self.view_data, wall_ns)
        elif key == tp.WORLD_TOPIC:
            self._on_world(data)
        elif is_clock:
            self._on_time(wall_ns)
        return log_ns

    def _on_world(self, data: bytes) -> None:
        try:
            doc = json.loads(data)
            people = [(float(p["x_m"]), float(p["y_m"])) for p in doc["people"]]
        except (ValueError, KeyError, TypeError, RecursionError):
            self.counts.invalid_fields += 1
            return
        if not all(plausible_position_m(x, y, 0.0) for x, y in people):
            self.counts.invalid_fields += 1
            return
        self._people = people

    def _on_frames(self, key: str, data: bytes, wall_ns: int) -> None:
        parts = key.split("/")
        if len(parts) != 4:
            return
        out = parts[3] == "out"
        wanted = _WANTED_OUT if out else _WANTED_IN
        _, frames = self._decoder.frames(key, data, wanted)
        counts = self.counts
        streams = counts.streams
        for f in frames:
            sysid = f.system_id
            skey = (out, sysid, f.component_id)
            seq = f.seq
            st = streams.get(skey)
            if st is None:
                st = streams[skey] = StreamStats()
            elif (step := (seq - st.last_seq) & 0xFF) > 1:
                # 0: the same frame again (a ground station's broadcast goes to every
                # vehicle's in key), 1: the next one; more: frames the recorder never saw
                st.gaps += step - 1
                counts.sequence_gaps += step - 1
            st.last_seq = seq
            st.frames += 1
            counts.frames += 1
            fields = f.fields
            if fields is None:
                continue
            if out:
                self._on_vehicle(sysid, f.message_id, fields, wall_ns)
            else:
                self._on_command(f.message_id, fields)

    def _on_command(self, msgid: int, f: tuple[Any, ...]) -> None:
        command = f[7]  # COMMAND_LONG and COMMAND_INT: the command follows 7 param slots
        if command != CMD_START_MISSION_AT or not math.isnan(self._mission_start_s):
            return
        try:
            start = decode_start_at(f[0], f[1], f[2])
        except ValueError:
            return
        self._mission_start_s = start
        if self._monitor is not None:
            self._monitor.set_mission_window(start)

    def _on_vehicle(self, sysid: int, msgid: int, f: tuple[Any, ...], wall_ns: int) -> None:
        if msgid == _ID_LOCAL_POSITION_NED:
            if not plausible_position_m(f[1], f[2], f[3]):
                self.counts.invalid_fields += 1
                return
            t_ms = self._vehicle_t_ms[sysid] = f[0]
            p = ned_to_enu(f[1], f[2], f[3])
            self._positions[sysid] = p
            if sysid in self._leaders:
                self._on_leader_position(sysid, t_ms, p, wall_ns)
            roll, pitch, yaw = self._attitude.get(sysid, (0.0, 0.0, 0.0))
            q = quaternion_xyzw(roll, pitch, yaw)
            self._emit(tp.pose_topic(sysid), _pose_pb(t_ms, p, q), wall_ns, t_ms * 1_000_000)
            if self._monitor is not None:
                self._on_position(sysid, t_ms / 1000.0, p, wall_ns)
        elif msgid == _ID_GLOBAL_POSITION_INT:
            self._vehicle_t_ms[sysid] = f[0]
        elif msgid == _ID_ATTITUDE:
            if not (math.isfinite(f[1]) and math.isfinite(f[2]) and math.isfinite(f[3])):
                self.counts.invalid_fields += 1
                return
            self._vehicle_t_ms[sysid] = f[0]
            att = (f[1], -f[2], _enu_yaw(f[3]))  # FRD/NED -> the paper's FLU/ENU angles
            self._attitude[sysid] = att
            doc = {"timestamp": _stamp(f[0]), "roll_rad": att[0], "pitch_rad": att[1],
                   "yaw_rad": att[2]}  # fmt: skip
            self._emit(tp.attitude_topic(sysid), _dumps(doc), wall_ns, f[0] * 1_000_000)
        elif msgid == _ID_POSITION_TARGET_LOCAL_NED:
            t_ms = self._vehicle_t_ms[sysid] = f[0]
            p = ned_to_enu(f[1], f[2], f[3])
            v = ned_to_enu(f[4], f[5], f[6])
            a = ned_to_enu(f[7], f[8], f[9])
            yaw = _enu_yaw(f[10]) if math.isfinite(f[10]) else 0.0
            if all(math.isfinite(x) for x in p):
                q = quaternion_xyzw(0.0, 0.0, yaw)
                self._emit(
                    tp.setpoint_topic(sysid), _pose_pb(t_ms, p, q), wall_ns, t_ms * 1_000_000
                )
            doc = {
                "timestamp": _stamp(t_ms),
                "position_m": dict(zip("xyz", map(_num, p), strict=True)),
                "velocity_m_s": dict(zip("xyz", map(_num, v), strict=True)),
                "accel_m_s2": dict(zip("xyz", map(_num, a), strict=True)),
                "yaw_rad": yaw,
            }
            self._emit(tp.setpoint_full_topic(sysid), _dumps(doc), wall_ns, t_ms * 1_000_000)
        elif msgid == _ID_STATUSTEXT:
            # STATUSTEXT has no time: that of the vehicle's last time-stamped message before
            # it on its key (same publisher, same key: the same in every run); before any,
            # the last tick's (which may depend on arrival order, see sim.record.topics)
            t_ms = self._vehicle_t_ms.get(sysid, round(self.t_s * 1000))
            for text in self._statustexts.feed(sysid, f[1], f[2], f[3]):  # chunks joined
                log = fm.Log(
                    timestamp=fm.Timestamp(t_ms // 1000, (t_ms % 1000) * 1_000_000),
                    level=_LOG_LEVEL.get(f[0], fm.LogLevel.Unknown),
                    message=text,
                    name=str(sysid),
                )
                self._emit(tp.EVENTS_TOPIC, log.encode(), wall_ns, t_ms * 1_000_000)

    def _on_leader_position(
        self, sysid: int, t_ms: int, p: tuple[float, float, float], wall_ns: int
    ) -> None:
        """The scene follows the leaders' reports: one per SCENE_PERIOD_S of their time stamps
        (a complete triangle of one time stamp, grouped by `FleetSampler`), so that it is the
        same in every run."""
        sample = self._leader_sampler.add(sysid, t_ms / 1000.0, p)
        if sample is None:
            return
        t_s = sample.t_s
        self._scene_from_leaders = True
        if t_s + 1e-9 >= self._next_scene_s:
            self._next_scene_s = (math.floor(t_s / SCENE_PERIOD_S + 1e-6) + 1) * SCENE_PERIOD_S
            triangle = [(float(x), float(y), float(z)) for x, y, z in sample.positions_enu_m]
            scene = self.scene(t_s, triangle).encode()
            self._emit(tp.SCENE_TOPIC, scene, wall_ns, t_ms * 1_000_000)

    def _on_position(
        self, sysid: int, t_s: float, p: tuple[float, float, float], wall_ns: int
    ) -> None:
        monitor = self._monitor
        assert monitor is not None and self.context is not None
        if not monitor.add_position(sysid, t_s, p):
            return
        st = monitor.status
        cfg = self.context.monitor
        stamp = _stamp_s(t_s)
        doc = {
            "timestamp": stamp,
            "min_separation_m": st.min_separation_m,
            "required_separation_m": 2.0 * cfg.epsilon_m,
            "lambda1": st.lambda1,
            "lambda2": st.lambda2,
            "lambda_min": cfg.lambda_min,
            "nfz_clearance_m": _num(st.nfz_clearance_m),
        }
        t_ns = round(t_s * _NS)
        self._emit(tp.SAFETY_TOPIC, _dumps(doc), wall_ns, t_ns)
        if self._mission_start_s <= t_s:
            for s, dev in st.deviation_m.items():
                body = {"timestamp": stamp, "deviation_m": dev, "delta_m": cfg.delta_m}
                self._emit(tp.deviation_topic(s), _dumps(body), wall_ns, t_ns)

    # ---- time-driven channels ----------------------------------------------------------------

    def _on_time(self, wall_ns: int) -> None:
        t = self.t_s
        if not self._scene_from_leaders and t + 1e-9 >= self._next_scene_s:
            # no leader triangle heard yet: zones and people on the clock
            self._next_scene_s = (math.floor(t / SCENE_PERIOD_S + 1e-6) + 1) * SCENE_PERIOD_S
            self._emit(tp.SCENE_TOPIC, self.scene(t, None).encode(), wall_ns)
        ctx = self.context
        if ctx is None or t + 1e-9 < self._next_presence_s:
            return
        moving = ctx.scenario.presence.time_varying
        if self._presence_done and not moving:
            return
        self._next_presence_s = (math.floor(t / PRESENCE_PERIOD_S + 1e-6) + 1) * PRESENCE_PERIOD_S
        self._presence_done = True
        self._emit(tp.PRESENCE_TOPIC, presence_grid(ctx.scenario, t).encode(), wall_ns)

    def scene(
        self, t_s: float, leaders: Sequence[tuple[float, float, float]] | None
    ) -> fm.SceneUpdate:
        """foxglove.SceneUpdate at t_s: the leading triangle (if given), no-fly zones, people.

        People: with a plan, the scenario's moving presence bumps at t_s (what the world
        publishes, computed here so that the scene is the same in every run); without one,
        the last `cdf/sim/world` message."""
        stamp = _timestamp_s(t_s)

        def entity(eid: str, **prims: Any) -> fm.SceneEntity:
            return fm.SceneEntity(timestamp=stamp, frame_id=tp.WORLD_FRAME, id=eid, **prims)

        entities: list[fm.SceneEntity] = []
        if leaders is not None:
            pts = [_point(*p) for p in leaders]
            entities.append(entity("leaders", lines=[_line(pts, _LEADERS_RGBA)]))
        for eid, prims in self._zone_primitives():
            entities.append(entity(eid, **prims))
        people = self._people
        if self.context is not None and self._bump_sizes_m:
            people = [b.centre_at(t_s) for b in self.context.scenario.presence.bumps if b.moving]
        for k, (x, y) in enumerate(people):
            size = self._bump_sizes_m[k] if k < len(self._bump_sizes_m) else 2.0
            sphere = fm.SpherePrimitive(
                pose=_at(x, y, 0.0), size=fm.Vector3(x=size, y=size, z=size), color=_PERSON_COLOR
            )
            entities.append(entity(f"person/{k}", spheres=[sphere]))
        return fm.SceneUpdate(entities=entities)

    def _zone_primitives(self) -> list[tuple[str, dict[str, Any]]]:
        """The no-fly zones' entity ids and primitives (outline, filled triangles): the same
        in every scene, built once."""
        if self._zones is None:
            self._zones = []
            zones = () if self.context is None else self.context.scenario.no_fly_zones
            for k, zone in enumerate(zones):
                pts = [_point(float(x), float(y), 0.0) for x, y in zone]
                tris = [
                    fm.TriangleListPrimitive(
                        pose=_IDENTITY_POSE, points=[pts[0], pts[j], pts[j + 1]], color=_NFZ_FILL
                    )
                    for j in range(1, len(pts) - 1)
                ]
                self._zones.append(
                    (f"nfz/{k}", {"lines": [_line(pts, _NFZ_RGBA)], "triangles": tris})
                )
        return self._zones


def presence_grid(scenario: Scenario, t_s: float) -> fm.Grid:
    """foxglove.Grid of Pr(Human) over the scenario's bounds at t_s (float32 cells, rows along
    y from y_min, columns along x from x_min, cell centres sampled)."""
    import numpy as np

    b = scenario.bounds
    width, height = b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m
    cell = max(scenario.dp_m, width / MAX_GRID_CELLS_PER_SIDE, height / MAX_GRID_CELLS_PER_SIDE)
    cols, rows = max(1, math.ceil(width / cell)), max(1, math.ceil(height / cell))
    xs = b.x_min_m + (np.arange(cols) + 0.5) * cell
    ys = b.y_min_m + (np.arange(rows) + 0.5) * cell
    gx, gy = np.meshgrid(xs, ys)
    values: npt.NDArray[np.float64] = scenario.presence.evaluate(gx, gy, t_s)
    return fm.Grid(
        timestamp=_timestamp_s(t_s),
        frame_id=tp.WORLD_FRAME,
        pose=_at(b.x_min_m, b.y_min_m, 0.0),
        column_count=cols,
        cell_size=fm.Vector2(x=cell, y=cell),
        row_stride=cols * 4,
        cell_stride=4,
        fields=[
            fm.PackedElementField(
                name="presence", offset=0, type=fm.PackedElementFieldNumericType.Float32
            )
        ],
        data=np.ascontiguousarray(values, dtype="<f4").tobytes(),
    )


# ---- the shell -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordConfig:
    """connect: router endpoints; out: the final file (written as out + '.part' first);
    rerun: also stream the samples into rerun (`spawn`, `connect [URL]`, `save FILE`; None:
    no live view; needs a context), batches sent every rerun_flush_wall_s wall seconds;
    exit_on_stop: end after the world's stop tick, once no sample has arrived for quiet_s
    wall seconds (frames sent before the tick may arrive after it) or drain_cap_s after it."""

    connect: tuple[str, ...]
    out: Path
    context: RunContext | None = None
    writer: WriterConfig = field(default_factory=WriterConfig)
    rerun: tuple[str, ...] | None = None
    rerun_flush_wall_s: float = 1.0
    exit_on_stop: bool = True
    quiet_s: float = StopDrain.quiet_s
    drain_cap_s: float = StopDrain.cap_s
    segment_note: str | None = None
    """Why this record is a further segment of a run (e.g. the previous recorder died): a
    `segment` metadata record, so that a reader knows the record has a gap before it."""
    key: SigningKey | None = field(default=None, repr=False)
    """The fleet's signing key (`sim.bus.verdicts`); None: frames are not judged."""
    namespace: str | None = None
    """The bus key prefix of the fleet recorded (`fleet_wire.bus`, `--namespace`); None: none.
    The MCAP's topics are the keys without it (`cdf/...`), as every process sees them."""
    credentials: BusCredentials | None = None
    """The recorder's observer credentials on an authenticated bus (`fleet_wire.bus_access`;
    its token is then `cdf/sim/observer/<username>`, the name its ACL allows); None: the
    plain bus. The repr shows no password."""
    fleet_recorder: bool = False
    """This is the run's own recorder (`sim run` starts one): its session takes the fleet's
    `recorder` role, so the router sends it every sample and holds the fleet back when it
    falls behind (`fleet_wire.bus`, "Delivery"); one per bus at a time (zenoh refuses a second
    session with the same id). False: an attached recorder, given best effort like any
    observer (what the router drops shows as sequence gaps in the stopped line)."""
    epoch_ns: int | None = None
    """The run's epoch (UTC ns since the Unix epoch; log_time = epoch + simulated ns): the
    launcher's, the same for every segment of a run; None: the recorder's own start time."""


class LiveView:
    """The live rerun view inside a recorder: the same samples, read once (from the bus, or
    from the in-process flight's pipe).

    Every sample goes to `sim.view.pipeline.RerunFleetView` with t_s = its simulated time
    (raw log time - epoch: what `python -m sim replay` feeds from the MCAP, so a replay
    rebuilds the same recording);
    batches go to rerun every flush_wall_s of wall time (the viewer's latency, whatever the
    simulation speed). `cpu_s` is the recorder thread's CPU time spent in the view (feeding,
    batching, logging); rerun's own encoder and sink threads are not in it.
    """

    def __init__(
        self,
        context: RunContext,
        words: tuple[str, ...],
        flush_wall_s: float,
        epoch_ns: int | None = None,
    ) -> None:
        from sim.view.pipeline import (
            RerunFleetView,
            ViewOptions,
            open_recording,
            parse_rerun_sink,
            view_plan_from_bytes,
        )

        self.sink = parse_rerun_sink(list(words))
        plan = view_plan_from_bytes(context.plan_json)
        self.recording = open_recording(self.sink)
        options = ViewOptions(batch_sim_s=math.inf, epoch_ns=epoch_ns)  # + the UTC timeline
        self.view = RerunFleetView(plan, self.recording, options)
        self.flush_wall_s = flush_wall_s
        self.cpu_s = 0.0
        self._next_send = time.monotonic() + flush_wall_s

    def feed(self, key: str, data: bytes, t_ns: int) -> None:
        c0 = time.thread_time()
        self.view.feed(key, data, t_ns / _NS)
        self.cpu_s += time.thread_time() - c0

    def tick(self) -> None:
        """Send the buffered rows if a batch is due (call at least every 0.25 s)."""
        if time.monotonic() >= self._next_send:
            c0 = time.thread_time()
            self.view.send()
            self.cpu_s += time.thread_time() - c0
            self._next_send = time.monotonic() + self.flush_wall_s

    def close(self) -> None:
        from sim.view.pipeline import close_recording

        c0 = time.thread_time()
        self.view.close()
        close_recording(self.recording)
        self.cpu_s += time.thread_time() - c0

    def line(self) -> str:
        st = self.view.stats
        target = f" {self.sink.target}" if self.sink.target else ""
        return (
            f"rerun {self.sink.mode}{target}: {st.positions} positions, {st.fleet_samples} "
            f"fleet samples, {st.events} events in {st.batches} batches, "
            f"{self.cpu_s:.2f} s cpu in the view"
        )


def part_path(out: Path) -> Path:
    return out.with_name(out.name + ".part")


def run_recorder(config: RecordConfig, stdout: IO[str] = sys.stdout) -> int:
    """Record until the world's stop tick (and the quiet after it) or SIGTERM/SIGINT; 0.

    While it runs it holds an observer token (`fleet_wire.bus.observer_key`): the world, which
    is the router, does not exit before the recorder has received what was sent."""
    from ground_station.errors import GroundStationError
    from sim.bus.session import BusSession, install_stop_signals

    live: LiveView | None = None
    start_ns = time.time_ns()
    epoch_ns = start_ns if config.epoch_ns is None else config.epoch_ns
    if config.rerun is not None:  # before the MCAP is opened: a bad view leaves no file
        if config.context is None:
            raise RecordError("--rerun: needs --plan (the view draws the plan)")
        try:
            live = LiveView(config.context, config.rerun, config.rerun_flush_wall_s, epoch_ns)
        except GroundStationError as exc:
            raise RecordError(f"--plan: {' '.join(str(exc).split())}") from exc
    part = part_path(config.out)
    try:
        config.out.parent.mkdir(parents=True, exist_ok=True)
        stream = open(part, "wb")  # noqa: SIM115 (closed below, after the rename decision)
    except OSError as exc:
        raise RecordError(f"--out {config.out}: {exc.strerror or exc}") from exc
    events: queue.SimpleQueue[tuple[str, bytes, int, int | None] | None] = queue.SimpleQueue()
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    try:
        writer = RecordWriter(stream, config.writer)
        core = FlightRecorder(writer, config.context, config.key, epoch_ns=epoch_ns)
        core.write_header(start_ns)
        if config.segment_note is not None:
            writer.metadata("segment", {"note": config.segment_note})
        writer.flush(time.time_ns())
        restore = install_stop_signals(events, None)
        creds = config.credentials
        access = None if creds is None else client_auth_config(creds)
        role = RECORDER_ROLE if config.fleet_recorder else None
        bus = BusSession(
            mode="client",
            connect=config.connect,
            access=access,
            role=role,
            namespace=config.namespace,
        )

        def record(key: str, data: bytes, wall_ns: int, sent_t_ns: int | None) -> None:
            # Last line of defence: the core drops and counts invalid input itself (the fuzz
            # tests call it without this guard); should a sample still raise, it is counted
            # and the first traceback printed, and the flight's record goes on. An OSError
            # is the record's own output failing: that ends the recorder.
            try:
                log_ns = core.on_sample(key, data, wall_ns, sent_t_ns)
                if live is not None:
                    live.feed(key, core.view_data, log_ns)
            except OSError:
                raise
            except Exception:
                core.counts.internal_errors += 1
                if core.counts.internal_errors == 1:
                    traceback.print_exc(file=sys.stderr)

        try:
            put = events.put
            now = time.time_ns

            def on_sample(sample: Any) -> None:
                att = sample.attachment
                sent = None if att is None else decode_sent_time_ns(att.to_bytes())
                put((str(sample.key_expr), sample.payload.to_bytes(), now(), sent))

            bus.subscribe(SUBSCRIBE_KEY, on_sample)
            view = f", rerun {' '.join(config.rerun)}" if config.rerun is not None else ""
            print(
                ready_line(
                    "record",
                    f"subscribed {SUBSCRIBE_KEY} on {', '.join(config.connect)}, "
                    f"writing {part}{view} (pid {os.getpid()})",
                ),
                file=stdout,
                flush=True,
            )
            if config.exit_on_stop:  # the world waits for this token (not for --keep-running)
                token = f"recorder-{os.getpid()}" if creds is None else creds.username
                bus.token(observer_key(token))
            cpu0, wall0 = time.process_time(), time.perf_counter()
            n = 0
            drain = StopDrain(config.quiet_s, config.drain_cap_s)
            while True:
                try:
                    item = events.get(timeout=drain.timeout_s(0.25))
                except queue.Empty:
                    if drain.stopped:
                        break  # quiet after the stop tick: everything has arrived
                    core.idle(time.time_ns())
                    if live is not None:
                        live.tick()
                    continue
                if item is None:
                    break
                record(*item)
                n += 1
                if live is not None and not n & 63:
                    live.tick()
                if core.stop_seen and config.exit_on_stop:
                    drain.stop()
                if drain.expired():
                    break  # samples still coming long after the stop (a ground station's)
        finally:
            bus.close()  # drops the token; no callback runs after this
        while True:  # drain
            try:
                item = events.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                record(*item)
        if live is not None:
            live.close()
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    finally:
        stream.close()
    os.replace(part, config.out)
    restore()  # only now: a signal before the rename must not kill a recorder mid-write
    cpu_s = time.process_time() - cpu0
    wall_s = time.perf_counter() - wall0
    print(
        f"record stopped: {core.counts.line()}; wrote {config.out}; cpu {cpu_s:.2f} s over "
        f"{wall_s:.1f} s wall since ready ({100.0 * cpu_s / max(wall_s, 1e-9):.1f}% of a core)",
        file=stdout,
        flush=True,
    )
    c = core.counts
    dropped = {**c.wire.as_dict(), "invalid_fields": c.invalid_fields,
               "invalid_ticks": c.invalid_ticks, "internal_errors": c.internal_errors}  # fmt: skip
    if c.signing is not None:
        dropped |= {f"signing_{v}": n for v, n in c.signing.by_verdict.items() if v != "ok"}
    print(json.dumps({"record_counts": dropped}), file=stdout, flush=True)
    if live is not None:
        print(
            f"record view: {live.line()} ({100.0 * live.cpu_s / max(wall_s, 1e-9):.1f}% of a core)",
            file=stdout,
            flush=True,
        )
    return 0


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `python -m sim record`."""
    from sim.bus.session import add_bus_client_arguments

    add_bus_client_arguments(parser)
    parser.add_argument("--out", required=True, help="the MCAP file to write")
    parser.add_argument("--plan", help="plan.json of the run (decoded safety channels, attached)")
    parser.add_argument("--scenario", help="scenario TOML (attached; needs --plan)")
    from sim.view.pipeline import add_rerun_arguments

    add_rerun_arguments(parser, None, "also stream into rerun (default off; needs --plan)")
    parser.add_argument("--keep-running", dest="exit_on_stop", action="store_false",
                        help="do not end at the world's stop tick (only on a signal)")  # fmt: skip
    parser.add_argument("--epoch-ns", type=int, metavar="NS",
                        help="the run's epoch: UTC wall ns since the Unix epoch at its start "
                        "(log_time = epoch + simulated ns; `sim run` gives every segment the "
                        "same; default: this recorder's start time)")  # fmt: skip
    parser.add_argument("--segment-note", help="this record continues a run after a gap: why "
                        "(a `segment` metadata record)")  # fmt: skip
    parser.add_argument(
        "--key-file",
        type=Path,
        metavar="PATH",
        help="the fleet signing key (0600): decoded channels and the view from verified "
        "frames only, refused ones named on cdf/signing/rejected",
    )
    parser.add_argument("--bus-auth-stdin", action="store_true",
                        help="read the recorder's bus credentials (an observer's) as one "
                        "JSON line on stdin, as `sim run --bus-auth` writes it")  # fmt: skip
    parser.add_argument("--fleet-recorder", action="store_true",
                        help="the run's own recorder (as `sim run` starts it): the router sends "
                        "it every sample and the fleet waits for it; one per bus (default: an "
                        "attached recorder, best effort like any observer)")  # fmt: skip


def cmd_record(args: argparse.Namespace) -> int:
    """`python -m sim record`: 0 after a clean stop, 2 for bad input."""
    from fleet_wire.bus import DEFAULT_ROUTER_ENDPOINT
    from fleet_wire.signing import SigningError, read_key_file
    from sim.bus.session import BusArgumentError, check_endpoint
    from sim.view.pipeline import ViewInputError, parse_rerun_sink, rerun_words

    try:
        connect = tuple(args.connect or (DEFAULT_ROUTER_ENDPOINT,))
        for endpoint in connect:
            check_endpoint("--connect", endpoint)
        out = Path(args.out)
        if out.suffix != ".mcap":
            raise RecordError(f"--out: expected a file name ending in .mcap, got {args.out!r}")
        if args.epoch_ns is not None and args.epoch_ns < 0:
            raise RecordError(f"--epoch-ns: must be >= 0 (ns since the Unix epoch), got "
                              f"{args.epoch_ns}")  # fmt: skip
        context = load_context(args.plan, args.scenario)
        rerun: tuple[str, ...] | None = None
        words = rerun_words(args.rerun, args.rerun_target)
        if words is not None and parse_rerun_sink(words).mode != "off":
            rerun = tuple(words)
            if context is None:
                raise RecordError("--rerun: needs --plan (the view draws the plan)")
        config = RecordConfig(
            connect=connect,
            out=out,
            context=context,
            rerun=rerun,
            exit_on_stop=args.exit_on_stop,
            segment_note=args.segment_note,
            key=None if args.key_file is None else read_key_file(args.key_file),
            credentials=read_role_credentials(sys.stdin, OBSERVER) if args.bus_auth_stdin else None,
            fleet_recorder=args.fleet_recorder,
            epoch_ns=args.epoch_ns,
            namespace=args.namespace,
        )
        return run_recorder(config)
    except (BusArgumentError, BusAccessError, RecordError, ViewInputError, SigningError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
