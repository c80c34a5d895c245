"""Fault isolation on the bus (issue 10, point 3): a dying recorder does not stop the flight.

The small scenario flies as separate processes with the record on; once the ground station
is up, the recorder is killed (SIGKILL). The launcher restarts it into a second segment
(run-2.mcap, whose `segment` metadata says why), the mission completes within its bounds
(exit 0), and the killed recorder's file is still readable (run.mcap.part). With
`--bus-auth` the restarted recorder logs in again under the ACL's observer name `recorder`
(its segment has the poses: it was let in and let subscribe).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.bus_runs import free_endpoint, wait_for_child
from tests.e2e.test_sim_run_bus import REPO, SCENARIOS, _alive, _assert_within_bounds, _small

pytestmark = pytest.mark.e2e


@pytest.mark.parametrize("auth", [[], ["--bus-auth"]], ids=["plain", "bus-auth"])
def test_killed_recorder_is_restarted_and_the_flight_goes_on(
    tmp_path: Path, auth: list[str]
) -> None:
    from sim.record.mcap_io import read_record

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(_small(tmp_path)), "--log-dir", str(out),
           "--no-figures", "--no-status", "--rerun", "off", *auth]  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",
    )  # fmt: skip
    try:
        pids = wait_for_child(out, launcher, "ground_station")
        os.kill(pids["recorder"], signal.SIGKILL)
        stdout, stderr = launcher.communicate(timeout=600)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stdout + stderr
    assert "restarting it as recorder-2" in stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    assert summary["record_segments"] == ["run.mcap", "run-2.mcap"]
    second = read_record(out / "run-2.mcap")
    assert "recorder exited with status -9" in second.metadata["segment"]["note"]
    assert any(m.topic.endswith("/pose") for m in second.messages)
    first = read_record(out / "run.mcap.part")  # what the killed recorder had flushed
    assert first.metadata["run"]["scenario"] == "small"
    # one timeline for the run: both segments carry the launcher's epoch (summary.json's)
    assert first.epoch_ns == second.epoch_ns == summary["epoch_ns"] > 0
    assert not [name for name, pid in pids.items() if _alive(pid)]


def test_a_stalled_subscriber_cannot_stall_the_fleet(tmp_path: Path) -> None:
    """A client subscribed to cdf/** that takes one sample per wall second, for the whole
    case1 flight (18 UAVs: the small scenario's traffic fits in the socket buffers): the
    mission completes within its bounds, no vehicle goes to failsafe. Before (issue 10) 18 of
    18 vehicles went to failsafe in 2 of 2 runs ("vehicle 11 lost: no frame for 10.0 s of
    wall time", reproduced on the code before the change)."""
    endpoint = free_endpoint()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(SCENARIOS / "case1.toml"), "--log-dir",
           str(out), "--bus", endpoint, "--no-figures", "--no-status",
           "--rerun", "off"]  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",
    )  # fmt: skip
    slow: subprocess.Popen[str] | None = None
    try:
        wait_for_child(out, launcher, "world")
        slow = subprocess.Popen(
            [sys.executable, "-m", "tests.e2e.slow_subscriber", "--connect", endpoint],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert slow.stdout is not None
        assert slow.stdout.readline().startswith("slow subscriber ready")
        stdout, stderr = launcher.communicate(timeout=600)
    finally:
        for proc in (launcher, slow):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    assert launcher.returncode == 0, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    assert summary["failsafes"] == 0
