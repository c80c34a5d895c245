"""A* driver: builds the search problem from a Scenario, runs the compiled kernel, explains failure.

The search is bounded by the scenario's node limit (planner.max_expansions), its memory limit
(planner.max_memory_mb, on the estimated size of the open list and node table) and its CPU
time limit (planner.time_limit_s, CPU seconds of the planning thread, `time.thread_time`: the
compiled kernel runs in the calling thread, so other load on the machine does not count);
it never hangs. The node limit is the deterministic one: the same file hits it at the same
expansion, with the same partial result, on any machine; the CPU time limit is
load-independent but not bit-for-bit reproducible across machines. All three are checked
between kernel slices (32 expansions, doubling up to CHUNK_EXPANSIONS). A search that cannot
succeed ends with `NoValidDeformationError` saying why: the target violates lambda_min, the
target (or start) is inside an inflated no-fly zone, no formation that lambda_min allows can
get from start to target (proved before the search by planner.feasibility, naming the
blocking zones), the reachable space is exhausted, or a limit was hit (with the best partial
progress: the configuration closest to the target by the heuristic).
On a terminal, searches longer than a second show a progress line (expansions, best f,
open-list size, elapsed).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import types
from numba.typed import Dict, List
from tqdm import tqdm

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    edge_matrix,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.errors import NoValidDeformationError
from ground_station.geometry import hull_zones_clearance_m
from ground_station.planner import kernel
from ground_station.planner.feasibility import prove_infeasible
from ground_station.planner.heuristic import blocked_points, leader_cost_to_go
from ground_station.planner.result import SearchResult
from ground_station.scenario import Scenario

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

CHUNK_EXPANSIONS = 2000
"""Expansions per kernel call between two limit checks, once the search is under way."""

FIRST_CHUNK_EXPANSIONS = 32
"""The first call's expansions; each later call doubles it up to CHUNK_EXPANSIONS, and none
is longer than the time left at the rate so far, so a short CPU budget (the anytime mode's) is
kept within a few ms even where expansions are slow (the expansion order, and so the result,
does not depend on the slicing)."""

BYTES_PER_NODE = 128
"""Upper estimate of one node-table entry (numba typed Dict int64 -> (g, F, parent, closed)):
hash, key and the padded 32-byte value, plus the index table and the capacity slack of its
doubling growth (measured: about 100 bytes per entry in RSS at 1.5 to 4 million entries)."""

BYTES_PER_OPEN_ENTRY = 48
"""Upper estimate of one open-list entry (typed List of (F, h, key) tuples: 24 bytes, up to
twice that with the list's growth slack; measured 24 to 45 bytes per entry)."""

PlanClock = Callable[[], float]


def search_memory_bytes(n_nodes: int, n_open: int) -> int:
    """Estimated storage of the search state: node-table and open-list entries times bytes."""
    return n_nodes * BYTES_PER_NODE + n_open * BYTES_PER_OPEN_ENTRY


@dataclass(frozen=True)
class SearchProblem:
    """Everything the kernel needs, derived once from a scenario (arrays are read-only)."""

    xs_m: FloatArray
    ys_m: FloatArray
    start_idx: IntArray
    goal_idx: IntArray
    nt: int
    time_varying: bool
    moves: IntArray
    e0_inv: FloatArray
    alphas: FloatArray
    lambda_min: float
    zones_xy: FloatArray
    zone_offsets: IntArray
    zone_boxes: FloatArray
    clearance_m: float
    bumps: FloatArray
    bump_reach: FloatArray
    cost_model: int
    zeta_s: float
    zeta_h: float
    dt_s: float
    h_tables: FloatArray

    @property
    def nx(self) -> int:
        return int(self.xs_m.size)

    @property
    def ny(self) -> int:
        return int(self.ys_m.size)

    def positions(self, idx: IntArray) -> FloatArray:
        """(3, 2) leader positions (m) of a 6-index configuration."""
        return np.array([[self.xs_m[idx[2 * l]], self.ys_m[idx[2 * l + 1]]] for l in range(3)])


def _grid_index(values_m: FloatArray, lo_m: float, dp_m: float, what: str) -> IntArray:
    idx = np.rint((values_m - lo_m) / dp_m).astype(np.int64)
    if np.any(np.abs(lo_m + idx * dp_m - values_m) > 1e-6):
        raise NoValidDeformationError("off_grid", f"{what} {values_m.tolist()} is not on the grid")
    return idx


def build_problem(scenario: Scenario) -> SearchProblem:
    """Derive the search problem; raises NoValidDeformationError when it cannot succeed."""
    s = scenario
    b = s.bounds
    nx = round((b.x_max_m - b.x_min_m) / s.dp_m) + 1
    ny = round((b.y_max_m - b.y_min_m) / s.dp_m) + 1
    xs: FloatArray = b.x_min_m + s.dp_m * np.arange(nx, dtype=np.float64)
    ys: FloatArray = b.y_min_m + s.dp_m * np.arange(ny, dtype=np.float64)
    start = np.empty(6, dtype=np.int64)
    goal = np.empty(6, dtype=np.int64)
    start[0::2] = _grid_index(s.leaders_initial[:, 0], b.x_min_m, s.dp_m, "initial x")
    start[1::2] = _grid_index(s.leaders_initial[:, 1], b.y_min_m, s.dp_m, "initial y")
    goal[0::2] = _grid_index(s.leaders_target[:, 0], b.x_min_m, s.dp_m, "target x")
    goal[1::2] = _grid_index(s.leaders_target[:, 1], b.y_min_m, s.dp_m, "target y")
    for name, idx in (("initial", start), ("target", goal)):
        if np.any(idx[0::2] < 0) or np.any(idx[0::2] >= nx) or np.any(idx[1::2] < 0):
            raise NoValidDeformationError("out_of_bounds", f"{name} leaders outside the grid")
        if np.any(idx[1::2] >= ny):
            raise NoValidDeformationError("out_of_bounds", f"{name} leaders outside the grid")

    bounds = safety_bounds(s.leaders_initial, s.followers_initial, s.epsilon_m, s.delta_m)
    if not bounds.delta_max_m > 0.0:
        raise NoValidDeformationError(
            "start_invalid", f"delta_max = {bounds.delta_max_m:.4g} m <= 0 (Theorem 1 premise)"
        )
    q_goal, _ = jacobian_and_displacement(s.leaders_target, s.leaders_initial)
    lam_goal = float(deformation_eigenvalues(q_goal)[0])
    if lam_goal < bounds.lambda_min:
        raise NoValidDeformationError(
            "target_violates_lambda_min",
            f"lambda_1 of the target {lam_goal:.4f} < lambda_min {bounds.lambda_min:.4f}",
        )
    clearance = s.epsilon_m + s.delta_m
    zones = s.zones
    for name, tri in (("target", s.leaders_target), ("initial", s.leaders_initial)):
        c = hull_zones_clearance_m(tri, zones)
        if c < clearance:
            raise NoValidDeformationError(
                "target_in_no_fly_zone" if name == "target" else "start_invalid",
                f"the {name} triangle is {c:.3f} m from a no-fly zone, "
                f"closer than epsilon + delta = {clearance:.3f} m",
            )

    proof = prove_infeasible(s, bounds.lambda_min)
    if proof is not None:
        raise NoValidDeformationError("infeasible", proof.message())

    bumps = s.presence.packed()
    time_varying = bool(s.presence.time_varying and s.zeta_h > 0.0)
    if time_varying:
        t_static = max(bmp.t_end_s for bmp in s.presence.bumps if bmp.moving)
        nt = math.ceil(t_static / s.dt_s) + 1
    else:
        nt = 1
    reach = np.zeros((bumps.shape[0], 4))
    for k, bmp in enumerate(s.presence.bumps):
        r = bmp.cutoff_sigmas * bmp.sigma_m
        c0 = bmp.centre_at(bmp.t_start_s)
        c1 = bmp.centre_at(bmp.t_end_s)
        reach[k] = (
            min(c0[0], c1[0]) - r,
            max(c0[0], c1[0]) + r,
            min(c0[1], c1[1]) - r,
            max(c0[1], c1[1]) + r,
        )

    if zones:
        zones_xy = np.ascontiguousarray(np.vstack(zones), dtype=np.float64)
        offsets = np.cumsum([0, *[len(z) for z in zones]]).astype(np.int64)
        boxes = np.array(
            [[z[:, 0].min(), z[:, 0].max(), z[:, 1].min(), z[:, 1].max()] for z in zones]
        )
    else:
        zones_xy = np.zeros((0, 2))
        offsets = np.zeros(1, dtype=np.int64)
        boxes = np.zeros((0, 4))

    blocked = blocked_points(xs, ys, zones, clearance)
    goals_ij = [(int(goal[2 * l]), int(goal[2 * l + 1])) for l in range(3)]
    h_tables = leader_cost_to_go(
        xs,
        ys,
        blocked,
        goals_ij,
        zeta_s=s.zeta_s,
        zeta_h=s.zeta_h,
        cost_model=s.cost_model,
        bumps=bumps,
        time_varying=time_varying,
        dt_s=s.dt_s,
        gl_s=kernel.GL_S,
        gl_w=kernel.GL_W,
        gl_beta=kernel.GL_BETA,
    )
    alphas = np.ascontiguousarray(alpha_weights(s.leaders_initial, s.everyone_initial))
    return SearchProblem(
        xs_m=xs,
        ys_m=ys,
        start_idx=start,
        goal_idx=goal,
        nt=nt,
        time_varying=time_varying,
        moves=kernel.all_moves(include_stay=time_varying),
        e0_inv=np.ascontiguousarray(np.linalg.inv(edge_matrix(s.leaders_initial))),
        alphas=alphas,
        lambda_min=bounds.lambda_min,
        zones_xy=zones_xy,
        zone_offsets=offsets,
        zone_boxes=np.ascontiguousarray(boxes, dtype=np.float64),
        clearance_m=clearance,
        bumps=np.ascontiguousarray(bumps),
        bump_reach=reach,
        cost_model=kernel.COST_EXPOSURE if s.cost_model == "exposure" else kernel.COST_PAPER,
        zeta_s=s.zeta_s,
        zeta_h=s.zeta_h,
        dt_s=s.dt_s,
        h_tables=h_tables,
    )


ProgressCallback = Callable[[int, float, int, float], None]


NODE_TYPE = types.Tuple((types.float64, types.float64, types.int64, types.boolean))  # type: ignore[no-untyped-call]


def _new_state() -> tuple[List, Dict, IntArray, FloatArray]:
    """Empty open list, node table {key: (g, F, parent key, closed)}, counters, best h."""
    heap = List()
    heap.append((0.0, 0.0, np.int64(0)))
    heap.pop()
    nodes = Dict.empty(key_type=types.int64, value_type=NODE_TYPE)
    counters = np.zeros(kernel.N_COUNTERS, dtype=np.int64)
    counters[kernel.C_GOAL_KEY] = -1
    return heap, nodes, counters, np.array([np.inf, 0.0])


def _run_kernel(
    p: SearchProblem,
    heap: List,
    nodes: Dict,
    counters: IntArray,
    best_h_seen: FloatArray,
    max_expansions: int,
    f_prune: float = math.inf,
) -> int:
    """One bounded call of the compiled search (see kernel.astar_run)."""
    return int(
        kernel.astar_run(
            heap, nodes, counters, best_h_seen, p.goal_idx, p.nx, p.ny, p.nt,
            p.time_varying, p.moves, float(p.xs_m[0]), float(p.ys_m[0]),
            float(p.xs_m[1] - p.xs_m[0]), p.e0_inv, p.alphas, p.lambda_min, p.zones_xy,
            p.zone_offsets, p.zone_boxes, p.clearance_m, p.bumps, p.bump_reach, p.cost_model,
            p.zeta_s, p.zeta_h, p.dt_s, kernel.GL_S, kernel.GL_W, kernel.GL_BETA,
            p.h_tables, max_expansions, f_prune,
        )
    )  # fmt: skip


@dataclass(frozen=True)
class BoundedRun:
    """How one bounded A* run ended: status (kernel.FOUND, EXHAUSTED, or RUNNING when a limit
    stopped it), the node table and counters, cpu_s and wall_s of the search, the estimated
    memory_bytes at the end, h0 = h(start), and lower_bound: the F of the last node expanded
    (with a consistent heuristic every plan costs at least that, and at least h0)."""

    status: int
    nodes: Dict
    counters: IntArray
    cpu_s: float
    wall_s: float
    memory_bytes: int
    h0: float
    lower_bound: float


def load_kernel(p: SearchProblem) -> None:
    """Load (or compile, the first time ever) the search kernel for this problem's types."""
    _run_kernel(p, *_new_state(), 0)


def start_heuristic(p: SearchProblem) -> float:
    """h(start); a search cannot succeed when it is infinite (a leader is walled in)."""
    h0 = float(kernel.heuristic(p.h_tables, p.start_idx))
    if not np.isfinite(h0):
        raise NoValidDeformationError(
            "search_exhausted", "a leader cannot reach its target around the no-fly zones"
        )
    return h0


def bounded_search(
    problem: SearchProblem,
    *,
    max_expansions: int,
    time_limit_s: float,
    max_memory_mb: float,
    progress: bool | None = None,
    clock: PlanClock | None = None,
    f_prune: float = math.inf,
) -> BoundedRun:
    """Run A* until it finds the target, exhausts the open list or hits a limit (the node
    limit, the CPU seconds of `clock`, the estimated memory); f_prune: see kernel.astar_run."""
    p = problem
    heap, nodes, counters, best_h_seen = _new_state()
    h0 = start_heuristic(p)
    start_key = int(kernel.encode(p.start_idx, 0, p.nx, p.ny, p.nt))
    nodes[start_key] = (0.0, h0, np.int64(-1), False)
    kernel.heap_push(heap, h0, h0, start_key)
    load_kernel(p)  # outside the timed search
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(
        desc="A*",
        unit=" exp",
        delay=1.0,
        disable=not show,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
    )
    if clock is None:
        clock = time.thread_time
    t0 = clock()
    t0_wall = time.perf_counter()
    status = kernel.RUNNING
    memory_limit_bytes = max_memory_mb * 2**20
    memory_bytes = 0
    slice_size = FIRST_CHUNK_EXPANSIONS
    elapsed = 0.0
    try:
        while True:
            done = int(counters[kernel.C_EXPANSIONS])
            chunk = min(slice_size, CHUNK_EXPANSIONS, max_expansions - done)
            slice_size *= 2
            if done > 0 and elapsed > 0.0:  # no slice much past the time limit
                rate = done / elapsed
                chunk = min(
                    chunk, max(FIRST_CHUNK_EXPANSIONS, int(rate * (time_limit_s - elapsed)))
                )
            if chunk <= 0:
                break
            status = _run_kernel(p, heap, nodes, counters, best_h_seen, chunk, f_prune)
            elapsed = clock() - t0
            memory_bytes = search_memory_bytes(len(nodes), int(counters[kernel.C_OPEN]))
            bar.update(int(counters[kernel.C_EXPANSIONS]) - done)
            bar.set_postfix_str(
                f"best f={best_h_seen[1]:.3f} open={int(counters[kernel.C_OPEN])}", refresh=False
            )
            if status != kernel.RUNNING or elapsed > time_limit_s:
                break
            if memory_bytes > memory_limit_bytes:
                break
    finally:
        bar.close()
    return BoundedRun(
        status=status,
        nodes=nodes,
        counters=counters,
        cpu_s=clock() - t0,
        wall_s=time.perf_counter() - t0_wall,
        memory_bytes=memory_bytes,
        h0=h0,
        lower_bound=max(h0, float(best_h_seen[1])),
    )


def search(
    problem: SearchProblem,
    *,
    max_expansions: int,
    time_limit_s: float,
    max_memory_mb: float = 2048.0,
    progress: bool | None = None,
    cost_model_name: str = "exposure",
    clock: PlanClock | None = None,
) -> SearchResult:
    """Run A* on a built problem. progress=None shows a line only on a terminal.

    time_limit_s is CPU seconds of this thread (`clock`, default time.thread_time, looked up at
    each call); max_memory_mb
    bounds `search_memory_bytes` of the node table and open list (1 MB = 2**20 bytes).
    planning_time_s of the result stays the search's wall time.
    """
    p = problem
    run = bounded_search(
        p,
        max_expansions=max_expansions,
        time_limit_s=time_limit_s,
        max_memory_mb=max_memory_mb,
        progress=progress,
        clock=clock,
    )
    if run.status == kernel.FOUND:
        return result_from_nodes(p, run.nodes, run.counters, run.wall_s, run.h0, cost_model_name)
    raise limit_error(p, run, max_expansions, time_limit_s, max_memory_mb)


def limit_error(
    p: SearchProblem,
    run: BoundedRun,
    max_expansions: int,
    time_limit_s: float,
    max_memory_mb: float,
) -> NoValidDeformationError:
    """Why a bounded run ended without a plan, with its best partial progress."""
    counters = run.counters
    best_idx = np.empty(6, dtype=np.int64)
    kernel.decode(int(counters[kernel.C_BEST_H_KEY]), p.nx, p.ny, p.nt, best_idx)
    best_h = float(kernel.heuristic(p.h_tables, best_idx))
    partial = (
        f"closest configuration reached: leaders at {p.positions(best_idx).round(3).tolist()} "
        f"with cost-to-go >= {best_h:.3f} of {run.h0:.3f} at the start; "
        f"{int(counters[kernel.C_EXPANSIONS])} expansions in {run.cpu_s:.2f} s CPU "
        f"({run.wall_s:.2f} s wall)"
    )
    if run.status == kernel.EXHAUSTED:
        return NoValidDeformationError(
            "search_exhausted",
            "every reachable valid configuration was expanded without reaching the target; "
            + partial,
        )
    if int(counters[kernel.C_EXPANSIONS]) >= max_expansions:
        return NoValidDeformationError("node_limit", f"node limit {max_expansions} hit; {partial}")
    if run.memory_bytes > max_memory_mb * 2**20:
        return NoValidDeformationError(
            "memory_limit",
            f"memory limit {max_memory_mb:g} MB (planner.max_memory_mb) hit: the open list and "
            f"node table hold an estimated {run.memory_bytes / 2**20:.1f} MB ({len(run.nodes)} "
            f"nodes, {int(counters[kernel.C_OPEN])} open entries); {partial}",
        )
    return NoValidDeformationError(
        "time_limit", f"CPU time limit {time_limit_s:g} s (planner.time_limit_s) hit; {partial}"
    )


def result_from_nodes(
    p: SearchProblem,
    nodes: Dict,
    counters: IntArray,
    elapsed: float,
    h0: float,
    cost_model_name: str,
) -> SearchResult:
    goal_key = int(counters[kernel.C_GOAL_KEY])
    keys = [goal_key]
    while int(nodes[keys[-1]][2]) >= 0:
        keys.append(int(nodes[keys[-1]][2]))
    keys.reverse()
    idx = np.empty(6, dtype=np.int64)
    configs = []
    for key in keys:
        kernel.decode(key, p.nx, p.ny, p.nt, idx)
        configs.append(p.positions(idx))
    return path_result(
        p,
        np.asarray(configs),
        float(nodes[goal_key][0]),
        nodes,
        counters,
        cost_model=cost_model_name,
        expansions=int(counters[kernel.C_EXPANSIONS]),
        planning_time_s=elapsed,
        heuristic_start=h0,
    )


def path_result(
    p: SearchProblem,
    configurations_xy_m: FloatArray,
    cost: float,
    nodes: Dict,
    counters: IntArray,
    **fields: Any,
) -> SearchResult:
    """The SearchResult of a path (K + 1, 3, 2) of the given cost: its step times, its cost
    split into distance and presence, the search's counts (`counters`, `nodes`) and `fields`
    (cost_model, expansions, planning_time_s, heuristic_start, and any other)."""
    conf = configurations_xy_m
    distance = float(p.zeta_s * np.linalg.norm(np.diff(conf, axis=0), axis=-1).sum())
    return SearchResult(
        configurations_xy_m=conf,
        step_times_s=p.dt_s * np.arange(conf.shape[0], dtype=np.float64),
        cost=cost,
        cost_distance=distance,
        cost_presence=max(cost - distance, 0.0),  # >= 0; clip float round-off
        successors_validated=int(counters[kernel.C_VALIDATED]),
        successors_generated=int(counters[kernel.C_GENERATED]),
        search_memory_bytes=search_memory_bytes(len(nodes), int(counters[kernel.C_OPEN])),
        **fields,
    )


def validate_all_successors(problem: SearchProblem, states_idx: IntArray) -> BoolArray:
    """Validity of every move of every state, as one batch: (S, n_moves) booleans.

    states_idx: (S, 6) grid indices of valid configurations. The same checks as the search
    (lambda_1 at the end and over the segment, the swept hull against the zones), without the
    search's pruning; used to cross-check the validity test and to measure its throughput.
    """
    p = problem
    states = np.ascontiguousarray(states_idx, dtype=np.int64).reshape(-1, 6)
    out = np.zeros((states.shape[0], p.moves.shape[0]), dtype=np.bool_)
    kernel.validate_successors(
        states, p.moves, p.nx, p.ny, float(p.xs_m[0]), float(p.ys_m[0]),
        float(p.xs_m[1] - p.xs_m[0]), p.e0_inv, p.lambda_min, p.zones_xy, p.zone_offsets,
        p.zone_boxes, p.clearance_m, out,
    )  # fmt: skip
    return out


def grid_indices(problem: SearchProblem, configurations_xy_m: FloatArray) -> IntArray:
    """(..., 6) grid indices of (..., 3, 2) leader positions that lie on the grid."""
    p = problem
    conf = np.asarray(configurations_xy_m, dtype=np.float64)
    dp = float(p.xs_m[1] - p.xs_m[0])
    ij = np.rint((conf - np.array([p.xs_m[0], p.ys_m[0]])) / dp).astype(np.int64)
    return np.asarray(ij.reshape(*conf.shape[:-2], 6), dtype=np.int64)
