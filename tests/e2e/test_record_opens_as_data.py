"""The flight record opens as data in the viewers (issue 13, point 3), on a real recorded run.

The small scenario is flown in-process. Every message of a decoded channel decodes against the
schema the file holds for it (the Foxglove types as protobuf, with the FileDescriptorSet as
schema data; the project's own cdf.* types as JSON with their JSON schema), and
`rerun mcap convert` (the rerun executable beside this Python) imports the UAV poses as pose
components (InstancePoses3D translations and quaternions) and the events as TextLog, not as
`McapMessage` blobs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 600
SYSIDS = range(1, 7)
DECODED_PREFIXES = ("cdf/uav/", "cdf/fleet/", "cdf/world/", "cdf/events")


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.scenarios_small import small_scenario_toml

    base = tmp_path_factory.mktemp("as_data")
    toml = base / "small.toml"
    toml.write_text(small_scenario_toml())
    out = base / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "run", str(toml), "--in-process", "--log-dir", str(out),
         "--no-figures", "--no-status", "--rerun", "off"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out / "run.mcap"


def _decoded_channels(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """{topic: [(log_time_ns, message decoded against the file's own schema)]}, checking
    each channel's encodings on the way."""
    from mcap.reader import make_reader

    from sim.record.topics import decode_message

    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if not channel.topic.startswith(DECODED_PREFIXES) or "/onboard/" in channel.topic:
                continue
            assert schema is not None, channel.topic
            if schema.name.startswith("foxglove."):
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
                doc = decode_message("protobuf", schema.name, message.data, schema.data)
            else:
                assert schema.name.startswith("cdf.")
                assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
                doc = json.loads(message.data)
                assert set(doc) <= set(json.loads(schema.data)["properties"]), channel.topic
            out.setdefault(channel.topic, []).append((message.log_time, doc))
    return out


def test_every_decoded_message_decodes_against_its_schema(record: Path) -> None:
    channels = _decoded_channels(record)
    for s in SYSIDS:
        for leaf in ("pose", "setpoint", "attitude", "setpoint_full", "deviation"):
            assert len(channels[f"cdf/uav/{s}/{leaf}"]) > 100, (s, leaf)
        for _, pose in channels[f"cdf/uav/{s}/pose"]:
            assert pose["frame_id"] == "world" and pose["pose"] is not None
            q = pose["pose"]["orientation"]
            assert sum(q[k] ** 2 for k in "xyzw") == pytest.approx(1.0)
    for topic in ("cdf/fleet/scene", "cdf/world/presence", "cdf/events", "cdf/fleet/safety"):
        assert channels[topic], topic
    scene = channels["cdf/fleet/scene"][-1][1]
    assert {"leaders", "nfz/0"} <= {e["id"] for e in scene["entities"]}
    grid = channels["cdf/world/presence"][0][1]
    rows = len(grid["data"]) // grid["row_stride"]
    assert grid["column_count"] * grid["cell_stride"] == grid["row_stride"] and rows > 0
    events = [doc for _, doc in channels["cdf/events"]]
    assert {e["name"] for e in events} == {str(s) for s in SYSIDS}
    assert any(e["message"] == "Mission complete" and e["level"] == 2 for e in events)  # INFO


def test_rerun_imports_poses_and_events_as_components(record: Path, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from sim.record.mcap_io import read_messages
    from sim.record.topics import decoded

    rerun = Path(sys.executable).with_name("rerun")
    rrd = tmp_path / "x.rrd"
    proc = subprocess.run(
        [str(rerun), "mcap", "convert", str(record), "-o", str(rrd)],
        capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0 and rrd.exists(), proc.stdout + proc.stderr
    components: dict[str, set[str]] = {}
    translations: dict[str, dict[int, list[float]]] = {}
    texts: list[str] = []
    for chunk in RrdReader(rrd).stream():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        components.setdefault(entity, set()).update(batch.schema.names)
        if "InstancePoses3D:translations" in batch.schema.names:
            rows = batch.column("InstancePoses3D:translations").to_pylist()
            times = batch.column("message_log_time").cast("int64").to_pylist()
            by_time = translations.setdefault(entity, {})
            for t, r in zip(times, rows, strict=True):
                by_time[t] = r[0]
        if entity == "cdf/events" and "TextLog:text" in batch.schema.names:
            texts += [r[0] for r in batch.column("TextLog:text").to_pylist()]
    messages = read_messages(record)
    for s in SYSIDS:
        for topic in (f"cdf/uav/{s}/pose", f"cdf/uav/{s}/setpoint"):
            got = components[topic]
            assert {"InstancePoses3D:translations", "InstancePoses3D:quaternions"} <= got
            assert "McapMessage:data" not in got, topic
            want = {m.log_time_ns: decoded(m)["pose"]["position"] for m in messages
                    if m.topic == topic}  # fmt: skip
            got_xyz = translations[topic]
            assert sorted(got_xyz) == sorted(want), topic
            for t, p in want.items():  # rerun keeps float32
                assert got_xyz[t] == pytest.approx([p["x"], p["y"], p["z"]], abs=1e-5)
    assert "TextLog:text" in components["cdf/events"]
    assert "McapMessage:data" not in components["cdf/events"]
    sent = [decoded(m)["message"] for m in messages if m.topic == "cdf/events"]
    assert Counter(texts) == Counter(sent) and "Mission complete" in texts
    # the scene and the grid: decoded through their protobuf schemas (rerun's reflection)
    for topic in ("cdf/fleet/scene", "cdf/world/presence"):
        assert "McapMessage:data" not in components[topic], topic
