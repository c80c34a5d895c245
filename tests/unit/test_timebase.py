"""One timebase (issue 13, point 5): MCAP log_time = the run's epoch + simulated time.

The recorder's core stamps every message epoch_ns + simulated ns and records the epoch in
the `run` metadata; a reader (`sim.record.mcap_io.run_epoch_ns`, the replay, the behaviour
baseline) subtracts it to get simulated time back; the tlog export is stamped epoch +
simulated time, monotonic, spanning the simulated duration; `sim run` gives every record
segment the same epoch.
"""

from __future__ import annotations

import io
import itertools
import struct
from pathlib import Path

import pytest

from fleet_wire.clock import ClockTick
from sim.record.mcap_io import (
    EPOCH_KEY,
    McapFileError,
    RecordWriter,
    read_record,
    run_epoch_ns,
)
from sim.record.recorder import FlightRecorder, RecordError
from tests.e2e.test_recorder import SyntheticVehicle

EPOCH_NS = 1_765_432_100_123_456_789  # 2025-12-11T05:48:20.123456789Z
WALL0_NS = EPOCH_NS + 40_000_000  # the recorder starts a little after the run's epoch
STEPS = 250  # 5 s of simulated time at 0.02 s
STEP_S = 0.02


def _record(path: Path, epoch_ns: int, *, wall_step_ns: int = 1_000_000) -> None:
    """A synthetic flight of three vehicles through the recorder's core: one tick per step,
    each vehicle's sample stamped with its send time; wall time runs at its own pace (here
    50x faster than simulated time, and with a step back, as a wall clock may)."""
    vehicles = [SyntheticVehicle(s) for s in (1, 2, 3)]
    with path.open("wb") as f:
        writer = RecordWriter(f)
        core = FlightRecorder(writer, epoch_ns=epoch_ns)
        core.write_header(WALL0_NS)
        writer.attach("plan.json", "application/json", b"{}", epoch_ns, WALL0_NS)
        wall = WALL0_NS
        for k in range(STEPS + 1):
            t = round(k * STEP_S, 9)
            wall += wall_step_ns if k != 100 else -5 * wall_step_ns  # NTP steps the clock
            core.on_sample("cdf/sim/clock", ClockTick(k, t).encode(), wall)
            for v in vehicles:
                data = v.frames(k, t)
                if data:
                    core.on_sample(f"cdf/mav/{v.sysid}/out", data, wall, round(t * 1e9))
            core.on_sample("cdf/mav/1/in", v.gcs_heartbeat(), wall)  # no send time: the tick's
        writer.finish()


