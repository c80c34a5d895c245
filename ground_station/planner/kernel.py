"""Compiled A* kernel (numba, nopython, cached on disk).

One call of `astar_run` expands up to `max_expansions` nodes and returns, so that the Python
driver can print progress and enforce its node, memory and CPU time limits between calls; the
open list (a binary heap of (f, h, key) tuples), the best-g table, the parents and the closed
set live in numba typed containers that persist across calls.

State key: the six leader grid indices and (only when the presence field moves) the step
index k, packed in mixed radix into one int64. Every expansion generates the paper's
9^3 = 729 moves (h in {-1, 0, 1}^2 for each leader, paper notes 9: "all stay" only when time
is part of the state) and validates them as one batch:
  1. leaders inside the grid;
  2. lambda_1 of U_CD at the successor >= lambda_min (Theorem 1; the signed lambda_1 also
     rejects flipped triangles, paper notes 2);
  3. the exact minimum of lambda_1 over the segment >= lambda_min (paper notes 3), accepted
     without the quartic when Weyl's bound (lambda_c + lambda_n - ||Q_n - Q_c||_2) / 2 already
     clears it;
  4. the hull of the six vertices at least epsilon + delta from every zone (paper notes 4),
     accepted without the exact distance when bounding boxes are already that far apart.
Edge cost (paper notes 7): zeta_s * sum_l |P_l,n - P_l,c| plus either
  exposure: zeta_h * dt * sum over every UAV of the time-average presence under it along the
            segment (3-point Gauss-Legendre in normalised time s, positions at beta(s)), or
  paper:    zeta_h * sum_l |Pr(P_l,n, t_n) - Pr(P_l,c, t_c)|.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import heapq

import numpy as np
import numpy.typing as npt
from numba import njit

from ground_station.deformation import segment_min_lambda1_scalar, signed_lambda1_scalar
from ground_station.geometry import hull_zone_distance
from ground_station.presence import presence_at

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

COST_EXPOSURE = 0
COST_PAPER = 1

# Status codes returned by astar_run.
RUNNING = 0
FOUND = 1
EXHAUSTED = 2

# Counter slots (int64 array shared with the driver).
C_EXPANSIONS = 0
C_GENERATED = 1
C_VALIDATED = 2
C_GOAL_KEY = 3
C_BEST_H_KEY = 4
C_OPEN = 5
N_COUNTERS = 6

SQRT2 = float(np.sqrt(2.0))

# Gauss-Legendre nodes and weights on [0, 1] (exact for degree-5 polynomials).
GL_S = np.array([0.5 - np.sqrt(0.15), 0.5, 0.5 + np.sqrt(0.15)])
GL_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])


def quintic_beta(s: FloatArray) -> FloatArray:
    """Minimum-jerk time law beta(s) = 10 s^3 - 15 s^4 + 6 s^5 (paper notes 6)."""
    return np.asarray(10.0 * s**3 - 15.0 * s**4 + 6.0 * s**5, dtype=np.float64)


GL_BETA = quintic_beta(GL_S)


def all_moves(include_stay: bool) -> IntArray:
    """(729 or 728, 6) integer moves (dx1, dy1, dx2, dy2, dx3, dy3), each in {-1, 0, 1}."""
    axis = np.array([-1, 0, 1], dtype=np.int64)
    grid = np.stack(np.meshgrid(*([axis] * 6), indexing="ij"), axis=-1).reshape(-1, 6)
    if not include_stay:
        grid = grid[np.any(grid != 0, axis=1)]
    return np.ascontiguousarray(grid)


@njit(cache=True)
def encode(idx: IntArray, k: int, nx: int, ny: int, nt: int) -> int:  # pragma: no cover
    key = 0
    for l in range(3):
        key = (key * nx + idx[2 * l]) * ny + idx[2 * l + 1]
    return key * nt + k


@njit(cache=True)
def decode(key: int, nx: int, ny: int, nt: int, out: IntArray) -> int:  # pragma: no cover
    k = key % nt
    key //= nt
    for l in range(2, -1, -1):
        out[2 * l + 1] = key % ny
        key //= ny
        out[2 * l] = key % nx
        key //= nx
    return k


@njit(cache=True)
def heuristic(h_tables: FloatArray, idx: IntArray) -> float:  # pragma: no cover
    """h = sum over leaders of the per-leader cost-to-go tables (see heuristic.py)."""
    return float(
        h_tables[0, idx[0], idx[1]] + h_tables[1, idx[2], idx[3]] + h_tables[2, idx[4], idx[5]]
    )


@njit(cache=True)
def _zones_clear(
    six: FloatArray,
    zones_xy: FloatArray,
    zone_offsets: IntArray,
    zone_boxes: FloatArray,
    clearance: float,
) -> bool:  # pragma: no cover
    xmin = six[:, 0].min()
    xmax = six[:, 0].max()
    ymin = six[:, 1].min()
    ymax = six[:, 1].max()
    for z in range(zone_offsets.shape[0] - 1):
        gap_x = max(zone_boxes[z, 0] - xmax, xmin - zone_boxes[z, 1])
        gap_y = max(zone_boxes[z, 2] - ymax, ymin - zone_boxes[z, 3])
        if gap_x >= clearance or gap_y >= clearance:
            continue
        zone = zones_xy[zone_offsets[z] : zone_offsets[z + 1]]
        if hull_zone_distance(six, zone) < clearance:
            return False
    return True


@njit(cache=True)
def _convexity_bound(
    uc0: float,
    uc1: float,
    wc0: float,
    wc1: float,
    un0: float,
    un1: float,
    wn0: float,
    wn1: float,
) -> float:  # pragma: no cover - compiled
    """Lower bound of min over the segment of lambda_1 = (|u| - |w|) / 2, both ends valid.

    u(beta) and w(beta) are affine, so |u| and |w| are convex in beta: |u| lies above its
    tangents at beta = 0 and 1 and |w| below its chord. The bound max(tangents) - chord is
    piecewise linear, so its minimum is at an end or where the tangents cross. For the short
    segments of one grid step it is within a hair of the exact minimum, which is then
    needed only for the few segments that graze lambda_min. Needs |u| > 0 at both ends
    (true where lambda_1 > 0).
    """
    du0 = un0 - uc0
    du1 = un1 - uc1
    nu_c = np.sqrt(uc0 * uc0 + uc1 * uc1)
    nu_n = np.sqrt(un0 * un0 + un1 * un1)
    nw_c = np.sqrt(wc0 * wc0 + wc1 * wc1)
    nw_n = np.sqrt(wn0 * wn0 + wn1 * wn1)
    slope_c = (uc0 * du0 + uc1 * du1) / nu_c  # d|u|/dbeta at beta = 0
    slope_n = (un0 * du0 + un1 * du1) / nu_n  # d|u|/dbeta at beta = 1
    chord = nw_n - nw_c
    best = min(nu_c - nw_c, nu_n - nw_n)
    if slope_n > slope_c:
        beta = (nu_n - slope_n - nu_c) / (slope_c - slope_n)
        if 0.0 < beta < 1.0:
            best = min(best, nu_c + beta * slope_c - (nw_c + beta * chord))
    return float(0.5 * best)


@njit(cache=True)
def successors_need_zone_test(
    pc: FloatArray,
    zones_xy: FloatArray,
    zone_offsets: IntArray,
    zone_boxes: FloatArray,
    clearance: float,
    dp: float,
) -> bool:  # pragma: no cover - compiled
    """False when no successor of the triangle pc (3, 2) can come near a zone.

    Every successor's swept hull lies within sqrt(2) dp of the current triangle (each
    vertex moves at most one diagonal grid step and the hull of the six vertices is inside
    triangle_c + disk(sqrt(2) dp)), so if the current triangle clears every zone by
    clearance + sqrt(2) dp no successor needs the per-segment zone test.
    """
    if zone_offsets.shape[0] <= 1:
        return False
    return not _zones_clear(pc, zones_xy, zone_offsets, zone_boxes, clearance + np.sqrt(2.0) * dp)


@njit(cache=True)
def q_cd(
    p: FloatArray, e0_inv: FloatArray
) -> tuple[float, float, float, float]:  # pragma: no cover
    """Q_CD = [P2 - P1, P3 - P1] E0^-1 of leader positions p (3, 2) (paper notes 1), row-major."""
    a0 = p[1, 0] - p[0, 0]
    a1 = p[2, 0] - p[0, 0]
    b0 = p[1, 1] - p[0, 1]
    b1 = p[2, 1] - p[0, 1]
    return (
        a0 * e0_inv[0, 0] + a1 * e0_inv[1, 0],
        a0 * e0_inv[0, 1] + a1 * e0_inv[1, 1],
        b0 * e0_inv[0, 0] + b1 * e0_inv[1, 0],
        b0 * e0_inv[0, 1] + b1 * e0_inv[1, 1],
    )


@njit(cache=True)
def segment_valid(
    qc00: float,
    qc01: float,
    qc10: float,
    qc11: float,
    lam_c: float,
    pn: FloatArray,
    e0_inv: FloatArray,
    lambda_min: float,
    check_zones: bool,
    six: FloatArray,
    zones_xy: FloatArray,
    zone_offsets: IntArray,
    zone_boxes: FloatArray,
    clearance: float,
) -> bool:  # pragma: no cover - compiled
    """Validity of the segment from a valid configuration (Q_c, lambda_1 = lam_c) to pn.

    pn: (3, 2) next leader positions; six: (6, 2) scratch whose first 3 rows hold the current
    leaders. Checks, cheapest first: lambda_1 of the end (con2, Theorem 1), lambda_1 over the
    whole segment (paper notes 3: Weyl bound, then the convexity bound, then the exact
    minimum), and, if check_zones, the swept hull against every inflated zone (paper notes 4).
    """
    qn00, qn01, qn10, qn11 = q_cd(pn, e0_inv)
    un0 = qn00 + qn11
    un1 = qn10 - qn01
    wn0 = qn00 - qn11
    wn1 = qn01 + qn10
    lam_n = 0.5 * (np.sqrt(un0 * un0 + un1 * un1) - np.sqrt(wn0 * wn0 + wn1 * wn1))
    if lam_n < lambda_min:
        return False
    # Weyl: sigma_min(Q(beta)) >= (lam_c + lam_n - ||dQ||_2) / 2 over the whole segment.
    d0 = (qn00 - qc00) + (qn11 - qc11)
    d1 = (qn10 - qc10) - (qn01 - qc01)
    d2 = (qn00 - qc00) - (qn11 - qc11)
    d3 = (qn01 - qc01) + (qn10 - qc10)
    dq_norm = 0.5 * (np.sqrt(d0 * d0 + d1 * d1) + np.sqrt(d2 * d2 + d3 * d3))
    if 0.5 * (lam_c + lam_n - dq_norm) < lambda_min:
        uc0 = qc00 + qc11
        uc1 = qc10 - qc01
        wc0 = qc00 - qc11
        wc1 = qc01 + qc10
        if _convexity_bound(uc0, uc1, wc0, wc1, un0, un1, wn0, wn1) < lambda_min:
            seg_min, _ = segment_min_lambda1_scalar(qc00, qc01, qc10, qc11, qn00, qn01, qn10, qn11)
            if seg_min < lambda_min:
                return False
    if check_zones:
        for l in range(3):
            six[3 + l, 0] = pn[l, 0]
            six[3 + l, 1] = pn[l, 1]
        if not _zones_clear(six, zones_xy, zone_offsets, zone_boxes, clearance):
            return False
    return True


@njit(cache=True)
def validate_successors(
    states: IntArray,
    moves: IntArray,
    nx: int,
    ny: int,
    x_min: float,
    y_min: float,
    dp: float,
    e0_inv: FloatArray,
    lambda_min: float,
    zones_xy: FloatArray,
    zone_offsets: IntArray,
    zone_boxes: FloatArray,
    clearance: float,
    out_valid: npt.NDArray[np.bool_],
) -> int:  # pragma: no cover - compiled
    """Validate every move of every state as one batch: out_valid[s, m]; returns the count.

    states: (S, 6) grid indices of valid configurations. The same checks as the search
    (segment_valid), without pruning: this is the planner's validation throughput.
    """
    pc = np.empty((3, 2))
    pn = np.empty((3, 2))
    six = np.empty((6, 2))
    n_valid = 0
    for s in range(states.shape[0]):
        for l in range(3):
            pc[l, 0] = x_min + states[s, 2 * l] * dp
            pc[l, 1] = y_min + states[s, 2 * l + 1] * dp
            six[l, 0] = pc[l, 0]
            six[l, 1] = pc[l, 1]
        qc00, qc01, qc10, qc11 = q_cd(pc, e0_inv)
        lam_c = signed_lambda1_scalar(qc00, qc01, qc10, qc11)
        check_zones = successors_need_zone_test(
            pc, zones_xy, zone_offsets, zone_boxes, clearance, dp
        )
        for m in range(moves.shape[0]):
            inside = True
            for l in range(3):
                ix = states[s, 2 * l] + moves[m, 2 * l]
                iy = states[s, 2 * l + 1] + moves[m, 2 * l + 1]
                if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                    inside = False
                pn[l, 0] = x_min + ix * dp
                pn[l, 1] = y_min + iy * dp
            ok = inside and segment_valid(
                qc00,
                qc01,
                qc10,
                qc11,
                lam_c,
                pn,
                e0_inv,
                lambda_min,
                check_zones,
                six,
                zones_xy,
                zone_offsets,
                zone_boxes,
                clearance,
            )
            out_valid[s, m] = ok
            if ok:
                n_valid += 1
    return n_valid


@njit(cache=True)
def bumps_near(
    pc: FloatArray, dp: float, bump_reach: FloatArray, near_bump: npt.NDArray[np.bool_]
) -> bool:  # pragma: no cover - compiled
    """Which presence bumps can matter during one step from the triangle pc (3, 2): a box
    test of each bump's reach against the area the leaders can reach in one grid step."""
    bx0 = pc[:, 0].min() - dp
    bx1 = pc[:, 0].max() + dp
    by0 = pc[:, 1].min() - dp
    by1 = pc[:, 1].max() + dp
    any_bump = False
    for b in range(bump_reach.shape[0]):
        near_bump[b] = not (
            bump_reach[b, 0] > bx1
            or bump_reach[b, 1] < bx0
            or bump_reach[b, 2] > by1
            or bump_reach[b, 3] < by0
        )
        if near_bump[b]:
            any_bump = True
    return any_bump


