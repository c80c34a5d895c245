"""`python -m sim run SCENARIO --log-dir DIR`: the whole fleet as separate processes on the bus.

The launcher plans (or loads the plan), writes the run folder (plan.json, figures, the fleet
file the vehicles read), then starts and supervises, each as its own process (subprocess,
never fork: the launcher itself holds a zenoh session):

1. the world (`python -m sim world`): the zenoh router and the lockstep clock, whose
   participants are the vehicle processes;
   then the recorder (`python -m sim record`: run.mcap, and the live rerun view unless
   `--rerun off`), or with `--no-record` the view alone (`python -m sim view`), each ready
   once it has printed that it subscribed; the run's epoch (UTC ns when the launcher
   starts, `epoch_ns` in summary.json) goes to every record segment (`--epoch-ns`), whose
   log times are epoch + simulated ns (`sim.record.mcap_io`, "Time base");
2. the vehicle processes (`python -m vehicle`), `--vehicle-processes` of them, each hosting a
   contiguous block of system ids (leaders first);
3. once every vehicle's HEARTBEAT has been seen on the bus (readiness by heartbeat, never by
   sleeping), the ground station (`python -m ground_station fly`), which drives the fleet
   through MAVSDK and ends the mission.

Supervision (fault isolation, `_Supervisor`): before the flight, a child that exits ends the
run. During it, only the world's exit does (it is the router and the clock). A vehicle
process that exits is reported (name, exit status, last line of its log) and the rest of the
fleet flies on: the world drops it from the lockstep (`--step-deadline-s`), the others'
failsafes run, the ground station sees the vehicles lost and lands the fleet; the run then
ends with exit 1 and the reason. The recorder (or view) that dies is restarted into a new
record segment (DIR/run-2.mcap, ...; a `segment` metadata record says why; summary.json
lists the segments). If the ground station itself exits with an error (killed, or refusing
to go on), the run waits for every vehicle still running to be down (their link-loss
failsafe lands them, or the landing it commanded), at most LANDING_WAIT_S, then ends with
exit 1. At the end the recorder (or view) is waited for as long as its record files keep
growing (a recorder that lags behind a large fleet finishes its record: `wait_while_writing`),
then every child still running is stopped (SIGTERM, then SIGKILL after a grace period),
nothing is left running. Ctrl-C (SIGINT) or SIGTERM stops everything at once.
Every child's output goes to DIR/<name>.log (the ground station's live status
goes to the terminal).

DIR/summary.json (written atomically, last) has the keys of the in-process summary, computed
from the frames that crossed the bus (`sim.run.telemetry`), not from inside the vehicles.
`--disturbance` pushes (`vehicle.disturbance`) go to the vehicle process hosting their UAV
and are listed in summary.json ("disturbances").

`--key-file PATH` (the fleet's MAVLink 2 signing key, `python -m ground_station keygen`):
its path, never the key, goes to the ground station and to every vehicle process (each reads
the 0600 file itself, as an autopilot holds its provisioned key); every frame on the bus is
then signed and only verified frames are obeyed (`fleet_wire.signing`). summary.json names
the key by its key id only ("signing").

`--bus-auth` (`fleet_wire.bus_access`): the bus is authenticated and access-controlled by
zenoh itself. The launcher generates a user and password per role for the run (the world,
the ground station, itself, each vehicle process under its participant name, the recorder as
`recorder` or the view as `view`: a restarted segment logs in again under the same name), or
takes them from `--bus-credentials FILE` (a 0600 JSON object `{user: password}`; names other
than the run's roles are further read-only observers). Each child is started with
`--bus-auth-stdin` and gets its own credentials (the world: everyone's) as one JSON line on
its stdin, which the launcher then closes: no password is ever on a command line, in the
environment, in a log, in the MCAP or in a file of the run folder; summary.json says only
that the bus was authenticated and who the users were ("bus_auth").

`--namespace NS` (`fleet_wire.bus`): the run's bus keys are all under the prefix NS; every
child is started with `--namespace NS`. Two fleets share one router thus: the first runs as
usual (`sim run A.toml --bus tcp/127.0.0.1:7447 --namespace fleetA`), the second gets its own
world (its own clock and router, on another port) whose router connects to the first's
(`sim run B.toml --bus tcp/127.0.0.1:7448 --router-connect tcp/127.0.0.1:7447 --namespace
fleetB`). Each fleet's processes connect to their own world; the two routers form one zenoh
network, where each fleet sees only its own keys. The second world must not end before the
first (its router forwards nothing the first fleet needs, but a raw `**` subscriber on the
first router would lose the second fleet). `--router-connect` is for the plain bus: with
`--bus-auth` the other router would refuse this world.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from fleet_wire import bus
from fleet_wire import bus_access as ba
from fleet_wire.bus import STOP_KEY
from fleet_wire.clock import ClockMessageError, ClockTick, StopRequest
from fleet_wire.ids import one_network_refusal
from fleet_wire.readiness import ready_role
from ground_station.fleet.link_loss import LinkLossConfig
from ground_station.fleet.missions import DEFAULT_MISSION_FRAME, LEADER_SYSIDS, MissionFrame
from ground_station.fleet.procedure import HOLD_AFTER_S
from ground_station.plan_io import write_json_atomic
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory
from sim.bus.session import StopDrain
from sim.errors import SimError, SimInputError, SimRunError
from sim.run.files import fleet_file
from sim.run.inprocess import resolve_plan
from sim.run.metrics import FlightSummary, flight_metrics, scenario_targets
from sim.run.progress import progress
from sim.run.telemetry import FleetTelemetry
from sim.view.pipeline import rerun_argv, run_folder_sink
from vehicle.disturbance import Disturbance, format_disturbance
from vehicle.errors import VehicleConfigError

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 120.0
"""Wall time (s) a child may take to report ready (first runs compile numba kernels)."""
STOP_GRACE_S = 10.0
"""Wall time (s) a child gets to exit after SIGTERM before SIGKILL."""
LANDING_WAIT_S = 180.0
"""Wall time (s) the run goes on after the ground station has failed, for the fleet to land
on its own (its link-loss failsafe) or as the ground station last commanded."""
MAX_RECORD_SEGMENTS = 4
"""A recorder (or view) that dies is restarted into a new segment at most this many times
in all; after that the run goes on unrecorded (and reports it)."""
OBSERVER_STALL_S = 60.0
"""At the end, a recorder (or view) still writing is waited for as long as its output in the
run folder keeps growing; one whose output has not grown for this long (s of wall time) is
stopped. A recorder that lags (issue 15: at 234 UAVs on the bus it ended minutes behind the
flight) then finishes its record instead of being killed with it unwritten."""
OBSERVER_DRAIN_LIMIT_S = 3600.0
"""Wall time (s) a recorder still making progress is waited for at most, after the flight."""


def output_bytes(out: Path) -> int:
    """Bytes of the record files in the run folder (run*.mcap*, run*.rrd): what a lagging
    recorder still writes grows them."""
    total = 0
    for path in out.glob("run*"):
        with contextlib.suppress(OSError):
            total += path.stat().st_size
    return total


def wait_while_writing(
    proc: subprocess.Popen[bytes],
    out: Path,
    stall_s: float = OBSERVER_STALL_S,
    limit_s: float = OBSERVER_DRAIN_LIMIT_S,
    poll_s: float = 0.5,
) -> bool:
    """Wait for an observer process to end by itself while its record files in `out` grow;
    True if it ended, False if it stalled (no growth for stall_s) or limit_s passed."""
    start = last_change = time.monotonic()
    last = output_bytes(out)
    while True:
        try:
            proc.wait(timeout=poll_s)
            return True
        except subprocess.TimeoutExpired:
            pass
        now = time.monotonic()
        size = output_bytes(out)
        if size != last:
            last, last_change = size, now
        if now - last_change > stall_s or now - start > limit_s:
            return False


@dataclass(frozen=True)
class LaunchConfig:
    """Options of a multi-process run (see the module docstring)."""

    scenario_path: str | None
    plan_path: str | None
    log_dir: Path
    bus_endpoint: str | None = None  # default: a free port on 127.0.0.1
    vehicle_processes: int = 2
    realtime: bool = False
    speed: float = 1.0
    timeout_s: float = 1800.0
    figures: bool = True
    status: bool | None = None  # the ground station's live status (None: if a terminal)
    rerun: tuple[str, ...] = ("save",)  # spawn | connect [URL] | save [FILE] | off
    record: bool = True  # DIR/run.mcap and DIR/vehicle-<sysid>.ulg
    step_deadline_s: float | None = None  # the world's --step-deadline-s (None: its default)
    link_loss: LinkLossConfig | None = None  # a lossy ground-station link (the fly options)
    disturbances: tuple[Disturbance, ...] = ()  # simulated pushes (vehicle.disturbance)
    key_file: Path | None = None  # the fleet's MAVLink signing key (0600; only its path here)
    bus_auth: bool = False  # authenticated, access-controlled bus (module docstring)
    bus_credentials_file: Path | None = None  # given passwords (0600 JSON); implies bus_auth
    verbosity: int = 0  # -v (1) / -q (-1) of `python -m sim`, passed on to the sim children
    namespace: str | None = None  # bus key prefix (fleet_wire.bus), passed on to every child
    router_connect: tuple[str, ...] = ()  # other routers the world's router joins (module doc)
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME  # the ground station's --mission-frame


def free_tcp_endpoint() -> str:
    """tcp/127.0.0.1:<a port free right now>."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def split_sysids(n_vehicles: int, n_processes: int) -> list[tuple[int, int]]:
    """Contiguous blocks (first, last) of system ids 1..n for n_processes hosts."""
    k = max(1, min(n_processes, n_vehicles))
    bounds = np.linspace(0, n_vehicles, k + 1).round().astype(int)
    return [(int(bounds[i]) + 1, int(bounds[i + 1])) for i in range(k)]


