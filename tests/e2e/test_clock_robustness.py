"""The clock plane on the bus survives any input and any participant's death (issue 10).

Real processes on loopback, started with subprocess (`tests.e2e.test_world_clock`'s helpers):
the world, a real vehicle process (`python -m vehicle`, case1's leader 1) or fake
participants, and a zenoh client in the test that attacks the clock keys as a tester did:
ticks at t = NaN (it crashed both vehicle processes), t = 1e6 and step 10^9 (they hung or
ended the run), backward and repeated ticks, stray stop ticks and pause notices, a StepDone
for step 10^9 (it ended the run) and from an unknown name, garbage on the stop key.
Readiness comes from ready lines; every wait has a timeout that fails the test.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import time
from pathlib import Path

import pytest

from fleet_wire.bus import CLOCK_KEY, PACE_KEY, PAUSE_KEY, STOP_KEY, done_key
from fleet_wire.clock import ClockFollower, StepDone, step_time_s
from tests.e2e.test_world_clock import (
    TIMEOUT_S,
    Observer,
    Proc,
    endpoint,
    observer_factory,
    procs,
    read_log,
    start_participant,
    start_world,
)

pytestmark = pytest.mark.e2e

__all__ = ["endpoint", "observer_factory", "procs"]  # fixtures used here

REPO = Path(__file__).resolve().parents[2]
_TICK = struct.Struct("<QdB")
P = 0.1  # the vehicles' lockstep period (the default)


class FollowingObserver(Observer):
    """The tests' observer, but it sees the clock as a participant does (`ClockFollower`):
    the attack's own ticks, which it also receives, neither raise nor count as progress."""

    def __init__(self, endpoint: str) -> None:
        self.follower = ClockFollower(period_s=P)
        super().__init__(endpoint)

    def _on_tick(self, sample: object) -> None:
        tick = self.follower.feed(sample.payload.to_bytes())  # type: ignore[attr-defined]
        if tick is not None:
            self.ticks.put(tick)


def _attack(obs: Observer, participant: str) -> int:
    """Put every bad clock input on the bus; returns how many ticks were sent."""
    ticks = [
        _TICK.pack(1, math.nan, 0),
        _TICK.pack(1, math.inf, 0),
        _TICK.pack(1, 1e6, 0),
        _TICK.pack(10**9, step_time_s(10**9, P), 0),
        _TICK.pack(0, 0.0, 0),  # the step it has (repeated)
        _TICK.pack(7, 0.7, 1),  # a stop tick for another step
        _TICK.pack(3, 0.3, 2),  # a pause notice for another step
        _TICK.pack(1, 0.1, 0xFF),
        b"\x00\x01\x02",
    ]
    for payload in ticks:
        obs.session.put(CLOCK_KEY, payload)
    obs.session.put(done_key(participant), StepDone(10**9).encode())
    obs.session.put(done_key(participant), b"\x01\x02")
    obs.session.put(done_key("stranger"), StepDone(1).encode())
    obs.session.put(STOP_KEY, b"\xff garbage")
    obs.session.put(PAUSE_KEY, struct.pack("<Q", 10**9))
    obs.session.put(PACE_KEY, b"\x01\x02\x03")  # not a PaceLimit
    return len(ticks)


@pytest.fixture
def fleet_file(tmp_path: Path) -> Path:
    from ground_station.scenario import load_scenario
    from sim.run.files import fleet_file as make_fleet_file

    path = tmp_path / "fleet.json"
    scenario = load_scenario(REPO / "sim/scenarios/case1.toml")
    path.write_text(json.dumps(make_fleet_file(scenario)), encoding="utf-8")
    return path


