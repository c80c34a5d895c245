"""A fast first plan: the formation flies as one shape from a small family (anytime mode, step 1).

The full search space is the 6-D grid of the three leaders' positions. The shape family is a
3-D slice of it: a reference grid point (the formation's rounded centroid) and a shape, the
three leaders' integer grid offsets from it. The shapes are the start shape blended towards
the target shape (about one grid step of change between neighbouring blends), each blend
rotated about the centroid in N_ROTATIONS steps and compressed along x or along y, from 1
down towards lambda_min (sigma_min of the map is the compression, Theorem 1's con2;
`build_family`). Two kinds of move:

- translate the shape by one grid step (8 moves: every leader makes the same unit move, so
  U_CD and lambda_1 do not change and only the swept hull is checked);
- change to a neighbouring shape (blend, rotation or compression +-1): the leaders move by
  the rounded offset difference, split into unit grid moves (each leader at most one grid
  step per axis per step, as in the full search).

Every unit move is validated and costed exactly as in the full search (kernel.segment_valid,
kernel.presence_step_cost), so a path found here is a valid plan of the full problem and its
cost an upper bound of the optimum. Weighted A* over the slice (f = g + FAMILY_WEIGHT h, with
the full problem's admissible heuristic h) returns a plan within FAMILY_WEIGHT of the family's
cheapest when presence is static; with moving presence each step is costed at the time the
path reaches it (label-setting over (cell, shape): valid, and it never waits).

This is what makes narrow gates fast: the exact search's open list fills with configurations
that each leader reaches optimally alone but that the gate blocks jointly; the family cannot
express those, only formations that shrink as a whole to pass.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from numba import njit, types
from numba.typed import Dict

from ground_station.deformation import signed_lambda1_scalar
from ground_station.planner import kernel
from ground_station.presence import presence_at

if TYPE_CHECKING:
    from ground_station.planner.astar import SearchProblem
    from ground_station.planner.heuristic import FollowersToGo

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

MAX_BLENDS = 8
"""At most this many blend steps from the start shape to the target shape."""

N_ROTATIONS = 8
"""Rotations of the shape about its centroid, in steps of 360 / N_ROTATIONS degrees."""

MAX_COMPRESSIONS = 4
"""At most this many compression levels below 1 along each world axis."""

FAMILY_EXPANSION_LIMIT = 400_000
"""Node limit of the family search."""

FAMILY_WEIGHT = 1.5
"""Weight w of the heuristic in the family search's f = g + w h: 1.5 finds the plans of the
suite 1.5-6x faster than 1 (the family's best plan) at costs 0-6% higher (measured)."""


@dataclass(frozen=True)
class ShapeFamily:
    """shapes: (n_shapes, 6) leader grid offsets (dx1, dy1, dx2, dy2, dx3, dy3) from the
    reference cell; neighbours: (n_shapes, 6) indices of the shapes one step away in blend,
    rotation or compression (-1: none); start_shape, goal_shape: indices of the start and
    target shapes; start_ref, goal_ref: (2,) reference cells of the start and the target."""

    shapes: IntArray
    neighbours: IntArray
    start_shape: int
    goal_shape: int
    start_ref: IntArray
    goal_ref: IntArray


def build_family(start_idx: IntArray, goal_idx: IntArray, lambda_min: float) -> ShapeFamily:
    """The family between the start and target configurations (grid indices).

    Shape (b, r, c): the offsets diag(c_x, c_y) R(theta_r) ((1 - b) O_start + b O_target),
    rounded to the grid, with O the leaders' offsets from their rounded centroid, theta_r =
    2 pi r / N_ROTATIONS, and c one compression level along x (c < 0), none (c = 0) or along
    y (c > 0), from 1 down towards lambda_min. sigma_min of diag(c_x, c_y) R is min(c_x, c_y),
    so a blend of lambda_1 = 1 keeps lambda_1 >= lambda_min up to the rounding, which the
    moves' validation catches.
    """
    start = np.asarray(start_idx, dtype=np.int64).reshape(3, 2)
    goal = np.asarray(goal_idx, dtype=np.int64).reshape(3, 2)
    start_ref = np.floor(start.mean(axis=0) + 0.5).astype(np.int64)
    goal_ref = np.floor(goal.mean(axis=0) + 0.5).astype(np.int64)
    o_start = (start - start_ref).astype(np.float64)
    o_goal = (goal - goal_ref).astype(np.float64)
    n_b = 1 + min(MAX_BLENDS, int(np.abs(o_goal - o_start).max()))
    reach = max(float(np.abs(o_start).max()), float(np.abs(o_goal).max()), 1.0)
    # about one grid step of change at the farthest leader per level, down to lambda_min
    c_step = max(1.0 / reach, (1.0 - lambda_min) / MAX_COMPRESSIONS)
    n_c = max(0, math.floor((1.0 - lambda_min) / c_step + 1e-9))
    levels = 1.0 - c_step * np.arange(n_c + 1)
    n_r = N_ROTATIONS
    n_k = 2 * n_c + 1  # compression index k - n_c: < 0 along x, > 0 along y

    def index(b: int, r: int, k: int) -> int:
        return (b * n_r + r) * n_k + k

    shapes = np.empty((n_b * n_r * n_k, 6), dtype=np.int64)
    neighbours = np.full((n_b * n_r * n_k, 6), -1, dtype=np.int64)
    for b in range(n_b):
        blend = b / (n_b - 1) if n_b > 1 else 0.0
        base = (1.0 - blend) * o_start + blend * o_goal
        for r in range(n_r):
            theta = 2.0 * math.pi * r / n_r
            rot = np.array(
                [[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]
            )
            rotated = base @ rot.T
            for k in range(n_k):
                c = levels[abs(k - n_c)]
                scale = np.array([c, 1.0]) if k < n_c else np.array([1.0, c])
                i = index(b, r, k)
                shapes[i] = np.floor(rotated * scale + 0.5).astype(np.int64).ravel()
                neighbours[i, 0] = index(b - 1, r, k) if b > 0 else -1
                neighbours[i, 1] = index(b + 1, r, k) if b < n_b - 1 else -1
                neighbours[i, 2] = index(b, (r - 1) % n_r, k) if n_r > 1 else -1
                neighbours[i, 3] = index(b, (r + 1) % n_r, k) if n_r > 1 else -1
                neighbours[i, 4] = index(b, r, k - 1) if k > 0 else -1
                neighbours[i, 5] = index(b, r, k + 1) if k < n_k - 1 else -1
    # the exact start and target shapes (blend 0 or 1, no rotation, no compression)
    start_shape = index(0, 0, n_c)
    goal_shape = index(n_b - 1, 0, n_c)
    shapes[start_shape] = (start - start_ref).ravel()
    shapes[goal_shape] = (goal - goal_ref).ravel()
    return ShapeFamily(shapes, neighbours, start_shape, goal_shape, start_ref, goal_ref)


_ENTRY = types.Tuple((types.float64, types.int64, types.int64, types.boolean))  # type: ignore[no-untyped-call]


@njit(cache=True)
def _unit_steps(a: IntArray, b: IntArray, out: IntArray) -> int:  # pragma: no cover - compiled
    """Split the move of the six offsets a -> b into unit grid moves: out[k] (k = 1..n) are the
    intermediate offsets (out[n] = b), n = max |b - a| (0: no move); returns n."""
    n = 0
    for j in range(6):
        n = max(n, abs(b[j] - a[j]))
    for k in range(1, n + 1):
        for j in range(6):
            out[k, j] = a[j] + int(np.floor((b[j] - a[j]) * k / n + 0.5))
    return n


@njit(cache=True)
def family_astar(
    shapes: IntArray,
    neighbours: IntArray,
    start_shape: int,
    goal_shape: int,
    start_ref: IntArray,
    goal_ref: IntArray,
    nx: int,
    ny: int,
    x_min: float,
    y_min: float,
    dp: float,
    e0_inv: FloatArray,
    alphas: FloatArray,
    lambda_min: float,
    zones_xy: FloatArray,
    zone_offsets: IntArray,
    zone_boxes: FloatArray,
    clearance: float,
    bumps: FloatArray,
    bump_reach: FloatArray,
    cost_model: int,
    zeta_s: float,
    zeta_h: float,
    dt: float,
    gl_s: FloatArray,
    gl_w: FloatArray,
    gl_beta: FloatArray,
    h_tables: FloatArray,
    follower_rows: IntArray,
    follower_tables: FloatArray,
    max_expansions: int,
    weight: float,
) -> tuple[IntArray, float, int]:  # pragma: no cover - compiled
    """A* over (reference cell, shape) states; state = (i * ny + j) * n_shapes + shape.

    The search is guided by h (the leaders' tables) plus the followers' relaxed exposure to
    go (follower_tables (n_f, nx, ny) of the alpha rows follower_rows, at each follower's
    nearest node; inf counts 0), weighted: f = g + weight (h + followers).
    Returns the states from start to target (empty: none found within max_expansions), the
    plan's cost and the expansions. A state's time index is the number of unit grid steps
    on its path from the start (the moving presence is costed at that time).
    """
    n_shapes = shapes.shape[0]
    # state -> (g, parent state, unit steps from the start, closed)
    table = Dict.empty(key_type=types.int64, value_type=_ENTRY)
    step_len = np.array(
        [np.sqrt(2.0), 1.0, np.sqrt(2.0), 1.0, 0.0, 1.0, np.sqrt(2.0), 1.0, np.sqrt(2.0)]
    )
    subs = np.empty((2 * np.abs(shapes).max() + 2, 6), dtype=np.int64)  # one shape change
    cur = np.empty(6, dtype=np.int64)
    nxt = np.empty(6, dtype=np.int64)
    pc = np.empty((3, 2))
    pn = np.empty((3, 2))
    six = np.empty((6, 2))
    rc = np.empty((alphas.shape[0], 2))
    near_bump = np.zeros(bumps.shape[0], dtype=np.bool_)
    start = (start_ref[0] * ny + start_ref[1]) * n_shapes + start_shape
    goal = (goal_ref[0] * ny + goal_ref[1]) * n_shapes + goal_shape
    table[start] = (0.0, np.int64(-1), np.int64(0), False)
    heap = [(0.0, 0.0, start)]
    absent = (np.inf, np.int64(-1), np.int64(0), False)
    expansions = 0
    tol = 1e-9
    while len(heap) > 0 and expansions < max_expansions:
        _f, _h, state = heapq.heappop(heap)
        g_c, par_c, steps_c, closed_c = table[state]
        if closed_c:
            continue
        table[state] = (g_c, par_c, steps_c, True)
        expansions += 1
        if state == goal:
            chain = [state]
            while table[chain[-1]][1] >= 0:
                chain.append(table[chain[-1]][1])
            return np.array(chain[::-1], dtype=np.int64), g_c, expansions
        shape = state % n_shapes
        cell = state // n_shapes
        ri = cell // ny
        rj = cell % ny
        for move in range(8 + neighbours.shape[1]):
            if move < 8:  # translation by one grid step
                m = move if move < 4 else move + 1  # the 3 x 3 moves without "stay"
                di = m // 3 - 1
                dj = m % 3 - 1
                new_shape = shape
                subs[1, :] = shapes[shape]
                n_sub = 1
            else:
                new_shape = neighbours[shape, move - 8]
                if new_shape < 0:
                    continue
                di = 0
                dj = 0
                n_sub = _unit_steps(shapes[shape], shapes[new_shape], subs)
            ni = ri + di
            nj = rj + dj
            if ni < 0 or ni >= nx or nj < 0 or nj >= ny:
                continue
            new_state = (ni * ny + nj) * n_shapes + new_shape
            g_old, _par, _steps, closed_old = table.get(new_state, absent)
            if closed_old:
                continue
            # walk the unit steps, validating and costing each as the full search does
            for j in range(6):
                cur[j] = (ri if j % 2 == 0 else rj) + shapes[shape, j]
            cost = 0.0
            k_time = steps_c
            ok = True
            for k in range(1, n_sub + 1):
                for j in range(6):
                    nxt[j] = (ni if j % 2 == 0 else nj) + subs[k, j]
                for l in range(3):
                    ix = nxt[2 * l]
                    iy = nxt[2 * l + 1]
                    if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                        ok = False
                if not ok:
                    break
                for l in range(3):
                    pc[l, 0] = x_min + cur[2 * l] * dp
                    pc[l, 1] = y_min + cur[2 * l + 1] * dp
                    six[l, 0] = pc[l, 0]
                    six[l, 1] = pc[l, 1]
                    pn[l, 0] = x_min + nxt[2 * l] * dp
                    pn[l, 1] = y_min + nxt[2 * l + 1] * dp
                qc00, qc01, qc10, qc11 = kernel.q_cd(pc, e0_inv)
                lam_c = signed_lambda1_scalar(qc00, qc01, qc10, qc11)
                check_zones = kernel.successors_need_zone_test(
                    pc, zones_xy, zone_offsets, zone_boxes, clearance, dp
                )
                if not kernel.segment_valid(
                    qc00, qc01, qc10, qc11, lam_c, pn, e0_inv, lambda_min, check_zones, six,
                    zones_xy, zone_offsets, zone_boxes, clearance,
                ):  # fmt: skip
                    ok = False
                    break
                dist = 0.0
                for l in range(3):
                    ddx = nxt[2 * l] - cur[2 * l]
                    ddy = nxt[2 * l + 1] - cur[2 * l + 1]
                    dist += step_len[(ddx + 1) * 3 + (ddy + 1)]
                cost += zeta_s * dp * dist
                if zeta_h > 0.0 and kernel.bumps_near(pc, dp, bump_reach, near_bump):
                    t_c = (k_time + k - 1) * dt
                    pr0 = 0.0
                    pr1 = 0.0
                    pr2 = 0.0
                    if cost_model == kernel.COST_PAPER:
                        pr0 = presence_at(bumps, pc[0, 0], pc[0, 1], t_c)
                        pr1 = presence_at(bumps, pc[1, 0], pc[1, 1], t_c)
                        pr2 = presence_at(bumps, pc[2, 0], pc[2, 1], t_c)
                    else:
                        kernel.uav_positions(alphas, pc, rc)
                    cost += kernel.presence_step_cost(
                        pn, rc, pr0, pr1, pr2, t_c, alphas, bumps, cost_model, zeta_h, dt,
                        gl_s, gl_w, gl_beta,
                    )  # fmt: skip
                for j in range(6):
                    cur[j] = nxt[j]
            if not ok:
                continue
            g_new = g_c + cost
            if g_new >= g_old - tol:
                continue
            h_new = kernel.heuristic(h_tables, cur)
            if h_new == np.inf:
                continue
            for f in range(follower_rows.shape[0]):
                a = alphas[follower_rows[f]]
                fx = a[0] * pn[0, 0] + a[1] * pn[1, 0] + a[2] * pn[2, 0]
                fy = a[0] * pn[0, 1] + a[1] * pn[1, 1] + a[2] * pn[2, 1]
                fi = min(max(int(np.floor((fx - x_min) / dp + 0.5)), 0), nx - 1)
                fj = min(max(int(np.floor((fy - y_min) / dp + 0.5)), 0), ny - 1)
                to_go = follower_tables[f, fi, fj]
                if to_go < np.inf:
                    h_new += to_go
            table[new_state] = (g_new, np.int64(state), np.int64(steps_c + n_sub), False)
            heapq.heappush(heap, (g_new + weight * h_new, h_new, new_state))
    return np.zeros(0, dtype=np.int64), np.inf, expansions


@dataclass(frozen=True)
class FamilyPlan:
    """The family's plan: configurations_idx (K + 1, 6) grid indices, start first, each a
    unit move from the one before; cost: its exact edge cost; expansions of the family search."""

    configurations_idx: IntArray
    cost: float
    expansions: int


def family_plan(
    problem: SearchProblem,
    followers: FollowersToGo | None = None,
    *,
    family: ShapeFamily | None = None,
    max_expansions: int = FAMILY_EXPANSION_LIMIT,
) -> FamilyPlan | None:
    """A plan of the shape family (module doc), or None when the family has none; followers:
    their relaxed exposure to go, which guides the search (heuristic.follower_cost_to_go);
    family: the problem's `build_family`, if already built. max_expansions = 0 only loads
    (or compiles) the search."""
    p = problem
    if followers is None:
        rows = np.zeros(0, dtype=np.int64)
        tables = np.zeros((0, 1, 1))
    else:
        rows, tables = followers.rows, followers.tables
    if family is None:
        family = build_family(p.start_idx, p.goal_idx, p.lambda_min)
    chain_arr, cost, expansions = family_astar(
        family.shapes, family.neighbours, family.start_shape, family.goal_shape,
        family.start_ref, family.goal_ref, p.nx, p.ny, float(p.xs_m[0]), float(p.ys_m[0]),
        float(p.xs_m[1] - p.xs_m[0]), p.e0_inv, p.alphas, p.lambda_min, p.zones_xy,
        p.zone_offsets, p.zone_boxes, p.clearance_m, p.bumps, p.bump_reach, p.cost_model,
        p.zeta_s, p.zeta_h, p.dt_s, kernel.GL_S, kernel.GL_W, kernel.GL_BETA, p.h_tables,
        rows, tables, max_expansions, FAMILY_WEIGHT,
    )  # fmt: skip
    if chain_arr.size == 0:
        return None
    chain = [int(x) for x in chain_arr]
    n_shapes = family.shapes.shape[0]
    subs = np.empty((2 * int(np.abs(family.shapes).max()) + 2, 6), dtype=np.int64)

    def absolute(state: int, offsets: IntArray) -> IntArray:
        cell = state // n_shapes
        ref = np.array([cell // p.ny, cell % p.ny] * 3, dtype=np.int64)
        return np.asarray(ref + offsets, dtype=np.int64)

    configs = [absolute(chain[0], family.shapes[chain[0] % n_shapes])]
    for a, b in itertools.pairwise(chain):
        shape_a, shape_b = a % n_shapes, b % n_shapes
        if shape_a == shape_b:  # a translation: one unit move
            configs.append(absolute(b, family.shapes[shape_b]))
            continue
        n_sub = _unit_steps(family.shapes[shape_a], family.shapes[shape_b], subs)
        configs += [absolute(b, subs[k].copy()) for k in range(1, n_sub + 1)]
    return FamilyPlan(np.asarray(configs, dtype=np.int64), float(cost), int(expansions))
