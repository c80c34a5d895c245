"""Live supervision on the bus (issue 10, point 5): a follower force-disarmed mid-mission.

The small scenario flies as separate processes (world, vehicle processes, ground station) on
a fixed loopback port. Once the mission runs (the clock past the common start + 6 s), a
stranger on the bus (a plain zenoh client with pymavlink, using the ground station's ids
245/190: the vehicles do not authenticate yet) sends COMMAND_LONG COMPONENT_ARM_DISARM
(param1 = 0, param2 = 21196: forced) to one follower's `cdf/mav/<sysid>/in`. The ground
station must detect it within 1 s of simulated time (of the vehicle's own heartbeat saying
so, read on the clock by this test), hold every vehicle, land the others
together after the hold, exit 1 naming the vehicle and the cause, and the fleet must keep
2 epsilon of separation throughout (summary.json, from the frames that crossed the bus).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.bus_runs import free_endpoint, wait_for_child
from tests.e2e.test_sim_run_bus import REPO, _alive, _small

pytestmark = pytest.mark.e2e

VICTIM = 5
"""A follower of the small scenario (sysids 4..6 are its followers)."""
DISARM_AFTER_START_S = 6.0
"""Simulated seconds into the mission when the disarm is sent (the formation is moving)."""
FORCE_MAGIC = 21196.0


def _disarm_when_flying(endpoint: str, start_at_s: float, sent: dict[str, Any]) -> None:
    """Wait on the clock until start_at_s + DISARM_AFTER_START_S, then send the disarm, and
    note the clock time at which the victim's own HEARTBEAT first says it is disarmed
    (`disarmed_clock_t_s`).

    That is the reference for the detection latency: the clock time when the command was
    sent (`clock_t_s`) trails the world by however long this process took to be scheduled
    and publish (1.5 s of simulated time once in a loaded suite: the world ticks at about
    10x real time). The heartbeat's clock time is exact to one step: the vehicle acts on
    the command at the step it is in, after that step's tick, and both samples reach this
    session in the router's order (callbacks run in the receive thread), so the tick read
    before the heartbeat is that step or the next."""
    import zenoh

    from fleet_wire.bus import CLOCK_KEY, session_config, vehicle_in_key, vehicle_out_key
    from fleet_wire.clock import ClockMessageError, ClockTick
    from fleet_wire.mavlink import mav

    due = threading.Event()
    disarmed = threading.Event()
    clock: dict[str, float] = {}
    parser = mav.MAVLink(None)
    parser.robust_parsing = True

    def on_tick(sample: zenoh.Sample) -> None:
        try:
            tick = ClockTick.decode(sample.payload.to_bytes())
        except ClockMessageError:
            return
        clock["t_s"] = tick.t_s
        if tick.t_s >= start_at_s + DISARM_AFTER_START_S:
            due.set()

    def on_victim(sample: zenoh.Sample) -> None:
        if "clock_t_s" not in sent or disarmed.is_set():
            return
        for msg in parser.parse_buffer(sample.payload.to_bytes()) or []:
            if msg.get_type() == "HEARTBEAT" and not (
                msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
            ):
                sent["disarmed_clock_t_s"] = clock["t_s"]
                disarmed.set()
                return

    def in_order(cb: Any) -> Any:
        return zenoh.handlers.Callback(cb, indirect=False)

    session = zenoh.open(session_config(mode="client", connect=(endpoint,)))
    try:
        subs = [
            session.declare_subscriber(CLOCK_KEY, in_order(on_tick)),
            session.declare_subscriber(vehicle_out_key(VICTIM), in_order(on_victim)),
        ]
        if not due.wait(timeout=300):
            sent["error"] = "the clock never reached the disarm time"
            return
        m = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        frame = m.command_long_encode(
            VICTIM, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, FORCE_MAGIC, 0, 0, 0, 0, 0
        ).pack(m)
        sent["clock_t_s"] = clock["t_s"]
        session.put(vehicle_in_key(VICTIM), bytes(frame))
        if not disarmed.wait(timeout=120):
            sent["error"] = "the victim never reported itself disarmed"
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        session.close()  # type: ignore[no-untyped-call]


def test_a_follower_disarmed_mid_mission_is_detected_held_and_landed(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sim", "run", str(_small(tmp_path)), "--log-dir", str(out),
           "--bus", endpoint, "--no-figures", "--no-status", "--rerun", "off",
           "--no-record"]  # fmt: skip
    launcher = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        errors="backslashreplace",
    )  # fmt: skip
    sent: dict[str, Any] = {}
    try:
        pids = wait_for_child(out, launcher, "ground_station")
        start_at_s = 26.0  # gate_schedule: t_k1 = 25 s + 1 s start margin
        _disarm_when_flying(endpoint, start_at_s, sent)
        stdout, stderr = launcher.communicate(timeout=600)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert "error" not in sent, sent
    assert launcher.returncode == 1, stdout + stderr
    gs = json.loads((out / "ground_station.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    fault = gs["fault"]
    assert fault is not None, gs["failure"]
    assert (fault["sysid"], fault["cause"]) == (VICTIM, "disarmed"), fault
    # detected within 1 s of simulated time of the disarm: from the vehicle's own heartbeat
    # as the ground station read it (onset), and as this test read it on the clock
    assert fault["latency_s"] <= 1.0, fault
    assert sent["disarmed_clock_t_s"] >= sent["clock_t_s"], sent
    assert fault["detected_t_s"] - sent["disarmed_clock_t_s"] <= 1.0, (fault, sent)
    # ... and the world had not run on: the ground station paces it while it supervises
    world_t_s = gs["supervision"]["world_step_at_fault_pause"] * 0.1
    assert world_t_s - sent["disarmed_clock_t_s"] <= 1.0, (gs["supervision"], sent)
    # the whole formation was held, then landed together after the hold
    assert fault["hold_t_s"] is not None and fault["land_t_s"] is not None, fault
    assert fault["land_t_s"] - fault["hold_t_s"] >= gs["supervision"]["fault_hold_s"] - 1e-6
    assert fault["hold_t_s"] - fault["detected_t_s"] <= 1.0, (fault, gs["supervision"])
    assert [p["phase"] for p in gs["phases"]][-4:] == ["hold", "land", "landing", "failed"]
    assert gs["ok"] is False and f"vehicle {VICTIM} disarmed" in gs["failure"]
    assert f"vehicle {VICTIM} disarmed" in stderr  # the terminal line, and the exit reason
    assert any(e.get("fault", {}).get("sysid") == VICTIM for e in gs["events"])
    for sysid, final in gs["final"].items():
        assert final["armed"] is False and final["landed"] is True, (sysid, final)
    # separation held throughout (from the frames on the bus)
    assert summary["min_separation_m"] >= summary["required_separation_m"], summary
    assert summary["mission_complete"] is False
    print(json.dumps({"fault": fault, "sent": sent, "min_separation_m":
                      summary["min_separation_m"]}))  # fmt: skip
    assert not [name for name, pid in pids.items() if _alive(pid)]  # every child ended
