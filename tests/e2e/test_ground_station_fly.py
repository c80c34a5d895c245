"""`python -m ground_station fly` against the real world and vehicle processes on loopback.

Three processes, all started with subprocess: the world (`python -m sim world`: the zenoh
router and the lockstep clock, one participant), one vehicle process hosting 3 leaders and
1 follower (`python -m vehicle`), and the ground station (`python -m ground_station fly`,
one MAVSDK instance for the fleet over zenoh). The plan is the small test scenario reduced to
one follower, planned with `python -m ground_station plan`. Readiness is read from each
process's ready line; every wait has a timeout that fails the test.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
PARTICIPANT = "fly-e2e"
READY_TIMEOUT_S = 60.0
FLY_TIMEOUT_S = 300.0


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _one_follower_toml() -> str:
    text = small_scenario_toml(with_zone=True)
    new = "followers_initial_xy_m = [[3.5, 4.0]]"
    return re.sub(r"^followers_initial_xy_m = .*$", new, text, count=1, flags=re.M)


def _fleet_file(plan: dict[str, Any]) -> dict[str, Any]:
    """The vehicles' fleet file for a plan (what the launcher writes)."""
    sc = plan["scenario"]
    positions = sc["leaders_initial_xy_m"] + sc["followers_initial_xy_m"]
    return {
        "home": sc["home"],
        "airframe": sc["airframe"],
        "takeoff_altitude_m": sc["z_m"],
        "period_s": 0.02,
        "leader_sysids": [1, 2, 3],
        "vehicles": [
            {"sysid": i + 1, "initial_position_enu_m": [p[0], p[1], 0.0]}
            for i, p in enumerate(positions)
        ],
    }


def _wait_line(proc: subprocess.Popen[str], pattern: str, timeout_s: float) -> str:
    """The first stdout line matching `pattern`; fails after timeout_s."""
    import selectors

    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    seen: list[str] = []
    try:
        while time.monotonic() < end:
            if not sel.select(timeout=max(0.0, end - time.monotonic())):
                continue
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if re.search(pattern, line):
                return line
    finally:
        sel.close()
    err = proc.stderr.read() if proc.stderr is not None and proc.poll() is not None else ""
    pytest.fail(f"no line matching {pattern!r} within {timeout_s:g} s: {seen!r} {err[-2000:]}")


