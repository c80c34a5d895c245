"""`python -m sim bench flight`: whole flights of N UAVs, against the compiled physics floor.

The yardstick of issue 15 is CPU time per vehicle per simulated second, as a ratio to the
compiled floor measured in the same benchmark run: the batch physics and control alone
(`vehicle.flight_core.advance` on N states at the host's period, nothing else). A flight
whose ratio is flat in N costs the same per vehicle at any fleet size.

The fleets (`scaled_case1`): case 1's city scaled by s = L / 7, with the followers on the
barycentric lattice of denominator L (case 1 is L = 7, 18 UAVs). The lattice keeps its
spacing (d_s 2.14 m, d_b 2.14 m), so Theorem 1's bounds and lambda_min (0.660) are case 1's;
every length of the city (leaders, no-fly zones, bounds, crowds, the grid step) scales by s
and the step duration by sqrt(s), so the A* plan is case 1's shape and the accelerations
stay case 1's (speeds grow by sqrt(s): 1.8x at 234 UAVs). A requested N is flown as the
lattice whose fleet (L - 1)(L - 2)/2 + 3 is nearest: 18, 94, 234 and 993 for 18, 94, 234 and
1000 (`lattice_for`).

Variants, each measured in a fresh process started by spawn (its CPU time and peak RSS are
its own; nothing is shared between measurements):

- ``in_process``: the in-process flight loop (`sim.run.inprocess.fly_in_process`) without a
  record: every vehicle, its autopilot and endpoint, the in-memory ground station;
- ``in_process_record``: the same with the full record of `sim run --in-process`: the MCAP
  (raw and decoded channels) and the rerun recording in the recorder process, the ULog
  onboard logs; the recorder's CPU is counted;
- ``bus``: `python -m sim run --plan plan.json` (world, vehicle processes, ground station over
  MAVSDK and zenoh, recorder with the rerun recording; lockstep), CPU of the whole process
  tree (`os.wait4`).

Per (N, variant), one JSON object: vehicles, lattice, sim_s (simulated seconds flown), wall_s,
real_time_factor, cpu_s, cpu_ms_per_vehicle_s, floor_cpu_ms_per_vehicle_s, ratio_to_floor,
peak_rss_mb (the largest process's), mission_complete, failure, max_deviation_m and delta_m,
networks (MAVLink networks: more than one above 244 UAVs, `fleet_wire.ids`), and for the
recorded variants frames_per_vehicle_s (MAVLink frames on the bus per vehicle per
simulated second by message name and direction, counted from the run's MCAP).
`--sim-s S` flies only the first S simulated seconds (a window: the flight is then not
complete; the CPU figures are of that window).
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from fleet_wire.ids import MAX_VEHICLES, network_count
from sim.errors import SimInputError, SimRunError

CASE1 = Path(__file__).resolve().parent / "scenarios" / "case1.toml"
CASE1_LATTICE = 7
"""Case 1's 15 followers are the interior points of the lattice of denominator 7."""
VARIANTS = ("in_process", "in_process_record", "bus")
DEFAULT_VEHICLES = (18, 94, 234)
MAX_BENCH_VEHICLES = 10_000
FLOOR_MAX_STEPS = 5000
"""Steps of the compiled floor at most (it is timed per vehicle-second: more adds nothing)."""
FLOOR_REPEATS = 3
"""The floor is the least of this many timings (one timing varied by 25-60% on a shared
machine, which moved the ratio as much)."""


def fleet_size(lattice: int) -> int:
    """UAVs of the scaled case 1 with followers on the lattice of denominator `lattice`."""
    return (lattice - 1) * (lattice - 2) // 2 + 3


def lattice_for(n_vehicles: int) -> int:
    """The lattice denominator whose fleet is nearest n_vehicles (ties: the smaller)."""
    if n_vehicles < 4:
        raise SimInputError(f"vehicles: at least 4 (3 leaders, 1 follower), got {n_vehicles}")
    lattice = 3
    while fleet_size(lattice + 1) <= n_vehicles:
        lattice += 1
    below, above = fleet_size(lattice), fleet_size(lattice + 1)
    return lattice if n_vehicles - below <= above - n_vehicles else lattice + 1


