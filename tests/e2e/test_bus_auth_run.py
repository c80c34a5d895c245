"""`python -m sim run --bus-auth` (issue 11, point 5): the small scenario flown on the
authenticated, access-controlled bus, with real processes on loopback.

- (a) with generated credentials it flies exactly as on the plain bus (same telemetry digest
  to the mission's end, within its bounds);
- (b) during an authenticated flight, clients without credentials (or with a wrong password)
  get no session, and a logged-in observer (`spy`, a further user of the given credentials
  file: read-only) that floods what would change the flight if it passed (a force-disarm and
  a LAND to every vehicle on `cdf/mav/<s>/in`, a stop tick on `cdf/sim/clock`, stop, pause,
  a pace limit at step 1, a forged StepDone, and marker payloads on every one of those keys)
  changes nothing: the same digest, no rejected input anywhere, not one marker in the
  record (the recorder subscribes `cdf/**`), while the spy itself reads the clock (it is on
  the bus);
- (c) no password of the run is in any file of the run folder (logs, MCAPs, summary.json,
  ...), in the launcher's output, or on the command line or in the environment of any
  process of the run (read from /proc while it flies), and the world's private dictionary
  folder is gone while the run flies and after it.

The credentials of (b) and (c) are given (`--bus-credentials FILE`, 0600): the test knows
every password without the launcher ever showing one.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import (
    CLOCK_KEY,
    PACE_KEY,
    PAUSE_KEY,
    STOP_KEY,
    done_key,
    session_config,
    vehicle_in_key,
)
from fleet_wire.clock import (
    ClockMessageError,
    ClockTick,
    PaceLimit,
    PauseRequest,
    StepDone,
    StopRequest,
)
from fleet_wire.mavlink import MavlinkCodec, mav
from sim.run.launcher import split_sysids
from tests.e2e.bus_runs import free_endpoint, wait_for_child, write_bus_credentials
from tests.e2e.test_sim_run_bus import REPO, TIMEOUT_S, _assert_within_bounds, _small

pytestmark = pytest.mark.e2e

VEHICLES = range(1, 7)  # the small scenario's six UAVs
PROCESSES = 2  # vehicle processes (the launcher's default)
SPY = "spy"
MARKER = b"spy-forgery-"
FORCE_DISARM = 21196.0
CONNECT_TIMEOUT_MS = 1500
DICTIONARY_PREFIX = "cdf-bus-auth-"  # fleet_wire.bus_access.router_dictionary's folders


def _sim_run(scenario: Path, out: Path, *extra: str | Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
         "--no-figures", "--no-status", "--rerun", "off", *map(str, extra)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _finish(proc: subprocess.Popen[str], out: Path) -> dict[str, Any]:
    stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, (stdout + stderr)[-3000:]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    summary["_output"] = stdout + stderr
    _assert_within_bounds(summary, len(VEHICLES))
    return summary


def _vehicle_hosts() -> list[str]:
    return [f"vehicles-{a}-{b}" for a, b in split_sysids(len(VEHICLES), PROCESSES)]


def _open(endpoint: str, user: str | None, password: str | None) -> Any:
    """A client session (bounded connect timeout: zenoh.ZError when refused)."""
    import zenoh

    config = session_config(mode="client", connect=(endpoint,))
    config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    config.insert_json5("connect/exit_on_failure", "true")
    if user is not None:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
        )
    return zenoh.open(config)


def _forgeries() -> list[tuple[str, bytes]]:
    """(key, payload) of one round of the spy's puts: each would change the flight if the
    router passed it on, and a marker on the same key (found in the record if it did)."""
    stranger = MavlinkCodec(77, 190)
    gcs_name = MavlinkCodec(245, 190)
    out: list[tuple[str, bytes]] = []
    for s in VEHICLES:
        disarm = mav.MAVLink_command_long_message(s, 1, 400, 0, 0.0, FORCE_DISARM, 0, 0, 0, 0, 0)
        land = mav.MAVLink_command_long_message(s, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        out.append((vehicle_in_key(s), stranger.encode(disarm)))
        out.append((vehicle_in_key(s), gcs_name.encode(land)))
    out += [
        (CLOCK_KEY, ClockTick(step=1, t_s=0.1, stop=True).encode()),
        (STOP_KEY, StopRequest().encode()),
        (PAUSE_KEY, PauseRequest(step=1).encode()),
        (PACE_KEY, PaceLimit(step=1).encode()),
        (done_key(_vehicle_hosts()[0]), StepDone(step=1).encode()),
    ]
    keys = sorted({key for key, _ in out})
    return out + [(key, MARKER + key.encode()) for key in keys]


@dataclass
class Spy:
    """A logged-in observer that floods forbidden puts until stopped, and counts the clock
    ticks it reads (it is on the bus)."""

    session: Any
    ticks: int = 0
    sent: int = 0
    first_tick: threading.Event = field(default_factory=threading.Event)
    stop: threading.Event = field(default_factory=threading.Event)

    def on_tick(self, sample: Any) -> None:
        try:
            ClockTick.decode(sample.payload.to_bytes())
        except ClockMessageError:
            return
        self.ticks += 1
        self.first_tick.set()

    def run(self) -> None:
        rounds = _forgeries()
        while not self.stop.is_set():
            for key, data in rounds:
                self.session.put(key, data)
                self.sent += 1
            self.stop.wait(0.05)


def _descendants(root: int) -> list[int]:
    """root and every process below it (from /proc's parent links)."""
    parent: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parent[int(entry.name)] = int(fields[1])
    found, frontier = [root], [root]
    while frontier:
        frontier = [p for p, pp in parent.items() if pp in frontier and p not in found]
        found += frontier
    return found


def _dictionary_folders() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob(f"{DICTIONARY_PREFIX}*")}


