"""`python -m sim run` without --in-process: world, vehicle processes and the MAVSDK ground
station on a real zenoh bus on loopback, in lockstep (issue 4, section 7)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.bus_runs import wait_for_child
from tests.scenarios_small import small_scenario_toml
from tests.unit.test_rerun_view import rrd_entity_times, rrd_has_blueprint

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sim" / "scenarios"
TIMEOUT_S = 900


def _run(
    *args: str | Path, timeout_s: float = TIMEOUT_S, record: bool = False
) -> subprocess.CompletedProcess[str]:
    extra = [] if record else ["--rerun", "off", "--no-record"]
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "sim",
            "run",
            *map(str, args),
            "--no-figures",
            "--no-status",
            *extra,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _assert_within_bounds(summary: dict[str, object], vehicles: int) -> None:
    assert summary["mode"] == "multi-process"
    assert summary["mission_complete"] is True, summary.get("failure")
    assert summary["vehicles"] == vehicles
    assert summary["max_deviation_m"] <= summary["delta_m"]  # type: ignore[operator]
    assert summary["min_separation_m"] >= summary["required_separation_m"]  # type: ignore[operator]
    assert summary["nfz_violations"] == 0
    assert summary["final_position_error_m"] <= summary["delta_m"]  # type: ignore[operator]
    assert summary["incomplete_position_groups"] == 0


def _small(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(small_scenario_toml())
    return path


DECODED_PREFIXES = ("cdf/uav/", "cdf/fleet/")


def _decoded_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Decoded channels of a run's MCAP: topic -> [(simulated ns, data)] (no wall times, no
    epoch: log_time - the run's epoch)."""
    from sim.record.mcap_io import read_record

    out: dict[str, list[tuple[int, bytes]]] = {}
    record = read_record(path)
    for m in record.messages:
        if m.topic.startswith(DECODED_PREFIXES):
            out.setdefault(m.topic, []).append((record.sim_time_ns(m), m.data))
    return out


def _vehicle_sequence_gaps(path: Path) -> dict[str, int]:
    """Frames missing from each vehicle's out stream in the MCAP, by MAVLink sequence number."""
    from pymavlink.dialects.v20 import common as mav

    from sim.record.mcap_io import read_messages

    parsers: dict[str, mav.MAVLink] = {}
    last: dict[str, int] = {}
    gaps: dict[str, int] = {}
    for m in read_messages(path):
        if not (m.topic.startswith("cdf/mav/") and m.topic.endswith("/out")):
            continue
        parser = parsers.setdefault(m.topic, mav.MAVLink(None))
        for msg in parser.parse_buffer(m.data) or []:
            seq = msg.get_seq()
            if m.topic in last:
                gaps[m.topic] = gaps.get(m.topic, 0) + (seq - last[m.topic] - 1) % 256
            last[m.topic] = seq
    return gaps