def scaled_case1(lattice: int) -> Any:
    """Case 1 scaled by s = lattice / 7 (see the module docstring); a Scenario."""
    from ground_station.scenario import parse_scenario

    data = tomllib.loads(CASE1.read_text(encoding="utf-8"))
    s = lattice / CASE1_LATTICE

    def xy(points: list[list[float]]) -> list[list[float]]:
        return [[s * x, s * y] for x, y in points]

    formation = data["formation"]
    formation["leaders_initial_xy_m"] = xy(formation["leaders_initial_xy_m"])
    formation["leaders_target_xy_m"] = xy(formation["leaders_target_xy_m"])
    del formation["followers_initial_xy_m"]
    formation["followers_lattice"] = lattice
    grid = data["grid"]
    for key in ("dp_m", "x_min_m", "x_max_m", "y_min_m", "y_max_m"):
        grid[key] *= s
    data["timing"]["dt_s"] *= math.sqrt(s)  # dp / dt^2: case 1's accelerations
    for zone in data["no_fly_zones"]:
        zone["vertices_xy_m"] = xy(zone["vertices_xy_m"])
    for bump in data["presence"]["bumps"]:
        bump["centre_xy_m"] = [s * c for c in bump["centre_xy_m"]]
        bump["sigma_m"] *= s
    data["name"] = f"case1-lattice{lattice}"
    data["description"] = f"case 1 scaled by {s:.4f}: {fleet_size(lattice)} UAVs (bench flight)"
    return parse_scenario(data, f"case 1 scaled to lattice {lattice}")


def write_plan(lattice: int, out_dir: Path) -> Path:
    """Plan the scaled case 1 and write OUT_DIR/plan.json (what `sim run --plan` flies)."""
    from ground_station.plan_io import build_plan_document, write_json_atomic
    from ground_station.planner.planning import plan_deformation
    from ground_station.trajectory import build_leader_trajectory

    scenario = scaled_case1(lattice)
    result = plan_deformation(scenario, progress=False)
    trajectory = build_leader_trajectory(result, scenario)
    out_dir.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(
        out_dir / "plan.json", build_plan_document(scenario, result, trajectory)
    )


# ---- the compiled floor ------------------------------------------------------------------


def floor_cpu_per_vehicle_s(n_vehicles: int, sim_s: float) -> float:
    """CPU s per vehicle per simulated second of the batch physics and control alone:
    `vehicle.flight_core.advance` on n_vehicles hovering states (10 m up, holding), at the
    hosts' period, for min(sim_s / period, FLOOR_MAX_STEPS) steps, in this thread; the least
    of FLOOR_REPEATS timings."""
    import numpy as np

    from vehicle.airframe import GRAVITY_MPS2, AirframeParams, ControlGains
    from vehicle.flight_core import I_F, I_Z, advance
    from vehicle.host import GUIDANCE_PERIOD_S

    airframe, gains = AirframeParams(), ControlGains()
    states = np.zeros((n_vehicles, 14))
    states[:, 0] = np.arange(n_vehicles) * 2.0
    states[:, I_Z] = 10.0
    states[:, I_F] = airframe.mass_kg * GRAVITY_MPS2  # the thrust that holds the weight
    pos_d = states[:, :3].copy()
    zeros = np.zeros((n_vehicles, 3))
    yaw_d = np.zeros(n_vehicles)
    armed = np.ones(n_vehicles, dtype=np.bool_)
    steps = max(1, min(FLOOR_MAX_STEPS, round(sim_s / GUIDANCE_PERIOD_S)))
    advance(states, pos_d, zeros, zeros, yaw_d, armed, GUIDANCE_PERIOD_S, airframe, gains,
            out=states)  # fmt: skip
    best = math.inf
    for _ in range(FLOOR_REPEATS):  # the least of a few: the floor, not the machine's noise
        c0 = time.thread_time()
        for _ in range(steps):
            advance(states, pos_d, zeros, zeros, yaw_d, armed, GUIDANCE_PERIOD_S, airframe,
                    gains, out=states)  # fmt: skip
        best = min(best, time.thread_time() - c0)
    return best / (steps * GUIDANCE_PERIOD_S * n_vehicles)


# ---- one measurement (in a spawned process) -----------------------------------------------