@dataclass
class _Child:
    name: str
    proc: subprocess.Popen[bytes]
    log: IO[bytes]
    lines: queue.Queue[str] = field(default_factory=queue.Queue)
    last_line: str = ""


class Children:
    """The launcher's child processes: start, readiness lines, supervision, orderly stop."""

    def __init__(self, log_dir: Path) -> None:
        self._log_dir = log_dir
        self.children: dict[str, _Child] = {}

    def start(
        self, name: str, argv: Sequence[str], *, capture: bool = True, stdin_line: str | None = None
    ) -> _Child:
        """Start child `name`; stdin_line (a secret: its bus credentials) is written to its
        stdin, which is then closed (without one, stdin is /dev/null)."""
        log = (self._log_dir / f"{name}.log").open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            list(argv),
            stdout=subprocess.PIPE if capture else None,
            stderr=log if capture else None,
            stdin=subprocess.DEVNULL if stdin_line is None else subprocess.PIPE,
            start_new_session=True,  # the launcher, not the terminal, signals its children
            env=env,
        )
        if stdin_line is not None:
            assert proc.stdin is not None
            with contextlib.suppress(BrokenPipeError):  # it died at once: supervision says so
                proc.stdin.write(stdin_line.encode())
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()
        child = _Child(name, proc, log)
        self.children[name] = child
        if capture and proc.stdout is not None:
            threading.Thread(target=self._pump, args=(child,), daemon=True).start()
        return child

    @staticmethod
    def _pump(child: _Child) -> None:
        assert child.proc.stdout is not None
        for raw in child.proc.stdout:
            child.log.write(raw)
            child.log.flush()
            line = raw.decode("utf-8", "replace").rstrip()
            child.last_line = line
            child.lines.put(line)

    def wait_line(self, name: str, predicate: Any, timeout_s: float) -> str:
        """The first stdout line of child `name` that satisfies predicate; SimRunError if the
        child exits or the timeout passes first."""
        child = self.children[name]
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimRunError(f"{name}: not ready after {timeout_s:g} s")
            try:
                line = child.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if child.proc.poll() is not None:
                    raise SimRunError(
                        f"{name} exited with status {child.proc.returncode} before it was ready"
                        f" ({self.last_words(name)})"
                    ) from None
                continue
            if predicate(line):
                return line

    def wait_ready(self, name: str, role: str, timeout_s: float) -> str:
        """Child `name`'s ready line (`fleet_wire.readiness`) of `role`; SimRunError if the
        child exits or the timeout passes first."""
        return self.wait_line(name, lambda line: ready_role(line) == role, timeout_s)

    def last_words(self, name: str) -> str:
        """The last line the child wrote (stdout or its log)."""
        child = self.children[name]
        try:
            tail = (self._log_dir / f"{name}.log").read_text(errors="replace").strip()
        except OSError:
            tail = ""
        last = tail.splitlines()[-1] if tail else child.last_line
        return last or "no output"

    def exited(self) -> list[_Child]:
        return [c for c in self.children.values() if c.proc.poll() is not None]

    def stop(self, names: Sequence[str], grace_s: float = STOP_GRACE_S) -> None:
        """SIGTERM the named children, wait, SIGKILL what is left; close their logs."""
        live = [self.children[n] for n in names if n in self.children]
        for c in live:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in live:
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()

    def close(self) -> None:
        self.stop(list(self.children))
        for c in self.children.values():
            c.log.close()


