"""The launcher waits for a lagging recorder while it writes (`launcher.wait_while_writing`).

At 234 UAVs on the bus the recorder ended minutes behind the flight and was killed after the
fixed 60 s wait, its record unwritten and the run failed (issue 15). Now the launcher waits
as long as the record files grow, and stops only an observer that has stalled.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.run.launcher import wait_while_writing

pytestmark = pytest.mark.e2e

WRITER = """
import sys, time
path = sys.argv[1]
for _ in range(int(sys.argv[2])):
    with open(path, "ab") as f:
        f.write(b"x" * 100)
    time.sleep(0.1)
"""


def test_a_recorder_that_keeps_writing_is_waited_for(tmp_path: Path) -> None:
    # writes for about 3 s, six times the stall limit: a fixed wait of 0.5 s would cut it
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path / "run.mcap.part"), "30"])
    t0 = time.monotonic()
    try:
        assert wait_while_writing(proc, tmp_path, stall_s=0.5, poll_s=0.05)
        assert proc.returncode == 0 and time.monotonic() - t0 > 2.0
        assert (tmp_path / "run.mcap.part").stat().st_size == 3000  # everything written
    finally:
        proc.kill()
        proc.wait()


def test_a_stalled_recorder_is_given_up(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    t0 = time.monotonic()
    try:
        assert not wait_while_writing(proc, tmp_path, stall_s=0.5, poll_s=0.05)
        assert proc.poll() is None and time.monotonic() - t0 < 10.0
    finally:
        proc.kill()
        proc.wait()
