"""MAVProxy, the third-party ground station, attached to a real flight through `sim bridge`.

One keyed bus run of the small scenario, flown in real time, with two bridges in front of it:

- a **trusted, keyed** bridge (`--allow-commands --key-file K`: it signs the local GCS's frames
  with the fleet key): a scripted MAVProxy session on it sees every vehicle, lists a leader's
  mission (its waypoints at the plan's latitude and longitude), fetches the parameters and
  reads SYSTEM_TIME;
- a **read-only** bridge (the default): a second MAVProxy sees every vehicle's telemetry and
  modes, and none of its own frames reach the bus.

Both MAVProxy telemetry logs (tlogs) must hold every frame each vehicle sent while they were
attached: no gap in any vehicle's MAVLink sequence numbers (the bridge is a best-effort
subscriber of the router; issue 13 found 8.4 % of the frames missing from MAVProxy's log).
Every HEARTBEAT's mode has a name in pymavlink's PX4 table (what MAVProxy shows), never
"UNKNOWN", and each vehicle shows take-off, mission, landing and hold.
"""

from __future__ import annotations

import itertools
import json
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from fleet_wire.mavlink import GeodeticHome, enu_to_geodetic
from fleet_wire.signing import SigningKey, write_key_file
from tests.e2e.test_world_clock import Proc, free_port
from tests.ports import tcp_port_accepts
from tests.scenarios_small import small_scenario_toml
from vehicle.parameters import PARAMETERS

PARAMETER_NAMES = tuple(spec.name for spec in PARAMETERS)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

TIMEOUT_S = 120.0
"""Wall-time limit of each wait (the flight itself lasts about 65 s of real time)."""

GCS_SYSID = 255
"""MAVProxy's own system id (as QGroundControl's), not the ground station's 245."""


class Mavproxy:
    """MAVProxy on pipes: console commands in, console lines out (read by a thread)."""

    def __init__(self, udp_port: int, state_dir: Path) -> None:
        state_dir.mkdir(parents=True)
        self.tlog = state_dir / "mav.tlog"
        self.console_file = state_dir / "console.txt"
        """What MAVProxy printed, written at `exit` (for a failing run's reader)."""
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy",
             f"--master=udpin:127.0.0.1:{udp_port}", f"--source-system={GCS_SYSID}",
             f"--logfile={self.tlog}", f"--state-basedir={state_dir}"],
            cwd=state_dir, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.console: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.console.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def send(self, command: str) -> None:
        """Type one console command."""
        assert self.popen.stdin is not None
        self.popen.stdin.write(command + "\n")
        self.popen.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = TIMEOUT_S) -> re.Match[str]:
        """The first console line from now on that matches `pattern` (re.search)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                tail = "".join(self.console[-30:])
                pytest.fail(f"MAVProxy: no line matching {pattern!r} in {timeout_s} s; last "
                            f"lines:\n{tail}")  # fmt: skip
            if line is None:
                pytest.fail(f"MAVProxy exited before {pattern!r}: {''.join(self.console)}")
            match = re.search(pattern, line)
            if match is not None:
                return match

    def collect(self, pattern: str, count: int, timeout_s: float = TIMEOUT_S) -> list[str]:
        """The next `count` console lines that match `pattern`."""
        return [self.expect(pattern, timeout_s).group(0) for _ in range(count)]

    def vehicles_detected(self, n: int) -> None:
        """Wait until MAVProxy has announced each of the n vehicles (system ids 1..n)."""
        pending = set(range(1, n + 1))
        while pending:
            pending.discard(int(self.expect(r"Detected vehicle (\d+):1").group(1)))

    def exit(self) -> None:
        """End the session as at a terminal's end of input (MAVProxy's `exit` command quits
        only with its `requireexit` setting) and check that it shut down cleanly: it unloads
        its modules, then exits with 1, as MAVProxy 1.8 always does after a shutdown."""
        assert self.popen.stdin is not None
        self.popen.stdin.close()
        try:
            rc = self.popen.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(timeout=10)
            pytest.fail(f"MAVProxy did not exit: {''.join(self.console[-20:])}")
        self._reader.join(timeout=5.0)
        self.console_file.write_text("".join(self.console))
        tail = "".join(self.console[-20:])
        assert rc == 1 and "Unloading module" in tail, f"exit {rc}: {tail}"


def wait_for_router(port: int) -> None:
    """Until the run's zenoh router accepts TCP connections on 127.0.0.1:port."""
    if not tcp_port_accepts(port, TIMEOUT_S):
        pytest.fail(f"no router on port {port} within {TIMEOUT_S} s")