def test_a_vehicle_process_survives_every_bad_clock_input(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], fleet_file: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "v", "--period-s", str(P),
                        "--max-sim-s", "2.0")  # fmt: skip
    vehicle = Proc(["-m", "vehicle", "--config", str(fleet_file), "--sysids", "1",
                    "--name", "v", "--connect", endpoint])  # fmt: skip
    procs.append(vehicle)
    vehicle.expect('{"ready"', timeout_s=60.0)
    obs = FollowingObserver(endpoint)
    observer_factory.append(obs)
    sent = _attack(obs, "v")
    obs.start()  # after the attack, on the same session: the world sees it first
    obs.wait_tick(5)
    # During the run too: a backward tick, a repeated one, a stop tick for step 1.
    for payload in (_TICK.pack(1, 0.1, 0), _TICK.pack(2, 0.2, 0), _TICK.pack(1, 0.1, 1)):
        obs.session.put(CLOCK_KEY, payload)
    assert world.wait(timeout_s=120.0) == 0, world.stderr()
    assert vehicle.wait(timeout_s=60.0) == 0, vehicle.stderr()
    stats = world.expect("world stopped")
    assert "(max sim time reached at step 20): 20 steps" in stats, stats
    # done: step 10^9 (future) and a stranger's; bad payloads on done, stop; a pause beyond
    assert "bad done 1" in stats and "bad stop 1" in stats and "bad pace 1" in stats, stats
    assert "held 0 times by the pace limit" in stats, stats
    assert "future_step 1" in stats and "unknown_participant 1" in stats, stats
    assert "pause_beyond_end 1" in stats and "dropped 0 participants" in stats, stats
    stopped = json.loads(vehicle.expect('{"stopped"'))
    assert stopped["steps"] == 20
    rejected = stopped["clock_rejected"]
    # the attack before the start, at least, and everything after it that arrived in time
    assert sum(rejected.values()) >= sent, rejected
    assert rejected["malformed"] >= 4 and rejected["ahead"] >= 1 and rejected["notice"] >= 2
    err = vehicle.stderr() + world.stderr()
    assert "Traceback" not in err, err


def test_a_dead_or_hung_participant_is_dropped_and_the_others_step_on(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a,b,c", "--period-s", str(P),
                        "--realtime", "--speed", "20", "--step-deadline-s", "1.5")  # fmt: skip
    parts = {n: start_participant(procs, endpoint, n, tmp_path / f"{n}.jsonl") for n in "abc"}
    obs = FollowingObserver(endpoint)
    observer_factory.append(obs)
    obs.start()
    obs.wait_tick(10)
    parts["b"].popen.kill()  # dies: its token goes, it is dropped at once
    assert parts["b"].wait() != 0
    parts["c"].popen.send_signal(signal.SIGSTOP)  # hangs: dropped after the step deadline
    t0 = time.monotonic()
    obs.wait_tick(60, timeout_s=TIMEOUT_S)  # time did not freeze
    hung_for_s = time.monotonic() - t0
    obs.stop()
    assert world.wait() == 1, world.stderr()
    parts["c"].popen.send_signal(signal.SIGCONT)
    assert parts["a"].wait() == 0, parts["a"].stderr()
    parts["c"].wait()
    err = world.stderr()
    assert "Traceback" not in err
    assert "error: participant 'b' dropped at step" in err and "left the bus" in err, err
    assert "error: participant 'c' dropped at step" in err and "step deadline" in err, err
    stats = world.expect("world stopped")
    assert "dropped 2 participants" in stats, stats
    assert hung_for_s >= 1.5 - 0.2
    steps = [r["step"] for r in read_log(tmp_path / "a.jsonl") if not r["stop"]]
    assert steps == list(range(1, len(steps) + 1)) and steps[-1] >= 60


def test_garbage_on_the_stop_key_does_not_end_the_run(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a", "--max-sim-s", "2.0")
    part = start_participant(procs, endpoint, "a", tmp_path / "a.jsonl")
    obs = FollowingObserver(endpoint)
    observer_factory.append(obs)
    for junk in (b"", b"\x00", b"STOP", b"stop please"):
        obs.session.put(STOP_KEY, junk)
    obs.start()
    assert world.wait() == 0, world.stderr()
    assert part.wait() == 0
    stats = world.expect("world stopped")
    assert "max sim time reached" in stats and "bad stop 4" in stats, stats


def test_a_killed_vehicle_process_does_not_freeze_the_others(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], fleet_file: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "v1,v2", "--period-s", str(P),
                        "--realtime", "--speed", "10")  # fmt: skip
    hosts = {}
    for name, sysid in (("v1", "1"), ("v2", "2")):
        hosts[name] = Proc(["-m", "vehicle", "--config", str(fleet_file), "--sysids", sysid,
                            "--name", name, "--connect", endpoint])  # fmt: skip
        procs.append(hosts[name])
    for host in hosts.values():
        host.expect('{"ready"', timeout_s=60.0)
    obs = FollowingObserver(endpoint)
    observer_factory.append(obs)
    obs.start()
    obs.wait_tick(10, timeout_s=120.0)  # the first step compiles the vehicles' kernels
    hosts["v2"].popen.kill()
    assert hosts["v2"].wait() != 0
    obs.wait_tick(40)  # time goes on for v1
    obs.stop()
    assert world.wait() == 1, world.stderr()
    assert hosts["v1"].wait() == 0, hosts["v1"].stderr()
    assert "error: participant 'v2' dropped at step" in world.stderr()
    assert "dropped 1 participants" in world.expect("world stopped")
    assert json.loads(hosts["v1"].expect('{"stopped"'))["steps"] >= 40
