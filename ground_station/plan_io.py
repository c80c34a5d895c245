"""The plan file (plan.json): a self-contained record of one planned deformation.

A plan holds the resolved scenario (so the plan can be flown without the TOML file), the
alpha-weights of every UAV, the leaders' merged waypoints (the trajectory the vehicles fly),
the unmerged search steps, the cost and its breakdown, search statistics and the safety
certificate of the plan (Theorem 1 quantities, the exact smallest lambda_1 of U_CD along every
flown segment, the exact smallest no-fly-zone clearance of the flown leading triangle and of
every UAV). Units are in the key
names (m, s); frame x east, y north.

Files are written atomically (temporary file in the same folder, fsync, os.replace): a reader
sees the old file or the new one, never half of one; an output is mode 0666 & ~umask (0644
under the usual umask), a secret 0600 (`write_bytes_atomic`). `load_plan` checks the structure and
raises `PlanFileError` with one line naming the first bad field, then verifies what the plan
would fly (`ground_station.plan_verify`) and raises `PlanVerificationError` (a PlanFileError)
naming the first failing check, where, and the value.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
    segment_min_lambda1,
)
from ground_station.errors import PlanFileError, ScenarioError
from ground_station.flown_cost import flown_cost
from ground_station.plan_verify import (
    flown_triangle_clearance_m,
    uav_zone_clearance_m,
    verify_plan,
)
from ground_station.planner.result import SearchResult
from ground_station.scenario import Scenario, scenario_from_dict, scenario_to_dict
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]

PLAN_FORMAT = "cdflight.plan/1"
# A waypoint of the plan must match the scenario's start/target this closely (m).
ENDPOINT_TOLERANCE_M = 1e-6


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def plan_alphas(scenario: Scenario) -> FloatArray:
    """(N, 3) alpha-weights of every UAV, leaders 1-3 first (unit rows), then followers."""
    return alpha_weights(scenario.leaders_initial, scenario.everyone_initial)


def plan_safety(scenario: Scenario, trajectory: LeaderTrajectory) -> dict[str, float | None]:
    """Safety certificate of a trajectory: Theorem 1 bounds and what the plan achieves.

    Every figure is measured exactly on what the vehicles fly: the merged minimum-jerk segments
    of `trajectory`, not the search steps. min_lambda1_along_plan is the exact minimum over every
    segment (paper notes 3). min_nfz_clearance_m is the exact distance (m) to the zones of every
    leading triangle flown (`plan_verify.flown_triangle_clearance_m`; the triangle holds every
    UAV); min_uav_nfz_clearance_m the exact distance (m) of every UAV's desired path, followers
    included (condition con3, `plan_verify.uav_zone_clearance_m`), >= min_nfz_clearance_m.
    Both are None without zones. required_clearance_m = epsilon + delta, what con3 asks of
    every UAV. A planned plan meets it with the triangle too: the planner's test (the hull of
    every grid step's two triangles, paper notes 4, `plan_verify.formation_clearance_m`)
    contains every triangle flown, so min_nfz_clearance_m >= that test's value >= epsilon +
    delta. (The hull of a merged segment's end triangles is not what is flown: it cuts
    building corners, 0.499 m on case 2 where the flown triangles clear 0.905 m.)
    """
    bounds = safety_bounds(
        scenario.leaders_initial, scenario.followers_initial, scenario.epsilon_m, scenario.delta_m
    )
    wp = trajectory.waypoints_xy_m
    q, _ = jacobian_and_displacement(wp, scenario.leaders_initial)
    if trajectory.n_segments == 0:
        min_l1 = float(deformation_eigenvalues(q)[0].min())
    else:
        min_l1 = min(segment_min_lambda1(q[i], q[i + 1])[0] for i in range(trajectory.n_segments))
    clearance: float | None = None
    uav_clearance: float | None = None
    if scenario.zones:
        clearance = flown_triangle_clearance_m(scenario, trajectory)[0]
        uav_clearance = uav_zone_clearance_m(scenario, trajectory, plan_alphas(scenario))[0]
    return {
        "d_s_m": _finite_or_none(bounds.d_s_m),
        "d_b_m": _finite_or_none(bounds.d_b_m),
        "delta_max_m": _finite_or_none(bounds.delta_max_m),
        "lambda_min": _finite_or_none(bounds.lambda_min),
        "min_lambda1_along_plan": float(min_l1),
        "min_nfz_clearance_m": None if clearance is None else _finite_or_none(clearance),
        "min_uav_nfz_clearance_m": None
        if uav_clearance is None
        else _finite_or_none(uav_clearance),
        "required_clearance_m": scenario.epsilon_m + scenario.delta_m,
    }


def build_plan_document(
    scenario: Scenario, result: SearchResult, trajectory: LeaderTrajectory
) -> dict[str, Any]:
    """The plan.json content (JSON-ready dict) of one planned deformation.

    cost holds the search's cost (total = distance + presence) and, under "flown", the same
    cost model applied to the trajectory the vehicles fly (`flown_cost.flown_cost`: merged
    segments, re-timed); with time-varying presence merging keeps them within quadrature
    error (`trajectory.build_leader_trajectory`).
    """
    alphas = plan_alphas(scenario)
    flown = flown_cost(scenario, trajectory, alphas)
    return {
        "format": PLAN_FORMAT,
        "scenario": scenario_to_dict(scenario),
        "cost_model": result.cost_model,
        "merge_collinear": bool(trajectory.merged),
        "uav_ids": list(range(1, scenario.n_uavs + 1)),
        "alphas": alphas.tolist(),
        "leader_waypoints": [
            {"t_s": float(t), "leaders_xy_m": p.tolist()}
            for t, p in zip(trajectory.times_s, trajectory.waypoints_xy_m, strict=True)
        ],
        "search_steps": [
            {"t_s": float(t), "leaders_xy_m": np.asarray(p).tolist()}
            for t, p in zip(result.step_times_s, result.configurations_xy_m, strict=True)
        ],
        "cost": {
            "total": float(result.cost),
            "distance": float(result.cost_distance),
            "presence": float(result.cost_presence),
            "flown": {"total": flown.total, "distance": flown.distance, "presence": flown.presence},
        },
        "planner": {
            "mode": result.mode,
            "optimal": result.optimal,
            "lower_bound": float(result.proven_lower_bound),
            "suboptimality_bound": float(result.suboptimality_bound),
        },
        "expansions": int(result.expansions),
        "successors_validated": int(result.successors_validated),
        "planning_time_s": float(result.planning_time_s),
        "safety": plan_safety(scenario, trajectory),
        "duration_s": trajectory.duration_s,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }


# ---- atomic writes ----------------------------------------------------------------------------


OUTPUT_MODE = 0o666
"""The mode an output file is created with, before the umask (0644 under the usual 022), as
any program's output: not mkstemp's 0600, which is for secrets."""
SECRET_MODE = 0o600
"""A secret's file (signing key, credentials): its owner only, whatever the umask."""


