"""`sim run` refuses a fleet of several MAVLink networks where it cannot fly it yet (issue 15):
on the bus, and in-process with the record; one line, exit 2, nothing written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sim.bench_flight import fleet_size, write_plan

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("mode", [[], ["--in-process"]], ids=["bus", "in-process-record"])
def test_a_fleet_of_two_networks_is_refused_before_anything_runs(
    mode: list[str], tmp_path: Path
) -> None:
    assert fleet_size(24) == 256  # two MAVLink networks of up to 244
    plan = write_plan(24, tmp_path / "plan")
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "run", "--plan", str(plan), "--log-dir", str(out), *mode],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "256 UAVs" in lines[0] and "2 MAVLink networks" in lines[0], lines[0]
    assert "--no-record" in lines[0]
    assert not out.exists()  # nothing written
