"""The world process (`python -m sim world`): the bus's zenoh router and the simulated clock.

It opens the fleet's one zenoh **router** session (see `fleet_wire.bus`), runs the
`sim.world.clock.LockstepClock` on the bus and publishes what the world contains:

- `cdf/sim/start` (StartRequest) opens the gate; the clock ticks on `cdf/sim/clock` once every
  expected participant (`--participants`) holds its liveliness token
  `cdf/sim/participant/<name>`, and each next tick once all of them have published
  `cdf/sim/done/<name>` for the previous step (in `--realtime` mode also once the wall clock
  has caught up, at `--speed` simulated seconds per wall second); a PaceLimit on
  `cdf/sim/pace` (the supervising ground station's flow control) holds the next tick
  beyond its step until a higher limit arrives, and never touches the pause gate;
- `cdf/sim/world`: JSON `{"t_s": t, "people": [{"x_m": .., "y_m": ..}]}`, the centres of the
  scenario's moving presence bumps (the walking person of case study 2), every
  `world_period_s` of simulated time (step 0 included, just before tick 1);
- the run ends with the stop tick (ClockTick stop=True) at `--max-sim-s` (safety limit), on
  a stop request (`StopRequest`) on `cdf/sim/stop` (at the end of the current step), or on
  SIGTERM/SIGINT (at once); the world then waits (at most `stop_grace_s`) for the
  participants to drop their tokens, so that none is left waiting for a router that is gone,
  then (at most `observer_grace_s`) for the observers' tokens (`cdf/sim/observer/*`: the
  recorder and the view drop theirs once they have received everything, so that nothing
  still queued for them on the router is lost), closes its session and exits 0.

A participant that loses its token before the stop, or misses the step deadline
(`--step-deadline-s` wall seconds after a tick without its StepDone), is dropped from the
lockstep (`sim.world.clock`): one `error: ...` line on stderr at once, and the clock ticks on for
the others, so that the rest of the fleet flies on (its failsafes run) instead of time
freezing. Such a run ends as any other (a stop request, the safety limit, or every
participant gone) and exits 1, the drops in its statistics line.

Every input is validated before it acts (`fleet_wire.clock`): a payload that is not a valid
message on its key, a StepDone for a step other than the current one or from a name not in
`--participants`, a pause beyond the run's end, are dropped and counted (one warning per
kind on stderr); the counts are in the statistics line. Callbacks never raise.

With `--bus-auth-stdin` the bus is authenticated and access-controlled
(`fleet_wire.bus_access`): the world reads every role's credentials as one JSON line on its
stdin (`sim run --bus-auth` writes it there: never on a command line, never in a file of the
run folder), writes zenoh's user/password dictionary into a private temporary folder for the
time it takes its router session to open, then removes it; zenoh then refuses every client
that does not log in, and its ACL lets each role do only what the role needs.

With `--namespace NS` every key of the world's session is under the bus prefix NS
(`fleet_wire.bus`), its delivery rules and ACL cover `NS/cdf/**` only, and the fleet's zenoh
ids are NS's. `--router-connect EP` makes the world's router also connect to another zenoh
router (typically another fleet's world, with another namespace): that is how two fleets
share one router. The second fleet's clients still connect to their own world, whose router
forwards to the first router whatever a session there subscribes to (a raw `**` subscriber on
either sees both fleets), and each world runs its own clock. With `--bus-auth-stdin` the
other router would have to accept this world's credentials, which it does not: join only
plain routers.

stdout carries one readiness line (`world ready: listening on ...`) once every subscriber is
declared, and one line of statistics at the end (`WorldStats.line`). The shell follows one
concurrency model: zenoh callbacks and signal handlers push events into a queue; the main
thread owns the clock.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TextIO

from fleet_wire.bus import (
    CLOCK_ENCODING,
    CLOCK_KEY,
    DEFAULT_ROUTER_ENDPOINT,
    DONE_ALL,
    FLEET_SERVICE_ROLES,
    GROUND_STATION_TOKEN_KEY,
    JSON_ENCODING,
    NAMESPACE_HELP,
    OBSERVER_ALL,
    PACE_KEY,
    PARTICIPANT_ALL,
    PAUSE_KEY,
    START_KEY,
    STOP_KEY,
    WORLD_KEY,
    BusKeyError,
    namespace_argument,
    participant_key,
    participant_of,
)
from fleet_wire.bus_access import (
    BusAccessError,
    FleetCredentials,
    fleet_credentials_from_json,
    read_credentials_line,
    router_access_config,
    router_dictionary,
)
from fleet_wire.clock import (
    DEFAULT_PERIOD_S,
    ClockMessageError,
    PaceLimit,
    PauseRequest,
    StartRequest,
    StepDone,
    StopRequest,
    step_time_s,
)
from fleet_wire.readiness import ready_line
from sim.bus.session import BusSession, check_endpoint, install_stop_signals
from sim.world.clock import (
    DEFAULT_STEP_DEADLINE_S,
    ClockConfig,
    LockstepClock,
    ParticipantDropped,
    stop_step_for,
)

if TYPE_CHECKING:
    import zenoh

    from ground_station.presence import PresenceBump

EXIT_OK = 0
EXIT_RUN_FAILED = 1

_MAX_WAIT_S = 1.0
"""Longest wait for an event in one go (the loop re-checks its state at least this often)."""


@dataclass(frozen=True)
class WorldConfig:
    """The world process's settings.

    listen: zenoh endpoints of the router; clock: the lockstep clock's configuration;
    people: the presence bumps whose centres are published as people (moving bumps);
    world_period_s: simulated seconds between world-state messages; stop_grace_s: wall
    seconds to wait after the stop tick for the participants to leave; observer_grace_s:
    wall seconds to wait, after that, for the observers (recorder, view) to drain and leave;
    credentials: every role's (`fleet_wire.bus_access`): the router then requires them and
    enforces the roles' ACL (None: the plain bus; its repr shows no password); namespace:
    the bus key prefix (None: none); router_connect: zenoh endpoints of other routers the
    world's router connects to (module docstring).
    """

    listen: tuple[str, ...]
    clock: ClockConfig
    people: tuple[PresenceBump, ...] = ()
    world_period_s: float = 0.1
    stop_grace_s: float = 5.0
    observer_grace_s: float = 60.0
    credentials: FleetCredentials | None = None
    namespace: str | None = None
    router_connect: tuple[str, ...] = ()


# ---- events (pushed by zenoh callbacks and signal handlers, consumed by the main thread) ----


@dataclass(frozen=True)
class _Start:
    pass


@dataclass(frozen=True)
class _GroundStation:
    present: bool


@dataclass(frozen=True)
class _Done:
    participant: str
    step: int


@dataclass(frozen=True)
class _Token:
    participant: str
    present: bool


@dataclass(frozen=True)
class _Stop:
    reason: str
    at_once: bool


@dataclass(frozen=True)
class _Pause:
    step: int


@dataclass(frozen=True)
class _Pace:
    step: int


@dataclass(frozen=True)
class _BadMessage:
    """A sample that is not a valid message: `kind` names the class (for the counts)."""

    kind: str
    text: str


@dataclass(frozen=True)
class _Observer:
    name: str
    present: bool


_Event = _Start | _Done | _Token | _Stop | _Pause | _Pace | _BadMessage | _Observer | _GroundStation


# ---- pure pieces -------------------------------------------------------------------------


def moving_people(bumps: Sequence[PresenceBump]) -> tuple[PresenceBump, ...]:
    """The bumps that stand for walking people (the moving ones)."""
    return tuple(b for b in bumps if b.moving)


def world_state_json(t_s: float, people: Sequence[PresenceBump]) -> bytes:
    """The world-state payload at simulated time t_s: the people's centres (m, paper frame)."""
    centres = [b.centre_at(t_s) for b in people]
    doc = {"t_s": t_s, "people": [{"x_m": x, "y_m": y} for x, y in centres]}
    return json.dumps(doc, separators=(",", ":")).encode()