def tlog_by_vehicle(path: Path, n: int) -> dict[int, list[Any]]:
    """Every message of vehicles 1..n (component 1) in a tlog, in the order logged."""
    log = mavutil.mavlink_connection(str(path))
    out: dict[int, list[Any]] = {s: [] for s in range(1, n + 1)}
    try:
        while (msg := log.recv_match()) is not None:
            if msg.get_type() != "BAD_DATA" and msg.get_srcComponent() == 1:
                sysid = msg.get_srcSystem()
                if sysid in out:
                    out[sysid].append(msg)
    finally:
        log.close()
    return out


def sequence_gaps(messages: list[Any]) -> int:
    """Frames missing from one sender's messages by their MAVLink sequence numbers (mod 256)."""
    missing = 0
    for before, after in itertools.pairwise(messages):
        step = (after.get_seq() - before.get_seq()) % 256
        missing += (step - 1) % 256
    return missing


def mode_names(messages: list[Any]) -> set[str]:
    """The modes a vehicle's HEARTBEATs show, named as pymavlink and MAVProxy name them."""
    return {mavutil.mode_string_v10(m) for m in messages if m.get_type() == "HEARTBEAT"}


@pytest.fixture
def flight(procs: list[Proc], tmp_path: Path) -> Iterator[tuple[Path, int, int, Proc, Proc]]:
    """A keyed small-scenario run in real time, and two bridges: trusted (signing) and
    read-only. Yields (log dir, trusted UDP port, read-only UDP port, the run, the
    read-only bridge)."""
    scenario = tmp_path / "small.toml"
    scenario.write_text(small_scenario_toml())
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, SigningKey.generate())
    port, trusted_port, read_only_port = free_port(), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = tmp_path / "run"
    run = Proc(["-m", "sim", "run", str(scenario), "--log-dir", str(log_dir),
                "--bus", endpoint, "--realtime", "--key-file", str(key_file),
                "--no-figures", "--rerun", "off"])  # fmt: skip
    procs.append(run)
    wait_for_router(port)
    bridges = []
    for udp_port, extra in (
        (trusted_port, ["--allow-commands", "--key-file", str(key_file)]),
        (read_only_port, []),
    ):
        bridge = Proc(["-m", "sim", "bridge", "--connect", endpoint,
                       "--udp", f"127.0.0.1:{udp_port}", *extra])  # fmt: skip
        procs.append(bridge)
        bridge.expect("bridge ready")
        bridges.append(bridge)
    yield log_dir, trusted_port, read_only_port, run, bridges[1]


TIME_ANSWER = r"(\w{3} \w{3} [ \d]\d \d\d:\d\d:\d\d \d{4}) \((.+)\)|(No SYSTEM_TIME)"
"""MAVProxy's answer to `time`: "<SYSTEM_TIME as ctime> (<its own clock>)", or that it has none."""


