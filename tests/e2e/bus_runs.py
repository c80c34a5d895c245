"""Helpers of the end-to-end tests that fly `python -m sim run` on the bus and act on it.

- `free_endpoint()`: a loopback endpoint on a free port (so a test can reach the run's bus);
- `wait_for_child(out, launcher, name)`: the pids of processes.json once child `name` is in
  it (the launcher writes it when the vehicles are ready and again when the ground station
  starts); fails if the launcher exits first;
- `wait_clock(endpoint, t_s)`: blocks until the world's clock reaches t_s (a subscriber of
  the ticks), returns the tick's time.
"""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Any


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def wait_for_child(
    out: Path,
    launcher: subprocess.Popen[str] | subprocess.Popen[bytes],
    name: str,
    timeout_s: float = 300.0,
) -> dict[str, int]:
    deadline = time.monotonic() + timeout_s
    pids: dict[str, int] = {}
    while name not in pids:
        assert launcher.poll() is None, launcher.communicate()
        assert time.monotonic() < deadline, f"{name} never started"
        try:
            pids = json.loads((out / "processes.json").read_text())
        except (OSError, json.JSONDecodeError):
            pids = {}
        time.sleep(0.2)  # polling a file another process writes; not a readiness wait
    return pids


def wait_clock(endpoint: str, t_s: float, timeout_s: float = 300.0) -> float:
    import zenoh

    from fleet_wire.bus import CLOCK_KEY, session_config
    from fleet_wire.clock import ClockMessageError, ClockTick

    due = threading.Event()
    seen: dict[str, float] = {}

    def on_tick(sample: Any) -> None:
        try:
            tick = ClockTick.decode(sample.payload.to_bytes())
        except ClockMessageError:
            return
        if tick.t_s >= t_s and not due.is_set():
            seen["t_s"] = tick.t_s
            due.set()

    session = zenoh.open(session_config(mode="client", connect=(endpoint,)))
    try:
        sub = session.declare_subscriber(CLOCK_KEY, on_tick)
        assert due.wait(timeout=timeout_s), f"the clock never reached t = {t_s} s"
        sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return seen["t_s"]


def write_bus_credentials(path: Path, names: list[str]) -> dict[str, str]:
    """Given bus credentials for `sim run --bus-credentials`: a fresh password per user name,
    written as a new 0600 JSON file at `path` (its folder created); returns them."""
    import os
    import secrets

    passwords = {n: secrets.token_urlsafe(32) for n in names}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(passwords, f)
    return passwords
