"""The world process and its lockstep clock, end to end: world + fake participants on loopback.

Every process is a subprocess; readiness is read from their stdout lines and the bus, never
waited for by sleeping. Every wait has a timeout that fails the test.
"""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fleet_wire.bus import CLOCK_KEY, START_KEY, STOP_KEY, session_config
from fleet_wire.clock import ClockTick, StartRequest, step_time_s

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 30.0
PERIOD_S = 0.02


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A subprocess whose stdout lines are read by a thread (so that waits can time out)."""

    def __init__(self, args: list[str], stdin_line: str | None = None) -> None:
        """stdin_line: written to the process's stdin, which is then closed (its bus
        credentials, as `sim run --bus-auth` hands them); without one stdin is /dev/null."""
        self.args = args
        self.popen = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdin=subprocess.DEVNULL if stdin_line is None else subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        if stdin_line is not None:
            assert self.popen.stdin is not None
            self.popen.stdin.write(stdin_line)
            self.popen.stdin.close()
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.stdout.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def expect(self, prefix: str, timeout_s: float = TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"{self.args}: no line {prefix!r} within {timeout_s} s")
            if line is None:
                pytest.fail(f"{self.args}: exited before printing {prefix!r}: {self.stderr()}")
            if line.startswith(prefix):
                return line

    def wait(self, timeout_s: float = TIMEOUT_S) -> int:
        try:
            rc = self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.args} did not exit within {timeout_s} s")
        self._reader.join(timeout=5.0)
        return rc

    def stderr(self) -> str:
        if self.popen.poll() is None or self.popen.stderr is None:
            return ""
        return self.popen.stderr.read()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    """Processes started by a test; any still running at the end is an orphan: killed, fails."""
    started: list[Proc] = []
    yield started
    orphans = [p.args for p in started if p.popen.poll() is None]
    for p in started:
        if p.popen.poll() is None:
            p.popen.kill()
            p.popen.wait(timeout=10)
        for stream in (p.popen.stdout, p.popen.stderr):
            if stream is not None:
                stream.close()
    assert not orphans, f"processes still running at the end of the test: {orphans}"


class Observer:
    """A zenoh client in the test process: opens the gate, stops the world, sees the bus."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        self.session = zenoh.open(session_config(mode="client", connect=[endpoint]))
        self.lock = threading.Lock()
        self.seen: list[tuple[str, str, int]] = []  # (kind, who, step) in arrival order
        self.ticks: queue.Queue[ClockTick] = queue.Queue()
        self.subs = [
            self.session.declare_subscriber(CLOCK_KEY, self._direct(self._on_tick)),
            self.session.declare_subscriber("cdf/test/frame/*", self._direct(self._on_frame)),
        ]

    @staticmethod
    def _direct(callback: Callable[[Any], None]) -> Any:
        """Callbacks in zenoh's network thread: in the order the router sent the samples
        (zenoh-python's default runs each subscriber's callback in its own thread)."""
        import zenoh

        return zenoh.handlers.Callback(callback, indirect=False)

    def _on_tick(self, sample: object) -> None:
        tick = ClockTick.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with self.lock:
            self.seen.append(("tick", "stop" if tick.stop else "", tick.step))
        self.ticks.put(tick)

    def _on_frame(self, sample: object) -> None:
        name, step = sample.payload.to_bytes().decode().split(":")  # type: ignore[attr-defined]
        with self.lock:
            self.seen.append(("frame", name, int(step)))

    def start(self) -> None:
        self.session.put(START_KEY, StartRequest().encode())

    def stop(self) -> None:
        self.session.put(STOP_KEY, b"stop")

    def wait_tick(self, step: int, timeout_s: float = TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                tick = self.ticks.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"no clock tick {step} within {timeout_s} s")
            if tick.step >= step:
                return

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def observer_factory() -> Iterator[list[Observer]]:
    made: list[Observer] = []
    yield made
    for obs in made:
        obs.close()