class _InterruptedError(SimError):
    pass


def launch(config: LaunchConfig) -> FlightSummary:
    """Run the fleet (see the module docstring) and write DIR/summary.json."""
    wall0 = time.perf_counter()
    scenario, trajectory, doc = resolve_plan(config.scenario_path, config.plan_path)
    refusal = one_network_refusal(scenario.n_uavs, "the bus run")  # exit 2, before anything
    if refusal is not None:
        raise SimInputError(refusal)
    signing_key = None
    if config.key_file is not None:  # bad input (exit 2), before anything runs
        from fleet_wire.signing import read_key_file

        signing_key = read_key_file(config.key_file)
    key_id = None if signing_key is None else signing_key.key_id
    for d in config.disturbances:  # bad input (exit 2), before anything runs
        if d.sysid > scenario.n_uavs:
            raise VehicleConfigError(
                "--disturbance sysid", d.sysid, f"not a UAV of the scenario (1..{scenario.n_uavs})"
            )
    out = config.log_dir
    blocks = split_sysids(scenario.n_uavs, config.vehicle_processes)
    names = [f"vehicles-{a}-{b}" for a, b in blocks]
    rerun_mode = run_folder_sink(config.rerun, out)
    observer_kind = "recorder" if config.record else "view" if rerun_mode else None
    credentials = _run_credentials(config, names, blocks, observer_kind)  # bad input: exit 2
    out.mkdir(parents=True, exist_ok=True)
    epoch_ns = time.time_ns()  # the run's epoch, once: every record segment's log times
    plan_path = write_json_atomic(out / "plan.json", doc)
    if config.figures:
        from ground_station.figures import write_figures

        write_figures(scenario, trajectory, doc, out)
    fleet_path = write_json_atomic(out / "fleet.json", fleet_file(scenario))
    alphas = np.asarray(doc["alphas"], dtype=np.float64)
    endpoint = config.bus_endpoint or free_tcp_endpoint()
    py = sys.executable
    sim_cmd = [py, "-m", "sim", *_verbosity_argv(config.verbosity)]  # the sim children
    auth = [] if credentials is None else ["--bus-auth-stdin"]
    if config.namespace is not None:
        # every child's bus options: the namespace goes with the credentials' flag
        auth = [*auth, "--namespace", config.namespace]

    def line_of(username: str) -> str | None:
        """The child's credentials line (None on the plain bus)."""
        if credentials is None:
            return None
        return ba.credentials_line(credentials.by_name(username))

    sysids = tuple(range(1, scenario.n_uavs + 1))

    interrupted: list[int] = []
    segments: list[str] = []  # the recorder (or view) processes, one per record segment

    def on_signal(signum: int, _frame: object) -> None:
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children = Children(out)
    telemetry = FleetTelemetry(sysids, signing_key)  # with a key: only verified frames count
    samples: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    last_tick = [0.0]
    tick_wall = [math.nan, math.nan]  # wall time (perf_counter) of the first and last tick
    stop_seen = threading.Event()  # the world's stop tick has been read
    failure = ""
    gs_status: int | None = None
    run_wall_s = math.nan
    import zenoh

    session: Any = None
    declared: list[Any] = []
    try:
        world_argv = [*sim_cmd, "world", "--listen", endpoint,
                      "--participants", ",".join(names), "--scenario",
                      str(config.scenario_path or plan_path)]  # fmt: skip
        if config.scenario_path is None:
            world_argv = world_argv[:-2]
        if config.realtime:
            world_argv += ["--realtime", "--speed", f"{config.speed:g}"]
        if config.step_deadline_s is not None:
            world_argv += ["--step-deadline-s", f"{config.step_deadline_s:g}"]
        for other in config.router_connect:
            world_argv += ["--router-connect", other]
        world_line = None if credentials is None else ba.fleet_credentials_line(credentials)
        children.start("world", [*world_argv, *auth], stdin_line=world_line)
        children.wait_ready("world", "world", READY_TIMEOUT_S)
        # A client session blocks until its router exists: open it once the world is up.
        zconfig = bus.session_config(
            mode="client", connect=(endpoint,), role=bus.LAUNCHER_ROLE, namespace=config.namespace
        )
        if credentials is not None:
            ba.insert_config(zconfig, ba.client_auth_config(credentials.launcher))
        session = zenoh.open(zconfig)

        def on_sample(sample: Any) -> None:
            samples.put((str(sample.key_expr), sample.payload.to_bytes()))

        def on_tick(sample: Any) -> None:
            try:
                tick = ClockTick.decode(sample.payload.to_bytes())
            except ClockMessageError:
                return
            last_tick[0] = tick.t_s
            if tick.stop:
                stop_seen.set()
            now = time.perf_counter()
            if math.isnan(tick_wall[0]):
                tick_wall[0] = now
            tick_wall[1] = now

        # Callbacks run in zenoh's receive thread (indirect=False), in arrival order.
        for key, cb in ((bus.VEHICLE_OUT_ALL, on_sample), (bus.VEHICLE_IN_ALL, on_sample),
                        (bus.CLOCK_KEY, on_tick)):  # fmt: skip
            declared.append(
                session.declare_subscriber(key, zenoh.handlers.Callback(cb, indirect=False))
            )
        # An observer like the recorder: the world (the router) waits for this token to go
        # before it exits, and it goes only once the launcher has read the run to its end
        # (on a loaded machine the launcher reads seconds behind: it lost the tail of the
        # telemetry, and with it the landing, in 2 of 16 runs under load).
        launcher_name = f"launcher-{os.getpid()}" if credentials is None else ba.LAUNCHER
        observer_token = session.liveliness().declare_token(bus.observer_key(launcher_name))
        observers: list[str] = []
        observer_argv = _observer_argv_builder(
            config, sim_cmd, endpoint, plan_path, rerun_mode, auth, epoch_ns
        )
        observer_line = None if observer_kind is None else line_of(observer_kind)
        if observer_kind is not None:
            # One process reads every sample once, for the MCAP and the live view (reading
            # the bus twice, in two processes, cost more than rerun itself).
            children.start(observer_kind, observer_argv(1, None), stdin_line=observer_line)
            role = "record" if config.record else "view"
            children.wait_ready(observer_kind, role, READY_TIMEOUT_S)
            observers.append(observer_kind)
            segments.append(observer_kind)
        for name, (a, b) in zip(names, blocks, strict=True):
            # the epoch: SYSTEM_TIME's UNIX time, and the onboard logs' with a record
            vehicle_argv = [py, "-m", "vehicle", "--config", str(fleet_path), "--sysids",
                            f"{a}-{b}", "--name", name, "--connect", endpoint,
                            "--epoch-ns", str(epoch_ns)]  # fmt: skip
            if config.record:
                vehicle_argv += ["--log-dir", str(out)]
            if config.key_file is not None:
                vehicle_argv += ["--key-file", str(config.key_file)]
            for d in config.disturbances:  # each to the process hosting its vehicle
                if a <= d.sysid <= b:
                    vehicle_argv += ["--disturbance", format_disturbance(d)]
            children.start(name, [*vehicle_argv, *auth], stdin_line=line_of(name))
        progress(
            log,
            "waiting for %d vehicle process(es): they load their compiled kernels before "
            "joining the bus (a cold cache compiles them: up to a minute)",
            len(names),
        )
        wait0 = time.monotonic()
        for name in names:
            children.wait_ready(name, name, READY_TIMEOUT_S)  # its role: its participant name
        progress(log, "vehicle processes ready in %.1f s", time.monotonic() - wait0)
        write_json_atomic(
            out / "processes.json",
            {name: c.proc.pid for name, c in children.children.items()},
        )
        # readiness by heartbeat: every vehicle heard on the bus
        deadline = time.monotonic() + READY_TIMEOUT_S
        while any(telemetry.links[s].heartbeats == 0 for s in sysids):
            _drain(samples, telemetry, 0.2)
            _check(children, interrupted, [*names, "world", *observers])
            if time.monotonic() > deadline:
                missing = [s for s in sysids if telemetry.links[s].heartbeats == 0]
                raise SimRunError(f"no HEARTBEAT from vehicles {missing} in {READY_TIMEOUT_S:g} s")
        gs_argv = [py, "-m", "ground_station", "fly", str(plan_path), "--connect", endpoint,
                   "--log-dir", str(out), "--mission-frame", config.mission_frame]  # fmt: skip
        if config.status is not None:
            gs_argv.append("--status" if config.status else "--no-status")
        if config.key_file is not None:
            gs_argv += ["--key-file", str(config.key_file)]
        if config.link_loss is not None:
            ll = config.link_loss
            gs_argv += ["--link-loss", repr(ll.loss), "--link-duplicate", repr(ll.duplicate),
                        "--link-reorder", repr(ll.reorder),
                        "--link-seed", str(ll.seed)]  # fmt: skip
        gs = children.start(
            "ground_station",
            [*gs_argv, *auth],
            capture=False,
            stdin_line=line_of(ba.GROUND_STATION),
        )
        write_json_atomic(
            out / "processes.json",
            {name: c.proc.pid for name, c in children.children.items()},
        )
        deadline = time.monotonic() + config.timeout_s
        supervisor = _Supervisor(children, names, observers, segments, observer_argv, observer_line)
        while gs.proc.poll() is None:
            _drain(samples, telemetry, 0.2)
            if interrupted:
                raise _InterruptedError
            supervisor.check()
            if time.monotonic() > deadline:
                raise SimRunError(f"the run took longer than {config.timeout_s:g} s")
        gs_status = gs.proc.returncode
        if gs_status != 0:
            failure = f"ground station exited with status {gs_status}"
            # The fleet is on its own now (its link-loss failsafe, or the landing the ground
            # station commanded): the run goes on until every vehicle still running is down.
            landing_deadline = time.monotonic() + LANDING_WAIT_S
            while not _fleet_down(telemetry, supervisor.lost_sysids(blocks)):
                _drain(samples, telemetry, 0.2)
                if interrupted:
                    raise _InterruptedError
                supervisor.check()
                if time.monotonic() > landing_deadline:
                    failure += f"; the fleet was not down {LANDING_WAIT_S:g} s later"
                    break
        run_wall_s = tick_wall[1] - tick_wall[0]
        session.put(STOP_KEY, StopRequest().encode(), encoding=bus.encoding(bus.CLOCK_ENCODING))
        _drain_to_the_end(samples, telemetry, stop_seen)
        observer_token.undeclare()
        for name in ["world", *names]:
            if children.children[name].proc.poll() is not None:
                continue
            try:
                children.children[name].proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                break
        _drain(samples, telemetry, 0.0)
        # The recorder and the view end by themselves after the world's stop tick, once they
        # have received and written everything (the world waits for their observer tokens),
        # however far behind they are while they keep writing; SIGTERM only if one stalls.
        for name in observers:
            wait_while_writing(children.children[name].proc, out)
        children.stop(observers, grace_s=60.0)
        for name in observers:
            rc = children.children[name].proc.returncode
            if rc != 0 and not failure:
                failure = f"{name} exited with status {rc} ({children.last_words(name)})"
        if supervisor.failures:
            failure = "; ".join([*supervisor.failures, *([failure] if failure else [])])
    except _InterruptedError:
        failure = "interrupted"
    except SimError as exc:
        failure = str(exc)
    finally:
        # Stop what is still running, ground station first (it may still be commanding).
        children.stop(["ground_station"])
        children.stop(names)
        children.stop(["world"])
        children.stop(list(segments), grace_s=60.0)
        for c in children.children.values():
            c.log.close()
        for d in reversed(declared):
            d.undeclare()
        if session is not None:
            session.close()
        for s, handler in old.items():
            signal.signal(s, handler)
    summary = _summary(
        scenario, trajectory, alphas, telemetry, last_tick[0], wall0, run_wall_s, failure
    )
    record = summary.to_dict()
    record.update(
        scenario=scenario.name,
        bus_endpoint=endpoint,
        bus_namespace=config.namespace,
        router_connect=list(config.router_connect),
        vehicle_processes=len(names),
        ground_station_status=gs_status,
        failure=failure or None,
        clock=(f"lockstep paced at {config.speed:g}x real time" if config.realtime else "lockstep"),
        frames_decoded=telemetry.frames_seen,
        telemetry_digest=telemetry.telemetry_digest(),
        telemetry_digest_mission=telemetry.telemetry_digest(
            until_ms=round(summary.mission_end_s * 1000.0)
        )
        if math.isfinite(summary.mission_end_s)
        else None,
        incomplete_position_groups=telemetry.incomplete_groups,
        record_segments=[_segment_file(out, k + 1) for k in range(len(segments))]
        if config.record
        else [],
        epoch_ns=epoch_ns if config.record else None,
        disturbances=[d.as_dict() for d in config.disturbances],
        signing=None if key_id is None else {"key_id": key_id},
        bus_auth=None
        if credentials is None
        else {
            "credentials": "given" if config.bus_credentials_file is not None else "generated",
            "users": [c.username for c in credentials.clients()],
        },
        dropped_inputs={
            "launcher": {
                **telemetry.wire.as_dict(),
                "invalid_values": telemetry.invalid_values,
                **{f"signing_{v}": n for v, n in telemetry.signing_dropped.items()},
            }
        },
    )
    for name in segments:  # each record segment's recorder: its JSON counts line
        counts = _json_line(out / f"{name}.log", "record_counts")
        if counts is not None:
            record["dropped_inputs"][name] = counts.get("record_counts")
    for name in names:  # each vehicle process's own counts: its JSON stopped line
        stopped = _json_line(out / f"{name}.log", "stopped")
        if stopped is not None:
            record["dropped_inputs"][name] = {
                k: stopped.get(k) for k in ("dropped", "rejected_inputs", "clock_rejected")
            }
    gs_json = out / "ground_station.json"
    if gs_json.exists():
        try:
            gs_doc = json.loads(gs_json.read_text())
            record["upload_wall_time_s"] = gs_doc.get("upload_wall_time_s")
            record["dropped_inputs"]["ground_station"] = gs_doc.get("dropped_inputs")
            record["link_loss"] = gs_doc.get("link_loss")
        except (OSError, json.JSONDecodeError):
            pass
    write_json_atomic(out / "summary.json", record)
    if failure:
        log.error("%s", failure)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def _verbosity_argv(verbosity: int) -> list[str]:
    """The -v / -q option that gives a child `python -m sim` this verbosity."""
    return ["-v"] if verbosity > 0 else ["-q"] if verbosity < 0 else []


