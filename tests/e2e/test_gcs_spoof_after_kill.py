"""A ground station killed mid-mission while someone impersonates it (issue 11, point 6):
the fleet's link-loss failsafe still fires on time.

Two ways to keep a fleet flying after its ground station is gone, both tried here:

- **GCS heartbeats** in the ground station's name (system 245, MAV_TYPE_GCS) on every
  vehicle's in key: unsigned ones, and the ground station's own signed heartbeats captured
  earlier and replayed. The vehicles reset their link-loss timer only on a *verified* GCS
  heartbeat (`vehicle.signed_input`), so these change nothing even where they arrive;
- **the ground station's liveliness token** `cdf/gcs/link`, declared by someone else. The
  vehicles see the ground station leave when that token goes; zenoh aggregates tokens by key,
  so a second token on the same key hides the first one's departure
  (`test_a_second_token_hides_the_ground_station_leaving` shows it on a bare router), and
  the fleet would fly on until the wall-time stall guard (20 wall s, minutes of simulated
  time at 10x real time). On the authenticated bus (`--bus-auth`) only the ground station's
  role may hold that token (`fleet_wire.bus_access`).

The flight: the small scenario with the fleet key and given bus credentials (the spy is a
logged-in observer). The spy declares the token, captures the ground station's signed
frames and floods the forgeries and replays from the start; once the mission runs the ground
station is killed (SIGKILL). Every vehicle must go to its failsafe 5 simulated seconds after
the kill (4-7 s: a refresh may have come just before), as without the spy
(`tests/e2e/test_failsafes_bus.py`), with 2 epsilon of separation.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import CLOCK_KEY, GROUND_STATION_TOKEN_KEY, session_config, vehicle_in_key
from fleet_wire.clock import ClockMessageError, ClockTick
from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.signing import SigningKey, write_key_file
from tests.e2e.bus_runs import free_endpoint, wait_for_child, write_bus_credentials
from tests.e2e.test_bus_auth_run import _open, _vehicle_hosts
from tests.e2e.test_failsafes_bus import (
    FAULT_AFTER_START_S,
    START_AT_S,
    _events,
    _finish,
    _launch,
)
from tests.e2e.test_sim_run_bus import TIMEOUT_S

pytestmark = pytest.mark.e2e

VEHICLES = range(1, 7)
SPY = "spy"


class Impersonator:
    """A logged-in observer that holds `cdf/gcs/link` (if the router lets it), captures the
    ground station's signed heartbeats and floods unsigned and replayed ones to every
    vehicle until stopped; it reads the clock."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.t_s = 0.0
        self.captured: list[bytes] = []
        self.sent = 0
        self.stop = threading.Event()
        self.token = session.liveliness().declare_token(GROUND_STATION_TOKEN_KEY)
        self._subs = [
            session.declare_subscriber(CLOCK_KEY, self._on_tick),
            session.declare_subscriber("cdf/mav/*/in", self._capture),
        ]
        gcs = MavlinkCodec(245, 190)
        beat = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 4, 3)
        self._unsigned = gcs.encode(beat)

    def _on_tick(self, sample: Any) -> None:
        with contextlib.suppress(ClockMessageError):
            self.t_s = max(self.t_s, ClockTick.decode(sample.payload.to_bytes()).t_s)

    def _capture(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        # the ground station's signed HEARTBEATs (id 0); not this session's own unsigned
        # ones, which its subscriber gets too
        signed = len(data) > 12 and data[0] == 0xFD and data[2] & 0x01
        if signed and data[7:10] == b"\0\0\0" and len(self.captured) < 100:
            self.captured.append(data)

    def run(self) -> None:
        while not self.stop.is_set():
            for s in VEHICLES:
                self.session.put(vehicle_in_key(s), self._unsigned)
                for data in self.captured[-3:]:
                    self.session.put(vehicle_in_key(s), data)
                self.sent += 1
            self.stop.wait(0.05)

    def wait_clock(self, t_s: float) -> float:
        deadline = time.monotonic() + TIMEOUT_S
        while self.t_s < t_s:
            assert time.monotonic() < deadline, f"the clock never reached t = {t_s} s"
            time.sleep(0.01)  # polls a value the subscriber sets (no readiness implied)
        return self.t_s

    def close(self) -> None:
        self.stop.set()
        for sub in self._subs:
            sub.undeclare()
        self.token.undeclare()
        self.session.close()


def test_a_second_token_hides_the_ground_station_leaving() -> None:
    """zenoh 1.x, a bare router: with two tokens on `cdf/gcs/link` a watcher sees no DELETE
    when the first one's session closes, only when the last goes. (Why the token must be
    the ground station's alone: the authenticated bus's ACL.)"""
    import zenoh

    endpoint = free_endpoint()
    router = zenoh.open(session_config(mode="router", connect=(), listen=(endpoint,)))
    sessions = [zenoh.open(session_config(mode="client", connect=(endpoint,))) for _ in range(3)]
    gcs, impostor, watcher = sessions
    seen: list[str] = []
    changed = threading.Event()

    def on_token(sample: Any) -> None:
        seen.append("put" if sample.kind == zenoh.SampleKind.PUT else "delete")
        changed.set()

    try:
        sub = watcher.liveliness().declare_subscriber(
            GROUND_STATION_TOKEN_KEY, on_token, history=True
        )
        tokens = [gcs.liveliness().declare_token(GROUND_STATION_TOKEN_KEY)]  # kept: held
        assert changed.wait(10) and seen == ["put"]
        tokens.append(impostor.liveliness().declare_token(GROUND_STATION_TOKEN_KEY))
        # the router has the impostor's token once it has forwarded a put the impostor sent
        # after it (one session, one link: in order)
        synced = threading.Event()
        sync = watcher.declare_subscriber("cdf/test/sync", lambda _: synced.set())
        while not synced.is_set():
            impostor.put("cdf/test/sync", b"after the token")
            synced.wait(0.2)
        sync.undeclare()  # type: ignore[no-untyped-call]
        assert seen == ["put"]  # a second token on the key is no news to the watcher
        changed.clear()
        gcs.close()  # type: ignore[no-untyped-call]  # the ground station's process ends
        assert not changed.wait(2.0), seen  # ... and nobody is told
        impostor.close()  # type: ignore[no-untyped-call]
        assert changed.wait(10) and seen == ["put", "delete"]
        sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        for s in sessions:
            s.close()  # type: ignore[no-untyped-call]
        router.close()  # type: ignore[no-untyped-call]


def test_an_impersonated_ground_station_killed_mid_mission_still_fails_safe(
    tmp_path: Path,
) -> None:
    key_file = tmp_path / "keys" / "fleet.key"
    write_key_file(key_file, SigningKey.generate())
    names = ["world", "ground_station", "launcher", *_vehicle_hosts(), "recorder", SPY]
    creds = tmp_path / "secrets" / "bus.json"
    passwords = write_bus_credentials(creds, names)
    endpoint = free_endpoint()
    launcher, out = _launch(
        tmp_path, endpoint, "--key-file", str(key_file), "--bus-credentials", str(creds)
    )
    spy: Impersonator | None = None
    thread: threading.Thread | None = None
    try:
        wait_for_child(out, launcher, _vehicle_hosts()[-1])  # the world is up
        spy = Impersonator(_open(endpoint, SPY, passwords[SPY]))
        thread = threading.Thread(target=spy.run, daemon=True)
        thread.start()
        pids = wait_for_child(out, launcher, "ground_station")
        killed_t_s = spy.wait_clock(START_AT_S + FAULT_AFTER_START_S)
        os.kill(pids["ground_station"], signal.SIGKILL)
        stdout, stderr = _finish(launcher)
    finally:
        if spy is not None:
            spy.stop.set()
            if thread is not None:
                thread.join(timeout=10)
            captured, sent = len(spy.captured), spy.sent
            spy.close()
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 1, stdout + stderr
    assert captured > 0 and sent > 100, (captured, sent)  # the spy saw, and put
    summary = json.loads((out / "summary.json").read_text())
    assert "ground station exited with status -9" in summary["failure"], summary["failure"]
    assert summary["min_separation_m"] >= summary["required_separation_m"], summary
    n = summary["vehicles"]
    assert summary["failsafes"] == n
    lost = [(t, text) for t, text in _events(out) if "link lost" in text]
    assert len({text.split(":")[0] for _, text in lost}) == n, lost
    first = min(t for t, _ in lost)
    assert killed_t_s + 4.0 <= first <= killed_t_s + 7.0, (killed_t_s, lost[:3])
    vehicles = "".join(p.read_text() for p in out.glob("vehicles-*.log"))
    assert "the ground station left the bus" in vehicles  # the impostor's token was refused