@njit(cache=True)
def uav_positions(alphas: FloatArray, p: FloatArray, out: FloatArray) -> None:  # pragma: no cover
    """out (N, 2): every UAV's position r_i = sum_l alpha_il P_l of leader positions p (3, 2)."""
    for i in range(alphas.shape[0]):
        out[i, 0] = alphas[i, 0] * p[0, 0] + alphas[i, 1] * p[1, 0] + alphas[i, 2] * p[2, 0]
        out[i, 1] = alphas[i, 0] * p[0, 1] + alphas[i, 1] * p[1, 1] + alphas[i, 2] * p[2, 1]


@njit(cache=True)
def presence_step_cost(
    pn: FloatArray,
    rc: FloatArray,
    pr_c0: float,
    pr_c1: float,
    pr_c2: float,
    t_c: float,
    alphas: FloatArray,
    bumps: FloatArray,
    cost_model: int,
    zeta_h: float,
    dt: float,
    gl_s: FloatArray,
    gl_w: FloatArray,
    gl_beta: FloatArray,
) -> float:  # pragma: no cover - compiled
    """The human-presence part of one step's edge cost (paper notes 7), from the current UAV
    positions rc (N, 2) at t_c to the leaders pn (3, 2) at t_c + dt.

    exposure: zeta_h * dt * sum over UAVs of the time-average presence under it (3-point
    Gauss-Legendre in s, positions at beta(s)); paper: zeta_h * sum_l |Pr(P_l,n, t_n) -
    Pr(P_l,c, t_c)| with the current leaders' presence pr_c0..2 given.
    """
    if cost_model == COST_EXPOSURE:
        exposure = 0.0
        for q in range(gl_s.shape[0]):
            beta = gl_beta[q]
            tq = t_c + gl_s[q] * dt
            acc = 0.0
            for i in range(alphas.shape[0]):
                xn = alphas[i, 0] * pn[0, 0] + alphas[i, 1] * pn[1, 0] + alphas[i, 2] * pn[2, 0]
                yn = alphas[i, 0] * pn[0, 1] + alphas[i, 1] * pn[1, 1] + alphas[i, 2] * pn[2, 1]
                xq = (1.0 - beta) * rc[i, 0] + beta * xn
                yq = (1.0 - beta) * rc[i, 1] + beta * yn
                acc += presence_at(bumps, xq, yq, tq)
            exposure += gl_w[q] * acc
        return zeta_h * dt * exposure
    t_n = t_c + dt
    return zeta_h * (
        abs(presence_at(bumps, pn[0, 0], pn[0, 1], t_n) - pr_c0)
        + abs(presence_at(bumps, pn[1, 0], pn[1, 1], t_n) - pr_c1)
        + abs(presence_at(bumps, pn[2, 0], pn[2, 1], t_n) - pr_c2)
    )


