"""Attacks on a signed flight (issue 11, point 6): a stranger on the bus, without the key,
sends what the issue found obeyed before signing, for the whole flight:

- COMMAND_LONG force-disarm from system 77 to every vehicle, unsigned;
- COMMAND_LONG LAND in the ground station's name (245), signed with another key;
- GCS HEARTBEATs in the ground station's name, unsigned (they must not feed the link);
- POSITION_TARGET_LOCAL_NED in leader 1's name, 2 m off, on its out key (followers track
  leaders' setpoints), and LOCAL_POSITION_NED in vehicle 3's name 24 m off, and CRITICAL
  HEARTBEATs in its name (telemetry forgeries);
- the ground station's own genuine signed frames replayed on their key and copied to
  another vehicle's key.

The flight is the small scenario flown with `sim run --key-file`: it must be exactly the
unattacked signed flight (same telemetry digest to the mission's end, the same separation
and deviation, within its bounds, exit 0), and every
attacker frame is refused and counted where it arrives (vehicles, ground station, launcher).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import session_config, vehicle_in_key, vehicle_out_key
from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.signing import FrameSigner, SigningKey, write_key_file
from tests.e2e.bus_runs import free_endpoint, wait_clock
from tests.e2e.test_sim_run_bus import REPO, TIMEOUT_S, _assert_within_bounds, _small

pytestmark = pytest.mark.e2e

VEHICLES = range(1, 7)  # the small scenario's six UAVs (leaders 1-3)
ATTACKER = 77
FORCE_DISARM = 21196.0


def _sim_run(
    scenario: Path, out: Path, key_file: Path, *extra: str, record: bool = False
) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
         "--key-file", str(key_file), "--no-figures", "--no-status", "--rerun", "off",
         *([] if record else ["--no-record"]), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _forgeries(other_key: SigningKey) -> list[tuple[str, bytes]]:
    """(key, frames) of one round of the attack."""
    stranger = MavlinkCodec(ATTACKER, 190)
    gcs_name = MavlinkCodec(245, 190)
    out: list[tuple[str, bytes]] = []
    for s in VEHICLES:
        wrong = FrameSigner(other_key, s)  # the right link id for the key: only the key is wrong
        disarm = mav.MAVLink_command_long_message(s, 1, 400, 0, 0.0, FORCE_DISARM, 0, 0, 0, 0, 0)
        land = mav.MAVLink_command_long_message(s, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        beat = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)  # MAV_TYPE_GCS
        out.append((vehicle_in_key(s), stranger.encode(disarm)))
        out.append((vehicle_in_key(s), wrong.sign(gcs_name.encode(land))))
        out.append((vehicle_in_key(s), gcs_name.encode(beat)))
    leader = MavlinkCodec(1, 1)
    setpoint = mav.MAVLink_position_target_local_ned_message(
        0, 1, 0b110000000000, 2.0, 2.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    out.append((vehicle_out_key(1), leader.encode(setpoint)))
    three = MavlinkCodec(3, 1)
    position = mav.MAVLink_local_position_ned_message(0, 24.0, 24.0, -10.0, 0, 0, 0)
    critical = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 5, 3)  # MAV_STATE_CRITICAL
    out.append((vehicle_out_key(3), three.encode(position) + three.encode(critical)))
    return out


class Attacker:
    """A plain zenoh client with no key: floods forgeries and replays until stopped."""

    def __init__(self, endpoint: str, other_key: SigningKey) -> None:
        import zenoh

        self.session = zenoh.open(session_config(mode="client", connect=[endpoint]))
        self.captured: list[bytes] = []
        self.sent = 0
        self.stop = threading.Event()
        self._other_key = other_key
        self._sub = self.session.declare_subscriber(vehicle_in_key(2), self._capture)

    def _capture(self, sample: Any) -> None:
        if len(self.captured) < 200:
            self.captured.append(sample.payload.to_bytes())

    def run(self) -> None:
        while not self.stop.is_set():
            for key, data in _forgeries(self._other_key):
                self.session.put(key, data)
                self.sent += 1
            for data in list(self.captured[-5:]):  # the ground station's genuine frames
                self.session.put(vehicle_in_key(2), data)  # replayed on their key
                self.session.put(vehicle_in_key(5), data)  # copied to another vehicle's
                self.sent += 2
            self.stop.wait(0.02)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


def _stopped_signing(out: Path, name: str) -> dict[str, Any]:
    lines = (out / f"{name}.log").read_text().splitlines()
    stopped = [json.loads(line) for line in lines if line.startswith("{")]
    stats = [s["signing"] for s in stopped if "signing" in s]
    assert stats, lines[-5:]
    return dict(stats[-1])


def test_a_stranger_without_the_key_changes_nothing_in_a_signed_flight(tmp_path: Path) -> None:
    scenario = _small(tmp_path)
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, SigningKey.generate())

    reference = tmp_path / "reference"
    proc = _sim_run(scenario, reference, key_file)
    _, stderr = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, stderr[-3000:]

    attacked = tmp_path / "attacked"
    endpoint = free_endpoint()
    proc = _sim_run(scenario, attacked, key_file, "--bus", endpoint, record=True)
    attacker = None
    try:
        wait_clock(endpoint, 0.0)
        attacker = Attacker(endpoint, SigningKey.generate())
        thread = threading.Thread(target=attacker.run, daemon=True)
        thread.start()
        _, stderr = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if attacker is not None:
            attacker.stop.set()
            thread.join(timeout=30)
            attacker.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr[-3000:]
    assert attacker.sent > 1000 and attacker.captured, attacker.sent

    summary = json.loads((attacked / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    expected = json.loads((reference / "summary.json").read_text())
    # the whole flight's telemetry, to the last disarm (landing included), and to the plan's
    # end (the figure the README's table names)
    assert summary["telemetry_digest"] == expected["telemetry_digest"]
    assert summary["telemetry_digest_mission"] == expected["telemetry_digest_mission"]
    for figure in ("min_separation_m", "max_deviation_m"):
        assert summary[figure] == expected[figure], figure

    # refused and counted where they arrived
    for name in ("vehicles-1-3", "vehicles-4-6"):
        by_source = _stopped_signing(attacked, name)["dropped_by_source"]
        assert by_source.get(str(ATTACKER), 0) > 0, by_source  # the disarms
        assert by_source.get("245", 0) > 0, by_source  # forged and replayed GCS frames
    report = json.loads((attacked / "ground_station.json").read_text())
    verdicts = report["signing"]["dropped_by_verdict"]
    assert verdicts["unsigned"] > 0, verdicts  # forged telemetry never reached MAVSDK
    launcher = summary["dropped_inputs"]["launcher"]
    assert launcher.get("signing_unsigned", 0) > 0 and launcher.get("signing_bad_signature", 0) > 0
    assert launcher.get("signing_replayed", 0) + launcher.get("signing_misplaced", 0) > 0
    assert report["faults"] == [] and summary["failsafes"] == 0
    _assert_the_record_keeps_forgeries_raw_only(attacked / "run.mcap")


def _assert_the_record_keeps_forgeries_raw_only(path: Path) -> None:
    """The attacked run's MCAP: the forgeries are in the raw channels and named on the
    verdict channel; no decoded channel shows them (vehicle 3 never 24 m off; leader 1's
    setpoints never the forged one)."""
    from sim.bus.verdicts import VERDICT_TOPIC
    from sim.record.mcap_io import read_record
    from sim.record.topics import decoded

    rec = read_record(path)
    assert rec.metadata["run"]["signing"].startswith("key ")
    refused: dict[tuple[int, str], int] = {}
    for m in rec.messages:
        if m.topic == VERDICT_TOPIC:
            for r in json.loads(m.data)["rejected"]:
                k = (r["system_id"], r["verdict"])
                refused[k] = refused.get(k, 0) + 1
    assert refused.get((ATTACKER, "unsigned"), 0) > 0, refused  # the disarms
    assert refused.get((3, "unsigned"), 0) > 0, refused  # the false track and CRITICAL
    assert refused.get((245, "bad_signature"), 0) > 0, refused  # LAND with another key
    poses = [decoded(m) for m in rec.messages if m.topic == "cdf/uav/3/pose"]
    assert poses and all(abs(p["pose"]["position"]["x"]) < 20.0 for p in poses)
    assert refused.get((1, "unsigned"), 0) > 0, refused  # the forged leader setpoint
    # ... which is stamped t = 0 at 10 m up: at t = 0 leader 1 is on the ground
    setpoints = [json.loads(m.data) for m in rec.messages if m.topic == "cdf/uav/1/setpoint_full"]
    assert setpoints and not any(
        sp["timestamp"] == {"sec": 0, "nsec": 0} and sp["position_m"]["z"] == 10.0
        for sp in setpoints
    )
