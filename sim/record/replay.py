"""`python -m sim replay RUN.mcap [--rerun MODE [--rerun-target X] | --save FILE.rrd]
[--export-tlog F.tlog] [--onboard F...]`.

A replay rebuilds the rerun recording (and its blueprint) of a run from its MCAP alone: the
plan comes from the `plan.json` attachment, and the raw channels (`cdf/mav/<sysid>/out|in`,
encoding "mavlink2"; `cdf/sim/clock`; `cdf/sim/world`) are fed, in log-time order, to the same
`sim.view.pipeline.RerunFleetView` the live view uses, with t_s = (log time - the run's epoch)
/ 1e9, simulated seconds since the run start (`sim.record.mcap_io`, "Time base": the epoch is
the `run` metadata's `epoch_ns`, 0 in a record without one). The decoded Foxglove channels
are not read: the raw bytes are the record.

With --onboard the vehicles' onboard logs (DIR/vehicle-<sysid>.ulg) are merged in as well
(`sim.record.onboard`: state, commands and autopilot events on the same timeline, in an
"onboard" blueprint tab). The recording goes where `--rerun MODE` says, as for the other
commands (`spawn`, `connect [--rerun-target URL]`, `save --rerun-target FILE.rrd`, `off`;
`--save FILE.rrd` is `--rerun save --rerun-target FILE.rrd`); without either it goes nowhere
(the summary line only): a replay or an export never spawns a viewer unless asked.

--export-tlog writes the MAVLink frames of the raw vehicle channels (both directions) as a
telemetry log, the format of MAVProxy and QGroundControl that pymavlink's
`mavutil.mavlink_connection` reads: per frame, an 8-byte big-endian time stamp (microseconds
since the Unix epoch: the run's epoch + the message's simulated time, i.e. its log time, so
the stamps never step back and span the simulated duration; a record without an epoch, or
with 0, takes its first message's publish time - log time as one) and the frame's bytes.

A keyed record (its `run` metadata names a signing key) is replayed as its live view saw it:
the raw samples keep every frame, and the frames its verdicts (`cdf/signing/rejected`,
`sim.bus.verdicts.RecordedVerdicts`) name as refused are left out of the view and of the
tlog, which hold the fleet's own frames only.

The file is read with the recorder's recovering reader (`sim.record.mcap_io.read_record`), so that a
recording cut short (a run that was killed: no summary, a partial last chunk) still replays up
to its last complete chunk.
"""

from __future__ import annotations

import argparse
import struct
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from fleet_wire.bus import CLOCK_KEY, WORLD_KEY, BusKeyError, parse_vehicle_key
from sim.errors import SimError

if TYPE_CHECKING:
    from sim.view.pipeline import RerunSink

PLAN_ATTACHMENT = "plan.json"
RAW_VEHICLE_ENCODING = "mavlink2"
_TLOG_STAMP = struct.Struct(">Q")
REPLAY_BATCH_SIM_S = 5.0
"""Simulated seconds per batch sent to rerun by a replay."""


class ReplayError(SimError):
    """An MCAP that cannot be replayed (one line naming the file and what is wrong)."""


@dataclass(frozen=True)
class RawMessage:
    """One raw-channel message: the bus key, the sample bytes, log and publish time (ns)."""

    topic: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    epoch_ns: int = 0
    """The run's epoch (log_time = epoch + simulated ns)."""

    @property
    def t_s(self) -> float:
        """Simulated seconds since the run's start."""
        return (self.log_time_ns - self.epoch_ns) / 1e9


@dataclass(frozen=True)
class RunRecord:
    """What a replay reads from a run's MCAP: the plan document and the raw messages
    (in log-time order, ties in file order), and whether the file ended early."""

    plan_json: bytes
    messages: tuple[RawMessage, ...]
    truncated: bool
    refused_frames: int = 0
    """A keyed record: the frames its verdicts name as refused, left out of `messages`."""
    epoch_ns: int | None = None
    """The run's epoch recorded in the file (`run` metadata `epoch_ns`); None: none."""

    def tlog_epoch_ns(self) -> int:
        """The epoch of the tlog's stamps: the recorded one, else (an older record, or the
        pure core's 0: log time = simulated time) the first message's publish time - log
        time, else 0."""
        if self.epoch_ns:
            return self.epoch_ns
        for m in self.messages:
            if m.publish_time_ns:
                return max(0, m.publish_time_ns - m.log_time_ns)
        return 0


def is_raw_channel(topic: str, message_encoding: str) -> bool:
    """The channels that carry bus samples unchanged."""
    if topic in (CLOCK_KEY, WORLD_KEY):
        return True
    try:
        parse_vehicle_key(topic)
    except BusKeyError:
        return False
    return message_encoding == RAW_VEHICLE_ENCODING