def test_log_times_are_the_epoch_plus_simulated_time(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _record(path, EPOCH_NS)
    rec = read_record(path)
    run = rec.metadata["run"]
    assert run[EPOCH_KEY] == str(EPOCH_NS) and rec.epoch_ns == EPOCH_NS
    assert run["epoch_utc"] == "2025-12-11T05:48:20.123456789Z"
    assert run["clock"].startswith("log_time: epoch_ns + simulated ns")
    ticks = [m for m in rec.messages if m.topic == "cdf/sim/clock"]
    for m in ticks:  # raw: the tick's own time
        assert rec.sim_time_ns(m) == round(ClockTick.decode(m.data).t_s * 1e9)
    decoded = [m for m in rec.messages if m.topic.startswith("cdf/uav/")]
    assert decoded and all(m.log_time_ns % 100_000_000 == EPOCH_NS % 100_000_000
                           for m in decoded if m.topic.endswith("/pose"))  # fmt: skip
    # every message of the record lies on the run's timeline, from t = 0 to the last tick
    times = [rec.sim_time_ns(m) for m in rec.messages]
    assert min(times) == 0 and max(times) == round(STEPS * STEP_S * 1e9)
    # per channel, log times never step back (whatever the wall clock did)
    last: dict[str, int] = {}
    for m in rec.messages:
        assert m.log_time_ns >= last.get(m.topic, 0), m.topic
        last[m.topic] = m.log_time_ns


def test_the_pure_core_without_an_epoch_keeps_simulated_time() -> None:
    buf = io.BytesIO()
    core = FlightRecorder(RecordWriter(buf))
    core.write_header(WALL0_NS)
    assert core.on_sample("cdf/sim/clock", ClockTick(3, 0.3).encode(), WALL0_NS) == 300_000_000
    core.writer.finish()
    with pytest.raises(RecordError, match="epoch_ns"):
        FlightRecorder(RecordWriter(io.BytesIO()), epoch_ns=-1)


def test_run_epoch_of_the_metadata() -> None:
    assert run_epoch_ns({}) == 0  # a record from before the epoch: log time = simulated
    assert run_epoch_ns({"run": {"scenario": "x"}}) == 0
    assert run_epoch_ns({"run": {EPOCH_KEY: "12"}}) == 12
    for bad in ("soon", "-5", "1.5"):
        with pytest.raises(McapFileError, match=EPOCH_KEY):
            run_epoch_ns({"run": {EPOCH_KEY: bad}})


def _tlog_stamps_us(path: Path) -> list[int]:
    """The big-endian microsecond stamp of every frame of a tlog (walks the MAVLink 2
    framing: magic 0xFD, payload length, incompatibility flags: signed adds 13 bytes)."""
    data = path.read_bytes()
    stamps, i = [], 0
    while i < len(data):
        (us,) = struct.unpack_from(">Q", data, i)
        i += 8
        assert data[i] == 0xFD
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        stamps.append(us)
    return stamps


def test_replay_and_tlog_use_the_run_timeline(tmp_path: Path) -> None:
    """The replay's t_s is simulated time; the tlog's stamps are epoch + simulated time:
    monotonic although the wall clock stepped back, and spanning the simulated duration
    (not the 50x shorter wall time of the recording)."""
    from sim.record.replay import read_run, write_tlog

    path = tmp_path / "run.mcap"
    _record(path, EPOCH_NS)
    run = read_run(path)
    assert run.epoch_ns == EPOCH_NS == run.tlog_epoch_ns()
    t_s = [m.t_s for m in run.messages]
    assert t_s == sorted(t_s) and t_s[0] == 0.0 and t_s[-1] == pytest.approx(STEPS * STEP_S)
    tlog = tmp_path / "run.tlog"
    with tlog.open("wb") as fh:
        frames = write_tlog(run.messages, fh, run.tlog_epoch_ns())
    stamps = _tlog_stamps_us(tlog)
    assert len(stamps) == frames > 100
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert stamps[0] == EPOCH_NS // 1000  # t = 0
    span_us = stamps[-1] - stamps[0]
    assert span_us == pytest.approx(STEPS * STEP_S * 1e6, abs=STEP_S * 1e6)


def test_two_epochs_give_the_same_simulated_record(tmp_path: Path) -> None:
    """Two recordings of one flight with different epochs: the same simulated times and
    data, and the same behaviour-baseline digests (which bucket simulated time)."""
    from tests.behaviour_baseline import channel_digests

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _record(a, EPOCH_NS)
    _record(b, EPOCH_NS + 86_400 * 10**9 + 7)  # the next day
    ra, rb = read_record(a), read_record(b)
    assert ra.epoch_ns != rb.epoch_ns
    assert [(m.topic, ra.sim_time_ns(m), m.data) for m in ra.messages] == [
        (m.topic, rb.sim_time_ns(m), m.data) for m in rb.messages
    ]
    end_a, digests_a = channel_digests(a)
    end_b, digests_b = channel_digests(b)
    assert end_a == end_b == pytest.approx(STEPS * STEP_S) and digests_a == digests_b
    assert "cdf/uav/1/pose" in digests_a


def test_a_record_without_epoch_stamps_its_tlog_from_publish_time(tmp_path: Path) -> None:
    """A record without a real epoch (0: the pure core's default; an older record has none):
    its t_s is its log time and its tlog starts at the first publish time, still monotonic."""
    from sim.record.replay import read_run, write_tlog

    path = tmp_path / "old.mcap"
    _record(path, 0)
    run = read_run(path)
    assert run.messages[0].t_s == 0.0
    assert run.tlog_epoch_ns() == WALL0_NS + 1_000_000  # the first sample's arrival
    tlog = tmp_path / "old.tlog"
    with tlog.open("wb") as fh:
        write_tlog(run.messages, fh, run.tlog_epoch_ns())
    stamps = _tlog_stamps_us(tlog)
    assert stamps == sorted(stamps) and stamps[0] == (WALL0_NS + 1_000_000) // 1000


def test_every_record_segment_of_a_run_gets_the_run_epoch(tmp_path: Path) -> None:
    from sim.run.launcher import LaunchConfig, _observer_argv_builder

    config = LaunchConfig(scenario_path=None, plan_path=None, log_dir=tmp_path)
    argv = _observer_argv_builder(
        config, ["py", "-m", "sim"], "tcp/127.0.0.1:7447", tmp_path / "plan.json", None, (),
        EPOCH_NS,
    )  # fmt: skip
    for k, note in ((1, None), (2, "the recorder died")):
        cmd = argv(k, note)
        assert cmd[cmd.index("--epoch-ns") + 1] == str(EPOCH_NS), cmd
