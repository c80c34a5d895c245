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
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.bus_runs import free_endpoint, wait_for_child
from tests.e2e.test_sim_run_bus import REPO, _alive, _assert_within_bounds, _small

pytestmark = pytest.mark.e2e

FUZZ_INPUTS = 1_000_000
"""More than a flight lasts at RATE_HZ: the fuzzer publishes until it is stopped."""
RATE_HZ = 1000


def test_flight_completes_while_its_keys_are_fuzzed(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(_small(tmp_path)), "--log-dir", str(out),
           "--bus", endpoint, "--no-figures", "--no-status", "--rerun", "off"]  # fmt: skip
    # The fuzzer first: its client session opens as soon as the world's router is up (a
    # fuzzer started once the ground station is up came too late on a loaded machine, its
    # start-up alone taking longer than the small scenario's flight); it publishes at
    # RATE_HZ until it is told to stop, after the flight.
    fuzzer = subprocess.Popen(
        [sys.executable, "-m", "sim", "fuzz", "--connect", endpoint, "--inputs",
         str(FUZZ_INPUTS), "--rate", str(RATE_HZ), "--seed", "5"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",  # MAVSDK's log lines may quote bytes it was sent
    )  # fmt: skip
    try:
        pids = wait_for_child(out, launcher, "ground_station")
        stdout, stderr = launcher.communicate(timeout=600)
        fuzzer.send_signal(signal.SIGTERM)  # the flight is over: stop fuzzing, report
        try:
            fuzz_out, fuzz_err = fuzzer.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            fuzzer.kill()
            fuzz_out, fuzz_err = fuzzer.communicate()
            raise AssertionError(f"the fuzzer did not stop: {fuzz_out!r} {fuzz_err!r}") from None
    finally:
        for proc in (launcher, fuzzer):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert launcher.returncode == 0, stdout + stderr
    assert fuzz_out.startswith("fuzz ready"), (fuzz_out, fuzz_err)  # it published
    assert fuzzer.returncode == 0, (fuzz_out, fuzz_err)
    sent = json.loads(fuzz_out.strip().splitlines()[-1])
    assert sent["invalid_only"] is True and sent["stopped_by"] == "signal 15", sent
    assert sent["inputs"] >= 5000, sent  # 5 s of a flight of about a wall minute, at least
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    alive = [name for name, pid in pids.items() if _alive(pid)]
    assert not alive, alive  # every child ended
    # the invalid input reached the readers and was counted, never acted on
    dropped = summary["dropped_inputs"]
    assert dropped["launcher"]["bad_crc"] + dropped["launcher"]["unknown_message"] > 100
    assert dropped["ground_station"]["bad_crc"] > 100
    vehicle_counts = [v for k, v in dropped.items() if k.startswith("vehicles-")]
    assert len(vehicle_counts) == 2, dropped  # both vehicle processes' stopped lines
    assert sum(v["rejected_inputs"].get("bad_frame", 0) for v in vehicle_counts) > 100
    assert dropped["recorder"]["bad_crc"] > 100 and dropped["recorder"]["internal_errors"] == 0
    recorder = (out / "recorder.log").read_text()
    assert "0 internal errors" in recorder, recorder
    line = next(x for x in recorder.splitlines() if x.startswith("record stopped"))
    assert "dropped 0 invalid" not in line, line
    logs = "".join(p.read_text() for p in out.glob("vehicles-*.log"))
    assert "Traceback" not in logs and "Traceback" not in (out / "world.log").read_text()
