"""The ready-line protocol (fleet_wire.readiness) between the launcher and its children.

Round trips of both shapes, the exact lines the children have always printed (tests and
scripts wait for them), the rejection of malformed lines, and that every child's ready
line is written by `ready_line` (so the launcher's parser and the writers cannot drift).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet_wire.errors import FleetWireError
from fleet_wire.readiness import (
    Ready,
    ReadyLineError,
    parse_ready_line,
    ready_line,
    ready_role,
)

pytestmark = pytest.mark.contract

ROOT = Path(__file__).resolve().parents[2]


def test_text_shape_is_the_children_lines() -> None:
    line = ready_line("world", "listening on tcp/127.0.0.1:7447")
    assert line == "world ready: listening on tcp/127.0.0.1:7447"
    assert parse_ready_line(line) == Ready("world", "listening on tcp/127.0.0.1:7447")
    assert parse_ready_line(line + "\n") == Ready("world", "listening on tcp/127.0.0.1:7447")
    assert ready_line("record") == "record ready"
    assert parse_ready_line("record ready") == Ready("record")


def test_json_shape_is_the_vehicle_host_line() -> None:
    line = ready_line("vehicles-1-3", sysids=[1, 2, 3])
    # exactly what `python -m vehicle` has always printed (tests wait for '{"ready"')
    assert line == json.dumps({"ready": "vehicles-1-3", "sysids": [1, 2, 3]})
    assert line.startswith('{"ready"')
    assert parse_ready_line(line) == Ready("vehicles-1-3", None, {"sysids": [1, 2, 3]})
    assert ready_role(line) == "vehicles-1-3"


_roles = st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9_.-]{0,20}\Z")
_details = st.text(
    alphabet=st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1
).filter(lambda s: s.strip() == s and s != "")


@given(_roles, st.none() | _details)
def test_text_round_trip(role: str, detail: str | None) -> None:
    assert parse_ready_line(ready_line(role, detail)) == Ready(role, detail)


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.text(),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(), inner, max_size=3),
    max_leaves=8,
)


@given(_roles, st.dictionaries(st.text().filter(lambda k: k != "ready"), _json, min_size=1))
def test_json_round_trip(role: str, fields: dict[str, object]) -> None:
    assert parse_ready_line(ready_line(role, **fields)) == Ready(role, None, fields)


@pytest.mark.parametrize(
    "line",
    [
        "",
        "ready",
        "ready: x",
        "world ready:",  # a colon without a detail
        "world ready: ",  # a blank detail
        "world ready:  listening",  # detail with leading blank
        "world  ready: x",
        "world ready x",
        "world is ready: x",
        "wo rld ready: x",
        "-world ready: x",
        "World Ready: x",
        "world ready: x\ny",
        '{"ready": "v"',  # truncated JSON
        '{"sysids": [1], "ready": "v"}',  # "ready" not the first key
        '{"ready": true}',  # the role is a name
        '{"ready": ""}',
        '{"ready": "a b"}',
        "[1, 2]",
        '{"record_counts": {}}',  # a counts line, not a ready line
        "mission complete (multi-process): 18 UAVs",
    ],
)
def test_malformed_lines_are_rejected(line: str) -> None:
    with pytest.raises(ReadyLineError):
        parse_ready_line(line)
    assert ready_role(line) is None


def test_bad_arguments_are_rejected() -> None:
    for role in ("", "a b", "-x", "x:y", "wörld"):
        with pytest.raises(ReadyLineError, match="role"):
            ready_line(role, "detail")
    for detail in ("", " ", "two\nlines", " padded"):
        with pytest.raises(ReadyLineError, match="detail"):
            ready_line("world", detail)
    with pytest.raises(ReadyLineError, match="not both"):
        ready_line("world", "x", sysids=[1])
    with pytest.raises(ReadyLineError, match="role's key"):
        ready_line("world", ready=1)
    with pytest.raises(ReadyLineError, match="not JSON"):
        ready_line("world", sysids={1, 2})
    assert issubclass(ReadyLineError, FleetWireError)
    assert issubclass(ReadyLineError, ValueError)


def test_every_child_writes_its_ready_line_with_the_protocol() -> None:
    """No ready line is hand-formatted in the children, none parsed by hand in the launcher."""
    writers = {
        "sim/world/process.py": 'ready_line("world"',
        "sim/record/recorder.py": '"record",',
        "sim/view/live.py": '"view",',
        "sim/bridge.py": '"bridge",',
        "sim/fuzz.py": 'ready_line("fuzz"',
        "vehicle/bus_link.py": "ready_line(cfg.name, sysids=",
    }
    for path, call in writers.items():
        text = (ROOT / path).read_text()
        assert call in text, path
        role = "vehicle" if path.startswith("vehicle") else path.split("/")[1].removesuffix(".py")
        assert f'f"{role} ready' not in text and 'dumps({"ready"' not in text, path
    launcher = (ROOT / "sim/run/launcher.py").read_text()
    assert "ready_role" in launcher and 'startswith("world ready' not in launcher
    assert "s.startswith('{\"ready\"')" not in launcher
    assert launcher.count(".wait_ready(") >= 4
