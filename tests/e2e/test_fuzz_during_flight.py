"""A flight on the bus while a stranger floods its keys with invalid input (issue 10, point 2).

The small scenario flies as separate processes (world, two vehicle processes, ground station,
recorder) on a fixed loopback port; once the ground station is up, `python -m sim fuzz
--connect` publishes invalid samples (every frame's checksum broken, garbage, cut frames,
MAVLink 1, non-finite and out-of-sequence ticks, bad world messages) on the vehicles' in and
out keys, the clock and the world key. The mission must complete within its bounds, every
process must end by itself (exit 0), and the invalid input must be counted, not acted on.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.e2e.test_sim_run_bus import REPO, _alive, _assert_within_bounds, _small

pytestmark = pytest.mark.e2e

FUZZ_INPUTS = 30_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_flight_completes_while_its_keys_are_fuzzed(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(_small(tmp_path)), "--log-dir", str(out),
           "--bus", endpoint, "--no-figures", "--no-status", "--rerun", "off"]  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",  # MAVSDK's log lines may quote bytes it was sent
    )  # fmt: skip
    fuzzer: subprocess.Popen[str] | None = None
    try:
        deadline = time.monotonic() + 300
        pids: dict[str, int] = {}
        while "ground_station" not in pids:
            assert launcher.poll() is None, launcher.communicate()
            assert time.monotonic() < deadline, "the ground station never started"
            try:
                pids = json.loads((out / "processes.json").read_text())
            except (OSError, json.JSONDecodeError):
                pids = {}
            time.sleep(0.2)  # polling a file another process writes; not a readiness wait
        fuzzer = subprocess.Popen(
            [sys.executable, "-m", "sim", "fuzz", "--connect", endpoint, "--inputs",
             str(FUZZ_INPUTS), "--rate", "3000", "--seed", "5"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        stdout, stderr = launcher.communicate(timeout=600)
        fuzz_out, fuzz_err = fuzzer.communicate(timeout=120)
    finally:
        for proc in (launcher, fuzzer):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert fuzzer.returncode == 0, fuzz_err
    sent = json.loads(fuzz_out.strip().splitlines()[-1])
    assert sent["inputs"] == FUZZ_INPUTS and sent["invalid_only"] is True
    assert launcher.returncode == 0, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    assert not [name for name, pid in pids.items() if _alive(pid)]  # every child ended
    # the invalid input reached the readers and was counted, never acted on
    dropped = summary["dropped_inputs"]
    assert dropped["launcher"]["bad_crc"] + dropped["launcher"]["unknown_message"] > 100
    assert dropped["ground_station"]["bad_crc"] > 100
    vehicle_counts = [v for k, v in dropped.items() if k.startswith("vehicles-")]
    assert len(vehicle_counts) == 2, dropped  # both vehicle processes' stopped lines
    assert sum(v["rejected_inputs"].get("bad_frame", 0) for v in vehicle_counts) > 100
    recorder = (out / "recorder.log").read_text()
    assert "0 internal errors" in recorder, recorder
    line = next(x for x in recorder.splitlines() if x.startswith("record stopped"))
    assert "dropped 0 invalid" not in line, line
    logs = "".join(p.read_text() for p in out.glob("vehicles-*.log"))
    assert "Traceback" not in logs and "Traceback" not in (out / "world.log").read_text()
