"""`python -m sim ...` (or `cdf-sim ...`): simulation tools.

    python -m sim [-v | -q] [--version] COMMAND ...
    python -m sim bench planner [--runs N] [SCENARIO ...]
    python -m sim bench decoder [--runs N]
    python -m sim bench signing [--runs N]
    python -m sim bench host [--runs N]
    python -m sim bench flight [--vehicles 18,94,234] [--variants in_process,...] [--runs N]
                               [--sim-s S] | --table F.jsonl ...
    python -m sim fuzz [--inputs N] [--seed S] [--plan plan.json] [--targets a,b,...]
                       [--connect EP [--rate HZ] [--valid-frames]
                        [--bus-credentials FILE --role NAME]]
    python -m sim reliability [--quick] [--parts fuzz,faults,loss,load] [--out FILE.json]
    python -m sim run [SCENARIO] [--plan PLAN.json] --log-dir DIR [--in-process] [--no-figures]
                      [--no-record] [--rerun spawn|connect|save|off [--rerun-target URL|FILE]]
                      [--bus tcp/HOST:PORT] [--vehicle-processes K] [--realtime [--speed X]]
                      [--disturbance SYSID:T_S:DURATION_S:AE,AN,AU ...]
                      [--key-file PATH] [--bus-auth [--bus-credentials FILE]]
                      [--namespace NS] [--router-connect EP]
    python -m sim world [--listen EP] [--participants A,B] [--period-s S] [--realtime]
                        [--speed X] [--max-sim-s T] [--scenario FILE] [--namespace NS]
                        [--router-connect EP]
    python -m sim bridge [--udp HOST:PORT] [--bind HOST:PORT] [--connect EP] [--allow-commands]
        [--key-file K] [--bus-credentials FILE | --bus-auth-stdin]
    python -m sim view --plan PLAN.json [--connect EP] [--rerun spawn|connect|save|off]
                       [--rerun-target URL|FILE]
    python -m sim replay RUN.mcap [--rerun spawn|connect|save|off [--rerun-target URL|FILE]]
                         [--save FILE.rrd] [--export-tlog FILE.tlog] [--onboard F ...]
    python -m sim record --out FILE.mcap [--connect EP] [--plan PLAN.json] [--scenario S.toml]
                         [--rerun spawn|connect|save|off [--rerun-target URL|FILE]]

Every command that opens the bus (fuzz --connect, run, world, bridge, view, record) takes
`--namespace NS`: the fleet's keys under the bus prefix NS (`fleet_wire.bus`).

Options may come in any order, before or after positional arguments; `-v`/`-q` (more or
fewer human messages: `logging` DEBUG or WARNING instead of INFO, on stderr) may also come
after the command, and `sim run` passes them on to the world, recorder and view it starts.
Machine-read lines (ready lines, `fleet_wire.readiness`; JSON counts lines) stay on stdout
whatever the level. `--rerun MODE` takes one word; the viewer's URL (connect) or the .rrd
file (save) is `--rerun-target`. No command spawns a viewer unless asked (`--rerun spawn`:
the rerun executable beside the interpreter; on a headless host, exit 2 with the recipe of
the web viewer).

Exit status: 0 success (for `run`: the mission completed within every safety bound); 1 the
mission flew but did not complete or broke a bound (see DIR/summary.json), or a run that
could not go on (`sim.errors.SimRunError`, one line), or an internal error (any exception
that is not one of the project's errors: its traceback on stderr); 2 bad input, and only
bad input: the project's errors (`SimError`, `GroundStationError`, `VehicleError`,
`FleetWireError`) and a file named on the command line that cannot be opened, reported as
one line "error: <message>" on stderr naming the field and value, no traceback; 3 no valid
deformation exists; 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import traceback
from collections.abc import Sequence

from fleet_wire.bus import NAMESPACE_HELP, namespace_argument
from fleet_wire.errors import FleetWireError
from fleet_wire.version import version_text
from ground_station.cli import (
    add_link_loss_arguments,
    add_mission_frame_argument,
    link_loss_from_args,
    report_error,
)
from ground_station.errors import GroundStationError
from sim.errors import SimError, SimInputError
from vehicle.errors import VehicleError

log = logging.getLogger("sim")

PROJECT_ERRORS: tuple[type[Exception], ...] = (
    SimError,
    GroundStationError,
    VehicleError,
    FleetWireError,
)
"""The project's error classes: bad input (exit 2, one line), or a SimRunError (exit 1)."""


