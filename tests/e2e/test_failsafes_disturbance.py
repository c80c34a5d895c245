"""Failsafes that keep the formation safe, on the bus, under a simulated push (issue 10,
point 6: "NFZ breach predicted or deviation beyond delta: hold and report").

Each test is one real run of `python -m sim run` (world, vehicle processes, ground station,
recorder) of a small scenario with one `--disturbance`: the vehicle process hosting the UAV
adds a constant acceleration to its state during a window of simulated time, a gust its
autopilot does not know of (`vehicle.disturbance`). Everything asserted comes from the run's
outputs: summary.json (from the frames that crossed the bus), ground_station.json and the
recorder's run.mcap (the decoded deviation channel, the vehicles' STATUSTEXT events).

- deviation beyond delta: follower 5 is pushed up (an updraft, away from every other UAV:
  they all fly at one altitude) hard enough to leave delta; the ground station's supervision
  reports CAUSE_DEVIATION for it within 1 s of simulated time of the deviation exceeding
  delta (on the recorder's channel), holds the formation and lands it together.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_sim_run_bus import REPO, _small

pytestmark = pytest.mark.e2e

START_AT_S = 26.0
"""The common mission start of a bus run (gate t_k1 = 25 s + 1 s margin)."""
TIMEOUT_S = 600


def _fly(tmp_path: Path, scenario: Path, *disturbances: str) -> tuple[Path, str, int]:
    """One run through the launcher, recorded (no rerun, no figures); (run folder, stderr,
    exit status)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
           "--no-figures", "--no-status", "--rerun", "off"]  # fmt: skip
    for d in disturbances:
        cmd += ["--disturbance", d]
    done = subprocess.run(
        cmd, cwd=REPO, capture_output=True, text=True, errors="backslashreplace",
        timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    return out, done.stdout + done.stderr, done.returncode


def _channel(out: Path, topic: str) -> list[tuple[float, dict[str, Any]]]:
    """(simulated time s, decoded JSON) of every message of one channel of run.mcap."""
    from sim.mcap_io import read_record

    rec = read_record(out / "run.mcap")
    return [(m.log_time_ns / 1e9, json.loads(m.data)) for m in rec.messages if m.topic == topic]


def _events(out: Path, sysid: int) -> list[tuple[float, str]]:
    return [(t, e["message"]) for t, e in _channel(out, "cdf/events") if e["name"] == str(sysid)]


def _assert_held_and_landed(gs: dict[str, Any], summary: dict[str, Any]) -> None:
    """The fleet held, then landed together after the hold; everyone on the ground; 2 eps."""
    fault = gs["fault"]
    assert fault["hold_t_s"] is not None and fault["land_t_s"] is not None, fault
    assert fault["hold_t_s"] - fault["detected_t_s"] <= 1.0, fault
    assert fault["land_t_s"] - fault["hold_t_s"] >= gs["supervision"]["fault_hold_s"] - 1e-6
    assert [p["phase"] for p in gs["phases"]][-4:] == ["hold", "land", "landing", "failed"]
    for sysid, final in gs["final"].items():
        assert final["armed"] is False and final["landed"] is True, (sysid, final)
    assert summary["min_separation_m"] >= summary["required_separation_m"], summary
    assert summary["mission_complete"] is False
    assert summary["ground_station_status"] == 1
    assert summary["failure"] == "ground station exited with status 1", summary["failure"]


VICTIM = 5
"""The middle follower of the small scenario (followers are 4..6)."""
PUSH_AT_S = START_AT_S + 8.0
UPDRAFT = f"{VICTIM}:{PUSH_AT_S:g}:1.0:0,0,3"
"""3 m/s^2 up for 1 s: the position loop holds it to about 0.55 m above its desired
position (delta 0.3 m), and lets it back as soon as the push ends."""


def test_a_follower_pushed_beyond_delta_is_reported_and_the_fleet_held_and_landed(
    tmp_path: Path,
) -> None:
    out, output, status = _fly(tmp_path, _small(tmp_path), UPDRAFT)
    assert status == 1, output
    summary = json.loads((out / "summary.json").read_text())
    gs = json.loads((out / "ground_station.json").read_text())
    assert summary["disturbances"] == [
        {"sysid": VICTIM, "start_t_s": PUSH_AT_S, "duration_s": 1.0,
         "accel_enu_m_s2": [0.0, 0.0, 3.0]}
    ]  # fmt: skip
    fault = gs["fault"]
    assert fault is not None, gs["failure"]
    assert (fault["sysid"], fault["cause"]) == (VICTIM, "deviation"), fault
    # the deviation as the recorder saw it on the bus: first beyond delta after the push
    deviation = _channel(out, f"cdf/uav/{VICTIM}/deviation")
    beyond = [t for t, d in deviation if t >= PUSH_AT_S and d["deviation_m"] > d["delta_m"]]
    assert beyond, "the push never took the follower beyond delta"
    exceeded_t_s = beyond[0]
    assert 0.0 <= fault["detected_t_s"] - exceeded_t_s <= 1.0, (fault, exceeded_t_s)
    assert fault["onset_t_s"] == pytest.approx(exceeded_t_s, abs=0.11), (fault, exceeded_t_s)
    # only the pushed vehicle left delta before the hold; it was pushed up, not sideways
    for sysid in range(1, summary["vehicles"] + 1):
        if sysid != VICTIM:
            early = [d["deviation_m"] for t, d in _channel(out, f"cdf/uav/{sysid}/deviation")
                     if PUSH_AT_S <= t <= fault["hold_t_s"]]  # fmt: skip
            assert max(early) <= summary["delta_m"], (sysid, max(early))
    _assert_held_and_landed(gs, summary)
    assert f"vehicle {VICTIM} deviates" in gs["failure"] and f"vehicle {VICTIM} deviates" in output
    # the vehicle's own autopilot never knew: no failsafe of its own, it obeyed the hold
    assert summary["failsafes"] == 0
    assert any("mission -> hold: commanded" in text for _, text in _events(out, VICTIM))
    print(json.dumps({"fault": fault, "exceeded_t_s": exceeded_t_s,
                      "latency_s": fault["detected_t_s"] - exceeded_t_s,
                      "min_separation_m": summary["min_separation_m"]}))  # fmt: skip