def world_every_steps(world_period_s: float, period_s: float) -> int:
    """Steps between world-state messages (at least 1)."""
    return max(1, round(world_period_s / period_s))


@dataclass(frozen=True)
class WorldStats:
    """What a run did: steps ticked, simulated and wall time (from the first tick), the
    inputs dropped by kind (`rejected`: bad payloads per key, ignored reports per reason)
    and the participants dropped from the lockstep."""

    steps: int
    sim_time_s: float
    wall_time_s: float
    reason: str
    rejected: tuple[tuple[str, int], ...] = ()
    dropped: tuple[ParticipantDropped, ...] = ()
    pace_waits: int = 0

    @property
    def ticks_per_s(self) -> float:
        return self.steps / self.wall_time_s if self.wall_time_s > 0.0 else 0.0

    @property
    def rejected_total(self) -> int:
        return sum(n for _, n in self.rejected)

    def line(self) -> str:
        text = (
            f"world stopped ({self.reason}): {self.steps} steps, "
            f"{self.sim_time_s:.3f} s simulated in {self.wall_time_s:.3f} s wall, "
            f"{self.ticks_per_s:.0f} ticks/s; held {self.pace_waits} times by the pace limit; "
            f"rejected {self.rejected_total} inputs"
        )
        if self.rejected:
            text += " (" + ", ".join(f"{kind} {n}" for kind, n in self.rejected) + ")"
        text += f"; dropped {len(self.dropped)} participants"
        if self.dropped:
            text += ": " + "; ".join(str(d) for d in self.dropped)
        return text