@njit(cache=True)
def astar_run(
    # search state (mutated across calls)
    heap: list[tuple[float, float, int]],  # numba typed List: the open list (F, h, key)
    nodes: dict[int, tuple[float, float, int, bool]],  # typed Dict: key -> (g, F, parent, closed)
    counters: IntArray,
    floats: FloatArray,  # [smallest h expanded (best partial progress), F of the last pop]
    # problem
    goal_idx: IntArray,
    nx: int,
    ny: int,
    nt: int,
    time_varying: bool,
    moves: IntArray,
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
    max_expansions: int,
    f_prune: float,
) -> int:  # pragma: no cover - compiled
    """Partial-expansion A* (Yoshizumi, Miura and Ishida, AAAI 2000).

    With 729 successors per node, most of them never lie on an optimal path. A node popped
    at level F puts into the open list only the successors with f <= F + band (band = half
    a straight grid step's distance cost, zeta_s dp / 2); the node itself goes back with F = the
    smallest f it withheld, and is closed once it withholds nothing. A successor is validated
    only when its lower bound f_lo (distance cost, presence >= 0) is within the band: a
    withheld one re-queues its parent at f_lo, never later than its true f, so expansion
    order and the optimal cost are those of A*. The band bounds how many times a node is
    re-expanded (about (max f - F) / band) where exact withheld levels would re-expand it
    once per distinct successor f.

    f_prune: the cost of a plan already known (anytime mode; inf: none). A successor whose
    f (or lower bound f_lo) reaches it cannot lead to a cheaper plan and is dropped, so an
    open list that empties proves that plan optimal.
    """
    n_uav = alphas.shape[0]
    n_bumps = bumps.shape[0]
    cur = np.empty(6, dtype=np.int64)
    nxt = np.empty(6, dtype=np.int64)
    pc = np.empty((3, 2))
    pn = np.empty((3, 2))
    rc = np.empty((n_uav, 2))
    six = np.empty((6, 2))
    absent = (np.inf, np.inf, np.int64(-1), False)  # node-table entry of an unseen key
    near_bump = np.zeros(n_bumps, dtype=np.bool_)
    step_len = np.array(
        [np.sqrt(2.0), 1.0, np.sqrt(2.0), 1.0, 0.0, 1.0, np.sqrt(2.0), 1.0, np.sqrt(2.0)]
    )
    tol = 1e-9
    band = 0.5 * zeta_s * dp + tol
    done = 0
    while done < max_expansions:
        counters[C_OPEN] = len(heap)
        if len(heap) == 0:
            return EXHAUSTED
        f_pop, h_c, key = heapq.heappop(heap)
        g_c, f_stored, par_c, closed_c = nodes[key]
        if closed_c or f_pop != f_stored:
            continue  # stale entry
        k_c = decode(key, nx, ny, nt, cur)
        done += 1
        counters[C_EXPANSIONS] += 1
        floats[1] = f_pop
        if h_c < floats[0]:
            floats[0] = h_c
            counters[C_BEST_H_KEY] = key
        same = True
        for j in range(6):
            if cur[j] != goal_idx[j]:
                same = False
        if same:
            counters[C_GOAL_KEY] = key
            counters[C_OPEN] = len(heap)
            nodes[key] = (g_c, f_stored, par_c, True)
            return FOUND

        t_c = k_c * dt
        k_n = min(k_c + 1, nt - 1) if time_varying else 0
        for l in range(3):
            pc[l, 0] = x_min + cur[2 * l] * dp
            pc[l, 1] = y_min + cur[2 * l + 1] * dp
            six[l, 0] = pc[l, 0]
            six[l, 1] = pc[l, 1]
        qc00, qc01, qc10, qc11 = q_cd(pc, e0_inv)
        lam_c = signed_lambda1_scalar(qc00, qc01, qc10, qc11)

        # Which presence bumps can matter during this step (box test on the reachable area).
        any_bump = zeta_h > 0.0 and bumps_near(pc, dp, bump_reach, near_bump)
        if any_bump:
            uav_positions(alphas, pc, rc)
        pr_c0 = 0.0
        pr_c1 = 0.0
        pr_c2 = 0.0
        if cost_model == COST_PAPER and any_bump:
            pr_c0 = presence_at(bumps, pc[0, 0], pc[0, 1], t_c)
            pr_c1 = presence_at(bumps, pc[1, 0], pc[1, 1], t_c)
            pr_c2 = presence_at(bumps, pc[2, 0], pc[2, 1], t_c)

        check_zones = successors_need_zone_test(
            pc, zones_xy, zone_offsets, zone_boxes, clearance, dp
        )

        withheld = np.inf
        f_bound = f_pop + band
        for m in range(moves.shape[0]):
            counters[C_GENERATED] += 1
            inside = True
            for l in range(3):
                nxt[2 * l] = cur[2 * l] + moves[m, 2 * l]
                nxt[2 * l + 1] = cur[2 * l + 1] + moves[m, 2 * l + 1]
                if nxt[2 * l] < 0 or nxt[2 * l] >= nx or nxt[2 * l + 1] < 0 or nxt[2 * l + 1] >= ny:
                    inside = False
            if not inside:
                continue
            h_n = heuristic(h_tables, nxt)
            if h_n == np.inf:
                continue  # a leader cannot reach its target from there
            dist = 0.0
            for l in range(3):
                dist += step_len[(moves[m, 2 * l] + 1) * 3 + (moves[m, 2 * l + 1] + 1)]
            g_lo = g_c + zeta_s * dp * dist  # presence cost >= 0
            f_lo = g_lo + h_n
            if f_lo >= f_prune - tol:
                continue  # no cheaper than the known plan, whatever its presence cost
            if f_lo > f_bound:
                # Withheld whatever its presence cost. Its lower bound f_lo is enough to
                # re-queue the parent no later than needed, so it is not validated now.
                withheld = min(withheld, f_lo)
                continue
            key_n = encode(nxt, k_n, nx, ny, nt)
            g_old, _f_old, _par_old, closed_old = nodes.get(key_n, absent)
            if closed_old:
                continue
            if g_lo >= g_old - tol:
                continue  # cannot improve, whatever its presence cost
            counters[C_VALIDATED] += 1
            for l in range(3):
                pn[l, 0] = x_min + nxt[2 * l] * dp
                pn[l, 1] = y_min + nxt[2 * l + 1] * dp
            if not segment_valid(
                qc00,
                qc01,
                qc10,
                qc11,
                lam_c,
                pn,
                e0_inv,
                lambda_min,
                check_zones,
                six,
                zones_xy,
                zone_offsets,
                zone_boxes,
                clearance,
            ):
                continue

            # ---- edge cost (paper notes 7) ---------------------------------------------
            cost = zeta_s * dp * dist
            if any_bump:
                cost += presence_step_cost(
                    pn, rc, pr_c0, pr_c1, pr_c2, t_c, alphas, bumps, cost_model, zeta_h, dt,
                    gl_s, gl_w, gl_beta,
                )  # fmt: skip
            g_n = g_c + cost
            if g_n >= g_old - tol:
                continue
            f_n = g_n + h_n
            if f_n >= f_prune - tol:
                continue
            if f_n > f_bound:
                withheld = min(withheld, f_n)
                continue
            nodes[key_n] = (g_n, f_n, key, False)
            heapq.heappush(heap, (f_n, h_n, key_n))
        if withheld < np.inf:
            nodes[key] = (g_c, withheld, par_c, False)
            heapq.heappush(heap, (withheld, h_c, key))
        else:
            nodes[key] = (g_c, f_stored, par_c, True)
    counters[C_OPEN] = len(heap)
    return RUNNING