def _stop(proc: subprocess.Popen[str], grace_s: float = 10.0) -> int:
    """Exit status of proc: it may end by itself within grace_s, else SIGTERM (20 s)."""
    try:
        return proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        pass
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=20.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"{proc.args!r} did not stop on SIGTERM")


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fly_plan")
    scenario = d / "one_follower.toml"
    scenario.write_text(_one_follower_toml(), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", str(scenario), "--out", str(d),
         "--no-figures", "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return d / "plan.json"


@pytest.fixture
def fleet_on_bus(plan_file: Path, tmp_path: Path) -> Iterator[str]:
    """World + vehicle processes on a free port; yields the endpoint."""
    port = _free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    fleet = tmp_path / "fleet.json"
    fleet.write_text(json.dumps(_fleet_file(json.loads(plan_file.read_text()))), "utf-8")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    world = subprocess.Popen(
        [sys.executable, "-m", "sim", "world", "--listen", endpoint,
         "--participants", PARTICIPANT, "--max-sim-s", "400"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    vehicles: subprocess.Popen[str] | None = None
    try:
        _wait_line(world, r"world ready", READY_TIMEOUT_S)
        vehicles = subprocess.Popen(
            [sys.executable, "-m", "vehicle", "--config", str(fleet), "--sysids", "1-4",
             "--name", PARTICIPANT, "--connect", endpoint],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        _wait_line(vehicles, r'"ready"', READY_TIMEOUT_S)
        yield endpoint
    finally:
        # The world first: its stop tick ends the vehicle process, which then leaves cleanly.
        if world.poll() is None:
            world.send_signal(signal.SIGTERM)
        vehicles_rc = _stop(vehicles) if vehicles is not None else 0
        world_rc = _stop(world)
    assert (world_rc, vehicles_rc) == (0, 0)


def _fly(plan_file: Path, endpoint: str, log_dir: Path) -> tuple[Any, dict[str, Any]]:
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(plan_file), "--connect",
         endpoint, "--log-dir", str(log_dir), "--no-status", "--timeout-s", "240"],
        cwd=REPO, capture_output=True, text=True, timeout=FLY_TIMEOUT_S,
    )  # fmt: skip
    print(out.stdout)
    print(out.stderr[-3000:], file=sys.stderr)
    doc_path = log_dir / "ground_station.json"
    assert doc_path.exists(), f"rc {out.returncode}: {out.stderr[-3000:]}"
    return out, json.loads(doc_path.read_text())


def test_fly_small_plan_exits_0_and_writes_ground_station_json(
    plan_file: Path, fleet_on_bus: str, tmp_path: Path
) -> None:
    out, doc = _fly(plan_file, fleet_on_bus, tmp_path / "run")
    assert out.returncode == 0, f"{doc.get('reason')}\n{out.stderr[-3000:]}"
    assert "Traceback" not in out.stderr and "free()" not in out.stderr
    assert doc["ok"] and doc["mission_complete"] and doc["failure"] is None
    assert doc["vehicles"] == 4
    s = doc["summary"]
    assert s["max_deviation_m"] <= s["delta_m"]
    assert s["min_separation_m"] >= s["required_separation_m"]
    assert s["nfz_violations"] == 0 and s["fleet_samples"] > 100
    assert doc["final_position_error_m"] < 0.5
    assert doc["upload_wall_time_s"] > 0.0  # recorded; its spread is `sim reliability`'s figure
    assert [p["phase"] for p in doc["phases"]] == [
        "discover", "upload", "verify", "arm", "takeoff", "climb", "start", "mission",
        "land", "landing", "done",
    ]  # fmt: skip
    for v in doc["final"].values():
        assert v["armed"] is False and v["landed"] is True and v["mode"] == "STANDBY"
    assert any("mission complete" in e["text"].lower() for e in doc["events"])
    gate = doc["gate"]
    assert gate["used"] is True
    phases = {p["phase"]: p for p in doc["phases"]}
    assert phases["start"]["t_s"] == gate["t_k1_s"]
    assert phases["land"]["t_s"] == gate["t_k2_s"]
    # Commands only while the clock is held: the world must honour PauseRequest.
    assert gate["honoured"], "the world did not hold the clock at a PauseRequest step"


@pytest.mark.parametrize("run", range(5))
def test_fly_exit_is_clean_every_time(
    run: int, plan_file: Path, fleet_on_bus: str, tmp_path: Path
) -> None:
    out, doc = _fly(plan_file, fleet_on_bus, tmp_path / f"run{run}")
    assert out.returncode == 0, f"{doc.get('reason')}\n{out.stderr[-3000:]}"
    assert out.stderr == "", out.stderr[-3000:]  # no abort, no traceback, no MAVSDK error
    assert out.stdout.startswith("fly: OK")


def test_fly_bad_connect_is_one_line_exit_2(plan_file: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(plan_file), "--connect", "nope"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0
    assert out.stderr.startswith("error: --connect") and "'nope'" in out.stderr


def test_fly_missing_plan_is_exit_2(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(tmp_path / "none.json")],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2 and out.stderr.startswith("error: ")
    assert "Traceback" not in out.stderr


def test_fly_without_a_router_fails_with_one_line_exit_1(plan_file: Path) -> None:
    port = _free_tcp_port()
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(plan_file), "--connect",
         f"tcp/127.0.0.1:{port}", "--timeout-s", "2", "--no-status"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr
    errors = [ln for ln in out.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "cannot reach the zenoh router" in errors[0]
    assert "Traceback" not in out.stderr


def test_fly_with_a_key_keeps_the_key_out_of_its_outputs(plan_file: Path, tmp_path: Path) -> None:
    """--key-file (issue 11): only the path is on the command line; the report names the
    key by its id; neither the report nor stdout nor stderr holds the key. (No router: the
    flight fails at once, through the same report writer as any flight.)"""
    from fleet_wire.signing import SigningKey, write_key_file

    key = SigningKey.generate()
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, key)
    port = _free_tcp_port()
    log_dir = tmp_path / "out"
    out = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(plan_file), "--connect",
         f"tcp/127.0.0.1:{port}", "--timeout-s", "2", "--no-status", "--log-dir", str(log_dir),
         "--key-file", str(key_file)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr
    text = (log_dir / "ground_station.json").read_text()
    signing = json.loads(text)["signing"]
    assert signing["key_id"] == key.key_id and signing["downlink_accepted"] == 0
    for secret in (key.secret.hex(), key.secret.hex().upper()):
        assert secret not in text and secret not in out.stdout and secret not in out.stderr
    bad = tmp_path / "open.key"
    bad.write_text(key.secret.hex() + "\n")
    bad.chmod(0o644)
    refused = subprocess.run(
        [sys.executable, "-m", "ground_station", "fly", str(plan_file), "--key-file", str(bad)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert refused.returncode == 2 and refused.stderr.startswith("error: --key-file: ")
    assert refused.stderr.count("\n") == 1 and key.secret.hex() not in refused.stderr