def test_mavproxy_shows_the_flight_through_the_bridges(
    flight: tuple[Path, int, int, Proc, Proc], tmp_path: Path
) -> None:
    log_dir, trusted_port, read_only_port, run, read_only_bridge = flight
    trusted = Mavproxy(trusted_port, tmp_path / "mavproxy-trusted")
    watcher = Mavproxy(read_only_port, tmp_path / "mavproxy-read-only")
    try:
        fleet = json.loads((log_dir / "fleet.json").read_text())
        n = len(fleet["vehicles"])
        trusted.vehicles_detected(n)
        watcher.vehicles_detected(n)

        # A leader's mission, as MAVProxy lists it: "command frame lat lon alt p1=...".
        trusted.send("vehicle 1")
        trusted.expect(r"Set vehicle 1")
        trusted.send("wp list")
        plan = json.loads((log_dir / "plan.json").read_text())
        waypoints = plan["leader_waypoints"]
        item = r"^(?:\S+> )*(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(-?[\d.]+)"
        listed = [re.search(item, line) for line in trusted.collect(item, len(waypoints))]
        home_t = fleet["home"]
        home = GeodeticHome(home_t["lat_deg"], home_t["lon_deg"], home_t["alt_m"])
        z_m = plan["scenario"]["z_m"]
        for wp, match in zip(waypoints, listed, strict=True):
            assert match is not None
            command, frame, lat, lon, alt, t_s = match.groups()
            assert (int(command), int(frame)) == (16, 6), "NAV_WAYPOINT, GLOBAL_RELATIVE_ALT_INT"
            x_m, y_m = wp["leaders_xy_m"][0]
            want_lat, want_lon, _ = enu_to_geodetic(home, (x_m, y_m, z_m))
            assert float(lat) == pytest.approx(want_lat, abs=1.01e-7)  # 1e-7 deg on the wire
            assert float(lon) == pytest.approx(want_lon, abs=1.01e-7)
            assert float(alt) == pytest.approx(z_m, abs=1e-3)  # metres above home
            assert float(t_s) == pytest.approx(wp["t_s"], abs=0.05)  # printed with one decimal
        trusted.expect(r"Saved \d+ waypoints")

        # Every parameter, fetched: MAVProxy tries MAVLink FTP first, the vehicle NAKs it at
        # once (no files: vehicle/ftp.py), and MAVProxy falls back to PARAM_REQUEST_LIST.
        trusted.send("param fetch")
        count = int(trusted.expect(r"Received (\d+) parameters").group(1))
        trusted.send("param show *")
        shown = {m.split()[-2] for m in trusted.collect(r"\b[A-Z][A-Z0-9_]+\s+-?[\d.]+\s*$", count)}
        assert set(PARAMETER_NAMES) <= shown, set(PARAMETER_NAMES) - shown
        assert not any("FTP: request timed out" in line for line in trusted.console)

        # SYSTEM_TIME: the run's epoch + simulated time, which real time keeps near the clock
        # `time` reads the last SYSTEM_TIME (1 Hz of simulated time) of the vehicle MAVProxy
        # locked onto: typed right after attaching it can come before the first one ("No
        # SYSTEM_TIME time available", seen in CI), so it is asked again, once a second, until
        # SYSTEM_TIME has arrived.
        for _ in range(30):
            trusted.send("time")
            told = trusted.expect(TIME_ANSWER)
            if told.group(3) is None:
                break
            time.sleep(1.0)
        assert told.group(3) is None, "MAVProxy never had a SYSTEM_TIME in 30 s"
        vehicle_s, gcs_s = (time.mktime(time.strptime(t, "%c")) for t in told.groups()[:2])
        assert abs(vehicle_s - gcs_s) < 60.0, told.group(0)

        assert run.wait(TIMEOUT_S * 2) == 0, run.stderr()  # mission complete, landed
        assert any(line.startswith("fly: OK") for line in run.stdout), run.stdout
    finally:
        trusted.exit()
        watcher.exit()
    read_only_bridge.popen.terminate()
    assert read_only_bridge.wait() == 0
    stopped = read_only_bridge.expect("bridge stopped")
    refused = re.search(r"(\d+) frames to the bus, .* (\d+) refused", stopped)
    assert refused is not None and refused.group(1) == "0" and int(refused.group(2)) > 0, stopped

    console = "".join(trusted.console)
    for mode in ("TAKEOFF", "MISSION", "LAND", "LOITER"):
        assert f"Mode {mode}" in console, f"MAVProxy never showed vehicle 1 in {mode}"
    for gcs in (trusted, watcher):
        logged = tlog_by_vehicle(gcs.tlog, n)
        for sysid, messages in logged.items():
            assert len(messages) > 100, f"vehicle {sysid}: {len(messages)} frames in {gcs.tlog}"
            assert sequence_gaps(messages) == 0, f"vehicle {sysid}: frames lost in {gcs.tlog}"
            modes = mode_names(messages)
            assert {"TAKEOFF", "MISSION", "LAND", "LOITER"} <= modes, (sysid, modes)
            assert not any(m.startswith(("UNKNOWN", "Mode(")) for m in modes), (sysid, modes)
