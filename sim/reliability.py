"""The reliability campaign: `python -m sim reliability [--quick] [--out FILE.json]`.

One command regenerates every figure of the README's reliability section (issue 10): it runs,
each as its own processes, exactly what a user would run:

- **fuzz**: `python -m sim fuzz --inputs N --plan P` (every bus reader and the vehicle host,
  N hostile samples; crashes must be 0, RSS growth is reported);
- **load**: K lockstep case1 flights (`python -m sim run ... --rerun off --no-record`) while
  two busy-loop processes keep both cores busy; how many complete within their bounds;
- **loss**: case1 flights with `--link-loss P` (and duplication, reordering) over S seeds;
  success rate and the mission-upload wall time (median, max);
- **faults**: the fault-injection end-to-end tests (`FAULT_TESTS`: recorder, vehicle process,
  leader process and ground station killed, a follower disarmed, a follower pushed beyond
  delta and a leader toward a no-fly zone (`--disturbance`), a stalled subscriber, fuzz
  during a flight, bad clock input) through pytest: how many passed.

A flight that fails keeps its run folder: it is copied to `logs/reliability/<part>-<k>` (the
campaign's own work folder is temporary) and its path is in the JSON as `kept`.

It prints one markdown table (the README's) and writes the raw figures as JSON. `--quick`
runs a short version of each (for a check that the campaign itself works: minutes, not
hours). Exit 0 if every part met its bound, 1 otherwise.
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CASE1 = REPO / "sim" / "scenarios" / "case1.toml"
KEPT = REPO / "logs" / "reliability"


@dataclass(frozen=True)
class CampaignSize:
    """How much of each part to run."""

    fuzz_inputs: int
    load_runs: int
    loss_seeds: int
    loss: float
    duplicate: float
    reorder: float


FULL = CampaignSize(fuzz_inputs=1_000_000, load_runs=20, loss_seeds=20, loss=0.3,
                    duplicate=0.05, reorder=0.05)  # fmt: skip
QUICK = CampaignSize(fuzz_inputs=20_000, load_runs=1, loss_seeds=1, loss=0.3,
                     duplicate=0.05, reorder=0.05)  # fmt: skip


def _run(argv: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        argv, cwd=REPO, capture_output=True, text=True, errors="backslashreplace",
        timeout=timeout_s, check=False,
    )  # fmt: skip


def _plan(folder: Path) -> Path:
    proc = _run([sys.executable, "-m", "ground_station", "plan", str(CASE1), "--out",
                 str(folder), "--no-figures"], 600)  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"planning case1 failed: {proc.stderr.strip()}")
    return folder / "plan.json"


def _flight(folder: Path, extra: list[str]) -> dict[str, Any]:
    argv = [sys.executable, "-m", "sim", "run", str(CASE1), "--log-dir", str(folder),
            "--no-figures", "--no-status", "--rerun", "off", "--no-record", *extra]  # fmt: skip
    t0 = time.monotonic()
    proc = _run(argv, 3600)
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        summary = {}
    complete = bool(summary.get("mission_complete"))
    kept = None
    if not complete and folder.is_dir():  # keep the evidence of a failure
        kept = KEPT / folder.name
        shutil.rmtree(kept, ignore_errors=True)
        shutil.copytree(folder, kept)
        (kept / "campaign-stderr.txt").write_text(proc.stderr)
    return {
        "exit": proc.returncode,
        "wall_s": round(time.monotonic() - t0, 1),
        "mission_complete": complete,
        "kept": None if kept is None else str(kept),
        "failure": summary.get("failure"),
        "upload_wall_time_s": summary.get("upload_wall_time_s"),
        "real_time_factor": summary.get("real_time_factor"),
        "min_separation_m": summary.get("min_separation_m"),
        "max_deviation_m": summary.get("max_deviation_m"),
        "link_loss": summary.get("link_loss"),
    }


def fuzz_part(size: CampaignSize, plan: Path) -> dict[str, Any]:
    proc = _run([sys.executable, "-m", "sim", "fuzz", "--inputs", str(size.fuzz_inputs),
                 "--plan", str(plan)], 7200)  # fmt: skip
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    result["ok"] = proc.returncode == 0 and result["total_crashes"] == 0
    return result


def load_part(size: CampaignSize, work: Path) -> dict[str, Any]:
    burners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)
    ]  # both cores busy for the whole part
    try:
        runs = [_flight(work / f"load-{k}", []) for k in range(size.load_runs)]
    finally:
        for b in burners:
            b.kill()
            b.wait()
    complete = sum(r["mission_complete"] for r in runs)
    return {"runs": runs, "complete": complete, "ok": complete == len(runs)}


def _ground_station_figures(folder: Path) -> dict[str, Any]:
    """The fence upload time and the requests asked again, from a run's ground_station.json
    (empty when there is none)."""
    try:
        doc = json.loads((folder / "ground_station.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return {
        "fence_upload_wall_time_s": doc.get("fence_upload_wall_time_s"),
        "verify_wall_time_s": doc.get("verify_wall_time_s"),
        "fence_verify_wall_time_s": doc.get("fence_verify_wall_time_s"),
        "retries": doc.get("retries"),
    }


def loss_part(size: CampaignSize, work: Path) -> dict[str, Any]:
    """case1 over seeds 1..loss_seeds at the size's loss, duplication and reordering (each
    way): each run's result (summary.json, and from ground_station.json the fence upload
    and verification times and what was asked again), the success rate and the mission
    upload wall time (median, max; `upload_wall_time_s`, missions only, as summary.json)."""
    runs = []
    for seed in range(1, size.loss_seeds + 1):
        extra = ["--link-loss", f"{size.loss:g}", "--link-duplicate", f"{size.duplicate:g}",
                 "--link-reorder", f"{size.reorder:g}", "--link-seed", str(seed)]  # fmt: skip
        folder = work / f"loss-{seed}"
        run = {"seed": seed, **_flight(folder, extra), **_ground_station_figures(folder)}
        runs.append(run)
        print(f"loss seed {seed}: complete {run['mission_complete']}, upload "
              f"{run['upload_wall_time_s']} s, failure {run['failure']}",
              file=sys.stderr, flush=True)  # fmt: skip
    uploads = [r["upload_wall_time_s"] for r in runs if r["upload_wall_time_s"] is not None]
    complete = sum(r["mission_complete"] for r in runs)
    return {
        "loss": size.loss,
        "duplicate": size.duplicate,
        "reorder": size.reorder,
        "runs": runs,
        "complete": complete,
        "upload_wall_s_median": statistics.median(uploads) if uploads else None,
        "upload_wall_s_max": max(uploads) if uploads else None,
        "ok": complete == len(runs),
    }


FAULT_TESTS = (
    "tests/e2e/test_fault_isolation.py",
    "tests/e2e/test_fuzz_during_flight.py",
    "tests/e2e/test_clock_robustness.py",
    "tests/e2e/test_failsafes_bus.py",
    "tests/e2e/test_failsafes_disturbance.py",
    "tests/e2e/test_supervision_bus.py",
)


def faults_part() -> dict[str, Any]:
    proc = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 *FAULT_TESTS], 7200)  # fmt: skip
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    return {"tests": list(FAULT_TESTS), "pytest": last, "ok": proc.returncode == 0}


def table(results: dict[str, Any]) -> str:
    """The README's reliability table from the campaign's results."""
    rows = ["| promise | figure | command |", "|---|---|---|"]
    if "fuzz" in results:
        f = results["fuzz"]
        rows.append(
            f"| no input crashes a reader or a vehicle | {f['inputs']:,} fuzzed samples into 7 "
            f"receive paths, {f['total_crashes']} crashes, {f['seconds']:.0f} s, RSS "
            f"{f['rss_mib_after_first_tenth']:.0f} -> {f['rss_mib_at_end']:.0f} MiB | "
            f"`python -m sim fuzz --inputs {f['inputs']} --plan P` |"
        )
    if "faults" in results:
        r = results["faults"]
        rows.append(
            f"| a fault in one process does not take down the rest | {r['pytest']} "
            f"(recorder killed, vehicle or leader process killed or stopped, ground station "
            f"killed, follower disarmed, a follower pushed beyond delta, a leader pushed toward "
            f"a no-fly zone, stalled subscriber, fuzz during a flight, bad clock input) | "
            f"`pytest {' '.join(r['tests'])}` |"
        )
    if "loss" in results:
        r = results["loss"]
        n = len(r["runs"])
        up = r["upload_wall_s_median"]
        upload = "-" if up is None else f"{up:.2f} s median, {r['upload_wall_s_max']:.2f} s max"
        rows.append(
            f"| MAVLink's own retries recover a lossy link | case1 at {r['loss']:.0%} loss "
            f"(+{r['duplicate']:.0%} duplicated, {r['reorder']:.0%} reordered) each way: "
            f"{r['complete']} of {n} seeds complete; upload {upload} | "
            f"`python -m sim run case1.toml --link-loss {r['loss']:g} --link-seed S` |"
        )
    if "load" in results:
        r = results["load"]
        rows.append(
            f"| CPU load alone never fails a lockstep run | {r['complete']} of "
            f"{len(r['runs'])} case1 runs complete beside 2 busy-loop processes | "
            f"`python -m sim run case1.toml` beside `python -c 'while True: pass'` x2 |"
        )
    return "\n".join(rows)


def run_campaign(quick: bool, parts: tuple[str, ...], out: Path | None) -> int:
    size = QUICK if quick else FULL
    results: dict[str, Any] = {"quick": quick, "size": size.__dict__}
    with tempfile.TemporaryDirectory(prefix="cdf-reliability-") as tmp:
        work = Path(tmp)
        plan = _plan(work / "plan")
        if "fuzz" in parts:
            results["fuzz"] = fuzz_part(size, plan)
        if "faults" in parts:
            results["faults"] = faults_part()
        if "loss" in parts:
            results["loss"] = loss_part(size, work)
        if "load" in parts:
            results["load"] = load_part(size, work)
    print(table(results), flush=True)
    if out is not None:
        out.write_text(json.dumps(results, indent=1))
    return 0 if all(results[p]["ok"] for p in parts) else 1
