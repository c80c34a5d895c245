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
  delta (on the recorder's channel), holds the formation and lands it together;
- NFZ breach predicted: the small scenario with its no-fly zone moved 1.2 m north of leader
  2's final position; while leader 2 holds there (the others still fly), it is pushed north,
  toward the zone. Its own geofence predicts the breach from its measured motion (the
  desired position 1 s ahead shifted by the tracking error) while it is still more than
  epsilon from the zone, brakes and holds (FAILSAFE, STATUSTEXT CRITICAL); the ground station
  sees the claim (MAV_STATE_CRITICAL) confirmed, holds the fleet and lands it. No UAV comes
  within epsilon of the zone.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_sim_run_bus import REPO, _small
from tests.scenarios_small import small_scenario_toml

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
    """(simulated time s, decoded message) of every message of one channel of run.mcap."""
    from sim.record.mcap_io import read_record
    from sim.record.topics import decoded

    rec = read_record(out / "run.mcap")
    return [(rec.sim_time_ns(m) / 1e9, decoded(m)) for m in rec.messages
            if m.topic == topic]  # fmt: skip


def _events(out: Path, sysid: int) -> list[tuple[float, str]]:
    return [(t, e["message"]) for t, e in _channel(out, "cdf/events") if e["name"] == str(sysid)]


def _assert_held_and_landed(gs: dict[str, Any], summary: dict[str, Any]) -> None:
    """The fleet held, then landed together after the hold; everyone on the ground; 2 eps."""
    fault = gs["fault"]
    assert fault["hold_t_s"] is not None and fault["land_t_s"] is not None, fault
    # the hold follows the detection (asserted within 1 s) with the world held in between:
    # the hold came 1.3 s after it once under load while the ground station paced the world
    # with pauses of its own (a pacing reopen released the fault's pause); a PaceLimit cannot
    assert 0.0 <= fault["hold_t_s"] - fault["detected_t_s"] <= 1.0, fault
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


NFZ_LEADER = 2
"""Leader 2 of the small scenario reaches its target (14, 9) at mission time 16 s and holds
it until the plan ends (24 s)."""
NFZ_ZONE = "[[12.0, 10.2], [15.5, 10.2], [15.5, 11.5], [12.0, 11.5]]"
"""1.2 m north of (14, 9), 2 m or more from every other UAV's path."""
NFZ_PUSH_AT_S = START_AT_S + 18.0
NORTH_GUST = f"{NFZ_LEADER}:{NFZ_PUSH_AT_S:g}:0.6:0,3,0"
"""3 m/s^2 north for 0.6 s: about 0.63 m of drift at its peak (the position loop), while the
drift's velocity makes the predicted position cross into the zone about 0.4 s in."""


def _nfz_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "small_nfz.toml"
    zone = f"""
[[no_fly_zones]]
name = "kiosk"
vertices_xy_m = {NFZ_ZONE}
"""
    path.write_text(small_scenario_toml(with_zone=False) + zone)
    return path


def test_a_leader_pushed_toward_a_no_fly_zone_predicts_the_breach_holds_and_the_fleet_lands(
    tmp_path: Path,
) -> None:
    out, output, status = _fly(tmp_path, _nfz_scenario(tmp_path), NORTH_GUST)
    assert status == 1, output
    summary = json.loads((out / "summary.json").read_text())
    gs = json.loads((out / "ground_station.json").read_text())
    assert [d["sysid"] for d in summary["disturbances"]] == [NFZ_LEADER]
    # the vehicle's own fence: a predicted breach from its measured motion, CRITICAL
    failsafes = [(t, e["message"]) for t, e in _channel(out, "cdf/events")
                 if e["name"] == str(NFZ_LEADER) and e["level"] == 2 + 3
                 and e["message"].startswith("Failsafe:")]  # fmt: skip
    assert failsafes, _events(out, NFZ_LEADER)
    fs_t_s, fs_text = failsafes[0]
    assert "fence exclusion polygon 1 breach predicted: measured motion" in fs_text, fs_text
    assert NFZ_PUSH_AT_S < fs_t_s < NFZ_PUSH_AT_S + 0.6, failsafes
    assert summary["failsafes"] == 1  # only the pushed vehicle went to its failsafe
    # ... before the push had taken it beyond delta (it is predicted, not seen)
    deviation = dict(_channel(out, f"cdf/uav/{NFZ_LEADER}/deviation"))
    at_fs = [d["deviation_m"] for t, d in deviation.items() if abs(t - fs_t_s) < 1e-6]
    assert at_fs and at_fs[0] <= summary["delta_m"], (fs_t_s, at_fs)
    # the ground station: the CRITICAL claim confirmed, within 1 s of the vehicle's failsafe
    fault = gs["fault"]
    assert fault is not None, gs["failure"]
    assert (fault["sysid"], fault["cause"]) == (NFZ_LEADER, "mode"), fault
    assert 0.0 <= fault["detected_t_s"] - fs_t_s <= 1.0, (fault, fs_t_s)
    assert f"vehicle {NFZ_LEADER} left the mission" in gs["failure"], gs["failure"]
    _assert_held_and_landed(gs, summary)
    # the push was real (north, toward the zone), and nobody came within epsilon of it
    north = [p["pose"]["position"]["y"] for t, p in _channel(out, f"cdf/uav/{NFZ_LEADER}/pose")
             if NFZ_PUSH_AT_S <= t <= NFZ_PUSH_AT_S + 3.0]  # fmt: skip
    assert max(north) > 9.0 + summary["delta_m"], max(north)
    epsilon_m = summary["required_separation_m"] / 2.0
    assert summary["nfz_violations"] == 0, summary
    assert summary["min_nfz_clearance_m"] > epsilon_m, summary
    print(json.dumps({"failsafe_t_s": fs_t_s, "fault": fault,
                      "latency_s": fault["detected_t_s"] - fs_t_s,
                      "deviation_at_failsafe_m": at_fs[0], "max_north_m": max(north),
                      "min_nfz_clearance_m": summary["min_nfz_clearance_m"],
                      "min_separation_m": summary["min_separation_m"]}))  # fmt: skip
