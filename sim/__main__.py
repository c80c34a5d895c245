"""`python -m sim ...`: simulation tools.

    python -m sim bench planner [--runs N] [SCENARIO ...]

Exit status: 0 success; 2 bad input (one line "error: <message>" on stderr, no traceback);
3 no valid deformation exists.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ground_station.cli import report_error
from ground_station.errors import GroundStationError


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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    from sim.bench import run_bench_planner

    try:
        return run_bench_planner(args.scenarios, args.runs)
    except (GroundStationError, OSError) as exc:
        return report_error(exc)


if __name__ == "__main__":
    sys.exit(main())