def read_run(path: str | Path) -> RunRecord:
    """The plan attachment and raw messages of an MCAP (ReplayError if unusable).

    Uses the recorder's recovering reader (`sim.record.mcap_io.read_record`: every message up to the
    last complete chunk of a file that was cut short); `_read_run_streaming` is the fallback
    for a tree without it.
    """
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"{p}: cannot read: no such file")
    try:
        from sim.record.mcap_io import McapFileError, read_record
    except ImportError:  # pragma: no cover - the recorder's module is part of the tree
        return _read_run_streaming(p)
    try:
        record = read_record(p)
    except McapFileError as exc:
        raise ReplayError(f"{p}: {exc}") from exc
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    plan = record.attachments.get(PLAN_ATTACHMENT)
    if plan is None:
        raise ReplayError(f"{p}: attachment {PLAN_ATTACHMENT!r} missing (the plan of the run)")
    from sim.bus.verdicts import VERDICT_TOPIC, RecordedVerdicts
    from sim.record.mcap_io import EPOCH_KEY, run_epoch_ns

    try:
        epoch = run_epoch_ns(record.metadata)
    except McapFileError as exc:
        raise ReplayError(f"{p}: {exc}") from exc
    recorded = EPOCH_KEY in record.metadata.get("run", {})
    keyed = "signing" in record.metadata.get("run", {})
    verdicts = RecordedVerdicts() if keyed else None
    messages = []
    for m in record.messages:  # file order: each verdict just before the sample it judges
        if verdicts is not None and m.topic == VERDICT_TOPIC:
            verdicts.on_verdict(bytes(m.data))
        elif is_raw_channel(m.topic, m.message_encoding):
            data = bytes(m.data)
            if verdicts is not None:
                data = verdicts.genuine(m.topic, data)
            messages.append(
                RawMessage(m.topic, data, int(m.log_time_ns), int(m.publish_time_ns), epoch)
            )
    messages.sort(key=lambda m: m.log_time_ns)  # stable: file order within a time stamp
    refused = 0 if verdicts is None else verdicts.dropped_frames
    return RunRecord(
        bytes(plan), tuple(messages), not record.complete, refused, epoch if recorded else None
    )


