"""The recorder end to end: world + synthetic lockstep fleet + `python -m sim record`.

The fleet is this module run as a program (`python -m tests.e2e.test_recorder`): a lockstep
participant that, on every clock tick, publishes for each system id the frames a vehicle's
endpoint would stream at that step (LOCAL_POSITION_NED, ATTITUDE and POSITION_TARGET_LOCAL_NED
at 10 Hz, GLOBAL_POSITION_INT at 5 Hz, HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
MISSION_CURRENT and a STATUSTEXT at 1 Hz: 40 frames/s per vehicle), one sample per vehicle
and step with frames, some split in the middle of a frame, plus a ground station's HEARTBEAT
on every `in` key once a second; then StepDone. It prints one JSON line with what it sent.
It is also the recorder's bench: 18 vehicles, 60 s of simulated time, paced at 10x real time
(7,200 frames/s: 10x the telemetry rate) or unpaced (as fast as the publisher goes), with or
without the live view; the recorder ends by itself after the stop tick and prints its frame,
gap and CPU counts (compare the frames with the publisher's JSON line):

    python -m sim world --listen EP --participants pub --max-sim-s 60 [--realtime --speed 10]
    python -m sim record --connect EP --out /tmp/bench.mcap [--plan DIR/plan.json \
        --rerun save --rerun-target /tmp/bench.rrd]   # an 18-vehicle plan, e.g. case1's
    python -m tests.e2e.test_recorder --connect EP --sysids 1-18
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import queue
import signal
import stat
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import (
    CLOCK_KEY,
    DEFAULT_ROUTER_ENDPOINT,
    START_KEY,
    done_key,
    encode_sent_time_ns,
    participant_key,
    vehicle_in_key,
    vehicle_out_key,
)
from fleet_wire.clock import ClockTick, StartRequest, StepDone
from fleet_wire.mavlink import mav

pytestmark = pytest.mark.e2e

PARTICIPANT = "pub"
SLOT_S = 0.02
"""The synthetic vehicles' control period (s): their streams are scheduled in 20 ms slots."""


# ---- the synthetic fleet (a program) --------------------------------------------------------