class SimUsageError(SimInputError):
    """A command line that cannot be run as given."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {' '.join(message.split())}\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})") from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})")
    return value


def _vehicle_counts(text: str, largest: int | None = None) -> tuple[int, ...]:
    """Fleet sizes "18,94,234": each 1..largest (default MAX_VEHICLES, one MAVLink
    system-id space)."""
    from fleet_wire.ids import MAX_VEHICLES

    top = MAX_VEHICLES if largest is None else largest
    counts = []
    for part in text.split(","):
        try:
            n = int(part)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected counts like 18,94 (got {text!r})") from exc
        if not 1 <= n <= top:
            raise argparse.ArgumentTypeError(f"each count must be 1..{top} (got {n} in {text!r})")
        counts.append(n)
    return tuple(counts)


def _flight_counts(text: str) -> tuple[int, ...]:
    """`bench flight --vehicles`: sizes 4..MAX_BENCH_VEHICLES (several MAVLink networks
    above 244)."""
    from sim.bench_flight import MAX_BENCH_VEHICLES

    counts = _vehicle_counts(text, MAX_BENCH_VEHICLES)
    if min(counts) < 4:
        raise argparse.ArgumentTypeError(f"each count must be >= 4 (got {text!r})")
    return counts


def _flight_variants(text: str) -> tuple[str, ...]:
    """`bench flight --variants in_process,bus`: each one of sim.bench_flight.VARIANTS."""
    from sim.bench_flight import VARIANTS

    chosen = tuple(text.split(","))
    for variant in chosen:
        if variant not in VARIANTS:
            raise argparse.ArgumentTypeError(
                f"each variant must be one of {', '.join(VARIANTS)} (got {variant!r})"
            )
    return chosen


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number > 0 (got {text!r})") from exc
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0 (got {text!r})")
    return value


def _add_verbosity(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """-v / -q; on the subcommands too (SUPPRESS: they do not reset the top level's)."""
    default: object = 0 if top else argparse.SUPPRESS
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=1,
                       default=default, help="more messages (debug)")  # fmt: skip
    group.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=-1,
                       default=default, help="only warnings and errors")  # fmt: skip