def _read_run_streaming(p: Path) -> RunRecord:
    """One pass of mcap's StreamReader, keeping what was read before a damaged tail."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    channels: dict[int, bool] = {}
    topics: dict[int, str] = {}
    plan: bytes | None = None
    messages: list[RawMessage] = []
    truncated = False
    epoch: int | None = None
    try:
        fh = p.open("rb")
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    with fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = is_raw_channel(record.topic, record.message_encoding)
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    if channels.get(record.channel_id):
                        messages.append(
                            RawMessage(
                                topics[record.channel_id],
                                bytes(record.data),
                                int(record.log_time),
                                int(record.publish_time),
                            )
                        )
                elif isinstance(record, Attachment) and record.name == PLAN_ATTACHMENT:
                    plan = bytes(record.data)
                elif isinstance(record, Metadata) and record.name == "run":
                    text = record.metadata.get("epoch_ns")
                    epoch = int(text) if text is not None and text.isdigit() else None
        except (McapError, EOFError, struct.error, ValueError) as exc:
            if not messages and plan is None:
                raise ReplayError(f"{p}: not a readable MCAP file ({exc})") from exc
            truncated = True
    if plan is None:
        raise ReplayError(f"{p}: attachment {PLAN_ATTACHMENT!r} missing (the plan of the run)")
    e = epoch or 0  # the metadata record comes before the first message (write_header)
    messages = [RawMessage(m.topic, m.data, m.log_time_ns, m.publish_time_ns, e) for m in messages]
    messages.sort(key=lambda m: m.log_time_ns)
    return RunRecord(plan, tuple(messages), truncated, epoch_ns=epoch)


def write_tlog(messages: Iterable[RawMessage], out: IO[bytes], epoch_ns: int = 0) -> int:
    """Write the vehicle channels' valid frames as a .tlog; returns the number of frames (what
    was invalid on the bus, e.g. a stranger's garbage, stays in the MCAP, not in the tlog).

    Each frame is stamped epoch_ns + its message's simulated time (in microseconds, big
    endian): messages in log-time order give stamps that never step back."""
    from fleet_wire.decoder import WireDecoder

    splitter = WireDecoder()
    count = 0
    last_us = 0
    for m in messages:
        if m.topic in (CLOCK_KEY, WORLD_KEY):
            continue
        last_us = max(last_us, (epoch_ns + m.log_time_ns - m.epoch_ns) // 1000)
        stamp = _TLOG_STAMP.pack(last_us)
        for frame in splitter.frame_bytes(m.topic, m.data):
            out.write(stamp)
            out.write(frame)
            count += 1
    return count


def replay(
    path: str | Path,
    sink: RerunSink | None,
    tlog: str | None,
    out: IO[str] | None = None,
    onboard: Sequence[str | Path] = (),
) -> int:
    """Rebuild the recording of RUN.mcap into `sink` (None: off, nowhere; a viewer only with
    RerunSink("spawn")), and write the tlog if asked; 0 on success.

    onboard: vehicles' onboard logs (vehicle-<sysid>.ulg) to merge in (`sim.record.onboard`).
    """
    from sim.record.onboard import log_onboard, merged_blueprint, read_onboard_log
    from sim.view.pipeline import (
        RerunFleetView,
        RerunSink,
        ViewOptions,
        check_spawn,
        close_recording,
        open_recording,
        view_plan_from_bytes,
    )

    if out is None:
        out = sys.stdout  # at call time (not the stdout of import time)
    if sink is None:
        sink = RerunSink("off")
    if sink.mode == "spawn":
        check_spawn()  # a headless host: one line, exit 2, before anything is read

    run = read_run(path)
    plan = view_plan_from_bytes(run.plan_json, f"{path}:{PLAN_ATTACHMENT}")
    logs = [read_onboard_log(p) for p in onboard]  # every file checked before writing
    unknown = sorted({log.sysid for log in logs} - set(plan.sysids))
    if unknown:
        raise ReplayError(f"--onboard: vehicles {unknown} are not in the plan of {path}")
    if tlog is not None:
        tlog_path = Path(tlog)
        tlog_path.parent.mkdir(parents=True, exist_ok=True)
        with tlog_path.open("wb") as fh:
            frames = write_tlog(run.messages, fh, run.tlog_epoch_ns())
        print(f"replay: wrote {frames} frames to {tlog_path}", file=out, flush=True)
    if sink.mode == "save" and sink.target is not None:
        Path(sink.target).parent.mkdir(parents=True, exist_ok=True)
    rec = open_recording(sink)
    try:
        # offline: few large chunks (as the live view's wall-clock batches); same content
        # the UTC timeline with the recorded epoch, as the live view drew it
        options = ViewOptions(batch_sim_s=REPLAY_BATCH_SIM_S, epoch_ns=run.epoch_ns or None)
        view = RerunFleetView(plan, rec, options)
        for m in run.messages:
            view.feed(m.topic, m.data, m.t_s)
        view.close()
        onboard_rows = log_onboard(rec, logs)
        if logs:
            rec.send_blueprint(merged_blueprint(plan, sorted(log.sysid for log in logs)))
    finally:
        close_recording(rec)
    st = view.stats
    merged = (
        f", {len(logs)} onboard logs ({onboard_rows} state rows"
        f"{', some truncated' if any(log.truncated for log in logs) else ''})"
        if logs
        else ""
    )
    refused = f" ({run.refused_frames} frames refused by signing left out)"
    print(
        f"replay: {len(run.messages)} raw messages{' (file truncated)' if run.truncated else ''}"
        f"{refused if run.refused_frames else ''}, "
        f"{st.positions} positions, {st.fleet_samples} fleet samples, {st.events} events, "
        f"sim_time {st.first_t_s:.2f}..{st.last_t_s:.2f} s{merged} -> {_where(sink)}",
        file=out,
        flush=True,
    )
    return 0


def _where(sink: RerunSink) -> str:
    if sink.mode == "off":
        return "no view (--rerun spawn | connect | save to see it)"
    if sink.mode == "spawn":
        return "viewer"
    return sink.target or f"{sink.mode} (rerun's default)"


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    from sim.view.pipeline import add_rerun_arguments

    parser.add_argument("mcap", help="the run's MCAP (DIR/run.mcap)")
    add_rerun_arguments(parser, None, "where the recording goes (default off: no viewer "
                        "unless asked)")  # fmt: skip
    parser.add_argument("--save", metavar="FILE.rrd", help="write the recording here "
                        "(= --rerun save --rerun-target FILE.rrd)")  # fmt: skip
    parser.add_argument("--export-tlog", metavar="FILE.tlog",
                        help="also write the MAVLink frames as a telemetry log")  # fmt: skip
    parser.add_argument("--onboard", nargs="+", default=[], metavar="VEHICLE.ulg",
                        help="merge these onboard logs (DIR/vehicle-<sysid>.ulg) into the "
                        "recording, in an 'onboard' blueprint tab")  # fmt: skip


def cmd_replay(args: argparse.Namespace) -> int:
    """`python -m sim replay`: 0 on success, 2 for a file that cannot be replayed."""
    from ground_station.errors import PlanFileError
    from sim.record.onboard import OnboardLogError
    from sim.view.pipeline import RerunSink, ViewInputError, parse_rerun_sink, rerun_words

    try:
        words = rerun_words(args.rerun, args.rerun_target)
        if args.save is not None:
            if words is not None:
                raise ReplayError(f"--save {args.save}: not with --rerun (--save is --rerun "
                                  "save --rerun-target FILE.rrd)")  # fmt: skip
            words = ["save", args.save]
        sink = RerunSink("off") if words is None else parse_rerun_sink(words)
        return replay(args.mcap, sink, args.export_tlog, onboard=args.onboard)
    except (ReplayError, PlanFileError, OnboardLogError, ViewInputError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc.filename or args.mcap}: {exc.strerror or exc}", file=sys.stderr)
        return 2
