"""The in-process run's recorder process never holds up the flight (issue 15).

A `RecorderProcess` (the real child process, pipe and MCAP writer) is fed 20,000 vehicle
frames while its child is stopped (SIGSTOP): far more than the pipe (64 KiB) and the backlog
(shrunk to 64 KiB here) hold. Every call returns (a blocking one would hang the test, which
then fails by its timeout); the batches that did not fit are dropped, and once the child runs
again the record holds every other frame in order plus `recorder_gap.<k>` metadata records
whose sample counts add up to the loss. A recorder that keeps up loses nothing.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from fleet_wire.mavlink import MavlinkCodec, mav
from sim.record.mcap_io import read_record
from sim.run import inprocess
from sim.run.inprocess import RecorderProcess

pytestmark = pytest.mark.e2e

N_FRAMES = 20_000
KEY = "cdf/mav/1/out"


def _frames() -> list[bytes]:
    codec = MavlinkCodec(1, 1)
    return [
        codec.encode(mav.MAVLink_heartbeat_message(2, 12, 0, k % 256, 3, 3))
        for k in range(N_FRAMES)
    ]


def _recorded(path: Path) -> tuple[list[bytes], dict[str, dict[str, str]]]:
    record = read_record(path)
    assert record.complete
    data = [m.data for m in record.messages if m.topic == KEY]
    gaps = {k: dict(v) for k, v in record.metadata.items() if k.startswith("recorder_gap")}
    return data, gaps


def test_a_stalled_recorder_drops_what_does_not_fit_and_records_the_gap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(inprocess, "RECORDER_BACKLOG_BYTES", 64 * 1024)
    frames = _frames()
    recorder = RecorderProcess(tmp_path / "run.mcap", None, None)
    os.kill(recorder.child_pid, signal.SIGSTOP)
    try:
        for k, frame in enumerate(frames):
            recorder(KEY, frame, 1_000 + k, None)  # never blocks
    finally:
        os.kill(recorder.child_pid, signal.SIGCONT)
    recorder.close()
    assert recorder.gap_samples > 0
    data, gaps = _recorded(tmp_path / "run.mcap")
    assert len(data) == N_FRAMES - recorder.gap_samples
    assert sum(int(g["samples"]) for g in gaps.values()) == recorder.gap_samples
    for g in gaps.values():
        assert 1_000 <= int(g["from_wall_ns"]) <= int(g["to_wall_ns"]) < 1_000 + N_FRAMES
    # what was kept is a subsequence of what was sent, in order
    it = iter(frames)
    assert all(any(d == f for f in it) for d in data)
    assert "samples lost in recorder gaps" in recorder.counts


def test_a_recorder_that_keeps_up_loses_nothing(tmp_path: Path) -> None:
    frames = _frames()
    recorder = RecorderProcess(tmp_path / "run.mcap", None, None)
    for k, frame in enumerate(frames):
        recorder(KEY, frame, 1_000 + k, None)
    recorder.close()
    assert recorder.gap_samples == 0
    data, gaps = _recorded(tmp_path / "run.mcap")
    assert data == frames and gaps == {}