def _create_temp(target: Path, mode: int) -> tuple[int, str]:
    """A new temporary file beside target, created with `mode` (the kernel applies the
    umask, as for any file a program creates): (fd, name)."""
    for _ in range(100):
        name = str(target.parent / f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode), name
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {target}")


def write_bytes_atomic(path: str | Path, data: bytes, mode: int = OUTPUT_MODE) -> Path:
    """Write bytes to path atomically: temp file in the same folder, fsync, os.replace.

    The file's mode is `mode & ~umask` (OUTPUT_MODE: 0644 under umask 022); SECRET_MODE (or
    any mode without group and other bits) is set exactly, whatever the umask."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = _create_temp(target, mode)
    try:
        with os.fdopen(fd, "wb") as fh:
            if not mode & 0o077:  # a secret's: exactly, never narrowed by the umask
                os.fchmod(fh.fileno(), mode)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise
    try:  # make the rename itself durable (best effort: not every platform allows it)
        dir_fd = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return target
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return target


def write_json_atomic(path: str | Path, doc: Mapping[str, Any]) -> Path:
    """Serialise doc (strict JSON: no NaN/inf) and write it atomically to path.

    Serialisation happens before any file is touched, so a non-serialisable value leaves an
    existing file intact and no temporary file behind.
    """
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    return write_bytes_atomic(path, text.encode("utf-8"))


# ---- loading ----------------------------------------------------------------------------------


def _fail(source: str, field: str, reason: str) -> PlanFileError:
    return PlanFileError(f"{source}: {field}: {reason}")


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _triangle(source: str, field: str, value: object) -> FloatArray:
    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(
            isinstance(p, list) and len(p) == 2 and all(_number(c) for c in p) for p in value
        )
    ):
        raise _fail(source, field, f"expected 3 [x, y] pairs of numbers (got {value!r})")
    return np.asarray(value, dtype=np.float64)


def _waypoints(source: str, doc: Mapping[str, Any]) -> tuple[FloatArray, FloatArray]:
    raw = doc.get("leader_waypoints")
    if not isinstance(raw, list) or not raw:
        raise _fail(source, "leader_waypoints", f"expected a non-empty list (got {raw!r:.60})")
    times: list[float] = []
    tris: list[FloatArray] = []
    for k, item in enumerate(raw):
        field = f"leader_waypoints[{k}]"
        if not isinstance(item, Mapping):
            raise _fail(source, field, f"expected a table (got {item!r:.60})")
        for key in ("t_s", "leaders_xy_m"):
            if key not in item:
                raise _fail(source, f"{field}.{key}", "required key missing")
        t = item["t_s"]
        if not _number(t):
            raise _fail(source, f"{field}.t_s", f"expected a finite number (got {t!r})")
        if times and float(t) <= times[-1]:
            raise _fail(
                source, f"{field}.t_s", f"times must increase (got {t!r} after {times[-1]})"
            )
        times.append(float(t))
        tris.append(_triangle(source, f"{field}.leaders_xy_m", item["leaders_xy_m"]))
    return np.asarray(tris), np.asarray(times)


def load_plan(
    path: str | Path, *, verify: bool = True
) -> tuple[Scenario, LeaderTrajectory, dict[str, Any]]:
    """Read a plan.json: (resolved scenario, leaders' trajectory, the whole document).

    Raises PlanFileError (one line naming the field) if the file is missing, unreadable, not
    JSON, of another format, or has missing or malformed content. Then, unless verify is
    False, verifies what the plan would fly (`plan_verify.verify_plan`: alphas, triangles,
    Theorem 1, separation, motion space, every UAV's no-fly-zone clearance, speed and
    acceleration) and raises PlanVerificationError, a PlanFileError, with one line
    "<path>: plan refused (<check>): <where and the value>" if any check fails. Every entry
    point that flies a plan loads it here, so none can fly an unverified one; verify=False is
    for tools that only show a recorded plan.
    """
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlanFileError(f"{source}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise PlanFileError(f"{source}: not UTF-8 text: {exc}") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{source}: not JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise _fail(source, "plan", f"expected a JSON object (got {type(doc).__name__})")
    if doc.get("format") != PLAN_FORMAT:
        raise _fail(source, "format", f"expected {PLAN_FORMAT!r} (got {doc.get('format')!r})")
    if "scenario" not in doc:
        raise _fail(source, "scenario", "required key missing")
    if not isinstance(doc["scenario"], Mapping):
        raise _fail(source, "scenario", "expected a table")
    try:
        scenario = scenario_from_dict(doc["scenario"], source)
    except ScenarioError as exc:
        first = exc.problems[0] if exc.problems else None
        detail = f"{first.field}: {first.reason}" if first else str(exc)
        raise _fail(source, "scenario", detail) from exc
    merged = doc.get("merge_collinear")
    if not isinstance(merged, bool):
        raise _fail(source, "merge_collinear", f"expected true or false (got {merged!r})")
    alphas = doc.get("alphas")
    if (
        not isinstance(alphas, list)
        or len(alphas) != scenario.n_uavs
        or not all(
            isinstance(r, list) and len(r) == 3 and all(_number(a) for a in r) for r in alphas
        )
    ):
        raise _fail(
            source,
            "alphas",
            f"expected {scenario.n_uavs} rows of 3 numbers (got {str(alphas)[:60]})",
        )
    wp, ts = _waypoints(source, doc)
    if np.abs(wp[0] - scenario.leaders_initial).max() > ENDPOINT_TOLERANCE_M:
        raise _fail(source, "leader_waypoints[0]", "does not match the scenario's start")
    if np.abs(wp[-1] - scenario.leaders_target).max() > ENDPOINT_TOLERANCE_M:
        raise _fail(
            source, f"leader_waypoints[{len(ts) - 1}]", "does not match the scenario's target"
        )
    trajectory = LeaderTrajectory(waypoints_xy_m=wp, times_s=ts, merged=merged)
    if verify:
        verify_plan(scenario, trajectory, np.asarray(alphas, dtype=np.float64)).raise_if_refused(
            source
        )
    return scenario, trajectory, doc
