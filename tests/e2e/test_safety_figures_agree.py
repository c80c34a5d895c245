"""One safety computation (issue 12, point 4), on a real recorded run: the recorder's MCAP
safety channels, the rerun recording's safety plots and summary.json give the same figures.

The small scenario is flown in-process with a recording and a rerun save. The recorder
(`cdf/fleet/safety`, `cdf/uav/<sysid>/deviation`) and the rerun view (`cdf/fleet/safety/*`,
`cdf/uav/<sysid>/deviation`) both score the downlinked LOCAL_POSITION_NED fleet samples: they
must agree sample by sample, exactly. summary.json of an in-process run scores the true states
every guidance period (0.02 s) instead of the 10 Hz float32 downlink, so its extrema agree with
the channels' to the sampling (1 mm here), and `flight_metrics` applied to the downlinked poses
of the record (what the multi-process launcher's summary.json scores) gives the channels'
extrema exactly.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 600
SAMPLING_TOLERANCE_M = 1e-3
"""summary.json (true states at 50 Hz) against the channels (float32 downlink at 10 Hz)."""


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.scenarios_small import small_scenario_toml

    base = tmp_path_factory.mktemp("safety")
    toml = base / "small.toml"
    toml.write_text(small_scenario_toml())
    out = base / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "run", str(toml), "--in-process", "--log-dir", str(out),
         "--no-figures", "--no-status", "--rerun", "save", "--rerun-target",
         str(out / "view.rrd")],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def _rrd_scalars(path: Path) -> dict[str, dict[int, float]]:
    """{entity: {sim_time ns: scalar}} of every temporal Scalars entity of a .rrd."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[int, float]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static or "sim_time" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        rows = out.setdefault(chunk.entity_path.lstrip("/"), {})
        for ti, v in zip(t, values, strict=True):
            rows[ti] = float(v[0])
    return out


def _channels(path: Path) -> tuple[dict[int, dict[str, Any]], dict[int, dict[int, float]]]:
    """({simulated ns: cdf/fleet/safety doc}, {sysid: {simulated ns: deviation_m}}); simulated
    time: log time - the run's epoch."""
    from sim.record.mcap_io import read_record

    safety: dict[int, dict[str, Any]] = {}
    deviation: dict[int, dict[int, float]] = {}
    record = read_record(path)
    for m in record.messages:
        t_ns = record.sim_time_ns(m)
        if m.topic == "cdf/fleet/safety":
            safety[t_ns] = json.loads(m.data)
        elif m.topic.startswith("cdf/uav/") and m.topic.endswith("/deviation"):
            sysid = int(m.topic.split("/")[2])
            deviation.setdefault(sysid, {})[t_ns] = json.loads(m.data)["deviation_m"]
    return safety, deviation


def test_mcap_safety_channel_and_rerun_plots_are_the_same_figures(run: Path) -> None:
    safety, deviation = _channels(run / "run.mcap")
    plots = _rrd_scalars(run / "view.rrd")
    summary = json.loads((run / "summary.json").read_text())
    assert len(safety) > 500
    for name, key in (("min_separation", "min_separation_m"), ("lambda1", "lambda1"),
                      ("lambda2", "lambda2")):  # fmt: skip
        plot = plots[f"cdf/fleet/safety/{name}"]
        assert plot.keys() == safety.keys(), name  # every fleet sample, the same stamps
        mcap = np.array([safety[t][key] for t in sorted(safety)])
        np.testing.assert_array_equal(np.array([plot[t] for t in sorted(safety)]), mcap)
    # deviations: the rerun view's window ends with the plan (t_start + its duration), the
    # recorder's stays open; on the plots' stamps they are the same values
    start_ns = round(summary["mission_start_s"] * 1e9)
    for sysid in range(1, 7):
        plot = plots[f"cdf/uav/{sysid}/deviation"]
        assert min(plot) == start_ns and len(plot) > 200
        assert plot.keys() <= deviation[sysid].keys()
        for t, value in plot.items():
            assert value == deviation[sysid][t], (sysid, t)


def test_summary_json_agrees_with_the_channels(run: Path) -> None:
    from ground_station.plan_io import load_plan, plan_alphas
    from sim.record.mcap_io import read_record
    from sim.record.topics import decoded
    from sim.run.metrics import flight_metrics

    summary = json.loads((run / "summary.json").read_text())
    safety, deviation = _channels(run / "run.mcap")
    start, end = summary["mission_start_s"], summary["mission_end_s"]
    in_window = [t for t in deviation[1] if start * 1e9 <= t <= end * 1e9]
    channel_min_separation = min(doc["min_separation_m"] for doc in safety.values())
    channel_max_deviation = max(deviation[s][t] for s in deviation for t in in_window)
    channel_min_clearance = min(doc["nfz_clearance_m"] for doc in safety.values())
    # summary.json: the true states every 0.02 s (the channels' instants among them)
    for figure, channel in ((summary["min_separation_m"], channel_min_separation),
                            (summary["max_deviation_m"], channel_max_deviation),
                            (summary["min_nfz_clearance_m"], channel_min_clearance)):  # fmt: skip
        assert figure == pytest.approx(channel, abs=SAMPLING_TOLERANCE_M)
    assert summary["min_separation_m"] <= channel_min_separation + 1e-5
    assert summary["max_deviation_m"] >= channel_max_deviation - 1e-5
    # flight_metrics on the downlinked poses of the record: the channels' figures exactly
    scenario, trajectory, _ = load_plan(run / "plan.json", verify=False)
    poses: dict[int, dict[int, list[float]]] = {}
    record = read_record(run / "run.mcap")
    for m in record.messages:
        if m.topic.startswith("cdf/uav/") and m.topic.endswith("/pose"):
            p = decoded(m)["pose"]["position"]
            poses.setdefault(record.sim_time_ns(m), {})[int(m.topic.split("/")[2])] = [
                p["x"],
                p["y"],
                p["z"],
            ]
    stamps = sorted(t for t, group in poses.items() if len(group) == 6)
    assert stamps == sorted(safety)
    t_s = np.array(stamps, dtype=np.float64) / 1e9
    positions = np.array([[poses[t][s] for s in range(1, 7)] for t in stamps])
    metrics = flight_metrics(scenario, trajectory, plan_alphas(scenario), t_s, positions,
                             start, end)  # fmt: skip
    assert metrics.min_separation_m == channel_min_separation
    assert metrics.max_deviation_m == channel_max_deviation
    assert metrics.min_nfz_clearance_m == channel_min_clearance
    assert metrics.nfz_violations == summary["nfz_violations"] == 0
