"""Command line of the ground station (`python -m ground_station`, or the `cdf-gs` command).

    python -m ground_station plan SCENARIO --out DIR [--no-figures] [--progress | --no-progress]
    python -m ground_station fly SCENARIO_OR_PLAN [--connect tcp/HOST:PORT] [--log-dir DIR]
                                 [--status | --no-status] [--timeout-s T]
                                 [--fault-hold-s T] [--key-file PATH] [--bus-auth-stdin]
    python -m ground_station verify PLAN
    python -m ground_station keygen [--key-file PATH]
    python -m ground_station rotate-key --key-file OLD --new-key-file NEW --sysids 1-18
                                        [--connect tcp/HOST:PORT] [--timeout-s T]
                                        [--bus-auth-stdin]

`plan` loads and validates a scenario file, plans the leaders' deformation (A*), builds the
leaders' trajectory, verifies it (ground_station.plan_verify), writes DIR/plan.json
(atomically) and the paper's figures, and prints a summary.

`verify` runs every check of ground_station.plan_verify on a plan.json and prints each one
(worst value, bound, where, time); exit 0 if the plan may fly, 2 if it is refused. Every
command that loads a plan (`fly`, and `sim run --plan`, `sim record --plan`) runs the same
checks and refuses a failing plan with exit 2 before anything is sent.

`fly` flies a plan with the fleet on the bus (see ground_station.fleet.procedure) and
writes DIR/ground_station.json; it exits 1 when the flight failed or broke a bound (one line
"error: <reason>" on stderr). The mission is supervised live: a vehicle that disarms, leaves
the mission, stops reporting or deviates beyond delta is detected within a second of clock
time; the ground station holds the whole formation, lands it together --fault-hold-s later
(simulated seconds with a simulation on the bus), and exits 1 naming the vehicle and the
cause. With --key-file (the fleet key of `keygen`; only the path is ever on the command
line) the link layer signs every frame MAVSDK sends and passes on only the frames the
vehicles signed (see ground_station.fleet.link_signing); a missing or unusable key file is
bad input (exit 2), before anything connects. With --bus-auth-stdin it reads its bus
credentials (`fleet_wire.bus_access`) as one JSON line on stdin, as `sim run --bus-auth`
writes it, and logs in with them.

`keygen` generates the fleet's 32-byte MAVLink 2 signing key into a new file, mode 0600
(default ~/.config/cdf/fleet.key, outside every run folder; an existing file is never
overwritten) and prints its path and key id; the key itself is never printed.

`rotate-key` switches a running fleet (between flights) from the key in --key-file to the
one in --new-key-file: a SETUP_SIGNING signed with the old key to every vehicle, until each
one's frames verify with the new key (see ground_station.fleet.key_rotation); exit 0 when
every vehicle is confirmed, 1 naming those that are not. Only key ids are printed.

Exit status: 0 success; 2 bad input (scenario or plan file, missing file, bad arguments), with
one line "error: <message>" on stderr and no traceback; 3 no valid deformation exists.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from fleet_wire.bus import NAMESPACE_HELP, namespace_argument
from fleet_wire.version import version_text
from ground_station.errors import GroundStationError, NoValidDeformationError

if TYPE_CHECKING:
    from ground_station.fleet.link_loss import LinkLossConfig
    from ground_station.planner.result import SearchResult

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NO_DEFORMATION = 3
# The checks of ground_station.plan_verify (CHECK_NAMES), named here so that --help stays fast.
CHECKS = ("alphas", "triangle", "theorem1", "separation", "bounds", "nfz", "speed", "accel")


def _one_line(message: object) -> str:
    return " ".join(str(message).split())


def error_exit_code(exc: BaseException) -> int:
    """Exit status of an error caught at the top: 3 for no valid deformation, else 2."""
    return EXIT_NO_DEFORMATION if isinstance(exc, NoValidDeformationError) else EXIT_BAD_INPUT


def report_error(exc: BaseException) -> int:
    """Print one line "error: <message>" on stderr; return the exit status."""
    if isinstance(exc, OSError) and exc.filename is not None:
        message = f"{exc.filename}: {exc.strerror or exc}"
    else:
        message = str(exc)
    print(f"error: {_one_line(message)}", file=sys.stderr)
    return error_exit_code(exc)


def _fmt(value: object, spec: str = ".4g") -> str:
    return "none" if value is None else format(value, spec)


def _optimality(result: SearchResult) -> str:
    """How good the plan is proven to be: optimal, or within cost / lower bound of it."""
    if result.optimal:
        return f"optimal ({result.mode} mode)"
    return (
        f"within {result.suboptimality_bound:.4f} x the optimum (cost / proven lower bound "
        f"{result.proven_lower_bound:.4f}, anytime mode; first plan after "
        f"{result.first_plan_s or 0.0:.3f} s)"
    )


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan one scenario and write plan.json (and figures) into args.out."""
    # Imported here so that argument errors and --help stay fast (no numba import).
    from ground_station.plan_io import build_plan_document, plan_alphas, write_json_atomic
    from ground_station.plan_verify import verify_plan
    from ground_station.planner.planning import plan_deformation
    from ground_station.scenario import load_scenario
    from ground_station.trajectory import build_leader_trajectory

    scenario = load_scenario(args.scenario)
    result = plan_deformation(scenario, progress=args.progress)
    trajectory = build_leader_trajectory(result, scenario)
    # The planner's own plan passes the checks every loaded plan must pass; a plan that did not
    # would be a planner bug, and is not written.
    verification = verify_plan(scenario, trajectory, plan_alphas(scenario))
    verification.raise_if_refused(f"{args.scenario}: planned")
    doc = build_plan_document(scenario, result, trajectory)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_json_atomic(out / "plan.json", doc)]
    if args.figures:
        from ground_station.figures import write_figures

        written += write_figures(scenario, trajectory, doc, out)
    safety = doc["safety"]
    cost = doc["cost"]
    lines = [
        f"scenario      {scenario.name} ({args.scenario})",
        f"cost model    {result.cost_model}",
        f"search steps  {result.n_steps} (dt {scenario.dt_s:g} s)",
        f"waypoints     {trajectory.n_segments + 1} "
        f"({'merged' if trajectory.merged else 'unmerged'}), duration {trajectory.duration_s:g} s",
        f"cost          {cost['total']:.4f} = distance {cost['distance']:.4f}"
        f" + presence {cost['presence']:.4f}",
        f"flown cost    {cost['flown']['total']:.4f} = distance {cost['flown']['distance']:.4f}"
        f" + presence {cost['flown']['presence']:.4f} (the merged trajectory, re-costed)",
        f"expansions    {result.expansions} ({result.successors_validated} successors validated)",
        f"planning time {result.planning_time_s:.3f} s",
        f"optimality    {_optimality(result)}",
        f"lambda_min    {_fmt(safety['lambda_min'], '.4f')}, "
        f"min lambda_1 along plan {_fmt(safety['min_lambda1_along_plan'], '.4f')}",
        f"clearance     min {_fmt(safety['min_nfz_clearance_m'], '.3f')} m leading triangle, "
        f"{_fmt(safety['min_uav_nfz_clearance_m'], '.3f')} m UAVs, as flown "
        f"(required {safety['required_clearance_m']:.3f} m)",
        f"verified      {len(verification.checks)} checks in "
        f"{verification.wall_time_s * 1e3:.1f} ms ({', '.join(CHECKS)})",
    ]
    lines += [f"wrote         {p}" for p in written]
    print("\n".join(lines))
    return EXIT_OK