@njit(cache=True)
def heap_push(
    heap: list[tuple[float, float, int]], f: float, h: float, key: int
) -> None:  # pragma: no cover
    """Push onto the typed-list heap (the stdlib heapq does not accept numba typed lists)."""
    heapq.heappush(heap, (f, h, int(np.int64(key))))


@njit(cache=True)
def unit_step_cost(
    cur: IntArray,
    nxt: IntArray,
    t_c: float,
    pc: FloatArray,
    pn: FloatArray,
    six: FloatArray,
    rc: FloatArray,
    near_bump: npt.NDArray[np.bool_],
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
) -> float:  # pragma: no cover - compiled
    """The search's edge cost of one move between grid configurations cur -> nxt (6 indices
    each) starting at t_c, or inf when it is not a valid move (a leader moving more than one
    grid step per axis, or failing segment_valid). pc, pn (3, 2), six (6, 2), rc (N, 2),
    near_bump (K,): scratch. The same checks and cost as astar_run's, for paths built
    elsewhere (re-costing a spliced plan; the shape family's search has its own inlined copy
    of this walk: as a call it was 15-40% slower there)."""
    dist = 0.0
    for l in range(3):
        ddx = nxt[2 * l] - cur[2 * l]
        ddy = nxt[2 * l + 1] - cur[2 * l + 1]
        if abs(ddx) > 1 or abs(ddy) > 1:
            return np.inf
        if ddx != 0 and ddy != 0:
            dist += SQRT2
        elif ddx != 0 or ddy != 0:
            dist += 1.0
        pc[l, 0] = x_min + cur[2 * l] * dp
        pc[l, 1] = y_min + cur[2 * l + 1] * dp
        six[l, 0] = pc[l, 0]
        six[l, 1] = pc[l, 1]
        pn[l, 0] = x_min + nxt[2 * l] * dp
        pn[l, 1] = y_min + nxt[2 * l + 1] * dp
    qc00, qc01, qc10, qc11 = q_cd(pc, e0_inv)
    lam_c = signed_lambda1_scalar(qc00, qc01, qc10, qc11)
    check_zones = successors_need_zone_test(pc, zones_xy, zone_offsets, zone_boxes, clearance, dp)
    if not segment_valid(
        qc00, qc01, qc10, qc11, lam_c, pn, e0_inv, lambda_min, check_zones, six, zones_xy,
        zone_offsets, zone_boxes, clearance,
    ):  # fmt: skip
        return np.inf
    cost = zeta_s * dp * dist
    if zeta_h > 0.0 and bumps_near(pc, dp, bump_reach, near_bump):
        pr0 = 0.0
        pr1 = 0.0
        pr2 = 0.0
        if cost_model == COST_PAPER:
            pr0 = presence_at(bumps, pc[0, 0], pc[0, 1], t_c)
            pr1 = presence_at(bumps, pc[1, 0], pc[1, 1], t_c)
            pr2 = presence_at(bumps, pc[2, 0], pc[2, 1], t_c)
        else:
            uav_positions(alphas, pc, rc)
        cost += presence_step_cost(
            pn, rc, pr0, pr1, pr2, t_c, alphas, bumps, cost_model, zeta_h, dt, gl_s, gl_w,
            gl_beta,
        )  # fmt: skip
    return cost


