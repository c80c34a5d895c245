"""A flight over a lossy radio (issue 10, point 8): `sim run --link-loss 0.3` drops 30% of the
MAVLink frames each way below MAVSDK and the vehicles' endpoints (and duplicates and reorders
5%); MAVLink's own retries (MAVSDK's, the vehicle's item re-requests) and the ground station's
retries of whole transfers and idempotent commands recover, and the live supervision does not
take lost telemetry for a silent vehicle. The small scenario, one fixed seed, within its bounds.

The success rate over seeds and the upload-time distribution are a benchmark, not this test:
`python -m sim reliability --parts loss` (case1, 20 seeds).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.e2e.test_sim_run_bus import _assert_within_bounds, _run, _small

pytestmark = pytest.mark.e2e

SEED = 1
"""A seed whose flight completes (seeds 1 and 2 both did when this test was written)."""


def test_small_scenario_completes_at_thirty_percent_loss_each_way(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _run(_small(tmp_path), "--log-dir", out, "--link-loss", "0.3",
                "--link-duplicate", "0.05", "--link-reorder", "0.05",
                "--link-seed", str(SEED))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    _assert_within_bounds(summary, summary["vehicles"])
    loss = summary["link_loss"]
    assert loss["loss"] == 0.3 and loss["seed"] == SEED
    for direction in ("uplink", "downlink"):  # the radio really lost, duplicated, reordered
        counts = loss[direction]
        assert counts["dropped"] > 0.2 * counts["offered"], counts
        assert counts["duplicated"] > 0 and counts["reordered"] > 0, counts
    assert summary["upload_wall_time_s"] is not None
    report = json.loads((out / "ground_station.json").read_text())
    assert report["faults"] == []  # lost telemetry was not taken for a fault
    # silence is judged on every frame of a vehicle (>= 3 per 10 Hz instant): 0.5 s still
    # at 30% loss, within the 1 s to detect; the single setpoint stream's gap is raised
    assert report["supervision"]["silence_s"] == 0.5
    assert report["supervision"]["setpoint_silence_s"] > 1.0
    assert report["retries"]["policy"]["upload_timeout_s"] == 1.5