def _segment_file(out: Path, k: int, suffix: str = ".mcap") -> str:
    """File name of record segment k (1: run.mcap, then run-2.mcap, ...)."""
    return f"run{suffix}" if k == 1 else f"run-{k}{suffix}"


def _run_credentials(
    config: LaunchConfig,
    vehicle_names: Sequence[str],
    blocks: Sequence[tuple[int, int]],
    observer_kind: str | None,
) -> ba.FleetCredentials | None:
    """The run's bus credentials (module docstring): None on the plain bus; generated, or
    from the given passwords file (BusAccessError, exit 2, if it is unusable)."""
    if not (config.bus_auth or config.bus_credentials_file is not None):
        return None
    hosts = {n: range(a, b + 1) for n, (a, b) in zip(vehicle_names, blocks, strict=True)}
    observers = [] if observer_kind is None else [observer_kind]
    if config.bus_credentials_file is None:
        return ba.generate_credentials(hosts, observers)
    try:
        passwords = ba.read_password_file(config.bus_credentials_file)
        return ba.given_credentials(hosts, observers, passwords)
    except ba.BusAccessError as exc:
        raise ba.BusAccessError(f"--bus-credentials: {exc}") from None


def _observer_argv_builder(
    config: LaunchConfig,
    sim_cmd: Sequence[str],
    endpoint: str,
    plan_path: Path,
    rerun_mode: Any,
    auth: Sequence[str] = (),
    epoch_ns: int | None = None,
) -> Any:
    """argv(k, note) of record segment k: the recorder (or, without a record, the view);
    every segment's recorder gets the run's epoch (`--epoch-ns`: one timeline per run)."""
    out = config.log_dir

    def argv(k: int, note: str | None) -> list[str]:
        mode = list(rerun_mode) if rerun_mode is not None else None
        if mode is not None and k > 1 and mode[0] == "save" and len(mode) > 1:
            mode = ["save", str(out / _segment_file(out, k, ".rrd"))]
        keyed = [] if config.key_file is None else ["--key-file", str(config.key_file)]
        if not config.record:
            return [*sim_cmd, "view", "--connect", endpoint, "--plan", str(plan_path),
                    *auth, *rerun_argv(mode or ["off"]), *keyed]  # fmt: skip
        cmd = [*sim_cmd, "record", "--connect", endpoint, "--fleet-recorder",
               "--out", str(out / _segment_file(out, k)), "--plan", str(plan_path),
               *keyed]  # fmt: skip
        if epoch_ns is not None:
            cmd += ["--epoch-ns", str(epoch_ns)]
        if config.scenario_path is not None:
            cmd += ["--scenario", str(config.scenario_path)]
        if mode is not None:
            cmd += rerun_argv(mode)
        if note is not None:
            cmd += ["--segment-note", note]
        return [*cmd, *auth]

    return argv