def start_world(procs: list[Proc], endpoint: str, *extra: str) -> Proc:
    """The world at these tests' period (PERIOD_S), unless extra sets one."""
    period = [] if "--period-s" in extra else ["--period-s", str(PERIOD_S)]
    world = Proc(["-m", "sim", "world", "--listen", endpoint, *period, *extra])
    procs.append(world)
    world.expect("world ready: listening on " + endpoint)
    return world


def start_participant(procs: list[Proc], endpoint: str, name: str, log: Path) -> Proc:
    p = Proc(["-m", "tests.e2e.fake_participant", "--name", name, "--connect", endpoint,
              "--log", str(log)])  # fmt: skip
    procs.append(p)
    p.expect(f"participant {name} ready")
    return p


def read_log(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_lockstep_run_of_200_steps(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a,b", "--max-sim-s", "4.0")
    parts = {n: start_participant(procs, endpoint, n, tmp_path / f"{n}.jsonl") for n in "ab"}
    obs = Observer(endpoint)
    observer_factory.append(obs)
    obs.start()
    assert world.wait() == 0, world.stderr()
    for name, p in parts.items():
        assert p.wait() == 0, f"{name}: {p.stderr()}"
    stats = world.expect("world stopped")
    assert "200 steps" in stats and "4.000 s simulated" in stats

    logs = {n: read_log(tmp_path / f"{n}.jsonl") for n in "ab"}
    for name, log in logs.items():
        steps = [r["step"] for r in log if not r["stop"]]
        assert steps == list(range(1, 201)), name
        for r in log[:-1]:
            assert r["t_s"] == step_time_s(int(r["step"]), PERIOD_S)
        assert log[-1] == {**log[-1], "step": 200, "stop": True}
    # No tick k before every participant finished step k - 1 (one monotonic clock per host).
    for k in range(2, 201):
        last_done_ns = max(int(logs[n][k - 2]["done_ns"]) for n in "ab")
        first_recv_ns = min(int(logs[n][k - 1]["recv_ns"]) for n in "ab")
        assert first_recv_ns > last_done_ns, f"tick {k} before step {k - 1} was done"
    # Every frame of step k reached a subscriber before tick k + 1 (frames before StepDone).
    with obs.lock:
        seen = list(obs.seen)
    index = {event: i for i, event in enumerate(seen)}
    for k in range(1, 200):
        for name in "ab":
            assert index[("frame", name, k)] < index[("tick", "", k + 1)], (name, k)
    assert ("tick", "stop", 200) in index


def test_stop_request_ends_the_run_at_the_end_of_a_step(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a")
    part = start_participant(procs, endpoint, "a", tmp_path / "a.jsonl")
    obs = Observer(endpoint)
    observer_factory.append(obs)
    obs.start()
    obs.wait_tick(20)
    obs.stop()
    assert world.wait() == 0, world.stderr()
    assert part.wait() == 0, part.stderr()
    log = read_log(tmp_path / "a.jsonl")
    steps = [r["step"] for r in log if not r["stop"]]
    assert steps == list(range(1, len(steps) + 1))
    assert log[-1]["stop"] and log[-1]["step"] == steps[-1] >= 20
    assert f"{steps[-1]} steps" in world.expect("world stopped (stop request")


def test_sigterm_stops_the_world_and_its_participants(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a", "--realtime", "--speed", "5")
    part = start_participant(procs, endpoint, "a", tmp_path / "a.jsonl")
    obs = Observer(endpoint)
    observer_factory.append(obs)
    obs.start()
    obs.wait_tick(10)
    world.popen.send_signal(signal.SIGTERM)
    assert world.wait() == 0, world.stderr()
    assert part.wait() == 0, part.stderr()
    assert read_log(tmp_path / "a.jsonl")[-1]["stop"] is True
    world.expect("world stopped (signal)")


def test_a_killed_participant_is_dropped_and_the_run_fails_at_its_end(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a,b", "--realtime", "--speed", "5")
    survivor = start_participant(procs, endpoint, "a", tmp_path / "a.jsonl")
    victim = start_participant(procs, endpoint, "b", tmp_path / "b.jsonl")
    obs = Observer(endpoint)
    observer_factory.append(obs)
    obs.start()
    obs.wait_tick(30)
    victim.popen.kill()
    assert victim.wait() != 0
    obs.wait_tick(60)  # the world ticks on for the survivor (a dead process freezes no one)
    obs.stop()
    assert world.wait() == 1
    err = world.stderr()
    assert "error: participant 'b' dropped at step" in err and "left the bus" in err, err
    assert "Traceback" not in err
    assert survivor.wait() == 0, survivor.stderr()
    assert read_log(tmp_path / "a.jsonl")[-1]["stop"] is True
    assert "dropped 1 participants" in world.expect("world stopped")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--participants", "a,,a"], "--participants"),
        (["--period-s", "0"], "--period-s"),
        (["--speed", "fast"], "--speed"),
        (["--listen", "127.0.0.1:7447"], "--listen"),
        (["--scenario", "/no/such/scenario.toml"], "/no/such/scenario.toml"),
    ],
)
def test_bad_command_line_is_one_error_line(args: list[str], needle: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "sim", "world", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], done.stderr


def test_world_state_carries_the_walking_person(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer]
) -> None:
    from fleet_wire.bus import WORLD_KEY

    start_world(procs, endpoint, "--scenario", str(REPO / "sim/scenarios/case2.toml"),
                "--max-sim-s", "1.0")  # fmt: skip
    obs = Observer(endpoint)
    observer_factory.append(obs)
    states: queue.Queue[dict[str, Any]] = queue.Queue()
    sub = obs.session.declare_subscriber(
        WORLD_KEY, lambda s: states.put(json.loads(s.payload.to_bytes()))
    )
    obs.subs.append(sub)
    obs.start()
    got = [states.get(timeout=TIMEOUT_S) for _ in range(11)]
    assert [s["t_s"] for s in got] == [step_time_s(5 * k, PERIOD_S) for k in range(11)]
    people = [s["people"] for s in got]
    assert all(len(p) == 1 for p in people)
    first, last = people[0][0], people[-1][0]
    assert first["y_m"] == pytest.approx(25.0) and first["x_m"] == pytest.approx(50.0)
    assert last["x_m"] == pytest.approx(50.0 - 45.0 / 200.0 * 1.0)
    assert procs[0].wait() == 0, procs[0].stderr()


def test_realtime_never_runs_ahead_of_the_wall_clock(
    procs: list[Proc], endpoint: str, observer_factory: list[Observer], tmp_path: Path
) -> None:
    world = start_world(procs, endpoint, "--participants", "a", "--realtime", "--speed", "10",
                        "--max-sim-s", "2.0")  # fmt: skip
    part = start_participant(procs, endpoint, "a", tmp_path / "a.jsonl")
    obs = Observer(endpoint)
    observer_factory.append(obs)
    obs.start()
    assert world.wait() == 0, world.stderr()
    assert part.wait() == 0, part.stderr()
    log = read_log(tmp_path / "a.jsonl")
    assert [r["step"] for r in log] == [*range(1, 101), 100]
    # A lower bound only (pacing may lag, never lead): tick 100 comes >= (t_100 - t_1) / 10
    # wall seconds after tick 1.
    elapsed_s = (log[99]["recv_ns"] - log[0]["recv_ns"]) / 1e9
    assert elapsed_s >= (2.0 - 0.02) / 10.0 - 0.002


def test_world_state_payload_and_cadence() -> None:
    from ground_station.presence import PresenceBump
    from sim.world.process import moving_people, world_every_steps, world_state_json

    walker = PresenceBump(1.0, (50.0, 25.0), 1.5, (-0.225, 0.0), 3.0, 0.0, 200.0)
    crowd = PresenceBump(0.5, (10.0, 10.0), 3.0)
    assert moving_people([crowd, walker]) == (walker,)
    doc = json.loads(world_state_json(100.0, (walker,)))
    assert doc == {"t_s": 100.0, "people": [{"x_m": 27.5, "y_m": 25.0}]}
    assert json.loads(world_state_json(0.0, ())) == {"t_s": 0.0, "people": []}
    assert world_every_steps(0.1, 0.02) == 5
    assert world_every_steps(0.1, 0.5) == 1
