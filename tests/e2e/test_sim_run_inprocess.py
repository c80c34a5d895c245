"""`python -m sim run --in-process`: the whole formation of case 1 and case 2 flies within the
bound that Theorem 1 assumes (issue 3, section 2), checked on summary.json; the run folder holds
the record of what would have crossed the bus (issue 5): DIR/run.mcap and the onboard logs."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.mavlink import mav
from sim.record.mcap_io import RecoveredRecord

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sim" / "scenarios"
TIMEOUT_S = 600  # first runs compile the numba kernels
SUMMARY_KEYS = {
    "mission_complete",
    "vehicles",
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
    "min_separation_m",
    "required_separation_m",
    "max_deviation_m",
    "delta_m",
    "nfz_violations",
    "min_nfz_clearance_m",
    "final_position_error_m",
}
MODES = [
    "mode standby -> takeoff",
    "mode takeoff -> hold",
    "mode hold -> mission",
    "mode mission -> hold",
    "mode hold -> land",
    "mode land -> standby",
]
WALKER = """
[[presence.bumps]]
name = "walker"
peak = 1.0
centre_xy_m = [15.0, 1.0]
sigma_m = 1.0
cutoff_sigmas = 3.0
velocity_xy_mps = [-0.5, 0.0]
t_start_s = 0.0
t_end_s = 28.0
"""


def _run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim", "run", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def _assert_flight_within_bounds(summary: dict[str, Any], vehicles: int) -> None:
    assert summary.keys() >= SUMMARY_KEYS
    assert summary["mission_complete"] is True
    assert summary["vehicles"] == vehicles
    assert summary["failsafes"] == 0
    assert summary["failure"] is None
    assert summary["max_deviation_m"] <= summary["delta_m"]
    assert summary["min_separation_m"] >= summary["required_separation_m"]
    assert summary["nfz_violations"] == 0
    assert summary["min_nfz_clearance_m"] >= 0.0
    assert summary["final_position_error_m"] <= summary["delta_m"]
    assert summary["sim_time_s"] > 0.0


def _assert_events(out: Path, vehicles: int, waypoints: int) -> None:
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    # every leader reached every waypoint, in order
    for sysid in (1, 2, 3):
        items = [e["item"] for e in events if e["sysid"] == sysid and e["kind"] == "item_reached"]
        assert items == list(range(waypoints))
    # every UAV took off, flew the mission and landed (mode changes in this order)
    for sysid in range(1, vehicles + 1):
        modes = [
            e["text"].split(":")[0] for e in events if e["sysid"] == sysid and e["kind"] == "mode"
        ]
        assert modes == MODES, modes


def _frames(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(seq, sysid, msgid) of every MAVLink 2 frame in whole-frame bytes."""
    i, n = 0, len(data)
    while i < n:
        assert data[i] == 0xFD, f"not a MAVLink 2 frame start at byte {i}"
        size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        assert i + size <= n, "a partial frame"
        yield data[i + 4], data[i + 5], data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        i += size