def _refused_logins(endpoint: str, passwords: dict[str, str]) -> dict[str, str]:
    """Who tried to log in -> zenoh's error ("" if it got a session). In parallel: the small
    flight lasts a few wall seconds only, and each refusal takes the connect timeout."""
    import zenoh

    attempts = {
        "no credentials": (None, None),
        "wrong password": ("ground_station", "not-" + passwords["ground_station"]),
        "another role's password": ("ground_station", passwords[SPY]),
        "the world": ("world", passwords["world"]),
    }
    refused: dict[str, str] = {}

    def attempt(who: str, user: str | None, password: str | None) -> None:
        try:
            _open(endpoint, user, password).close()
            refused[who] = ""
        except zenoh.ZError as exc:
            refused[who] = str(exc) or type(exc).__name__

    threads = [
        threading.Thread(target=attempt, args=(who, *login)) for who, login in attempts.items()
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return refused


@dataclass
class AttackedRun:
    summary: dict[str, Any]
    out: Path
    passwords: dict[str, str]
    refused: dict[str, str]  # who tried to log in -> the error zenoh gave
    spy_ticks: int
    spy_sent: int
    proc_texts: dict[str, bytes]  # "<pid> cmdline|environ" -> its bytes, read in flight
    new_dictionaries_in_flight: set[str]
    new_dictionaries_after: set[str]


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _small(tmp_path_factory.mktemp("scenario"))


@pytest.fixture(scope="module")
def plain_run(small: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("plain") / "run"
    return _finish(_sim_run(small, out), out)


@pytest.fixture(scope="module")
def attacked_run(small: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[AttackedRun]:
    import zenoh

    folder = tmp_path_factory.mktemp("attacked")
    names = ["world", "ground_station", "launcher", *_vehicle_hosts(), "recorder", SPY]
    creds = folder / "secrets" / "bus.json"
    passwords = write_bus_credentials(creds, names)
    out = folder / "run"
    endpoint = free_endpoint()
    dictionaries_before = _dictionary_folders()
    proc = _sim_run(small, out, "--bus", endpoint, "--bus-credentials", creds)
    spy: Spy | None = None
    thread: threading.Thread | None = None
    try:
        wait_for_child(out, proc, _vehicle_hosts()[-1])  # the world is up (it came first)
        # the spy logs in before the ground station starts: it floods the whole flight
        spy = Spy(_open(endpoint, SPY, passwords[SPY]))
        sub = spy.session.declare_subscriber(CLOCK_KEY, spy.on_tick)
        thread = threading.Thread(target=spy.run, daemon=True)
        thread.start()
        refused = _refused_logins(endpoint, passwords)
        try:  # control: the router was up meanwhile
            _open(endpoint, SPY, passwords[SPY]).close()
        except zenoh.ZError:
            proc.wait(timeout=TIMEOUT_S)
            pytest.fail(f"the run ended during the attack: {(out / 'world.log').read_text()}")
        pids = wait_for_child(out, proc, "ground_station")
        assert spy.first_tick.wait(TIMEOUT_S), "the spy never read a clock tick"
        proc_texts: dict[str, bytes] = {}
        for pid in {*_descendants(proc.pid), *pids.values()}:
            for what in ("cmdline", "environ"):
                with contextlib.suppress(OSError):  # gone meanwhile
                    proc_texts[f"{pid} {what}"] = Path(f"/proc/{pid}/{what}").read_bytes()
        in_flight = _dictionary_folders() - dictionaries_before
        summary = _finish(proc, out)
        spy.stop.set()
        thread.join(timeout=10)
        sub.undeclare()
        yield AttackedRun(
            summary=summary,
            out=out,
            passwords=passwords,
            refused=refused,
            spy_ticks=spy.ticks,
            spy_sent=spy.sent,
            proc_texts=proc_texts,
            new_dictionaries_in_flight=in_flight,
            new_dictionaries_after=_dictionary_folders() - dictionaries_before,
        )
    finally:
        if spy is not None:
            spy.stop.set()
            spy.session.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_authenticated_run_flies_as_the_plain_one(
    small: Path, plain_run: dict[str, Any], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    summary = _finish(_sim_run(small, out, "--bus-auth"), out)
    assert summary["bus_auth"] == {
        "credentials": "generated",
        "users": ["ground_station", "launcher", *_vehicle_hosts(), "recorder"],
    }
    assert plain_run["bus_auth"] is None
    assert summary["telemetry_digest_mission"] == plain_run["telemetry_digest_mission"]
    world = (out / "world.log").read_text()
    assert "(authenticated: 5 users, access control by role)" in world
    assert "rejected 0 inputs" in world
    # the recorder logged in and recorded the flight, its token under the ACL's name
    assert "(0 sequence gaps)" in (out / "recorder.log").read_text()


def test_strangers_get_no_session_and_an_observer_changes_nothing(
    attacked_run: AttackedRun, plain_run: dict[str, Any]
) -> None:
    run = attacked_run
    assert all(run.refused.values()), run.refused  # each attempt raised: no session
    assert run.spy_ticks > 100 and run.spy_sent > 100  # the spy was on the bus, and put
    summary = run.summary
    assert summary["telemetry_digest_mission"] == plain_run["telemetry_digest_mission"]
    assert summary["bus_auth"]["credentials"] == "given"
    assert SPY in summary["bus_auth"]["users"]
    world = (run.out / "world.log").read_text()
    assert "stop request on cdf/sim/stop" in world  # the launcher's stop, at the end
    assert "rejected 0 inputs" in world and "ignored a bad message" not in world
    for host in _vehicle_hosts():
        dropped = summary["dropped_inputs"][host]
        assert dropped == {"dropped": {}, "rejected_inputs": {}, "clock_rejected": {}}, host
    assert MARKER not in (run.out / "run.mcap").read_bytes()  # the recorder reads cdf/**


def test_no_password_in_the_run_folder_logs_or_command_lines(attacked_run: AttackedRun) -> None:
    run = attacked_run
    files = {str(p): p.read_bytes() for p in run.out.rglob("*") if p.is_file()}
    assert {"run.mcap", "summary.json", "world.log", "recorder.log"} <= {
        Path(p).name for p in files
    }
    places = {
        **files,
        **run.proc_texts,
        "sim run output": run.summary["_output"].encode(),
    }
    assert sum(1 for k in run.proc_texts if k.endswith("cmdline")) >= 2 + PROCESSES + 2
    leaks = {
        (name, place)
        for name, password in run.passwords.items()
        for place, data in places.items()
        if password.encode() in data
    }
    assert leaks == set()
    assert run.new_dictionaries_in_flight == set()  # removed once the router opened
    assert run.new_dictionaries_after == set()


def test_unusable_credentials_file_is_one_line_error(small: Path, tmp_path: Path) -> None:
    loose = tmp_path / "loose.json"
    loose.write_text(json.dumps({"world": "x"}))
    loose.chmod(0o644)
    partial = tmp_path / "partial.json"
    fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump({"world": "w-secret", "ground_station": "g-secret"}, f)
    for path, message in (
        (tmp_path / "missing.json", "cannot open"),
        (loose, "must be 0600"),
        (partial, "no password for launcher, vehicles-1-3, vehicles-4-6, recorder"),
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "sim", "run", str(small), "--log-dir", str(tmp_path / "o"),
             "--no-figures", "--bus-credentials", str(path)],
            cwd=REPO, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --bus-credentials: "), lines
        assert message in lines[0], lines
        assert "secret" not in proc.stderr
        assert not (tmp_path / "o" / "world.log").exists()  # nothing ran