class _SubParser(_Parser):
    """A subcommand's parser: takes -v / -q as well (options in any order)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        _add_verbosity(self, top=False)


def build_parser() -> argparse.ArgumentParser:
    from sim.view.pipeline import add_rerun_arguments

    parser = _Parser(prog="python -m sim", description="simulation tools")
    parser.add_argument("--version", action="version", version=version_text("python -m sim"))
    _add_verbosity(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_SubParser)
    bench = sub.add_parser("bench", help="benchmarks")
    what = bench.add_subparsers(dest="target", required=True, parser_class=_SubParser)
    planner = what.add_parser("planner", help="A* planning time per scenario (JSON lines)")
    planner.add_argument("--runs", type=_positive_int, default=5, help="timed runs per scenario")
    planner.add_argument(
        "--mode",
        choices=("exact", "anytime"),
        default=None,
        help="planner.mode for every scenario (default: each file's own)",
    )
    planner.add_argument(
        "--baseline",
        action="store_true",
        help="also time a plain uniform-cost search (h = 0, same limits) once per scenario",
    )
    planner.add_argument(
        "scenarios", nargs="*", help="scenario TOML files (default: case1, case2, the suite)"
    )
    decoder = what.add_parser("decoder", help="bus decoder frames/s against pymavlink's parser")
    decoder.add_argument("--runs", type=_positive_int, default=5, help="timed runs")
    signing = what.add_parser(
        "signing",
        help="MAVLink signing cost: frames per CPU second "
        "(frames, vehicle input path, ground-station link layer)",
    )
    signing.add_argument("--runs", type=_positive_int, default=5, help="timed runs")
    host = what.add_parser(
        "host",
        help="vehicles in one VehicleHost: wall ms per simulated second, CPU ms per "
        "vehicle-second and the compiled physics floor (flying)",
    )
    host.add_argument("--runs", type=_positive_int, default=5, help="timed runs")
    host.add_argument(
        "--vehicles",
        type=_vehicle_counts,
        default=(18,),
        metavar="N[,N...]",
        help="fleet sizes, one line each (1..244; default 18)",
    )
    flight = what.add_parser(
        "flight",
        help="whole flights of N UAVs (case 1 scaled): real-time factor, CPU ms per "
        "vehicle-second against the compiled floor, frames per vehicle-second, peak RSS",
    )
    flight.add_argument("--runs", type=_positive_int, default=1, help="runs per line")
    flight.add_argument("--vehicles", type=_flight_counts, default=(18, 94, 234),
                        metavar="N[,N...]", help="fleet sizes, 4..10000 (default 18,94,234; "
                        "above 244: in_process only)")  # fmt: skip
    flight.add_argument("--variants", type=_flight_variants,
                        default=("in_process", "in_process_record", "bus"),
                        metavar="V[,V...]",
                        help="in_process, in_process_record, bus (default: all)")  # fmt: skip
    flight.add_argument("--table", nargs="+", metavar="F.jsonl", default=None,
                        help="print the README's markdown table of recorded JSON lines "
                        "instead of running")  # fmt: skip
    flight.add_argument("--sim-s", type=_positive_float, default=None, metavar="S",
                        help="in-process variants: fly the first S simulated s only")  # fmt: skip
    fuzz = sub.add_parser("fuzz", help="fuzz the bus readers' receive paths (one JSON line)")
    fuzz.add_argument("--inputs", type=_positive_int, default=100_000, help="bus samples fed")
    fuzz.add_argument("--seed", type=int, default=1, help="seed of the sample generator")
    fuzz.add_argument("--plan", help="plan.json: the recorder's safety channels and the view")
    fuzz.add_argument("--connect", help="publish the samples on this running bus instead "
                      "(zenoh endpoint, e.g. tcp/127.0.0.1:7447)")  # fmt: skip
    fuzz.add_argument("--rate", type=float, default=2000.0,
                      help="with --connect: samples per wall second (default 2000)")  # fmt: skip
    fuzz.add_argument("--valid-frames", action="store_true",
                      help="with --connect: valid frames too (random commands)")  # fmt: skip
    fuzz.add_argument("--bus-credentials", metavar="FILE",
                      help="with --connect, on an authenticated bus: a 0600 JSON "
                      "{user: password} (sim run --bus-credentials's format)")  # fmt: skip
    fuzz.add_argument("--role", metavar="NAME",
                      help="with --bus-credentials: the user to log in as (its entry "
                      "in FILE): the fuzzer attacks as an insider with its rights")  # fmt: skip
    fuzz.add_argument("--namespace", type=namespace_argument, metavar="NS",
                      help="with --connect: " + NAMESPACE_HELP)  # fmt: skip
    fuzz.add_argument("--targets", default=None,
                      help="comma-separated receive paths (default: all of them)")  # fmt: skip
    rel = sub.add_parser("reliability", help="the README's reliability figures, regenerated")
    rel.add_argument("--quick", action="store_true", help="a short version of every part")
    rel.add_argument("--parts", default="fuzz,faults,loss,load",
                     help="comma-separated, of fuzz,faults,loss,load")  # fmt: skip
    rel.add_argument("--out", help="also write the raw figures to this JSON file")
    run = sub.add_parser("run", help="plan (or load a plan) and fly it; writes a run folder")
    run.add_argument("scenario", nargs="?", help="scenario TOML file (planned first)")
    run.add_argument("--plan", help="fly this plan.json instead of planning")
    run.add_argument("--in-process", action="store_true",
                     help="fly every UAV in this process, without the bus")  # fmt: skip
    run.add_argument("--log-dir", required=True, help="run folder (created if missing)")
    run.add_argument("--no-figures", dest="figures", action="store_false",
                     help="do not draw the plan's figures")  # fmt: skip
    run.add_argument("--bus", help="zenoh endpoint of the world's router "
                     "(default: a free port on tcp/127.0.0.1)")  # fmt: skip
    run.add_argument("--vehicle-processes", type=_positive_int, default=2,
                     help="vehicle processes sharing the fleet (default 2)")  # fmt: skip
    run.add_argument("--realtime", action="store_true",
                     help="pace simulated time to the wall clock (default: lockstep)")  # fmt: skip
    run.add_argument("--speed", type=float, default=1.0,
                     help="with --realtime: simulated seconds per wall second")  # fmt: skip
    run.add_argument("--timeout-s", type=float, default=1800.0,
                     help="wall-time limit of the run (default 1800 s)")  # fmt: skip
    add_link_loss_arguments(run)  # the ground station's, passed on to it (bus runs)
    add_mission_frame_argument(run)  # the ground station's, on the bus and in-process
    run.add_argument("--step-deadline-s", type=float, default=None,
                     help="wall s a vehicle process may take for one lockstep step before "
                     "the world drops it and flies on (default 60)")  # fmt: skip
    add_rerun_arguments(run, "save", "live rerun view (default: save DIR/run.rrd)")
    run.add_argument("--no-record", dest="record", action="store_false",
                     help="no DIR/run.mcap and onboard logs (in-process too)")  # fmt: skip
    run.add_argument("--disturbance", action="append", default=None, metavar="SPEC",
                     help="bus runs: simulated push on UAV SYSID, acceleration AE,AN,AU "
                     "(m/s^2, x east, y north, z up) during [T_S, T_S + DURATION_S) of "
                     "simulated time, unknown to its autopilot; repeatable")  # fmt: skip
    run.add_argument("--key-file", default=None,
                     help="bus runs: the fleet's MAVLink signing key (0600 file, from "
                     "`python -m ground_station keygen`): every frame signed, only "
                     "verified frames obeyed")  # fmt: skip
    run.add_argument("--bus-auth", action="store_true",
                     help="bus runs: the zenoh router requires a user and password per role "
                     "(generated for the run, handed to each process on its stdin) and "
                     "enforces an access-control list by role")  # fmt: skip
    run.add_argument("--bus-credentials", default=None, metavar="FILE",
                     help="bus runs: --bus-auth with given passwords: a 0600 JSON object "
                     "{user: password} (world, ground_station, launcher, each "
                     "vehicles-A-B, recorder or view; more names: read-only "
                     "observers)")  # fmt: skip
    run.add_argument("--namespace", type=namespace_argument, metavar="NS",
                     help="bus runs: " + NAMESPACE_HELP)  # fmt: skip
    run.add_argument("--router-connect", action="append", default=[], metavar="ENDPOINT",
                     help="bus runs: the world's router also connects to this router (another "
                     "fleet's --bus, on another --namespace): two fleets on one router; "
                     "repeatable")  # fmt: skip
    run.add_argument("--telemetry-digest", action="store_true",
                     help="in-process runs: summary.json's telemetry_digest too, as a bus "
                     "run's (costs about 10%% of the run's CPU)")  # fmt: skip
    run.add_argument("--status", action=argparse.BooleanOptionalAction, default=None,
                     help="the ground station's live status (default: on a terminal)")  # fmt: skip
    from sim.bridge import add_bridge_arguments
    from sim.record.replay import add_replay_arguments
    from sim.view.live import add_view_arguments
    from sim.world.process import add_world_arguments

    add_world_arguments(sub.add_parser("world", help="the bus router and the lockstep clock"))
    add_bridge_arguments(
        sub.add_parser("bridge", help="forward the fleet's MAVLink frames to a UDP ground station")
    )
    add_view_arguments(sub.add_parser("view", help="stream the flying fleet into rerun"))
    add_replay_arguments(
        sub.add_parser("replay", help="rebuild a run's rerun recording from its MCAP")
    )
    from sim.record.recorder import add_record_arguments

    add_record_arguments(
        sub.add_parser("record", help="record every bus sample (raw and decoded) into an MCAP")
    )
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    from sim.run.inprocess import run_in_process
    from sim.view.pipeline import check_spawn, parse_rerun_sink, rerun_words
    from vehicle.disturbance import parse_disturbances

    rerun = rerun_words(args.rerun, args.rerun_target, save_needs_target=False)
    assert rerun is not None  # `run` has a default mode
    # ViewInputError (exit 2) before anything runs (`save` alone: DIR/run.rrd); a spawn on
    # a headless host or without a rerun executable too
    if rerun != ["save"] and parse_rerun_sink(rerun).mode == "spawn":
        check_spawn()
    disturbances = parse_disturbances(args.disturbance)  # VehicleConfigError: exit 2
    if args.in_process:
        if disturbances:
            raise SimUsageError("--disturbance: only on the bus (not with --in-process)")
        if (args.link_loss, args.link_duplicate, args.link_reorder) != (0.0, 0.0, 0.0):
            raise SimUsageError("--link-loss: only on the bus (the in-process run has no link)")
        if args.key_file is not None:
            raise SimUsageError("--key-file: only on the bus (the in-process run has no link)")
        if args.bus_auth or args.bus_credentials is not None:
            raise SimUsageError("--bus-auth: only on the bus (the in-process run has none)")
        if args.namespace is not None or args.router_connect:
            raise SimUsageError("--namespace: only on the bus (the in-process run has none)")
        summary = run_in_process(
            args.scenario,
            args.plan,
            args.log_dir,
            figures=args.figures,
            record=args.record,
            rerun=tuple(rerun),
            telemetry_digest=args.telemetry_digest,
            mission_frame=args.mission_frame,
        )
        if summary.failure:
            log.error("%s", summary.failure)
    else:
        from pathlib import Path

        from sim.bus.session import check_endpoint
        from sim.run.launcher import LaunchConfig, launch

        if args.bus is not None:
            check_endpoint("--bus", args.bus)
        for other in args.router_connect:
            check_endpoint("--router-connect", other)
        if args.router_connect and (args.bus_auth or args.bus_credentials is not None):
            raise SimUsageError("--router-connect: only on the plain bus (not with --bus-auth)")
        if not (args.speed > 0 and args.speed < float("inf")):
            raise SimUsageError(f"--speed: must be a number > 0 (got {args.speed!r})")
        if not args.timeout_s > 0:
            raise SimUsageError(f"--timeout-s: must be > 0 (got {args.timeout_s!r})")
        link_loss = link_loss_from_args(args)
        if args.key_file is not None:
            from fleet_wire.signing import SigningError, read_key_file

            try:
                read_key_file(Path(args.key_file))
            except SigningError as exc:
                raise SimUsageError(f"--key-file: {exc}") from None
        if args.bus_credentials is not None:
            from fleet_wire.bus_access import BusAccessError, read_password_file

            try:
                read_password_file(Path(args.bus_credentials))
            except BusAccessError as exc:
                raise SimUsageError(f"--bus-credentials: {exc}") from None
        deadline = args.step_deadline_s
        if deadline is not None and not (math.isfinite(deadline) and deadline > 0):
            raise SimUsageError(f"--step-deadline-s: must be > 0 (got {deadline!r})")
        summary = launch(
            LaunchConfig(
                scenario_path=args.scenario,
                plan_path=args.plan,
                log_dir=Path(args.log_dir),
                bus_endpoint=args.bus,
                vehicle_processes=args.vehicle_processes,
                realtime=args.realtime,
                speed=args.speed,
                timeout_s=args.timeout_s,
                figures=args.figures,
                status=args.status,
                rerun=tuple(rerun),
                record=args.record,
                verbosity=args.verbosity,
                step_deadline_s=args.step_deadline_s,
                link_loss=link_loss if link_loss.active else None,
                disturbances=disturbances,
                key_file=None if args.key_file is None else Path(args.key_file),
                bus_auth=args.bus_auth or args.bus_credentials is not None,
                bus_credentials_file=None
                if args.bus_credentials is None
                else Path(args.bus_credentials),
                namespace=args.namespace,
                router_connect=tuple(args.router_connect),
                mission_frame=args.mission_frame,
            )
        )
    ok = (
        summary.mission_complete
        and summary.max_deviation_m <= summary.delta_m
        and summary.min_separation_m >= summary.required_separation_m
        and summary.nfz_violations == 0
    )
    log.info(
        "%s",
        f"mission {'complete' if summary.mission_complete else 'NOT complete'} "
        f"({summary.mode}): {summary.vehicles} UAVs, {summary.sim_time_s:.1f} s simulated, "
        f"{summary.wall_time_s:.1f} s wall ({summary.real_time_factor:.1f}x real time); "
        f"max deviation {summary.max_deviation_m:.3f} m (delta {summary.delta_m:g}), "
        f"min separation {summary.min_separation_m:.3f} m "
        f"(2 eps {summary.required_separation_m:g}), nfz violations {summary.nfz_violations}; "
        f"wrote {args.log_dir}/summary.json",
    )
    return 0 if ok else 1


class _LevelFormatter(logging.Formatter):
    """`<message>` for INFO and DEBUG, `<level>: <message>` (lower case) above: the
    `warning: ...` and `error: ...` lines the commands have always printed."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.levelno >= logging.WARNING:
            return f"{record.levelname.lower()}: {text}"
        return text


