"""`python -m sim ...`: simulation tools.

    python -m sim bench planner [--runs N] [SCENARIO ...]
    python -m sim run [SCENARIO] [--plan PLAN.json] --in-process --log-dir DIR [--no-figures]

Exit status: 0 success (for `run`: the mission completed within every safety bound); 1 the
mission flew but did not complete or broke a bound (see DIR/summary.json); 2 bad input (one
line "error: <message>" on stderr, no traceback); 3 no valid deformation exists.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ground_station.cli import report_error
from ground_station.errors import GroundStationError
from vehicle.errors import VehicleError


class SimUsageError(Exception):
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m sim", description="simulation tools")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    bench = sub.add_parser("bench", help="benchmarks")
    what = bench.add_subparsers(dest="target", required=True, parser_class=_Parser)
    planner = what.add_parser("planner", help="A* planning time per scenario (JSON lines)")
    planner.add_argument("--runs", type=_positive_int, default=5, help="timed runs per scenario")
    planner.add_argument("scenarios", nargs="*", help="scenario TOML files (default: case1, case2)")
    run = sub.add_parser("run", help="plan (or load a plan) and fly it; writes a run folder")
    run.add_argument("scenario", nargs="?", help="scenario TOML file (planned first)")
    run.add_argument("--plan", help="fly this plan.json instead of planning")
    run.add_argument("--in-process", action="store_true",
                     help="fly every UAV in this process, without the bus")  # fmt: skip
    run.add_argument("--log-dir", required=True, help="run folder (created if missing)")
    run.add_argument("--no-figures", dest="figures", action="store_false",
                     help="do not draw the plan's figures")  # fmt: skip
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    from sim.inprocess import run_in_process

    if not args.in_process:
        raise SimUsageError(
            "--in-process: the multi-process run over the bus is not built yet (issue 4); "
            "add --in-process"
        )
    summary = run_in_process(args.scenario, args.plan, args.log_dir, figures=args.figures)
    ok = (
        summary.mission_complete
        and summary.max_deviation_m <= summary.delta_m
        and summary.min_separation_m >= summary.required_separation_m
        and summary.nfz_violations == 0
    )
    print(
        f"mission {'complete' if summary.mission_complete else 'NOT complete'}: "
        f"{summary.vehicles} UAVs, {summary.sim_time_s:.1f} s simulated in "
        f"{summary.wall_time_s:.1f} s ({summary.real_time_factor:.1f}x real time); "
        f"max deviation {summary.max_deviation_m:.3f} m (delta {summary.delta_m:g}), "
        f"min separation {summary.min_separation_m:.3f} m "
        f"(2 eps {summary.required_separation_m:g}), nfz violations {summary.nfz_violations}; "
        f"wrote {args.log_dir}/summary.json"
    )
    return 0 if ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    from sim.inprocess import SimError

    try:
        if args.command == "run":
            return _cmd_run(args)
        from sim.bench import run_bench_planner

        return run_bench_planner(args.scenarios, args.runs)
    except (GroundStationError, SimError, SimUsageError, VehicleError, OSError) as exc:
        status = report_error(exc)
        return status


if __name__ == "__main__":
    sys.exit(main())