def test_small_scenario_flies_twice_with_identical_telemetry(tmp_path: Path) -> None:
    """Lockstep: the same scenario twice gives the same telemetry and the same decoded MCAP
    channels; the run folder holds the record (run.mcap, run.rrd, one onboard log per UAV)."""
    scenario = _small(tmp_path)
    summaries = []
    records = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        proc = _run(scenario, "--log-dir", out, record=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        summary = json.loads((out / "summary.json").read_text())
        _assert_within_bounds(summary, summary["vehicles"])
        pids = json.loads((out / "processes.json").read_text())
        assert set(pids) >= {"world", "ground_station"}
        assert not [name for name, pid in pids.items() if _alive(pid)]  # no orphans
        summaries.append(summary)
        # commands only while the world held the clock at the gates (k1, k2): what makes
        # the two runs' landings start at the same step
        gs = json.loads((out / "ground_station.json").read_text())
        assert gs["gate"]["honoured"], (gs["gate"], gs["supervision"])
        n = summary["vehicles"]
        assert {f"vehicle-{i}.ulg" for i in range(1, n + 1)} <= {p.name for p in out.iterdir()}
        assert (out / "run.rrd").stat().st_size > 0
        records.append(_decoded_messages(out / "run.mcap"))
        # every frame a vehicle sent is in the record: sequence numbers without gaps
        gaps = _vehicle_sequence_gaps(out / "run.mcap")
        assert len(gaps) == n and not any(gaps.values()), gaps
        assert "(0 sequence gaps)" in (out / "recorder.log").read_text()
    # the live recording (the recorder's view) is what a replay of the MCAP alone rebuilds
    replayed = tmp_path / "replay.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "replay", tmp_path / "run0" / "run.mcap",
         "--save", replayed],
        capture_output=True, text=True, timeout=TIMEOUT_S, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    live = rrd_entity_times(tmp_path / "run0" / "run.rrd")
    assert rrd_entity_times(replayed) == live
    assert live["cdf/uav/1/pose"][2] > 100 and rrd_has_blueprint(tmp_path / "run0" / "run.rrd")
    # a replay merges the onboard logs in: every row at the 50 Hz control rate, every event
    from sim.record.onboard import read_onboard_log

    onboard = sorted((tmp_path / "run0").glob("vehicle-*.ulg"))
    merged = tmp_path / "merged.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "replay", tmp_path / "run0" / "run.mcap",
         "--save", merged, "--onboard", *onboard],
        capture_output=True, text=True, timeout=TIMEOUT_S, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    times = rrd_entity_times(merged)
    assert {k: v for k, v in times.items() if "/onboard/" not in k} == live
    for path in onboard:
        log = read_onboard_log(path)
        _, last, rows = times[f"cdf/uav/{log.sysid}/onboard/roll_rad"]
        assert rows == len(log.rows) > 50 * 20 and last == pytest.approx(log.rows[-1, 0])
        assert times[f"cdf/uav/{log.sysid}/onboard/events"][2] == len(log.events) > 0
    # lockstep: the same scenario twice gives the same telemetry content
    assert summaries[0]["telemetry_digest"] == summaries[1]["telemetry_digest"]
    assert all(v["messages"] > 0 for v in summaries[0]["telemetry_digest"].values())
    # the MCAP's decoded channels are identical except for wall-time fields (publish_time),
    # up to the last disarm (after it the world ticks on for as long as wall time decides)
    cut_ns = summaries[0]["telemetry_digest"]["1"]["until_ms"] * 1_000_000
    assert set(records[0]) == set(records[1])
    assert any(t.endswith("/pose") for t in records[0])
    for topic, msgs in records[0].items():
        a = [m for m in msgs if m[0] <= cut_ns]
        b = [m for m in records[1][topic] if m[0] <= cut_ns]
        assert a == b, topic


def test_case1_flies_eighteen_uavs_in_lockstep(tmp_path: Path) -> None:
    out = tmp_path / "case1"
    proc = _run(SCENARIOS / "case1.toml", "--log-dir", out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, 18)
    assert summary["upload_wall_time_s"] is not None


def test_crashed_vehicle_process_ends_the_run_cleanly(tmp_path: Path) -> None:
    scenario = _small(tmp_path)
    out = tmp_path / "crash"
    cmd = [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
           "--no-figures", "--no-status"]  # fmt: skip
    launcher = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # the ground station is started once every vehicle's heartbeat was heard
        pids = wait_for_child(out, launcher, "ground_station")
        victim = next(name for name in pids if name.startswith("vehicles-"))
        os.kill(pids[victim], signal.SIGKILL)
        _, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 1
    assert victim in err.decode() and "during the run" in err.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission_complete"] is False
    assert victim in summary["failure"]
    assert not [name for name, pid in pids.items() if _alive(pid)]  # every child stopped


def test_realtime_run_is_paced_to_the_wall_clock(tmp_path: Path) -> None:
    """--realtime --speed X: the same flight, never faster than X times the wall clock."""
    out = tmp_path / "realtime"
    proc = _run(_small(tmp_path), "--log-dir", out, "--realtime", "--speed", "20")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    assert summary["clock"] == "lockstep paced at 20x real time"
    # pacing may lag (pauses for the ground station's commands), never lead
    assert summary["real_time_factor"] <= 20.0 * 1.05
