"""A first run that always works (issue 13, point 1): `make run` on fresh clones, cold caches,
both cores busy.

    python -m tests.first_run [--runs 3] [--load 2] [--scenario sim/scenarios/case1.toml]

Each run clones the repository's HEAD into a new temporary folder (so no numba cache exists:
the planner's and the vehicles' kernels live under the packages' own `__pycache__`, keyed by
their sources), starts `--load` busy loops (one per core by default) and runs what `make run`
runs, `python -m sim run SCENARIO --log-dir logs/<id>`, in the clone with this interpreter
(`PYTHONPATH` = the clone, so the clone's code and its empty caches are used; the venv's
packages are shared, which `make venv` would only reinstall). NUMBA_CACHE_DIR is removed from
the environment. One JSON line per run: exit status, wall seconds, the summary's outcome and
real-time factor, and how long the vehicle processes took to load their kernels (from their
logs); then a line with the medians. Exit 1 if any run did not exit 0.

A long campaign, not a test: the figures go in the README ("A first run that always works").
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
_KERNELS = re.compile(r"vehicle kernels: ready in ([0-9.]+) s")


def _busy_loops(n: int) -> list[subprocess.Popen[bytes]]:
    code = "while True:\n    pass\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def one_run(scenario: str, load: int, timeout_s: float) -> dict[str, Any]:
    """Clone, load the machine, fly; the run's figures."""
    with tempfile.TemporaryDirectory(prefix="cdf-first-run-") as tmp:
        clone = Path(tmp) / "repo"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True, timeout=300)
        caches = sorted(str(p) for p in clone.rglob("numba-*"))
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["PYTHONPATH"] = str(clone)
        log_dir = clone / "logs" / "first-run"
        loops = _busy_loops(load)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "sim", "run", scenario, "--log-dir", str(log_dir)],
                cwd=clone,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                check=False,
            )
        finally:
            for p in loops:
                p.kill()
                p.wait()
        wall_s = time.perf_counter() - t0
        summary_path = log_dir / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        kernels_s = [
            float(m.group(1))
            for log in sorted(log_dir.glob("vehicles-*.log"))
            for m in _KERNELS.finditer(log.read_text(errors="replace"))
        ]
        return {
            "exit": proc.returncode,
            "wall_s": round(wall_s, 1),
            "caches_before": caches,
            "mission_complete": summary.get("mission_complete"),
            "failure": summary.get("failure"),
            "real_time_factor": summary.get("real_time_factor"),
            "vehicle_kernels_s": kernels_s,
            "stderr_tail": proc.stderr[-600:] if proc.returncode != 0 else "",
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.first_run", description=__doc__)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--load", type=int, default=os.cpu_count() or 2, help="busy loops")
    parser.add_argument("--scenario", default="sim/scenarios/case1.toml")
    parser.add_argument("--timeout-s", type=float, default=1800.0)
    args = parser.parse_args(argv)
    runs = []
    for _ in range(args.runs):
        run = one_run(args.scenario, args.load, args.timeout_s)
        runs.append(run)
        print(json.dumps(run), flush=True)
    print(
        json.dumps(
            {
                "runs": len(runs),
                "passed": sum(r["exit"] == 0 for r in runs),
                "load": args.load,
                "wall_s_median": statistics.median(r["wall_s"] for r in runs),
                "wall_s_all": [r["wall_s"] for r in runs],
            }
        ),
        flush=True,
    )
    return 0 if all(r["exit"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