# ---- the shell ---------------------------------------------------------------------------


class _World:
    """The world's main loop over one router session (owned by the main thread)."""

    def __init__(self, config: WorldConfig, bus: BusSession, err: TextIO) -> None:
        import zenoh

        self._put_kind = zenoh.SampleKind.PUT
        self.config = config
        self.bus = bus
        self.err = err
        self.events: queue.SimpleQueue[_Event] = queue.SimpleQueue()
        self.clock = LockstepClock(config.clock)
        self.every = world_every_steps(config.world_period_s, config.clock.period_s)
        self.clock_pub = bus.publisher(CLOCK_KEY, express=True, encoding=CLOCK_ENCODING)
        self.world_pub = bus.publisher(WORLD_KEY, encoding=JSON_ENCODING)
        self.warned: set[str] = set()
        self.bad_messages: dict[str, int] = {}
        """Samples that were not valid messages, by key kind (done, start, pause, pace, stop)."""
        self.reported_drops = 0
        bus.subscribe(DONE_ALL, self._on_done_sample)
        bus.subscribe(START_KEY, self._on_start_sample)
        bus.subscribe(STOP_KEY, self._on_stop_sample)
        bus.subscribe(PAUSE_KEY, self._on_pause_sample)
        bus.subscribe(PACE_KEY, self._on_pace_sample)
        bus.subscribe_liveliness(PARTICIPANT_ALL, self._on_token_sample)
        self.observers: set[str] = set()
        bus.subscribe_liveliness(OBSERVER_ALL, self._on_observer_sample)
        bus.subscribe_liveliness(GROUND_STATION_TOKEN_KEY, self._on_ground_station_sample)

    # zenoh threads: decode and push, nothing else; never raise (a bad sample is an event).
    def _guarded(self, kind: str, sample: zenoh.Sample, make: Callable[[bytes], _Event]) -> None:
        try:
            event = make(sample.payload.to_bytes())
        except Exception as exc:  # ClockMessageError, or anything a strange sample causes
            text = exc if isinstance(exc, ClockMessageError) else f"{type(exc).__name__}: {exc}"
            self.events.put(_BadMessage(kind, f"{kind}: {text}"))
            return
        self.events.put(event)

    def _on_done_sample(self, sample: zenoh.Sample) -> None:
        name = participant_of(str(sample.key_expr))
        self._guarded("done", sample, lambda data: _Done(name, StepDone.decode(data).step))

    def _on_start_sample(self, sample: zenoh.Sample) -> None:
        def make(data: bytes) -> _Event:
            StartRequest.decode(data)
            return _Start()

        self._guarded("start", sample, make)

    def _on_pause_sample(self, sample: zenoh.Sample) -> None:
        self._guarded("pause", sample, lambda data: _Pause(PauseRequest.decode(data).step))

    def _on_pace_sample(self, sample: zenoh.Sample) -> None:
        self._guarded("pace", sample, lambda data: _Pace(PaceLimit.decode(data).step))

    def _on_stop_sample(self, sample: zenoh.Sample) -> None:
        def make(data: bytes) -> _Event:
            StopRequest.decode(data)
            return _Stop(f"stop request on {STOP_KEY}", at_once=False)

        self._guarded("stop", sample, make)

    def _on_token_sample(self, sample: zenoh.Sample) -> None:
        try:
            present = sample.kind == self._put_kind
            self.events.put(_Token(participant_of(str(sample.key_expr)), present))
        except Exception as exc:
            self.events.put(_BadMessage("participant", f"participant token: {exc}"))

    def _on_ground_station_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.events.put(_GroundStation(sample.kind == self._put_kind))
        except Exception as exc:
            self.events.put(_BadMessage("ground station", f"ground station token: {exc}"))

    def _on_observer_sample(self, sample: zenoh.Sample) -> None:
        try:
            present = sample.kind == self._put_kind
            self.events.put(_Observer(participant_of(str(sample.key_expr)), present))
        except Exception as exc:
            self.events.put(_BadMessage("observer", f"observer token: {exc}"))

    # main thread
    def warn(self, text: str) -> None:
        if text not in self.warned:
            self.warned.add(text)
            print(f"warning: {text}", file=self.err, flush=True)

    def publish_world(self, step: int) -> None:
        t_s = step_time_s(step, self.config.clock.period_s)
        self.world_pub.put(world_state_json(t_s, self.config.people))

    def run(self) -> tuple[int, WorldStats]:
        """Tick until the stop; returns the exit status and the statistics."""
        status, reason = EXIT_OK, ""
        first_tick_wall_s: float | None = None
        clock = self.clock
        while True:
            now_s = time.monotonic()
            tick = clock.next_tick(now_s)
            self.report_drops()
            if tick is not None:
                if tick.stop:
                    self.clock_pub.put(tick.encode())
                    stop_step = clock.config.stop_step
                    if clock.config.participants and not clock.active:
                        reason = reason or "every participant dropped"
                    reason = reason or (
                        f"max sim time reached at step {stop_step}"
                        if tick.step == stop_step
                        else "stopped"
                    )
                    break
                if tick.paused:  # the gate closed after this step: tell the ground station
                    self.clock_pub.put(tick.encode())
                    continue
                if first_tick_wall_s is None:
                    first_tick_wall_s = now_s
                    self.publish_world(0)
                if tick.step % self.every == 0:
                    self.publish_world(tick.step)
                self.clock_pub.put(tick.encode())
                continue
            wait_s = clock.wait_s(now_s)
            timeout_s = _MAX_WAIT_S if not wait_s else min(wait_s, _MAX_WAIT_S)
            deadline_s = clock.deadline_in_s(now_s)
            if deadline_s is not None:
                timeout_s = min(timeout_s, deadline_s + 1e-3)
            try:
                event = self.events.get(timeout=timeout_s)
            except queue.Empty:
                continue
            self.handle(event)
            self.report_drops()
            if isinstance(event, _Stop):
                reason = event.reason
                if event.at_once:
                    self.clock_pub.put(clock.force_stop().encode())
                    break
        end_wall_s = time.monotonic()
        self.wait_for_leavers()
        if clock.dropped:
            status = EXIT_RUN_FAILED
            reason = f"{reason}; {clock.failure}" if reason else str(clock.failure)
        wall_s = end_wall_s - first_tick_wall_s if first_tick_wall_s is not None else 0.0
        return status, WorldStats(
            clock.step, clock.t_s, wall_s, reason, self.rejected(), clock.dropped,
            clock.pace_waits,
        )  # fmt: skip

    def rejected(self) -> tuple[tuple[str, int], ...]:
        """Every input dropped so far, by kind: bad payloads per key, ignored reports."""
        counts = {f"bad {k}": n for k, n in self.bad_messages.items()}
        counts.update(self.clock.rejected)
        return tuple(sorted(counts.items()))

    def report_drops(self) -> None:
        """One error line on stderr for each participant dropped since the last call."""
        dropped = self.clock.dropped
        for drop in dropped[self.reported_drops :]:
            left = ", ".join(self.clock.active) or "none"
            print(
                f"error: {drop}; the run goes on without it (in the lockstep: {left})",
                file=self.err,
                flush=True,
            )
        self.reported_drops = len(dropped)

    def handle(self, event: _Event) -> None:
        """Apply one event to the clock (nothing an event carries can raise here)."""
        clock = self.clock
        if isinstance(event, _Done):
            counted = clock.on_done(event.participant, event.step)
            if not counted and event.participant not in clock.config.participants:
                self.warn(f"reports from {event.participant!r}, not expected, are ignored")
        elif isinstance(event, _Token):
            if event.present:
                clock.on_joined(event.participant)
                if event.participant not in clock.config.participants:
                    self.warn(f"participant {event.participant!r} joined but is not expected")
                elif event.participant not in clock.active:
                    self.warn(f"participant {event.participant!r} is back, but was dropped")
            else:
                clock.on_lost(event.participant, time.monotonic())
        elif isinstance(event, _Start):
            clock.start(time.monotonic())
        elif isinstance(event, _GroundStation):
            if not event.present and clock.release(time.monotonic()):
                self.warn(
                    f"the ground station left with the clock held (step {clock.step}): "
                    "time goes on, the fleet's own failsafes take over"
                )
        elif isinstance(event, _Stop):
            clock.request_stop()
        elif isinstance(event, _Pause):
            if not clock.request_pause(event.step):
                self.warn(f"pause requests beyond the last step ({clock.config.stop_step}) ignored")
        elif isinstance(event, _Pace):
            clock.limit_pace(event.step)
        elif isinstance(event, _Observer):
            self._on_observer(event)
        else:
            self.bad_messages[event.kind] = self.bad_messages.get(event.kind, 0) + 1
            if self.bad_messages[event.kind] == 1:  # one line per kind; the rest are counted
                self.warn(f"ignored a bad message (more are counted, not shown): {event.text}")

    def _on_observer(self, event: _Observer) -> None:
        if event.present:
            self.observers.add(event.name)
        else:
            self.observers.discard(event.name)

    def wait_for_leavers(self) -> None:
        """After the stop tick: wait until every participant has dropped its token, then until
        every observer has (it has drained what the router still had for it)."""
        for what, grace_s, waiting in (
            ("participants", self.config.stop_grace_s, lambda: self.clock.joined),
            ("observers", self.config.observer_grace_s, lambda: self.observers),
        ):
            deadline_s = time.monotonic() + grace_s
            while waiting():
                remaining_s = deadline_s - time.monotonic()
                if remaining_s <= 0.0:
                    self.warn(
                        f"{what} still on the bus after the stop: {', '.join(sorted(waiting()))}"
                    )
                    break
                try:
                    event = self.events.get(timeout=remaining_s)
                except queue.Empty:
                    continue
                if isinstance(event, _Token):
                    if event.present:
                        self.clock.on_joined(event.participant)
                    else:
                        self.clock.on_lost(event.participant, time.monotonic())
                elif isinstance(event, _Observer):
                    self._on_observer(event)
                elif isinstance(event, _Stop) and event.at_once:
                    return


