"""The flight record's MCAP core: round trip, bounded chunks, flushes, truncated-file recovery."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from sim.record.mcap_io import (
    McapFileError,
    RecordWriter,
    WriterConfig,
    read_messages,
    read_record,
)
from sim.record.topics import ChannelSpec, decoded, decoded_channel, raw_channel

pytestmark = pytest.mark.unit

_WALL0_NS = 1_700_000_000_000_000_000


def _write(
    path: Path, n: int, *, finish: bool = True, config: WriterConfig | None = None
) -> list[tuple[str, int, bytes]]:
    sent: list[tuple[str, int, bytes]] = []
    with open(path, "wb") as f:
        w = RecordWriter(f, config or WriterConfig(chunk_size_bytes=4096))
        for topic in ("cdf/mav/1/out", "cdf/mav/2/out", "cdf/sim/clock"):
            w.declare(raw_channel(topic))
        w.declare(decoded_channel("cdf/uav/1/pose"))
        w.attach("plan.json", "application/json", b"{}", 0)
        w.metadata("run", {"scenario": "test"})
        for i in range(n):
            topic = ("cdf/mav/1/out", "cdf/mav/2/out", "cdf/uav/1/pose")[i % 3]
            data = bytes([i % 251]) * (20 + i % 60)
            # wall time advances 10 ms per message: a flush every 100 messages
            w.write(topic, i * 20_000_000, _WALL0_NS + i * 10_000_000, data)
            sent.append((topic, i * 20_000_000, data))
        if finish:
            w.finish()
        else:
            f.flush()
    return sent


def test_round_trip_with_summary(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    sent = _write(path, 1000)
    got = read_messages(path)
    assert [(m.topic, m.log_time_ns, m.data) for m in got] == sent
    rec = read_record(path)
    assert rec.complete and rec.attachments == {"plan.json": b"{}"}
    assert rec.metadata == {"run": {"scenario": "test"}}
    pose = next(m for m in got if m.topic == "cdf/uav/1/pose")
    assert pose.schema_name == "foxglove.PoseInFrame" and pose.message_encoding == "protobuf"
    raw = next(m for m in got if m.topic == "cdf/mav/1/out")
    assert raw.schema_name == "" and raw.message_encoding == "mavlink2"
    # mcap's own seeking reader agrees and finds the summary
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 1000
        assert len(summary.chunk_indexes) > 10  # bounded chunks
        schemas = {s.name: s for s in summary.schemas.values()}
        pose_schema = schemas["foxglove.PoseInFrame"]
        assert pose_schema.encoding == "protobuf"
        assert pose_schema.data == decoded_channel("cdf/uav/1/pose").schema_data
        ours = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    assert ours == sent


def test_sequence_numbers_count_per_channel(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _write(path, 30)
    seqs = [m.sequence for m in read_messages(path) if m.topic == "cdf/mav/2/out"]
    assert seqs == list(range(1, 11))


def test_flush_once_per_interval_writes_complete_chunks() -> None:
    buf = io.BytesIO()
    w = RecordWriter(buf, WriterConfig(chunk_size_bytes=10_000_000))
    w.declare(ChannelSpec("t", "json"))
    w.write("t", 0, _WALL0_NS, b"x")
    size0 = len(buf.getvalue())
    w.write("t", 1, _WALL0_NS + 500_000_000, b"y")
    assert w.flushes == 0 and len(buf.getvalue()) == size0  # in the open chunk
    w.write("t", 2, _WALL0_NS + 1_000_000_000, b"z")
    assert w.flushes == 1 and len(buf.getvalue()) > size0
    assert w.maybe_flush(_WALL0_NS + 1_500_000_000) is False
    assert w.maybe_flush(_WALL0_NS + 2_000_000_000) is True


@pytest.mark.slow
def test_truncated_file_recovers_a_prefix_at_every_offset(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    sent = _write(path, 600, finish=False)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    counts = []
    for offset in [*range(0, 64), *range(64, len(data), 97), len(data)]:
        cut.write_bytes(data[:offset])
        got = read_messages(cut)  # never raises
        assert [(m.topic, m.log_time_ns, m.data) for m in got] == sent[: len(got)]
        counts.append(len(got))
    assert counts == sorted(counts)  # more bytes, never fewer messages
    # flushed every 100 messages: all but the open chunk's messages are recovered
    assert counts[-1] >= 500


def test_seeking_reader_fails_on_a_killed_writers_file_but_ours_does_not(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    sent = _write(path, 300, finish=False)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 7])  # and a torn last record
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017
        list(make_reader(f).iter_messages())
    got = read_messages(path)
    assert 0 < len(got) <= len(sent)
    assert [m.data for m in got] == [d for _, _, d in sent[: len(got)]]
    assert not read_record(path).complete


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not mcap")
    with pytest.raises(McapFileError):
        read_messages(path)


def test_bad_writer_config() -> None:
    with pytest.raises(ValueError, match="compression"):
        WriterConfig(compression="gzip")


# ---- the recorder's core with a plan (no processes) -----------------------------------------


@pytest.mark.slow
def test_recorder_core_decodes_safety_scene_presence_with_a_plan(tmp_path: Path) -> None:
    import json

    from fleet_wire.clock import ClockTick
    from fleet_wire.mavlink import CMD_START_MISSION_AT, encode_start_at, mav
    from ground_station.plan_io import build_plan_document, write_json_atomic
    from ground_station.planner.planning import plan_deformation
    from ground_station.trajectory import build_leader_trajectory
    from sim.record.recorder import FlightRecorder, load_context
    from tests.e2e.test_recorder import SyntheticVehicle, _pack
    from tests.scenarios_small import small_scenario

    scenario = small_scenario()
    result = plan_deformation(scenario, progress=False)
    doc = build_plan_document(scenario, result, build_leader_trajectory(result, scenario))
    plan = write_json_atomic(tmp_path / "plan.json", doc)
    toml = tmp_path / "s.toml"
    toml.write_text("name = 'small'\n")
    ctx = load_context(str(plan), str(toml))
    assert ctx is not None and ctx.monitor.sysids == (1, 2, 3, 4, 5, 6)
    path = tmp_path / "rec.mcap"
    vehicles = [SyntheticVehicle(s) for s in range(1, 7)]
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    with open(path, "wb") as f:
        core = FlightRecorder(RecordWriter(f), ctx)
        core.write_header(_WALL0_NS)
        wall = _WALL0_NS
        p1, p2, p3 = encode_start_at(1.0)
        start = gcs.command_long_encode(1, 1, CMD_START_MISSION_AT, 0, p1, p2, p3, 0, 0, 0, 0)
        core.on_sample("cdf/mav/1/in", _pack(gcs, start), wall)
        for k in range(1, 151):  # 3 s of simulated time
            t = round(k * 0.02, 9)
            wall += 1_000_000
            core.on_sample("cdf/sim/clock", ClockTick(k, t).encode(), wall)
            if k % 5 == 0:
                world = {"t_s": t, "people": [{"x_m": 3.0, "y_m": 4.0}]}
                core.on_sample("cdf/sim/world", json.dumps(world).encode(), wall)
            for v in vehicles:
                data = v.frames(k, t)
                if data:
                    core.on_sample(f"cdf/mav/{v.sysid}/out", data, wall)
        core.writer.finish()
    rec = read_record(path)
    assert rec.attachments["plan.json"] == plan.read_bytes()
    assert rec.attachments["scenario.toml"] == b"name = 'small'\n"
    run = rec.metadata["run"]
    assert run["scenario"] == "small" and run["sysids"] == "1,2,3,4,5,6"
    assert float(run["lambda_min"]) == pytest.approx(ctx.monitor.lambda_min)
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for m in rec.messages:
        if m.topic.startswith(("cdf/uav/", "cdf/fleet/", "cdf/world/", "cdf/events")):
            by_topic.setdefault(m.topic, []).append(decoded(m))
    safety = by_topic["cdf/fleet/safety"]
    assert len(safety) == 30  # every fleet sample (10 Hz)
    assert safety[0]["required_separation_m"] == pytest.approx(0.6)
    assert all(s["min_separation_m"] > 0 for s in safety)
    deviation = by_topic["cdf/uav/4/deviation"]
    assert len(deviation) == 21  # from the mission start at 1.0 s to 3.0 s
    assert deviation[0]["delta_m"] == pytest.approx(0.3)
    grids = by_topic["cdf/world/presence"]
    assert len(grids) == 1  # a static field: once
    g = grids[0]
    assert isinstance(g["column_count"], int) and isinstance(g["data"], bytes)
    assert g["fields"] == [{"name": "presence", "offset": 0, "type": 7}]  # FLOAT32
    assert g["data"] and len(g["data"]) % g["row_stride"] == 0  # whole rows of float32
    scenes = by_topic["cdf/fleet/scene"]
    assert len(scenes) == 31  # the first tick, then every 0.1 s
    ids = {e["id"] for e in scenes[-1]["entities"]}
    assert ids == {"leaders", "nfz/0", "person/0"}
    person = next(e for e in scenes[-1]["entities"] if e["id"] == "person/0")
    assert person["spheres"][0]["pose"]["orientation"]["w"] == 1.0
    encodings = {m.topic: m.message_encoding for m in rec.messages}
    assert encodings["cdf/fleet/scene"] == encodings["cdf/uav/2/pose"] == "protobuf"
    assert encodings["cdf/fleet/safety"] == encodings["cdf/uav/4/deviation"] == "json"
    schemas = {m.topic: m.schema_name for m in rec.messages}
    assert schemas["cdf/fleet/scene"] == "foxglove.SceneUpdate"
    assert schemas["cdf/world/presence"] == "foxglove.Grid"
    assert schemas["cdf/events"] == "foxglove.Log"
    assert schemas["cdf/uav/2/setpoint"] == "foxglove.PoseInFrame"


def test_recorder_stamps_raw_samples_and_counts_gaps_per_sender() -> None:
    """A vehicle sample's attached send time is its raw log_time (the last tick otherwise);
    sequence gaps are counted per MAVLink sender: a ground station's broadcast, the same
    frame on every vehicle's in key, is not a gap, a frame the recorder never saw is."""
    from fleet_wire.clock import ClockTick
    from fleet_wire.mavlink import mav
    from sim.record.recorder import FlightRecorder
    from tests.e2e.test_recorder import _pack

    buf = io.BytesIO()
    core = FlightRecorder(RecordWriter(buf))
    gcs = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    vehicle = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    core.on_sample("cdf/sim/clock", ClockTick(3, 0.3).encode(), _WALL0_NS)
    broadcast = _pack(gcs, hb)
    for key in ("cdf/mav/1/in", "cdf/mav/2/in", "cdf/mav/3/in"):
        core.on_sample(key, broadcast, _WALL0_NS)
    core.on_sample("cdf/mav/1/out", _pack(vehicle, hb), _WALL0_NS, sent_t_ns=400_000_000)
    assert core.counts.sequence_gaps == 0
    _pack(vehicle, hb)  # a frame that never reaches the bus
    core.on_sample("cdf/mav/1/out", _pack(vehicle, hb), _WALL0_NS, sent_t_ns=500_000_000)
    assert core.counts.sequence_gaps == 1
    assert len(core.counts.streams) == 2  # the ground station and vehicle 1
    core.writer.finish()
    buf.seek(0)
    stamps = [
        (ch.topic, msg.log_time)
        for _, ch, msg in make_reader(buf).iter_messages()
        if ch.topic.startswith(("cdf/mav/", "cdf/sim/"))
    ]
    assert stamps == [("cdf/sim/clock", 300_000_000)] + [
        (k, 300_000_000) for k in ("cdf/mav/1/in", "cdf/mav/2/in", "cdf/mav/3/in")
    ] + [("cdf/mav/1/out", 400_000_000), ("cdf/mav/1/out", 500_000_000)]