def configure_logging(verbosity: int) -> None:
    """Human messages (`logging`) on stderr: DEBUG with -v, WARNING with -q, else INFO."""
    level = logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LevelFormatter("%(message)s"))
    root = logging.getLogger()
    for old in list(root.handlers):
        if getattr(old, "_sim_cli", False):
            root.removeHandler(old)
    handler._sim_cli = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)


def report_bad_input(exc: BaseException) -> int:
    """One line `error: <message>` on stderr; the exit status of a project error (2, 3 for no
    valid deformation, a SimRunError's 1) or of a file that cannot be opened (2)."""
    status = report_error(exc)
    return exc.exit_status if isinstance(exc, SimError) else status


def main(argv: Sequence[str] | None = None) -> int:
    """Run `python -m sim`; returns the exit status (module docstring)."""
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    configure_logging(args.verbosity)
    try:
        return _dispatch(args)
    except PROJECT_ERRORS as exc:
        return report_bad_input(exc)
    except OSError as exc:
        if exc.filename is None:  # not a file named on the command line: a bug
            return _internal_error()
        return report_bad_input(exc)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception:
        return _internal_error()


def _internal_error() -> int:
    """An exception that is none of the project's errors: a bug. Its traceback, exit 1."""
    traceback.print_exc(file=sys.stderr)
    return 1


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "world":
        from sim.world.process import cmd_world

        return cmd_world(args)
    if args.command == "bridge":
        from sim.bridge import cmd_bridge

        return cmd_bridge(args)
    if args.command == "view":
        from sim.view.live import cmd_view

        return cmd_view(args)
    if args.command == "replay":
        from sim.record.replay import cmd_replay

        return cmd_replay(args)
    if args.command == "reliability":
        from pathlib import Path

        from sim.reliability import run_campaign

        parts = tuple(p.strip() for p in args.parts.split(",") if p.strip())
        bad = [p for p in parts if p not in ("fuzz", "faults", "loss", "load")]
        if bad or not parts:
            print(f"error: --parts: unknown part {bad or args.parts!r}", file=sys.stderr)
            return 2
        return run_campaign(args.quick, parts, Path(args.out) if args.out else None)
    if args.command == "fuzz":
        from sim.fuzz import TARGET_NAMES, cmd_fuzz  # not at start-up: it loads the dialect

        text = ",".join(TARGET_NAMES) if args.targets is None else args.targets
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        unknown = [n for n in names if n not in TARGET_NAMES]
        if unknown or not names:
            print(f"error: --targets: unknown target {unknown or args.targets!r}", file=sys.stderr)
            return 2
        from sim.fuzz import fuzz_credentials

        credentials = fuzz_credentials(args.connect, args.bus_credentials, args.role)
        if args.namespace is not None and args.connect is None:
            print("error: --namespace: only with --connect (no bus otherwise)", file=sys.stderr)
            return 2
        if args.connect is not None:
            import json

            from sim.bus.session import check_endpoint
            from sim.fuzz import publish_campaign

            check_endpoint("--connect", args.connect)
            if not (args.rate > 0 and math.isfinite(args.rate)):
                print(
                    f"error: --rate: expected a positive number, got {args.rate}", file=sys.stderr
                )
                return 2
            result = publish_campaign(
                args.connect,
                args.inputs,
                args.seed,
                args.rate,
                not args.valid_frames,
                credentials,
                namespace=args.namespace,
            )
            print(json.dumps(result), flush=True)
            return 0
        return cmd_fuzz(args.inputs, args.seed, names, args.plan)
    if args.command == "record":
        from sim.record.recorder import cmd_record

        return cmd_record(args)
    if args.command == "run":
        return _cmd_run(args)
    from sim.bench import run_bench_decoder, run_bench_host, run_bench_planner, run_bench_signing

    if args.target == "decoder":
        return run_bench_decoder(args.runs)
    if args.target == "signing":
        return run_bench_signing(args.runs)
    if args.target == "host":
        return run_bench_host(args.runs, args.vehicles)
    if args.target == "flight":
        from sim.bench_flight import print_table, run_bench_flight

        if args.table:
            return print_table(args.table)
        return run_bench_flight(args.vehicles, args.variants, args.runs, args.sim_s)
    return run_bench_planner(args.scenarios, args.runs, args.mode, args.baseline)