def _rusage_cpu_s(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def measure_in_process(
    plan_path: str, out_dir: str, record: bool, sim_s: float | None
) -> dict[str, Any]:
    """One in-process flight of the plan (in this process: call it in a fresh one)."""
    import numpy as np

    from ground_station.plan_io import load_plan
    from sim.run.inprocess import fly_in_process, fly_recorded

    scenario, trajectory, doc = load_plan(plan_path)
    alphas = np.asarray(doc["alphas"], dtype=np.float64)
    out = Path(out_dir)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    children0 = _rusage_cpu_s(resource.RUSAGE_CHILDREN)
    if record:
        from sim.view.pipeline import run_folder_sink

        summary = fly_recorded(
            scenario, trajectory, alphas, out, plan_path, None, lambda _event: None,
            run_folder_sink(("save",), out), epoch_ns=time.time_ns(), until_s=sim_s,
        )  # fmt: skip
    else:
        summary = fly_in_process(scenario, trajectory, alphas, until_s=sim_s)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0 + _rusage_cpu_s(resource.RUSAGE_CHILDREN) - children0
    rss_kb = max(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
    )
    return {
        "sim_s": summary.sim_time_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "peak_rss_mb": rss_kb / 1024,
        "mission_complete": summary.mission_complete,
        "failure": summary.failure,
        "max_deviation_m": summary.max_deviation_m,
        "delta_m": summary.delta_m,
    }


def measure_bus(plan_path: str, out_dir: str, timeout_s: float) -> dict[str, Any]:
    """One bus run (`python -m sim run --plan`): wall, CPU and peak RSS of the process tree."""
    cmd = [sys.executable, "-m", "sim", "run", "--plan", plan_path, "--log-dir", out_dir,
           "--no-figures", "--rerun", "save", "--timeout-s", str(timeout_s),
           "--no-status"]  # fmt: skip
    wall0 = time.perf_counter()
    with open(Path(out_dir) / "bench-run.log", "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        _pid, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - wall0
    summary_path = Path(out_dir) / "summary.json"
    if not summary_path.exists():
        raise SimRunError(
            f"the bus run exited {proc.returncode} without a summary (see {out_dir}/bench-run.log)"
        )
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    return {
        "sim_s": summary["sim_time_s"],
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mb": usage.ru_maxrss / 1024,
        "mission_complete": summary["mission_complete"],
        "failure": summary.get("failure"),
        "max_deviation_m": summary["max_deviation_m"],
        "delta_m": summary["delta_m"],
        "exit_code": proc.returncode,
    }


def frames_per_vehicle_s(mcap_path: Path, n_vehicles: int, sim_s: float) -> dict[str, float]:
    """MAVLink frames on the bus per vehicle per simulated second, by message name and
    direction ("out": sent by the vehicles; "in": sent to them), from a run's MCAP raw
    channels (one stream parser per topic, as a reader must)."""
    from fleet_wire.decoder import WireDecoder
    from fleet_wire.mavlink import mav
    from sim.record.replay import read_run

    decoder = WireDecoder()  # keeps each topic's partial frame apart
    counts: Counter[str] = Counter()
    for message in read_run(mcap_path).messages:
        if not message.topic.startswith("cdf/mav/"):
            continue
        direction = message.topic.rsplit("/", 1)[-1]
        for frame in decoder.frames(message.topic, message.data)[1]:
            known = mav.mavlink_map.get(frame.message_id)
            counts[f"{direction}:{known.msgname if known else frame.message_id}"] += 1
    scale = 1.0 / max(n_vehicles * sim_s, 1e-9)
    return {key: round(count * scale, 3) for key, count in sorted(counts.items())}


def _measure_child(args: tuple[str, str, str, float | None, float]) -> dict[str, Any]:
    """The body of one spawned measurement process."""
    variant, plan_path, out_dir, sim_s, timeout_s = args
    if variant == "bus":
        return measure_bus(plan_path, out_dir, timeout_s)
    return measure_in_process(plan_path, out_dir, variant == "in_process_record", sim_s)


def not_flown_yet(n_vehicles: int, variant: str) -> str | None:
    """Why `variant` cannot fly the fleet for n_vehicles yet (None: it can): a fleet of
    several MAVLink networks flies in_process only so far."""
    n = fleet_size(lattice_for(n_vehicles))
    if n <= MAX_VEHICLES or variant == "in_process":
        return None
    return f"{network_count(n)} MAVLink networks: in_process only so far"


def bench_flight(
    n_vehicles: int,
    variant: str,
    sim_s: float | None = None,
    work_dir: Path | None = None,
    timeout_s: float = 3600.0,
) -> dict[str, Any]:
    """One measurement (see the module docstring); the JSON record."""
    import multiprocessing

    if variant not in VARIANTS:
        raise SimInputError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    lattice = lattice_for(n_vehicles)
    n = fleet_size(lattice)
    why_not = not_flown_yet(n_vehicles, variant)
    if why_not is not None:
        raise SimInputError(f"vehicles: {n_vehicles} UAVs fly as {why_not} (not {variant})")
    if variant == "bus" and sim_s is not None:
        raise SimInputError("sim_s: the bus variant flies whole flights only")
    with tempfile.TemporaryDirectory(prefix="bench-flight-", dir=work_dir) as tmp:
        root = Path(tmp)
        plan_path = write_plan(lattice, root)
        out_dir = root / "run"
        out_dir.mkdir()
        # a fresh, non-daemonic process (the recorded variants start the recorder in it)
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=1, mp_context=spawn) as pool:
            job = (variant, str(plan_path), str(out_dir), sim_s, timeout_s)
            measured = pool.submit(_measure_child, job).result()
        floor = floor_cpu_per_vehicle_s(n, measured["sim_s"])
        per_vehicle_s = measured["cpu_s"] / max(n * measured["sim_s"], 1e-9)
        record: dict[str, Any] = {
            "benchmark": "flight",
            "variant": variant,
            "vehicles_requested": n_vehicles,
            "vehicles": n,
            "lattice": lattice,
            "sim_s": round(measured["sim_s"], 3),
            "wall_s": round(measured["wall_s"], 2),
            "real_time_factor": round(measured["sim_s"] / max(measured["wall_s"], 1e-9), 2),
            "cpu_s": round(measured["cpu_s"], 2),
            "cpu_ms_per_vehicle_s": round(1e3 * per_vehicle_s, 4),
            "floor_cpu_ms_per_vehicle_s": round(1e3 * floor, 4),
            "ratio_to_floor": round(per_vehicle_s / floor, 2) if floor > 0 else None,
            "peak_rss_mb": round(measured["peak_rss_mb"], 1),
            "mission_complete": measured["mission_complete"],
            "failure": measured["failure"],
            "max_deviation_m": measured["max_deviation_m"],
            "delta_m": measured["delta_m"],
            "networks": network_count(n),
        }
        if "exit_code" in measured:
            record["exit_code"] = measured["exit_code"]
        mcap = out_dir / "run.mcap"
        if variant != "in_process" and mcap.exists():
            record["frames_per_vehicle_s"] = frames_per_vehicle_s(mcap, n, measured["sim_s"])
        return record


def run_bench_flight(
    vehicles: Sequence[int],
    variants: Sequence[str],
    runs: int = 1,
    sim_s: float | None = None,
) -> int:
    """One JSON line per (N, variant) (with runs > 1: the median run by CPU per
    vehicle-second, and every run's ratio); a variant that cannot fly N yet (several MAVLink
    networks) gets a line with `skipped` and why."""
    import statistics

    for n in vehicles:
        for variant in variants:
            why_not = not_flown_yet(n, variant)
            if why_not is not None:
                line = {"benchmark": "flight", "variant": variant, "vehicles_requested": n}
                print(json.dumps({**line, "skipped": why_not}), flush=True)
                continue
            records = [bench_flight(n, variant, sim_s) for _ in range(runs)]
            records.sort(key=lambda r: r["cpu_ms_per_vehicle_s"])
            record = dict(records[len(records) // 2])
            record["runs"] = runs
            if runs > 1:
                record["ratio_to_floor_all"] = [r["ratio_to_floor"] for r in records]
                record["real_time_factor_median"] = statistics.median(
                    r["real_time_factor"] for r in records
                )
            print(json.dumps(record), flush=True)
    return 0


TABLE_HEADER = (
    "| UAVs | networks | variant | simulated | real-time factor | CPU ms per vehicle-s | floor | "
    "ratio | frames per vehicle-s (out / in) | peak RSS | outcome |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def table_rows(records: Sequence[dict[str, Any]]) -> list[str]:
    """The README's table rows (TABLE_HEADER) of `bench flight` JSON records."""
    rows = []
    for r in records:
        if "skipped" in r:
            rows.append(
                f"| {r['vehicles_requested']} | | {r['variant']} | | | | | | | | "
                f"not flown: {r['skipped']} |"
            )
            continue
        frames = r.get("frames_per_vehicle_s")
        if frames:
            out = sum(v for k, v in frames.items() if k.startswith("out:"))
            into = sum(v for k, v in frames.items() if k.startswith("in:"))
            frame_cell = f"{out:.1f} / {into:.2f}"
        else:
            frame_cell = ""
        if r["mission_complete"]:
            outcome = f"complete, deviation {r['max_deviation_m']:.3f} m (delta {r['delta_m']:g})"
        elif "failure" not in r:  # (a record from before the field)
            outcome = "not complete"
        else:
            outcome = f"not complete: {r['failure'] or 'a window of the flight'}"
        rows.append(
            f"| {r['vehicles']} | {r.get('networks', 1)} | {r['variant']} | {r['sim_s']:.0f} s "
            f"| {r['real_time_factor']:.2f}x | {r['cpu_ms_per_vehicle_s']:.2f} "
            f"| {r['floor_cpu_ms_per_vehicle_s']:.3f} | {r['ratio_to_floor']:.1f}x "
            f"| {frame_cell} | {r['peak_rss_mb']:.0f} MB | {outcome} |"
        )
    return rows


def print_table(paths: Sequence[str]) -> int:
    """`bench flight --table F.jsonl ...`: the README's table of recorded JSON lines."""
    print(TABLE_HEADER)
    for path in paths:
        try:
            text = Path(path).read_text(encoding="utf-8")
            records = [json.loads(line) for line in text.splitlines() if line.strip()]
        except (OSError, json.JSONDecodeError) as exc:
            raise SimInputError(f"--table: cannot read {path}: {exc}") from None
        print("\n".join(table_rows(records)))
    return 0
