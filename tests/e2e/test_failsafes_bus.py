"""Failsafes that keep the formation safe, on the bus (issue 10, point 6).

The small scenario flies as separate processes on a fixed loopback port; once the mission
runs (the clock `FAULT_AFTER_START_S` past the common start), a process is killed:

- the ground station (SIGKILL): every vehicle sees its liveliness token go, its link clock is
  no longer refreshed, and 5 simulated seconds later it brakes to its current desired position
  (leaders stop on their trajectory, followers keep their alpha combination), holds, and
  lands `failsafe_land_timeout_s` later. The launcher waits for the fleet to be down, exit 1;
- leader 1's own vehicle process (one UAV per process): its followers brake and hold on
  their last consistent desired positions, the ground station sees vehicle 1 silent, holds
  the rest and lands them together; exit 1 naming the process.

In both, the minimum separation over the whole flight (from the frames that crossed the bus)
stays >= 2 epsilon, and every vehicle that is still running ends on the ground, disarmed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.bus_runs import free_endpoint, wait_clock, wait_for_child
from tests.e2e.test_sim_run_bus import REPO, _alive, _small

pytestmark = pytest.mark.e2e

START_AT_S = 26.0
"""The common mission start of a bus run (gate t_k1 = 25 s + 1 s margin)."""
FAULT_AFTER_START_S = 6.0


def _launch(tmp_path: Path, endpoint: str, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(_small(tmp_path)), "--log-dir", str(out),
           "--bus", endpoint, "--no-figures", "--no-status", "--rerun", "off", *extra]  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",
    )  # fmt: skip
    return launcher, out


def _events(out: Path) -> list[tuple[float, str]]:
    from sim.record.mcap_io import read_record
    from sim.record.topics import decoded

    path = out / "run.mcap"
    rec = read_record(path if path.exists() else out / "run.mcap.part")
    found = []
    for m in rec.messages:
        if m.topic == "cdf/events":
            doc = decoded(m)
            found.append((rec.sim_time_ns(m) / 1e9, f"uav {doc['name']}: {doc['message']}"))
    return found


def _finish(launcher: subprocess.Popen[str]) -> tuple[str, str]:
    try:
        return launcher.communicate(timeout=600)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()


def test_ground_station_killed_mid_mission_the_fleet_holds_then_lands(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    launcher, out = _launch(tmp_path, endpoint)
    try:
        pids = wait_for_child(out, launcher, "ground_station")
        killed_t_s = wait_clock(endpoint, START_AT_S + FAULT_AFTER_START_S)
        os.kill(pids["ground_station"], signal.SIGKILL)
    except BaseException:
        launcher.kill()
        raise
    stdout, stderr = _finish(launcher)
    assert launcher.returncode == 1, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "ground station exited with status -9" in summary["failure"], summary["failure"]
    assert "not down" not in summary["failure"]  # the fleet landed by itself, in time
    assert summary["min_separation_m"] >= summary["required_separation_m"], summary
    n = summary["vehicles"]
    assert summary["failsafes"] == n  # every vehicle went to its failsafe
    events = _events(out)
    lost = [(t, text) for t, text in events if "link lost" in text]
    assert len({text.split(":")[0] for _, text in lost}) == n, lost
    # the failsafe started 5 simulated s (the link timeout) after the kill, within a step or
    # two of the vehicles' link clock (a refresh may have come just before the kill)
    first = min(t for t, _ in lost)
    assert killed_t_s + 4.0 <= first <= killed_t_s + 7.0, (killed_t_s, lost[:3])
    # ... held (no landing yet), then landed failsafe_land_timeout_s (30 s) later
    landed = [t for t, text in events if "without a command; landing in place" in text]
    assert len(landed) >= n and min(landed) >= first + 25.0, (first, landed[:3])
    vehicles = "".join(p.read_text() for p in out.glob("vehicles-*.log"))
    assert "the ground station left the bus" in vehicles
    # (had the ground station held the clock when it died, the world let time go on:
    # test_clock_robustness.test_release_drops_the_pause_of_a_ground_station_that_is_gone)
    assert not [name for name, pid in pids.items() if _alive(pid)]


def test_a_leader_process_killed_mid_mission_the_rest_hold_and_land(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    launcher, out = _launch(tmp_path, endpoint, "--vehicle-processes", "6")
    try:
        pids = wait_for_child(out, launcher, "ground_station")
        wait_clock(endpoint, START_AT_S + FAULT_AFTER_START_S)
        os.kill(pids["vehicles-1-1"], signal.SIGKILL)
    except BaseException:
        launcher.kill()
        raise
    stdout, stderr = _finish(launcher)
    assert launcher.returncode == 1, stdout + stderr
    assert "vehicles-1-1 exited with status -9" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "vehicles-1-1 exited with status -9 during the run" in summary["failure"]
    assert summary["min_separation_m"] >= summary["required_separation_m"], summary
    gs = json.loads((out / "ground_station.json").read_text())
    fault = gs["fault"]
    assert fault is not None and fault["sysid"] == 1, gs.get("failure")
    for sysid, final in gs["final"].items():
        if sysid != "1":
            assert final["armed"] is False and final["landed"] is True, (sysid, final)
    world = (out / "world.log").read_text()
    assert "participant 'vehicles-1-1' dropped" in world
    assert not [name for name, pid in pids.items() if _alive(pid)]
