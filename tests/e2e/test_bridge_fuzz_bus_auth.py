"""`sim bridge` and `sim fuzz --connect` attached to an authenticated run (`sim run
--bus-credentials FILE`), with real processes on loopback, all beside one flight of the small
scenario:

- (1) a bridge given the credentials file logs in as the observer `bridge` and a pymavlink
  ground station on its UDP port receives every vehicle's HEARTBEAT;
- (2) the same bridge without credentials gets no session: it never prints its ready line and
  sends nothing, while the first one relays the whole fleet;
- (3) a fuzzer logged in as the observer `spy` (`--bus-credentials FILE --role spy`) publishes
  valid and invalid frames, clock ticks and world messages all flight long, and the router
  drops every one: the mission completes within its bounds, and no reader (vehicle hosts,
  launcher, ground station, recorder, world) counted a single bad input (on the plain bus a
  fuzzer makes each of them count hundreds: `tests/e2e/test_fuzz_during_flight.py`);
- (4) no password in either tool's output or on its command line;
- (5) on a bare authenticated router (`tests/e2e/zenoh_clients.AccessBus`), a fuzzer logged in
  as a vehicle host (`--role vehicles-1-2`) gets through on its own vehicles' out keys only:
  every other fuzzed put (other vehicles' keys, in keys, clock, world) is dropped.

The command-line refusals (`--allow-commands` with credentials, bad files and roles) are unit
tests: `tests/unit/test_bus_login_args.py`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from fleet_wire import bus_access as ba
from fleet_wire.bus import vehicle_out_key
from tests.e2e.bus_runs import free_endpoint, write_bus_credentials
from tests.e2e.test_bus_auth_run import VEHICLES, _finish, _sim_run, _vehicle_hosts
from tests.e2e.test_sim_run_bus import _small
from tests.e2e.test_world_clock import REPO, Proc, free_port
from tests.e2e.zenoh_clients import AccessBus

pytestmark = pytest.mark.e2e

SPY = "spy"
READY_TIMEOUT_S = 300.0
FUZZ_RATE_HZ = 500


@dataclass
class AttachedRun:
    summary: dict[str, Any]
    passwords: dict[str, str]
    bridge_ready: str
    bridge_stopped: str
    heartbeats: set[int]  # systems whose HEARTBEAT came through the logged-in bridge
    plain_bridge_lines: list[str]  # what the bridge without credentials printed meanwhile
    plain_gcs_messages: int  # what its ground station received meanwhile
    plain_bridge_waiting: bool  # it was still running (waiting for a session) at the end
    world_log: str
    fuzz_ready: str
    fuzz_result: dict[str, Any]
    texts: dict[str, bytes]  # the tools' output and /proc/<pid>/cmdline, read while alive


def _heartbeats(conn: Any, want: set[int], timeout_s: float) -> set[int]:
    seen: set[int] = set()
    deadline = time.monotonic() + timeout_s
    while seen != want and time.monotonic() < deadline:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None:
            seen.add(msg.get_srcSystem())
    return seen


def _drain(conn: Any) -> int:
    n = 0
    while conn.recv_match(blocking=False) is not None:
        n += 1
    return n


@pytest.fixture(scope="module")
def attached_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AttachedRun]:
    folder = tmp_path_factory.mktemp("attached")
    names = ["world", "ground_station", "launcher", *_vehicle_hosts(), "recorder", "bridge", SPY]
    creds = folder / "secrets" / "bus.json"
    passwords = write_bus_credentials(creds, names)
    endpoint = free_endpoint()
    out = folder / "run"
    port, plain_port = free_port(), free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    plain_gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{plain_port}", source_system=255)
    started: list[Proc] = []
    launcher = None
    try:
        # the tools first: they wait for the router, and their start-up alone can take longer
        # than the small flight on a loaded machine (as in test_fuzz_during_flight)
        bridge = Proc(["-m", "sim", "bridge", "--udp", f"127.0.0.1:{port}", "--connect",
                       endpoint, "--bus-credentials", str(creds)])  # fmt: skip
        plain = Proc(["-m", "sim", "bridge", "--udp", f"127.0.0.1:{plain_port}", "--connect",
                      endpoint])  # fmt: skip
        fuzzer = Proc(["-m", "sim", "fuzz", "--connect", endpoint, "--bus-credentials",
                       str(creds), "--role", SPY, "--valid-frames", "--inputs", "1000000",
                       "--rate", str(FUZZ_RATE_HZ), "--seed", "7"])  # fmt: skip
        started += [bridge, plain, fuzzer]
        launcher = _sim_run(_small(folder), out, "--bus", endpoint, "--bus-credentials", creds)
        ready = bridge.expect("bridge ready", READY_TIMEOUT_S)
        fuzz_ready = fuzzer.expect("fuzz ready", READY_TIMEOUT_S)
        heartbeats = _heartbeats(gcs, set(VEHICLES), READY_TIMEOUT_S)
        texts: dict[str, bytes] = {}
        for name, proc in (("bridge", bridge), ("fuzz", fuzzer)):
            with contextlib.suppress(OSError):
                texts[f"{name} cmdline"] = Path(f"/proc/{proc.popen.pid}/cmdline").read_bytes()
        plain_lines = list(plain.stdout)
        plain_messages = _drain(plain_gcs)
        bridge.popen.terminate()  # in flight: its session closes while the router is up
        assert bridge.wait() == 0, bridge.stderr()
        stopped = bridge.expect("bridge stopped")
        summary = _finish(launcher, out)
        fuzzer.popen.send_signal(signal.SIGTERM)  # the flight is over: report what was sent
        assert fuzzer.wait() == 0, fuzzer.stderr()
        fuzz_result = json.loads(fuzzer.stdout[-1])
        plain_lines = list(plain.stdout)  # until the flight's end
        plain_messages += _drain(plain_gcs)
        plain_waiting = plain.popen.poll() is None
        for name, proc in (("bridge", bridge), ("fuzz", fuzzer)):
            texts[f"{name} output"] = ("".join(proc.stdout) + proc.stderr()).encode()
        yield AttachedRun(
            summary=summary,
            passwords=passwords,
            bridge_ready=ready,
            bridge_stopped=stopped,
            heartbeats=heartbeats,
            plain_bridge_lines=plain_lines,
            plain_gcs_messages=plain_messages,
            plain_bridge_waiting=plain_waiting,
            world_log=(out / "world.log").read_text(),
            fuzz_ready=fuzz_ready,
            fuzz_result=fuzz_result,
            texts=texts,
        )
    finally:
        for proc in started:  # the plain bridge is still waiting for a session: SIGTERM ends it
            if proc.popen.poll() is None:
                proc.popen.terminate()
                try:
                    proc.popen.wait(timeout=60)
                except Exception:
                    proc.popen.kill()
                    proc.popen.wait(timeout=10)
            for stream in (proc.popen.stdout, proc.popen.stderr):
                if stream is not None:
                    stream.close()
        if launcher is not None and launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
        gcs.close()
        plain_gcs.close()


def test_a_bridge_with_the_credentials_file_relays_the_fleet(attached_run: AttachedRun) -> None:
    run = attached_run
    assert "logged in as observer bridge" in run.bridge_ready, run.bridge_ready
    assert "uplink read-only" in run.bridge_ready
    assert run.heartbeats == set(VEHICLES)
    assert "0 frames to the bus" in run.bridge_stopped, run.bridge_stopped
    assert "vehicles seen: " + ", ".join(map(str, VEHICLES)) in run.bridge_stopped


def test_a_bridge_without_credentials_gets_no_session(attached_run: AttachedRun) -> None:
    # while the logged-in bridge relayed every vehicle, and until the flight's end
    ready = [x for x in attached_run.plain_bridge_lines if x.startswith("bridge ready")]
    assert ready == [] and attached_run.plain_gcs_messages == 0
    assert attached_run.plain_bridge_waiting  # not an exit: it waited for a session all along


def test_a_fuzzing_observer_changes_nothing(attached_run: AttachedRun) -> None:
    run = attached_run
    assert f"as observer {SPY}" in run.fuzz_ready, run.fuzz_ready
    result = run.fuzz_result
    assert result["user"] == SPY and result["stopped_by"] == "signal 15", result
    assert result["invalid_only"] is False and result["inputs"] >= FUZZ_RATE_HZ, result
    summary = run.summary  # _finish: the mission completed within its bounds, exit 0
    dropped = summary["dropped_inputs"]
    for host in _vehicle_hosts():
        assert dropped[host] == {"dropped": {}, "rejected_inputs": {}, "clock_rejected": {}}, host
    for reader in ("launcher", "ground_station", "recorder"):
        assert dropped[reader]["bad_crc"] == 0, (reader, dropped[reader])
    assert dropped["recorder"]["internal_errors"] == 0
    assert "rejected 0 inputs" in run.world_log and "ignored a bad message" not in run.world_log


def test_no_password_in_the_tools_output_or_command_line(attached_run: AttachedRun) -> None:
    run = attached_run
    assert {"bridge cmdline", "fuzz cmdline", "bridge output", "fuzz output"} <= set(run.texts)
    leaks = {
        (name, place)
        for name, password in run.passwords.items()
        for place, data in run.texts.items()
        if password.encode() in data
    }
    assert leaks == set()


def test_a_fuzzing_vehicle_host_gets_through_on_its_own_keys_only(tmp_path: Path) -> None:
    host = "vehicles-1-2"
    credentials = ba.generate_credentials({host: [1, 2], "vehicles-3-3": [3]}, ["recorder"])
    bus = AccessBus(credentials, tmp_path)
    try:
        path = tmp_path / "bus.json"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump({c.username: c.password for c in credentials.all()}, f)
        done = subprocess.run(
            [sys.executable, "-m", "sim", "fuzz", "--connect", bus.endpoint, "--bus-credentials",
             str(path), "--role", host, "--valid-frames", "--inputs", "4000", "--rate", "4000",
             "--seed", "3"],
            cwd=REPO, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert f"as vehicle_host {host}" in done.stdout, done.stdout
        own = {vehicle_out_key(1), vehicle_out_key(2)}
        assert bus.accepted.wait_for(vehicle_out_key(1))  # the positive control arrived
        assert bus.accepted.keys() <= own, bus.accepted.keys() - own
    finally:
        bus.close()