def _check_record(out: Path, vehicles: int, *, scenario_toml: bytes | None) -> dict[str, int]:
    """The run's MCAP opens with mcap's seeking reader (indexed) and the project's reader;
    raw channels of every vehicle with gapless sequence numbers, ticks every 0.1 s, the
    decoded channels, the attachments. Returns the message count per topic."""
    from mcap.reader import make_reader

    from fleet_wire.clock import ClockTick
    from sim.record.mcap_io import read_record

    mcap = out / "run.mcap"
    assert mcap.is_file() and not (out / "run.mcap.part").exists()
    # the run's timeline: its epoch (summary.json's, in the `run` metadata) + simulated time
    record = read_record(mcap)
    epoch = record.epoch_ns
    assert epoch > 0 and epoch == json.loads((out / "summary.json").read_text())["epoch_ns"]
    with mcap.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        raw = [f"cdf/mav/{s}/out" for s in range(1, vehicles + 1)] + ["cdf/sim/clock"]
        last_seq: dict[int, int] = {}
        frames = 0
        ticks: list[tuple[int, float]] = []
        last_log_ns = 0
        for _, channel, message in reader.iter_messages(topics=raw, log_time_order=False):
            if channel.topic == "cdf/sim/clock":
                tick = ClockTick.decode(message.data)
                ticks.append((tick.step, tick.t_s))
                assert message.log_time - epoch == round(tick.t_s * 1e9)
                continue
            # a vehicle's sample: stamped with the simulated time it was sent (a tick's)
            t_ns = message.log_time - epoch
            assert t_ns >= last_log_ns and t_ns % 100_000_000 == 0
            last_log_ns = t_ns
            sysid = int(channel.topic.split("/")[2])
            for seq, src, _ in _frames(message.data):
                assert src == sysid
                if sysid in last_seq:
                    assert (seq - last_seq[sysid]) % 256 == 1, (sysid, last_seq[sysid], seq)
                last_seq[sysid] = seq
                frames += 1
        assert sorted(last_seq) == list(range(1, vehicles + 1))
        assert frames > 100 * vehicles
        # one tick per 0.1 s of simulated time, none skipped
        assert [k for k, _ in ticks] == list(range(1, len(ticks) + 1))
        assert all(t == pytest.approx(0.1 * k, abs=1e-9) for k, t in ticks)
    assert record.complete
    assert len(record.messages) == sum(counts.values())
    assert record.attachments["plan.json"] == (out / "plan.json").read_bytes()
    assert record.attachments.get("scenario.toml") == scenario_toml
    for s in range(1, vehicles + 1):
        for topic in (f"cdf/mav/{s}/in", f"cdf/uav/{s}/pose", f"cdf/uav/{s}/setpoint",
                      f"cdf/uav/{s}/attitude", f"cdf/uav/{s}/deviation"):  # fmt: skip
            assert counts.get(topic, 0) > 0, topic
    for topic in ("cdf/fleet/safety", "cdf/fleet/scene", "cdf/events", "cdf/world/presence"):
        assert counts.get(topic, 0) > 0, topic
    return counts


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_case_flies_within_theorem_bounds(case: str, tmp_path: Path) -> None:
    """case1 recorded (with figures), case2 with --no-record (no MCAP, no onboard logs)."""
    out = tmp_path / case
    extra = [] if case == "case1" else ["--no-figures", "--no-record"]
    proc = _run(SCENARIOS / f"{case}.toml", "--in-process", "--log-dir", out, *extra)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_flight_within_bounds(summary, 18)
    plan = json.loads((out / "plan.json").read_text())
    figures = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figures) == (4 if case == "case1" else 0), figures
    # the ground station's gates: start at t_k1 + 1 s; the mission lasted as planned
    assert summary["mission_start_s"] == 26.0
    flown = summary["mission_end_s"] - summary["mission_start_s"]
    assert flown == pytest.approx(plan["duration_s"], abs=0.05)
    _assert_events(out, 18, len(plan["leader_waypoints"]))
    if case == "case1":
        counts = _check_record(out, 18, scenario_toml=(SCENARIOS / "case1.toml").read_bytes())
        assert "cdf/sim/world" not in counts  # nobody walks in case 1
        assert sorted(p.name for p in out.glob("vehicle-*.ulg")) == sorted(
            f"vehicle-{s}.ulg" for s in range(1, 19)
        )
    else:
        assert not list(out.glob("*.mcap*")) and not list(out.glob("*.ulg*"))


@pytest.fixture(scope="module")
def small_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """The six-UAV scenario with a walking person, flown in-process twice: (scenario, a, b)."""
    from tests.scenarios_small import small_scenario_toml

    base = tmp_path_factory.mktemp("small")
    toml = base / "small_walker.toml"
    text = small_scenario_toml()
    toml.write_text(text.replace("\n[airframe]", WALKER + "\n[airframe]"))
    outs = []
    for name in ("a", "b"):
        out = base / name
        proc = _run(toml, "--in-process", "--log-dir", out, "--no-figures")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        outs.append(out)
    return toml, outs[0], outs[1]