class _Supervisor:
    """What the launcher does when a child exits during the flight (fault isolation).

    - the world (router and clock): the run cannot go on: SimError;
    - a vehicle process: noted (a failure of the run, exit 1), not fatal: the world drops it
      from the lockstep, the others fly on, their failsafes run and the ground station
      lands the fleet;
    - the recorder (or view): restarted into a new segment (run-2.mcap, ...; its `segment`
      metadata says why), up to MAX_RECORD_SEGMENTS in all; the flight never stops for it.
    """

    def __init__(
        self,
        children: Children,
        vehicle_names: Sequence[str],
        observers: list[str],
        segments: list[str],
        observer_argv: Any,
        observer_line: str | None = None,
    ) -> None:
        self.children = children
        self.observer_line = observer_line  # its credentials line (a secret), or None
        self.vehicle_names = tuple(vehicle_names)
        self.observers = observers
        self.segments = segments
        self.observer_argv = observer_argv
        self.failures: list[str] = []
        self._seen: set[str] = set()

    def lost_sysids(self, blocks: Sequence[tuple[int, int]]) -> set[int]:
        """System ids hosted by vehicle processes that have exited."""
        lost: set[int] = set()
        for name, (a, b) in zip(self.vehicle_names, blocks, strict=True):
            if self.children.children[name].proc.poll() is not None:
                lost.update(range(a, b + 1))
        return lost

    def check(self) -> None:
        children = self.children
        for c in children.exited():
            if c.name in self._seen:
                continue
            self._seen.add(c.name)
            what = f"{c.name} exited with status {c.proc.returncode} during the run"
            words = children.last_words(c.name)
            if c.name == "world":
                raise SimRunError(f"{what} ({words})")
            if c.name in self.vehicle_names:
                self.failures.append(f"{what} ({words})")
                log.error("%s; the others fly on (%s)", what, words)
            elif c.name in self.observers:
                self._restart(c.name, what)

    def _restart(self, name: str, what: str) -> None:
        self.observers.remove(name)
        k = len(self.segments) + 1
        if k > MAX_RECORD_SEGMENTS:
            self.failures.append(f"{what}; not restarted (segment {k} > {MAX_RECORD_SEGMENTS})")
            return
        kind = "recorder" if name.startswith("recorder") else "view"
        new = f"{kind}-{k}"
        note = f"segment {k}: {what}; samples before this record's start are not in it"
        log.warning("%s; restarting it as %s", what, new)
        self.children.start(new, self.observer_argv(k, note), stdin_line=self.observer_line)
        self.children.wait_ready(new, "record" if kind == "recorder" else "view", READY_TIMEOUT_S)
        self.observers.append(new)
        self.segments.append(new)


