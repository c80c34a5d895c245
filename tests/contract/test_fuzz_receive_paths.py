"""The bus readers' receive paths under hostile input (issue 10, point 1 and 2).

The attack rows of the issue, each as it was found, and then a short fuzz campaign
(`sim.fuzz`, the same generator as `python -m sim fuzz --inputs 1000000`) over every reader:
no exception escapes, what is invalid is counted, memory stays flat.
"""

from __future__ import annotations

import io
import json
import math
import struct
from pathlib import Path

import pytest

from fleet_wire.clock import ClockTick
from fleet_wire.decoder import build_frame
from fleet_wire.mavlink import mav
from sim.fuzz import TARGET_NAMES, SampleFuzzer, build_targets, run_campaign
from sim.record.mcap_io import RecordWriter
from sim.record.recorder import FlightRecorder
from sim.run.telemetry import FleetTelemetry

pytestmark = pytest.mark.contract

SHORT_FRAME = b"\xfe\0\0\0\0\0\0\0"
"""The 8-byte MAVLink 1 frame that raised struct.error in the recorder and ended a flight."""


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ground_station.plan_io import build_plan_document, write_json_atomic
    from ground_station.planner.planning import plan_deformation
    from ground_station.trajectory import build_leader_trajectory
    from tests.scenarios_small import small_scenario

    scenario = small_scenario()
    result = plan_deformation(scenario, progress=False)
    doc = build_plan_document(scenario, result, build_leader_trajectory(result, scenario))
    return write_json_atomic(tmp_path_factory.mktemp("plan") / "plan.json", doc)


def _position(sysid: int, x: float, y: float, z: float) -> bytes:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    msg = mav.MAVLink_local_position_ned_message(100, x, y, z, 0.0, 0.0, 0.0)
    return bytes(msg.pack(link))


def test_short_mavlink1_frame_on_any_key_is_counted_not_raised() -> None:
    core = FlightRecorder(RecordWriter(io.BytesIO()))
    good = _position(3, 1.0, 2.0, -10.0)
    for key in ("cdf/mav/3/in", "cdf/mav/3/out"):
        core.on_sample(key, SHORT_FRAME, 1)
        core.on_sample(key, SHORT_FRAME + good, 2)
    assert core.counts.wire.bad_crc == 4
    assert core.counts.frames == 2  # the valid frame behind it, on each key
    assert "dropped 4 invalid inputs" in core.counts.line()


def test_non_finite_values_are_counted_not_raised() -> None:
    """NaN attitude raised ValueError in the JSON writer; NaN/inf positions, ticks and world
    positions are not data: each is dropped and counted."""
    core = FlightRecorder(RecordWriter(io.BytesIO()))
    link = mav.MAVLink(None, srcSystem=2, srcComponent=1)
    attitude = mav.MAVLink_attitude_message(100, math.nan, 0.0, math.inf, 0.0, 0.0, 0.0)
    core.on_sample("cdf/mav/2/out", bytes(attitude.pack(link)), 1)
    core.on_sample("cdf/mav/2/out", _position(2, math.nan, 0.0, 0.0), 2)
    core.on_sample("cdf/mav/2/out", _position(2, 1e30, 0.0, 0.0), 3)
    for t_s in (math.nan, math.inf, -1.0, 1e300):
        core.on_sample("cdf/sim/clock", struct.pack("<QdB", 5, t_s, 0), 4)
    core.on_sample("cdf/sim/clock", ClockTick(7, 0.14).encode(), 5)
    world = {"t_s": 1.0, "people": [{"x_m": math.inf, "y_m": 0.0}]}
    core.on_sample("cdf/sim/world", json.dumps(world).encode(), 6)
    core.on_sample("cdf/sim/world", b"[" * 5000 + b"]" * 5000, 7)
    assert core.counts.invalid_fields == 5
    assert core.counts.invalid_ticks == 4
    assert core.t_ns == 140_000_000  # only the valid tick moved the record's clock
    from sim.record import topics as tp

    assert not core.writer.has_channel(tp.pose_topic(2))
    assert not core.writer.has_channel(tp.attitude_topic(2))
    core.writer.finish()