def cmd_verify(args: argparse.Namespace) -> int:
    """Verify a plan.json (every check printed); exit 0 if it may fly, 2 if refused."""
    import numpy as np

    from ground_station.plan_io import load_plan
    from ground_station.plan_verify import verify_plan

    scenario, trajectory, doc = load_plan(args.plan, verify=False)
    verification = verify_plan(scenario, trajectory, np.asarray(doc["alphas"], dtype=np.float64))
    lines = [
        f"{c.name:<10} {'ok  ' if c.passed else 'FAIL'} {c.wall_time_s * 1e3:6.2f} ms  {c.detail}"
        for c in verification.checks
    ]
    verdict = "plan may fly" if verification.ok else "plan refused"
    lines.append(
        f"verified   {len(verification.checks)} checks in "
        f"{verification.wall_time_s * 1e3:.1f} ms: {verdict}"
    )
    print("\n".join(lines))
    verification.raise_if_refused(str(args.plan))  # error line on stderr, exit 2
    return EXIT_OK


def cmd_keygen(args: argparse.Namespace) -> int:
    """Generate the fleet signing key into a new 0600 file; print the path and key id."""
    from fleet_wire.signing import SigningError, SigningKey, default_key_path, write_key_file

    path = Path(args.key_file) if args.key_file else default_key_path()
    key = SigningKey.generate()
    try:
        write_key_file(path, key)
    except SigningError as exc:
        return report_error(exc)
    print(f"signing key {key.key_id} written to {path} (mode 0600)")
    return EXIT_OK