@njit(cache=True)
def path_step_costs(
    configs: IntArray,
    k0: int,
    time_varying: bool,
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
    out_cost: FloatArray,
) -> int:  # pragma: no cover - compiled
    """The search's edge cost of every step of a path of grid configurations (K + 1, 6),
    its first at step index k0 (the time of a moving presence field): out_cost[k] for step
    k -> k + 1 (unit_step_cost). Returns the index of the first step that is not a valid
    move of the search, or -1."""
    pc = np.empty((3, 2))
    pn = np.empty((3, 2))
    six = np.empty((6, 2))
    rc = np.empty((alphas.shape[0], 2))
    near_bump = np.zeros(bumps.shape[0], dtype=np.bool_)
    for k in range(configs.shape[0] - 1):
        t_c = (k0 + k) * dt if time_varying else 0.0
        cost = unit_step_cost(
            configs[k], configs[k + 1], t_c, pc, pn, six, rc, near_bump, x_min, y_min, dp,
            e0_inv, alphas, lambda_min, zones_xy, zone_offsets, zone_boxes, clearance, bumps,
            bump_reach, cost_model, zeta_s, zeta_h, dt, gl_s, gl_w, gl_beta,
        )  # fmt: skip
        if cost == np.inf:
            return k
        out_cost[k] = cost
    return -1