def test_small_run_folder_holds_the_bus_record(small_runs: tuple[Path, Path, Path]) -> None:
    from fleet_wire.mavlink import CMD_START_MISSION_AT, MavlinkCodec, decode_start_at
    from sim.record.mcap_io import read_record
    from vehicle.onboard_log import log_path, read_onboard_ulog

    toml, out, _ = small_runs
    summary = json.loads((out / "summary.json").read_text())
    _assert_flight_within_bounds(summary, 6)
    # the run folder's outputs: mode 0666 & ~umask (the run inherited this one), not 0600
    umask = os.umask(0o022)
    os.umask(umask)
    for name in ("plan.json", "summary.json", "ground_station.json", "events.jsonl", "run.mcap"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask, name
    plan = json.loads((out / "plan.json").read_text())
    _assert_events(out, 6, len(plan["leader_waypoints"]))
    counts = _check_record(out, 6, scenario_toml=toml.read_bytes())
    record = read_record(out / "run.mcap")
    messages = record.messages
    # the walking person: one world document per tick (and step 0's), one person in each
    world = [json.loads(m.data) for m in messages if m.topic == "cdf/sim/world"]
    assert len(world) == counts["cdf/sim/clock"] + 1
    assert all(len(doc["people"]) == 1 for doc in world)
    assert world[0]["t_s"] == 0.0 and world[-1]["t_s"] == pytest.approx(summary["sim_time_s"])
    # what the ground station sent: the common start at t_k1 = 25 s, for t = 26 s, to all
    starts: dict[int, tuple[int, int, float]] = {}
    for s in range(1, 7):
        parser = MavlinkCodec(0, 0)
        for m in messages:
            if m.topic != f"cdf/mav/{s}/in":
                continue
            for msg in parser.decode(m.data):
                if msg.get_type() == "COMMAND_LONG" and msg.command == CMD_START_MISSION_AT:
                    at = decode_start_at(msg.param1, msg.param2, msg.param3)
                    starts[s] = (msg.get_srcSystem(), record.sim_time_ns(m), at)
    assert starts == {s: (245, 25_000_000_000, 26.0) for s in range(1, 7)}
    # the onboard logs: every control step of every vehicle
    from pyulog import ULog

    for s in range(1, 7):
        n = len(read_onboard_ulog(log_path(out, s)).rows)
        assert n == round(summary["sim_time_s"] / 0.02), (s, n)
        # ... on the run's timeline: the same epoch as run.mcap's log times
        info = ULog(str(log_path(out, s))).msg_info_dict
        assert info["cdf_run_epoch_utc_us"] == summary["epoch_ns"] // 1000


def _without_the_epoch(record: RecoveredRecord) -> list[tuple[str, int, object]]:
    """(topic, simulated ns, data) of every message of a record, with each SYSTEM_TIME frame
    of the vehicles' samples (its UNIX time is the run's epoch + simulated time) replaced by
    (its UNIX time - the epoch, its time_boot_ms), after checking that the two agree."""
    from fleet_wire.decoder import WireDecoder

    system_time = mav.MAVLINK_MSG_ID_SYSTEM_TIME
    epoch_us = record.epoch_ns // 1000
    decoder = WireDecoder()
    out: list[tuple[str, int, object]] = []
    for m in record.messages:
        t_ns = record.sim_time_ns(m)
        if not m.topic.startswith("cdf/mav/"):
            out.append((m.topic, t_ns, m.data))
            continue
        buf, frames = decoder.frames(m.topic, m.data, {system_time})
        parts: list[object] = []
        for f in frames:
            if f.message_id == system_time and f.fields is not None:
                unix_us, boot_ms = int(f.fields[0]), int(f.fields[1])
                assert abs((unix_us - epoch_us) - boot_ms * 1000) <= 1000  # the one timebase
                parts.append((unix_us - epoch_us, boot_ms))
            else:
                parts.append(buf[f.start : f.end])
        out.append((m.topic, t_ns, tuple(parts)))
    return out


def test_two_in_process_runs_record_the_same_messages(
    small_runs: tuple[Path, Path, Path],
) -> None:
    """Deterministic: every message (topic, simulated time, data) the same; only publish
    times (wall clock) and the epoch (each run's own start, which the vehicles' SYSTEM_TIME
    tells too) differ."""
    from sim.record.mcap_io import read_record

    _, a, b = small_runs
    ra, rb = read_record(a / "run.mcap"), read_record(b / "run.mcap")
    assert 0 < ra.epoch_ns < rb.epoch_ns  # b flew after a
    ma, mb = _without_the_epoch(ra), _without_the_epoch(rb)
    assert len(ma) == len(mb) > 10_000
    assert any(isinstance(p, tuple) for _, _, d in ma if isinstance(d, tuple) for p in d)
    assert ma == mb
    assert (a / "events.jsonl").read_bytes() == (b / "events.jsonl").read_bytes()


def test_replay_of_the_in_process_record(
    small_runs: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    from pymavlink import mavutil

    from tests.unit.test_rerun_view import rrd_entity_times

    _, out, _ = small_runs
    summary = json.loads((out / "summary.json").read_text())
    rrd, tlog = tmp_path / "replay.rrd", tmp_path / "run.tlog"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "replay", str(out / "run.mcap"), "--save", str(rrd),
         "--export-tlog", str(tlog)],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    times = rrd_entity_times(rrd)
    for s in range(1, 7):
        first, last, rows = times[f"cdf/uav/{s}/pose"]
        assert first < 1.0 and last == pytest.approx(summary["sim_time_s"], abs=0.2), (first, last)
        assert rows > 100
        assert f"cdf/uav/{s}/deviation" in times
    for entity in ("cdf/fleet/safety/lambda1", "cdf/fleet/safety/min_separation",
                   "cdf/fleet/scene/triangle", "cdf/fleet/scene/person", "cdf/events",
                   "cdf/fleet/scene/no_fly_zones"):  # fmt: skip
        assert entity in times, entity
    # the run's own live recording (the recorder process's view) is what the replay rebuilds
    assert rrd_entity_times(out / "run.rrd") == times
    conn = mavutil.mavlink_connection(str(tlog))
    senders: set[int] = set()
    commands = 0
    stamps: list[float] = []
    while (msg := conn.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        senders.add(msg.get_srcSystem())
        commands += msg.get_type() == "COMMAND_LONG"
        stamps.append(msg._timestamp)
    conn.close()
    assert senders == {1, 2, 3, 4, 5, 6, 245}
    assert commands == 6 * 4  # arm, take-off, start-at, land per vehicle
    # one timeline: the MCAP's log times and the tlog's stamps are the run's epoch +
    # simulated time, never stepping back, spanning the simulated duration
    from sim.record.mcap_io import read_record

    record = read_record(out / "run.mcap")
    assert record.epoch_ns == summary["epoch_ns"]
    clock = [m.log_time_ns for m in record.messages if m.topic == "cdf/sim/clock"]
    assert clock == sorted(clock) and len(set(clock)) == len(clock)
    for topic in ("cdf/mav/1/out", "cdf/uav/1/pose", "cdf/fleet/safety"):
        log_times = [m.log_time_ns for m in record.messages if m.topic == topic]
        assert log_times == sorted(log_times), topic
    span_ns = max(m.log_time_ns for m in record.messages) - record.epoch_ns
    assert min(m.log_time_ns for m in record.messages) == record.epoch_ns  # t = 0
    assert span_ns / 1e9 == pytest.approx(summary["sim_time_s"], abs=1e-6)
    assert stamps == sorted(stamps)
    # the tlog stamps whole microseconds (epoch_ns // 1000 at t = 0); compared in them, not
    # in float seconds, where the truncation and the float's 0.24 us made it flaky
    assert round(stamps[0] * 1e6) == record.epoch_ns // 1000
    assert stamps[-1] - stamps[0] == pytest.approx(summary["sim_time_s"], abs=0.11)
    # rerun: besides the simulated timeline, the UTC one at epoch + simulated time, the same
    # in the live recording and the replay
    for path in (rrd, out / "run.rrd"):
        offsets = _utc_minus_sim_ns(path, "cdf/uav/1/pose")
        assert offsets == {record.epoch_ns}, path


def _utc_minus_sim_ns(path: Path, entity: str) -> set[int]:
    """{utc_time - sim_time (ns)} over the rows of one entity of a .rrd."""
    import numpy as np
    from rerun.chunk import RrdReader

    out: set[int] = set()
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") != entity or chunk.is_static:
            continue
        assert {"sim_time", "utc_time"} <= set(chunk.timeline_names)
        batch = chunk.to_record_batch()
        sim = batch.column("sim_time").cast("int64").to_numpy(zero_copy_only=False)
        utc = batch.column("utc_time").cast("int64").to_numpy(zero_copy_only=False)
        out |= {int(x) for x in np.unique(np.asarray(utc) - np.asarray(sim))}
    return out


def test_flies_a_given_plan(tmp_path: Path) -> None:
    from sim.record.mcap_io import read_record
    from tests.scenarios_small import small_scenario_toml

    toml = tmp_path / "small.toml"
    toml.write_text(small_scenario_toml())
    planned = tmp_path / "planned"
    proc = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", toml, "--out", planned, "--no-figures"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "flown"
    proc = _run("--plan", planned / "plan.json", "--in-process", "--log-dir", out, "--no-figures")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    _assert_flight_within_bounds(json.loads((out / "summary.json").read_text()), 6)
    # the plan flown is the plan given, and the record says so (no scenario file given)
    given = json.loads((planned / "plan.json").read_text())
    flown = json.loads((out / "plan.json").read_text())
    assert flown["leader_waypoints"] == given["leader_waypoints"]
    record = read_record(out / "run.mcap")
    assert record.attachments["plan.json"] == (out / "plan.json").read_bytes()
    assert "scenario.toml" not in record.attachments


def test_unwritable_log_dir_is_one_line_exit_2(tmp_path: Path) -> None:
    from tests.scenarios_small import small_scenario_toml

    toml = tmp_path / "small.toml"
    toml.write_text(small_scenario_toml())
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = _run(toml, "--in-process", "--log-dir", blocker / "run", "--no-figures")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "file" in lines[0], lines
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["sim/scenarios/case1.toml", "--log-dir", "X", "--speed", "0"], "--speed"),
        (["sim/scenarios/case1.toml", "--log-dir", "X", "--bus", "nonsense"], "--bus"),
        (["--in-process", "--log-dir", "X"], "scenario"),
        (["missing.toml", "--in-process", "--log-dir", "X"], "missing.toml"),
        (["--plan", "missing.json", "--in-process", "--log-dir", "X"], "missing.json"),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], needle: str, tmp_path: Path) -> None:
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    proc = _run(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
    assert not (tmp_path / "X").exists()


def test_plan_for_another_scenario_is_refused(tmp_path: Path) -> None:
    planned = tmp_path / "planned"
    proc = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", SCENARIOS / "case1.toml",
         "--out", planned, "--no-figures"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "flown"
    proc = _run(SCENARIOS / "case2.toml", "--plan", planned / "plan.json", "--in-process",
                "--log-dir", out)  # fmt: skip
    assert proc.returncode == 2
    assert "planned for scenario 'case1'" in proc.stderr
    assert not out.exists()