def _json_line(log: Path, first_key: str) -> dict[str, Any] | None:
    """The last JSON line `{"<first_key>": ...}` of a child's log (a vehicle process's
    stopped line, a recorder's counts); None if it has none (killed, or still running)."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith(f'{{"{first_key}"'):
            try:
                doc = json.loads(line)
            except json.JSONDecodeError:
                return None
            return doc if isinstance(doc, dict) else None
    return None


def _fleet_down(telemetry: FleetTelemetry, lost: set[int]) -> bool:
    """Every vehicle still running has reported disarmed (landed)."""
    return all(
        link.heartbeats > 0 and not link.armed
        for s, link in telemetry.links.items()
        if s not in lost
    )


def _drain_to_the_end(
    samples: queue.SimpleQueue[tuple[str, bytes]],
    telemetry: FleetTelemetry,
    stop_seen: threading.Event,
    quiet_s: float = StopDrain.quiet_s,
    cap_s: float = 60.0,
) -> None:
    """Read the bus until the world's stop tick has come and nothing more has arrived for
    quiet_s wall seconds (frames sent before the tick may arrive after it), at most cap_s."""
    deadline = time.monotonic() + cap_s
    while time.monotonic() < deadline:
        try:
            key, data = samples.get(timeout=quiet_s)
        except queue.Empty:
            if stop_seen.is_set():
                return
            continue
        telemetry.feed(key, data)


def _drain(
    samples: queue.SimpleQueue[tuple[str, bytes]], telemetry: FleetTelemetry, wait_s: float
) -> None:
    try:
        key, data = samples.get(timeout=wait_s) if wait_s > 0 else samples.get_nowait()
    except queue.Empty:
        return
    telemetry.feed(key, data)
    while True:
        try:
            key, data = samples.get_nowait()
        except queue.Empty:
            return
        telemetry.feed(key, data)


def _check(children: Children, interrupted: list[int], names: Sequence[str]) -> None:
    if interrupted:
        raise _InterruptedError
    for c in children.exited():
        if c.name in names:
            raise SimRunError(
                f"{c.name} exited with status {c.proc.returncode} during the run "
                f"({children.last_words(c.name)})"
            )


def _summary(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: np.ndarray,
    telemetry: FleetTelemetry,
    sim_time_s: float,
    wall0: float,
    run_wall_s: float,
    failure: str,
) -> FlightSummary:
    t, positions = telemetry.fleet_samples()
    start = telemetry.mission_start_s
    end = start + trajectory.duration_s if not math.isnan(start) else math.nan
    metrics = flight_metrics(scenario, trajectory, alphas, t, positions, start, end)
    final_error = math.nan
    if not math.isnan(end) and t.size:
        before = np.flatnonzero(t <= end + HOLD_AFTER_S)
        if before.size:
            n = scenario.n_uavs
            target = np.column_stack([scenario_targets(scenario, alphas), np.full(n, scenario.z_m)])
            final_error = float(np.linalg.norm(positions[before[-1]] - target, axis=1).max())
    links = telemetry.links.values()
    landed = all(link.heartbeats > 0 and not link.armed for link in links)
    leaders_done = all(telemetry.links[s].mission_complete for s in LEADER_SYSIDS)
    failsafes = sum(1 for link in links if link.ever_critical)
    complete = bool(not failure and landed and leaders_done and failsafes == 0)
    wall = time.perf_counter() - wall0
    return FlightSummary(
        mission_complete=complete,
        vehicles=scenario.n_uavs,
        sim_time_s=float(sim_time_s),
        wall_time_s=wall,
        real_time_factor=float(sim_time_s) / run_wall_s if run_wall_s > 0 else math.nan,
        **metrics.summary_fields(scenario),
        final_position_error_m=final_error,
        mode="multi-process",
        mission_start_s=start,
        mission_end_s=end,
        failsafes=failsafes,
    )