@pytest.mark.slow
def test_launcher_telemetry_drops_bad_positions_and_bounds_its_groups() -> None:
    telemetry = FleetTelemetry((1, 2))
    telemetry.feed("cdf/mav/1/out", _position(1, math.nan, 0.0, 0.0))
    assert telemetry.invalid_values == 1
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for t_ms in range(5000):  # positions stamped with ever new times, never completed
        msg = mav.MAVLink_local_position_ned_message(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        telemetry.feed("cdf/mav/1/out", bytes(msg.pack(link)))
    assert telemetry._sampler.pending_stamps <= 4096
    assert telemetry.incomplete_groups == 5000


def test_fuzzer_is_deterministic_and_mixes_every_kind() -> None:
    a = [next(iter(SampleFuzzer(7))) for _ in range(1)]
    first = SampleFuzzer(7)
    second = SampleFuzzer(7)
    samples = [next(first) for _ in range(2000)]
    assert samples == [next(second) for _ in range(2000)]
    assert a[0] == samples[0]
    keys = {k for k, _ in samples}
    assert "cdf/sim/clock" in keys and "cdf/sim/world" in keys
    assert any(k.endswith("/in") for k in keys) and any(k.endswith("/out") for k in keys)
    assert any(d[:1] == b"\xfe" for _, d in samples)  # MAVLink 1


@pytest.mark.slow
@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_short_campaign_every_reader_survives(small_plan: Path) -> None:
    """20,000 hostile samples into each reader (decoder, recorder, launcher telemetry, view,
    ground-station downlink, UDP bridge, vehicle host): no exception (nor a numpy or rerun
    warning: an overflow or a malformed chunk is data silently lost); frames decoded and
    invalid input counted; RSS grows by less than 64 MiB between the first tenth and the
    end."""
    targets = build_targets(TARGET_NAMES, str(small_plan))
    assert [t.name for t in targets] == list(TARGET_NAMES)
    result = run_campaign(20_000, seed=11, targets=targets)
    assert result.first_errors == {}
    assert result.total_crashes == 0
    for name in ("recorder", "telemetry", "view", "ground_station"):
        counts = result.counts[name]
        assert counts["frames"] > 1000, name
        assert counts["bad_crc"] > 100 and counts["skipped_bytes"] > 10_000, name
    assert result.counts["recorder"]["invalid_ticks"] > 100
    assert result.counts["bridge"]["frames_to_udp"] > 1000
    assert result.counts["bridge"]["bad_frames"] > 100
    # the keyed core signed the trusted source's valid frames and refused the other's
    assert result.counts["bridge"]["keyed_frames_signed"] > 100
    assert result.counts["bridge"]["keyed_refused"] > 10
    vehicle = result.counts["vehicle"]
    assert vehicle.get("bad_frame", 0) > 100
    # the hosted vehicles kept their 1 Hz HEARTBEAT through it all (6 UAVs)
    assert vehicle["heartbeats_sent"] >= 6 * (vehicle["simulated_ms"] // 1000)
    assert result.rss_last_mib - result.rss_first_mib < 64.0


def test_valid_frames_still_decode_among_garbage() -> None:
    """The recorder sees every valid frame a key carries, whatever garbage surrounds it."""
    core = FlightRecorder(RecordWriter(io.BytesIO()))
    frames = [_position(4, float(k), 0.0, -10.0) for k in range(50)]
    junk = [bytes([0xFD, 200, 0, 0]), bytes([0xFE, 250]), b"\x00" * 3, build_frame(32, b"")[:-1]]
    for k, frame in enumerate(frames):
        core.on_sample("cdf/mav/4/out", junk[k % len(junk)] + frame, k)
    assert core.counts.frames >= 50
    assert core.counts.decoded >= 50
