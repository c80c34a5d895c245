"""A whole flight signed (issue 11): `sim run --key-file K` gives the key's path to the ground
station and to every vehicle process; every frame on the bus is signed, only verified frames
are obeyed. The small scenario flies within its bounds exactly as without a key (same
telemetry digest), nothing is refused, and the key is in none of the run's files (MCAPs,
rerun recording, logs, plan, summaries) nor in any process's command line.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet_wire.signing import SigningKey, write_key_file
from tests.e2e.test_sim_run_bus import REPO, TIMEOUT_S, _assert_within_bounds, _run, _small

pytestmark = pytest.mark.e2e


def _cmdlines_while_running(argv: list[str], folder: Path) -> tuple[int, list[bytes]]:
    """Run `sim run`, read every child's /proc/<pid>/cmdline as soon as processes.json
    names them (they fly for many seconds after), then wait for the run's end."""
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    cmdlines: list[bytes] = []
    deadline = time.monotonic() + TIMEOUT_S
    listed = folder / "processes.json"
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            pids = json.loads(listed.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
            continue
        if "ground_station" in pids:
            for pid in pids.values():
                with contextlib.suppress(OSError):  # already gone: nothing to read
                    cmdlines.append(Path(f"/proc/{pid}/cmdline").read_bytes())
            break
        time.sleep(0.05)
    _, stderr = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
    assert proc.returncode == 0, stderr.decode(errors="replace")[-3000:]
    return len(cmdlines), cmdlines


def test_a_signed_flight_flies_as_an_unsigned_one_and_never_shows_the_key(
    tmp_path: Path,
) -> None:
    scenario = _small(tmp_path)
    key = SigningKey.generate()
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, key)

    plain = tmp_path / "plain"
    proc = _run(scenario, "--log-dir", plain)
    assert proc.returncode == 0, proc.stderr[-3000:]

    signed = tmp_path / "signed"
    argv = [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(signed),
            "--key-file", str(key_file), "--no-figures", "--no-status"]  # fmt: skip
    n_cmdlines, cmdlines = _cmdlines_while_running(argv, signed)
    assert n_cmdlines >= 4  # world, two vehicle processes, ground station

    summary = json.loads((signed / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    assert summary["signing"] == {"key_id": key.key_id}
    reference = json.loads((plain / "summary.json").read_text())
    assert summary["telemetry_digest"] == reference["telemetry_digest"]  # landing included
    assert summary["telemetry_digest_mission"] == reference["telemetry_digest_mission"]

    report = json.loads((signed / "ground_station.json").read_text())
    signing = report["signing"]
    assert signing["key_id"] == key.key_id
    assert signing["downlink_accepted"] > 1000 and signing["downlink_dropped"] == 0
    assert signing["uplink_signed"] > 100 and signing["uplink_unsignable"] == 0
    for name in ("vehicles-1-3", "vehicles-4-6"):
        log = (signed / f"{name}.log").read_text()
        stopped = [json.loads(line) for line in log.splitlines() if line.startswith("{")]
        stats = [s["signing"] for s in stopped if "signing" in s]
        assert stats and stats[-1]["accepted"] > 100 and stats[-1]["dropped_by_source"] == {}

    # the recorder verified the record's frames (its decoded channels: the fleet's own)
    recorded = (signed / "recorder.log").read_text()
    assert "frames verified, 0 refused (kept raw only)" in recorded, recorded[-2000:]

    secret_hex = key.secret.hex().encode()
    written = [p for p in signed.rglob("*") if p.is_file()]
    assert any(p.suffix == ".mcap" for p in written) and any(p.suffix == ".rrd" for p in written)
    contents = [(str(p), p.read_bytes()) for p in written]
    from sim.record.mcap_io import read_record  # the MCAPs' chunks are compressed: read back too

    for path in written:
        if path.suffix == ".mcap":
            rec = read_record(path)
            contents += [(f"{path}:{m.topic}", bytes(m.data)) for m in rec.messages]
            contents += [(f"{path}:{n}", bytes(a)) for n, a in rec.attachments.items()]
            contents += [(f"{path}:{n}", json.dumps(v).encode()) for n, v in rec.metadata.items()]
    for where, data in contents:
        assert key.secret not in data and secret_hex not in data, where
        assert secret_hex.upper() not in data, where
    for cmdline in cmdlines:
        assert secret_hex not in cmdline and key.secret not in cmdline