def run_world(config: WorldConfig, out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> int:
    """Run the world until the stop; returns the exit status (0, or 1 if the run failed)."""
    creds = config.credentials
    early: queue.SimpleQueue[bool] = queue.SimpleQueue()  # a signal while the router opens
    # Every sample for the fleet's own processes, best effort for any other subscriber
    # (fleet_wire.bus, "Delivery"): a stalled observer cannot hold the router back.
    reliable = (*config.clock.participants, *FLEET_SERVICE_ROLES)

    def open_router(access: dict[str, Any] | None = None) -> BusSession:
        return BusSession(
            mode="router",
            listen=config.listen,
            connect=config.router_connect,
            access=access,
            reliable_roles=reliable,
            namespace=config.namespace,
        )

    if creds is None:
        bus = open_router()
    else:
        # The dictionary file exists only while the session opens (zenoh reads it then); a
        # SIGTERM meanwhile is held, so that the file is removed, and acted on below.
        restore_early = install_stop_signals(early, True)
        try:
            with router_dictionary(creds) as dictionary:
                access = router_access_config(creds, str(dictionary), config.namespace)
                bus = open_router(access)
        finally:
            restore_early()
    restore: Callable[[], None] | None = None
    try:
        world = _World(config, bus, err)
        restore = install_stop_signals(world.events, _Stop("signal", at_once=True))
        if not early.empty():
            world.events.put(_Stop("signal", at_once=True))
        auth = ""
        if creds is not None:
            auth = f" (authenticated: {len(creds.clients())} users, access control by role)"
        detail = f"listening on {', '.join(config.listen)}{auth}"
        if config.namespace is not None:
            detail += f", namespace {config.namespace}"
        if config.router_connect:
            detail += f", connected to router {', '.join(config.router_connect)}"
        print(ready_line("world", detail), file=out, flush=True)
        status, stats = world.run()
        print(stats.line(), file=out, flush=True)
        return status
    finally:
        bus.close()
        if restore is not None:  # only now: a SIGTERM while closing must not kill the world
            restore()


# ---- command line ------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive number (got {text!r})")
    return value


def _participant_list(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for name in names:
        try:
            participant_key(name)
        except BusKeyError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (in {text!r})") from exc
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"repeated participant name (got {text!r})")
    return names


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `python -m sim world`."""
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint the router listens on, repeatable "
        f"(default {DEFAULT_ROUTER_ENDPOINT})",
    )
    parser.add_argument(
        "--router-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint of another router (another fleet's world) this world's router "
        "also connects to, so that two fleets share a router; repeatable (default: none)",
    )
    parser.add_argument("--namespace", type=namespace_argument, metavar="NS", help=NAMESPACE_HELP)
    parser.add_argument(
        "--participants",
        type=_participant_list,
        default=(),
        metavar="NAME[,NAME...]",
        help="lockstep participants every tick waits for (default: none)",
    )
    parser.add_argument(
        "--period-s",
        type=_positive_float,
        default=DEFAULT_PERIOD_S,
        help=f"simulated seconds per step (default {DEFAULT_PERIOD_S})",
    )
    parser.add_argument(
        "--realtime", action="store_true", help="pace simulated time to the wall clock"
    )
    parser.add_argument(
        "--speed",
        type=_positive_float,
        default=1.0,
        help="with --realtime: simulated seconds per wall second (default 1)",
    )
    parser.add_argument(
        "--max-sim-s",
        type=_positive_float,
        default=3600.0,
        help="safety stop after this much simulated time (default 3600 s)",
    )
    parser.add_argument(
        "--step-deadline-s",
        type=_positive_float,
        default=DEFAULT_STEP_DEADLINE_S,
        help="wall seconds a participant may take for one step before it is dropped from "
        f"the lockstep, and the run goes on without it (default {DEFAULT_STEP_DEADLINE_S:g})",
    )
    parser.add_argument("--scenario", help="scenario TOML: its moving presence bumps are people")
    parser.add_argument(
        "--bus-auth-stdin",
        action="store_true",
        help="read every role's bus credentials as one JSON line on stdin (as `sim run "
        "--bus-auth` writes it): the router requires them and enforces the roles' ACL",
    )


def config_from_args(args: argparse.Namespace) -> WorldConfig:
    """The world's configuration from parsed options (loads the scenario, if any)."""
    listen = tuple(args.listen or (DEFAULT_ROUTER_ENDPOINT,))
    for endpoint in listen:
        check_endpoint("--listen", endpoint)
    router_connect = tuple(args.router_connect)
    for endpoint in router_connect:
        check_endpoint("--router-connect", endpoint)
    people: tuple[PresenceBump, ...] = ()
    if args.scenario is not None:
        from ground_station.scenario import load_scenario

        people = moving_people(load_scenario(args.scenario).presence.bumps)
    clock = ClockConfig(
        participants=tuple(args.participants),
        period_s=args.period_s,
        realtime=args.realtime,
        speed=args.speed,
        stop_step=stop_step_for(args.max_sim_s, args.period_s),
        step_deadline_s=args.step_deadline_s,
    )
    credentials = None
    if args.bus_auth_stdin:
        doc = read_credentials_line(sys.stdin)  # its errors name --bus-auth-stdin
        try:
            credentials = fleet_credentials_from_json(doc)
        except BusAccessError as exc:
            raise BusAccessError(f"--bus-auth-stdin: {exc}") from None
    return WorldConfig(
        listen=listen,
        clock=clock,
        people=people,
        credentials=credentials,
        namespace=args.namespace,
        router_connect=router_connect,
    )


def cmd_world(args: argparse.Namespace) -> int:
    """`python -m sim world`: 0 after a stop, 1 if the run failed, 2 for bad input."""
    from fleet_wire.errors import FleetWireError
    from ground_station.errors import GroundStationError
    from sim.errors import SimError

    try:
        config = config_from_args(args)
    except (SimError, GroundStationError, FleetWireError) as exc:  # bad input, not a bug
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: --scenario {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        return run_world(config)
    except Exception as exc:  # zenoh.ZError: e.g. the listen endpoint is taken
        if type(exc).__name__ != "ZError":
            raise
        print(
            f"error: --listen {', '.join(config.listen)}: cannot open the router: "
            f"{' '.join(str(exc).split())}",
            file=sys.stderr,
        )
        return 2