class SyntheticVehicle:
    """Frames of one vehicle at slot k (t = k * 0.02 s): a circle of radius 5 m at 10 m."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent = 0

    def frames(self, step: int, t_s: float) -> bytes:
        c, s = self.codec, self.sysid
        t_ms = round(t_s * 1000)
        w = 0.2 * t_s + s
        msgs: list[Any] = []
        if step % 5 == 0:
            north, east = 5.0 * math.sin(w), 10.0 * s + 5.0 * math.cos(w)
            msgs.append(c.local_position_ned_encode(t_ms, north, east, -10.0, 1.0, -1.0, 0.0))
            msgs.append(c.attitude_encode(t_ms, 0.01 * s, -0.02, w % math.pi, 0.0, 0.0, 0.0))
            msgs.append(
                c.position_target_local_ned_encode(
                    t_ms, mav.MAV_FRAME_LOCAL_NED, 0, north + 0.1, east, -10.0,
                    1.0, -1.0, 0.0, 0.1, 0.2, 0.0, 0.5, 0.0,
                )
            )  # fmt: skip
        if step % 10 == 2:
            msgs.append(c.global_position_int_encode(t_ms, 473977420, 85455940, 498000, 10000,
                                                     0, 0, 0, 0))  # fmt: skip
        if step % 50 == 3:
            msgs.append(c.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                           129, 4 << 16, mav.MAV_STATE_ACTIVE))  # fmt: skip
            msgs.append(c.sys_status_encode(0, 0, 0, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0))
            msgs.append(c.extended_sys_state_encode(0, mav.MAV_LANDED_STATE_IN_AIR))
            msgs.append(c.mission_current_encode(step // 50))
            msgs.append(c.statustext_encode(mav.MAV_SEVERITY_INFO, f"step {step}".encode()))
        self.sent += len(msgs)
        return b"".join(_pack(c, m) for m in msgs)

    def gcs_heartbeat(self) -> bytes:
        g = self.gcs
        return _pack(g, g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def _pack(codec: Any, msg: Any) -> bytes:
    """Encode with the codec's sequence number, then count it (pymavlink's pack alone does not
    advance the sequence; its send does)."""
    data = bytes(msg.pack(codec))
    codec.seq = (codec.seq + 1) % 256
    return data


def _sysids(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    return out


def publisher_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT)
    parser.add_argument("--sysids", default="1-3")
    args = parser.parse_args(argv)
    from sim.bus.session import BusSession

    vehicles = [SyntheticVehicle(s) for s in _sysids(args.sysids)]
    ticks: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    bus = BusSession(mode="client", connect=(args.connect,), role=PARTICIPANT)
    samples = gcs_frames = last_slot = 0
    try:
        outs = {v.sysid: bus.publisher(vehicle_out_key(v.sysid)) for v in vehicles}
        ins = {v.sysid: bus.publisher(vehicle_in_key(v.sysid)) for v in vehicles}
        done = bus.publisher(done_key(PARTICIPANT))
        start = bus.publisher(START_KEY)
        bus.subscribe(CLOCK_KEY, lambda s: ticks.put(s.payload.to_bytes()))
        bus.token(participant_key(PARTICIPANT))
        print("vehicles ready", flush=True)
        start.put(StartRequest().encode())
        while True:
            tick = ClockTick.decode(ticks.get(timeout=60.0))
            if tick.stop:
                break
            if tick.paused:
                continue
            # the 20 ms slots of this tick (the lockstep period may be any multiple of 20 ms;
            # the frames of every slot go in the vehicle's one sample of the tick, as a host's)
            slot = round(tick.t_s / SLOT_S)
            slots = range(last_slot + 1, slot + 1)
            last_slot = slot
            sent_at = encode_sent_time_ns(round(tick.t_s * 1e9))  # as a vehicle host's
            for v in vehicles:
                data = b"".join(v.frames(k, round(k * SLOT_S, 9)) for k in slots)
                if not data:
                    continue
                if v.sysid == vehicles[0].sysid and tick.step % 3 == 0:
                    outs[v.sysid].put(data[:13], attachment=sent_at)  # split inside a frame
                    outs[v.sysid].put(data[13:], attachment=sent_at)
                    samples += 2
                else:
                    outs[v.sysid].put(data, attachment=sent_at)
                    samples += 1
                if any(k % 50 == 3 for k in slots):
                    ins[v.sysid].put(v.gcs_heartbeat())
                    samples += 1
                    gcs_frames += 1
            done.put(StepDone(tick.step).encode())
    finally:
        bus.close()
    sent = {str(v.sysid): v.sent for v in vehicles}
    print(json.dumps({"sent": sent, "samples": samples, "gcs_frames": gcs_frames}), flush=True)
    return 0


# ---- the tests ---------------------------------------------------------------------------


def _frames_by_system(messages: Sequence[Any], direction: str = "out") -> dict[int, list[Any]]:
    """Parse the raw channels' bytes with pymavlink (one parser per topic)."""
    out: dict[int, list[Any]] = {}
    parsers: dict[str, Any] = {}
    for m in messages:
        if not (m.topic.startswith("cdf/mav/") and m.topic.endswith("/" + direction)):
            continue
        parser = parsers.setdefault(m.topic, mav.MAVLink(None))
        for msg in parser.parse_buffer(m.data) or ():
            out.setdefault(msg.get_srcSystem(), []).append(msg)
    return out


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[dict[str, Any]]:
    from tests.e2e.test_world_clock import Proc, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started: list[Any] = []

    def start(args: list[str]) -> Any:
        p = Proc(args)
        started.append(p)
        return p

    try:
        yield {"endpoint": endpoint, "start": start, "dir": tmp_path}
    finally:
        orphans = [p.args for p in started if p.popen.poll() is None]
        for p in started:
            if p.popen.poll() is None:
                p.popen.kill()
                p.popen.wait(timeout=10)
            for stream in (p.popen.stdout, p.popen.stderr):
                if stream is not None:
                    stream.close()
        assert not orphans, f"processes still running at the end: {orphans}"