def _sysid_list(text: str) -> tuple[int, ...]:
    """ "1-18" or "1,2,5": MAVLink system ids 1..255 (argparse type)."""
    try:
        ids: list[int] = []
        for part in text.split(","):
            a, _, b = part.strip().partition("-")
            lo, hi = int(a), int(b or a)
            ids += range(lo, hi + 1)
    except ValueError:
        ids = []
    if not ids or not all(1 <= i <= 255 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(
            f"expected system ids such as 1-18 or 1,2,5 (got {text!r})"
        )
    return tuple(ids)


def cmd_rotate_key(args: argparse.Namespace) -> int:
    """Rotate the fleet's signing key with SETUP_SIGNING (exit 0 / 1; 2: bad input)."""
    from fleet_wire.bus_access import GROUND_STATION, BusAccessError, read_role_credentials
    from fleet_wire.signing import SigningError, read_key_file
    from ground_station.fleet.key_rotation import (
        KeyRotationError,
        RotationConfig,
        RotationCore,
        rotate_keys,
    )

    try:
        old = read_key_file(Path(args.key_file))
        new = read_key_file(Path(args.new_key_file))
        core = RotationCore(old, new, RotationConfig(args.sysids, timeout_s=args.timeout_s))
        credentials = (
            read_role_credentials(sys.stdin, GROUND_STATION) if args.bus_auth_stdin else None
        )
    except (SigningError, KeyRotationError, BusAccessError) as exc:
        return report_error(exc)
    result = rotate_keys(core, (args.connect,), credentials, namespace=args.namespace)
    ids = ",".join(map(str, result.confirmed)) or "none"
    print(
        f"rotate-key: key {old.key_id} -> {new.key_id}: vehicles {ids} confirmed in "
        f"{result.wall_s:.1f} s wall ({result.requests_sent} SETUP_SIGNING sent)"
    )
    if result.missing:
        missing = ",".join(map(str, result.missing))
        print(
            f"error: vehicles {missing} not confirmed within {args.timeout_s:g} s (no frame "
            f"of theirs verified with key {new.key_id})",
            file=sys.stderr,
        )
        return 1
    return EXIT_OK


def cmd_fly(args: argparse.Namespace) -> int:
    """Fly a plan (or a scenario, planned first) with the fleet on the bus (exit 0 / 1)."""
    import signal

    from ground_station.fleet import fly
    from ground_station.fleet.errors import FlightFailedError

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # unwinds through fly()'s teardown (MAVSDK, then zenoh)

    signal.signal(signal.SIGTERM, stop)
    credentials = None
    if args.bus_auth_stdin:
        from fleet_wire.bus_access import GROUND_STATION, BusAccessError, read_role_credentials

        try:
            credentials = read_role_credentials(sys.stdin, GROUND_STATION)
        except BusAccessError as exc:
            print(f"error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        return fly(
            args.plan,
            connect=args.connect,
            log_dir=args.log_dir,
            status=args.status,
            timeout_s=args.timeout_s,
            fault_hold_s=args.fault_hold_s,
            link_loss=link_loss_from_args(args),
            key_file=args.key_file,
            credentials=credentials,
            namespace=args.namespace,
            mission_frame=args.mission_frame,
        )
    except FlightFailedError as exc:
        print(f"error: {_one_line(exc.reason)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted; the fleet was left as it was", file=sys.stderr)
        return 130


def add_mission_frame_argument(parser: argparse.ArgumentParser) -> None:
    """--mission-frame {global,local}: the frame of the leaders' waypoints (the values of
    `ground_station.fleet.missions.MissionFrame`, not imported here: the parser stays light)."""
    parser.add_argument(
        "--mission-frame",
        choices=("global", "local"),
        default="global",
        help="frame of the leaders' waypoints: global (GLOBAL_RELATIVE_ALT_INT, lat/lon to "
        "1e-7 deg from the scenario's home, what PX4 flies and GCS maps show; default) or "
        "local (LOCAL_NED, bit-exact to 0.1 mm)",
    )


def add_link_loss_arguments(parser: argparse.ArgumentParser) -> None:
    """The lossy-link options (`ground_station.fleet.link_loss`), of `fly` and `sim run`."""
    parser.add_argument("--link-loss", type=_probability, default=0.0, metavar="P",
                        help="drop each MAVLink frame to and from the fleet with probability "
                        "P, each way, below MAVSDK (default 0)")  # fmt: skip
    parser.add_argument("--link-duplicate", type=_probability, default=0.0, metavar="P",
                        help="with a lossy link: duplicate a frame with probability P")  # fmt: skip
    parser.add_argument("--link-reorder", type=_probability, default=0.0, metavar="P",
                        help="with a lossy link: hold a frame back past the next one")  # fmt: skip
    parser.add_argument("--link-seed", type=int, default=0, help="seed of the lossy link")


def link_loss_from_args(args: argparse.Namespace) -> LinkLossConfig:
    """The LinkLossConfig of parsed `add_link_loss_arguments` options."""
    from ground_station.fleet.link_loss import LinkLossConfig

    return LinkLossConfig(args.link_loss, args.link_duplicate, args.link_reorder, args.link_seed)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(f"expected a probability 0 <= p < 1 (got {text!r})")
    return value


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0.0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds (got {text!r})")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (argparse's own exit status 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"error: {_one_line(message)}\n")


def build_parser() -> argparse.ArgumentParser:
    from ground_station.fleet.procedure import FAULT_HOLD_S

    parser = _Parser(prog="python -m ground_station", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--version", action="version", version=version_text("python -m ground_station")
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    plan = sub.add_parser("plan", help="plan a scenario: plan.json and figures")
    plan.add_argument("scenario", help="scenario TOML file (see sim/scenarios/case1.toml)")
    plan.add_argument("--out", required=True, help="output folder (created if missing)")
    plan.add_argument("--no-figures", dest="figures", action="store_false",
                      help="write plan.json only")  # fmt: skip
    plan.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                      help="A* progress line on stderr (default: only on a terminal)")  # fmt: skip
    plan.set_defaults(func=cmd_plan)
    fly = sub.add_parser("fly", help="fly a plan with the fleet on the bus (MAVSDK over zenoh)")
    fly.add_argument("plan", help="plan.json, or a scenario TOML file (planned first)")
    fly.add_argument("--connect", default="tcp/127.0.0.1:7447",
                     help="zenoh router endpoint (default tcp/127.0.0.1:7447)")  # fmt: skip
    fly.add_argument("--log-dir", help="write DIR/ground_station.json (atomically)")
    fly.add_argument("--status", action=argparse.BooleanOptionalAction, default=None,
                     help="live status on stderr (default: only on a terminal)")  # fmt: skip
    fly.add_argument("--timeout-s", type=_positive_seconds, default=600.0,
                     help="wall-time limit of the whole flight (default 600 s)")  # fmt: skip
    fly.add_argument("--fault-hold-s", type=_positive_seconds, default=FAULT_HOLD_S,
                     help="after a fault: how long the held formation hovers before it "
                          f"lands together (clock s; default {FAULT_HOLD_S:g})")  # fmt: skip
    fly.add_argument("--key-file", metavar="PATH",
                     help="the fleet's MAVLink 2 signing key (see keygen): sign what is sent, "
                     "accept only frames the vehicles signed (default: no signing)")  # fmt: skip
    fly.add_argument("--bus-auth-stdin", action="store_true",
                     help="read the ground station's bus credentials as one JSON line on "
                     "stdin (as `sim run --bus-auth` writes it) and log in with them")  # fmt: skip
    fly.add_argument("--namespace", type=namespace_argument, metavar="NS", help=NAMESPACE_HELP)
    add_mission_frame_argument(fly)
    add_link_loss_arguments(fly)
    fly.set_defaults(func=cmd_fly)
    verify = sub.add_parser("verify", help="verify a plan.json before it flies (exit 2: refused)")
    verify.add_argument("plan", help="plan.json")
    verify.set_defaults(func=cmd_verify)
    keygen = sub.add_parser("keygen", help="generate the fleet's MAVLink signing key (0600)")
    keygen.add_argument("--key-file", help="where (default ~/.config/cdf/fleet.key)")
    keygen.set_defaults(func=cmd_keygen)
    rotate = sub.add_parser("rotate-key", help="switch a running fleet to a new signing key")
    rotate.add_argument("--key-file", required=True, help="the key in use (0600)")
    rotate.add_argument("--new-key-file", required=True, help="the new key (0600; see keygen)")
    rotate.add_argument("--sysids", required=True, type=_sysid_list,
                        help="the vehicles, e.g. 1-18")  # fmt: skip
    rotate.add_argument("--connect", default="tcp/127.0.0.1:7447",
                        help="zenoh router endpoint (default tcp/127.0.0.1:7447)")  # fmt: skip
    rotate.add_argument("--timeout-s", type=_positive_seconds, default=15.0,
                        help="wall seconds to wait for every vehicle (default 15)")  # fmt: skip
    rotate.add_argument("--bus-auth-stdin", action="store_true",
                        help="log in with the ground station's bus credentials read as one "
                        "JSON line on stdin")  # fmt: skip
    rotate.add_argument("--namespace", type=namespace_argument, metavar="NS",
                        help=NAMESPACE_HELP)  # fmt: skip
    rotate.set_defaults(func=cmd_rotate_key)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    from fleet_wire.errors import FleetWireError

    args = build_parser().parse_args(list(argv) if argv is not None else None)
    try:
        status: int = args.func(args)
    except (GroundStationError, FleetWireError, OSError) as exc:  # bad input (exit 2)
        return report_error(exc)
    return status