def test_every_frame_is_recorded_decoded_and_recoverable(fleet: dict[str, Any]) -> None:
    from mcap.reader import make_reader

    from sim.record.mcap_io import read_messages, read_record
    from sim.record.topics import decoded

    ep, start, tmp = fleet["endpoint"], fleet["start"], fleet["dir"]
    clean, killed = tmp / "clean.mcap", tmp / "killed.mcap"
    world = start(["-m", "sim", "world", "--listen", ep, "--participants", PARTICIPANT,
                   "--realtime", "--speed", "10", "--max-sim-s", "30"])  # fmt: skip
    world.expect("world ready")
    # --keep-running: this one ends on SIGTERM (the other path: see _record_once)
    rec = start(["-m", "sim", "record", "--connect", ep, "--out", str(clean), "--keep-running",
                 "--fleet-recorder"])  # fmt: skip
    rec.expect("record ready")
    doomed = start(["-m", "sim", "record", "--connect", ep, "--out", str(killed)])
    doomed.expect("record ready")
    pub = start(["-m", "tests.e2e.test_recorder", "--connect", ep, "--sysids", "1-4"])
    pub.expect("vehicles ready")
    # SIGKILL the second recorder once its file holds flushed chunks (read back by our reader)
    part = killed.with_name(killed.name + ".part")
    seen = 0
    while seen < 2000:
        assert doomed.popen.poll() is None and world.popen.poll() is None
        seen = len(read_messages(part))
    doomed.popen.send_signal(signal.SIGKILL)
    assert doomed.wait() == -signal.SIGKILL
    report = json.loads(pub.expect("{"))
    assert pub.wait() == 0 and world.wait() == 0
    rec.popen.send_signal(signal.SIGTERM)
    assert rec.wait() == 0, rec.stderr()
    assert clean.exists() and not clean.with_name("clean.mcap.part").exists()
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(clean.stat().st_mode) == 0o666 & ~umask  # an output, not a secret

    clean_record = read_record(clean)
    messages = clean_record.messages
    # the record's timeline: its epoch (a recorder started by hand: its own start time, UTC
    # wall ns, in the `run` metadata) + simulated time
    epoch = clean_record.epoch_ns
    assert 0 < epoch <= min(m.publish_time_ns for m in messages)
    assert all(m.log_time_ns >= epoch for m in messages)
    sim_ns = clean_record.sim_time_ns
    # 1. every frame sent is in the file: per-system sequence numbers without gaps
    frames = _frames_by_system(messages)
    for sysid, count in report["sent"].items():
        got = frames[int(sysid)]
        assert len(got) == count
        seqs = [m.get_seq() for m in got]
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    assert sum(len(v) for v in _frames_by_system(messages, "in").values()) == report["gcs_frames"]
    raw = [m for m in messages if m.topic.startswith("cdf/mav/")]
    assert all(m.message_encoding == "mavlink2" and m.schema_name == "" for m in raw)
    assert sum(1 for m in raw) == report["samples"]
    # raw log_time: a vehicle sample's attached send time (the tick it answers: a multiple
    # of the 0.1 s step), the last tick seen for the others; each clock message its own t_s
    log_ns = [sim_ns(m) for m in messages if m.topic.startswith(("cdf/mav/", "cdf/sim/"))]
    assert log_ns[-1] >= 29_000_000_000
    timed = [sim_ns(m) for m in messages if m.topic.endswith("/out") or "clock" in m.topic]
    assert timed == sorted(timed)  # a step's frames come after the tick before it
    outs = [m for m in raw if m.topic.endswith("/out")]
    assert all(sim_ns(m) % 100_000_000 == 0 and sim_ns(m) > 0 for m in outs)
    for m in messages:
        if m.topic == "cdf/sim/clock":
            assert sim_ns(m) == round(ClockTick.decode(m.data).t_s * 1e9)
    assert "0 sequence gaps" in rec.expect("record stopped")
    # 2. decoded channels agree with the raw frames (pymavlink decodes them here)
    positions = [f for f in frames[2] if f.get_type() == "LOCAL_POSITION_NED"]
    poses = [decoded(m) for m in messages if m.topic == "cdf/uav/2/pose"]
    assert len(poses) == len(positions) > 100
    for f, p in zip(positions, poses, strict=True):
        assert p["frame_id"] == "world"
        assert p["timestamp"]["sec"] * 1000 + p["timestamp"]["nsec"] // 1_000_000 == (
            f.time_boot_ms
        )
        pos = p["pose"]["position"]
        assert (pos["x"], pos["y"], pos["z"]) == pytest.approx((f.y, f.x, -f.z), abs=1e-6)
    pose_log_ns = [sim_ns(m) for m in messages if m.topic == "cdf/uav/2/pose"]
    assert pose_log_ns == [f.time_boot_ms * 1_000_000 for f in positions]
    events = [decoded(m) for m in messages if m.topic == "cdf/events"]
    assert {e["name"] for e in events} == {"1", "2", "3", "4"}
    assert all(e["message"].startswith("step ") and e["level"] == 2 for e in events)
    setpoints = [json.loads(m.data) for m in messages if m.topic == "cdf/uav/3/setpoint_full"]
    assert setpoints and setpoints[0]["accel_m_s2"] == pytest.approx({"x": 0.2, "y": 0.1, "z": 0})
    # 3. the killed recorder's file: a prefix of the clean one, up to its last flush
    lost = read_record(part)
    assert not lost.complete and len(lost.messages) >= seen
    # (per topic: the interleaving of different publishers' samples may differ between two
    # subscribers)
    for topic in {m.topic for m in lost.messages if m.topic.startswith(("cdf/mav/", "cdf/sim/"))}:
        mine = [m.data for m in lost.messages if m.topic == topic]
        assert mine == [m.data for m in messages if m.topic == topic][: len(mine)]
    # 4. a clean stop gives a file with a summary that mcap's own reader reads
    with open(clean, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(messages)
        topics = {c.topic for c in summary.channels.values()}
        assert {"cdf/sim/clock", "cdf/mav/1/out", "cdf/mav/4/in", "cdf/uav/1/pose",
                "cdf/uav/1/attitude", "cdf/uav/1/setpoint", "cdf/events"} <= topics  # fmt: skip
        assert sum(1 for _ in reader.iter_messages()) == len(messages)
    assert clean_record.metadata["run"]["clock"].startswith("log_time: epoch_ns + simulated")


def test_bad_arguments_are_one_line_errors(tmp_path: Path) -> None:
    import subprocess

    from tests.e2e.test_world_clock import REPO

    for args, field in (
        (["--out", str(tmp_path / "x.txt")], "--out"),
        (["--out", str(tmp_path / "x.mcap"), "--connect", "nonsense"], "--connect"),
        (["--out", str(tmp_path / "x.mcap"), "--plan", str(tmp_path / "none.json")], "--plan"),
        (["--out", str(tmp_path / "x.mcap"), "--epoch-ns", "-1"], "--epoch-ns"),
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "sim", "record", *args],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert lines[0].startswith("error: ") and field in lines[0]
        assert not os.path.exists(tmp_path / "x.mcap")


if __name__ == "__main__":
    sys.exit(publisher_main())


def _record_once(fleet: dict[str, Any], out: Path) -> list[Any]:
    """The record's messages, each with its simulated time (log_time - the record's epoch:
    a recorder started by hand takes its own start time) as log_time_ns."""
    import dataclasses

    from sim.record.mcap_io import read_record
    from tests.e2e.test_world_clock import free_port

    ep, start = f"tcp/127.0.0.1:{free_port()}", fleet["start"]
    world = start(["-m", "sim", "world", "--listen", ep, "--participants", PARTICIPANT,
                   "--max-sim-s", "10"])  # fmt: skip
    world.expect("world ready")
    rec = start(["-m", "sim", "record", "--connect", ep, "--out", str(out), "--fleet-recorder"])
    rec.expect("record ready")
    pub = start(["-m", "tests.e2e.test_recorder", "--connect", ep, "--sysids", "1-3"])
    # unpaced: the recorder may lag behind (as the fleet's recorder, it holds the publisher
    # back); it ends by itself after the stop tick once it has everything, and the world (the
    # router) waits for it before exiting
    assert rec.wait() == 0, rec.stderr()
    assert pub.wait() == 0 and world.wait() == 0
    assert "0 sequence gaps" in rec.expect("record stopped")
    record = read_record(out)
    return [dataclasses.replace(m, log_time_ns=record.sim_time_ns(m)) for m in record.messages]


def test_the_same_run_twice_gives_the_same_messages(fleet: dict[str, Any]) -> None:
    """Per topic, the same data in the same order and the same log_time (decoded channels:
    the message's own time; vehicles' raw samples: their attached send time); the clock's
    and the ground station's raw samples carry the last tick seen, which zenoh may deliver
    after the frames it caused (see sim.record.topics). Only publish_time (wall) differs."""
    runs = [_record_once(fleet, fleet["dir"] / f"run{i}.mcap") for i in (1, 2)]

    def by_topic(messages: list[Any]) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for m in messages:
            exact = not m.topic.startswith(("cdf/mav/", "cdf/sim/")) or m.topic.endswith("/out")
            out.setdefault(m.topic, []).append((m.data, m.log_time_ns if exact else None))
        return out

    first, second = (by_topic(r) for r in runs)
    assert first == second
    # every frame each synthetic vehicle sent: 40 frames/s for the 10 s of the run
    for s in (1, 2, 3):
        parser = mav.MAVLink(None)
        frames = [f for m in runs[0] if m.topic == f"cdf/mav/{s}/out"
                  for f in parser.parse_buffer(m.data) or []]  # fmt: skip
        assert len(frames) == 400, (s, len(frames))
    assert len(first["cdf/uav/1/pose"]) == 100
