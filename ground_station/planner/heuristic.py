"""Admissible, consistent A* heuristic: per-leader 2-D cost-to-go tables (paper notes 8).

Relaxation: drop the coupling between the leaders (the lambda_min and swept-hull constraints)
and every follower's share of the cost. What is left separates per leader: leader l walks the
8-connected grid from its position to its target, never standing within epsilon + delta of a
no-fly zone (no valid configuration has a leader there), paying zeta_s * step length plus,
for a time-invariant presence field, its *own* part of the presence cost on that step (the
exposure model's leader term, or the paper model's |delta Pr| of that leader). One Dijkstra
from each target gives H_l; h = sum_l H_l is a lower bound of the true cost-to-go because
every real move of the formation costs at least the sum of the leaders' relaxed step costs,
and it is consistent because each H_l satisfies the triangle inequality on every grid step
("stay" costs >= 0). With zeta_h = 0 and no zones it is zeta_s * sum_l octile distance.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ground_station.geometry import hull_zone_distance
from ground_station.presence import presence_at

FloatArray = npt.NDArray[np.float64]

NEIGHBOURS = ((1, 0), (0, 1), (1, 1), (1, -1))  # each undirected edge once


def blocked_points(
    xs_m: FloatArray, ys_m: FloatArray, zones: tuple[FloatArray, ...], clearance_m: float
) -> npt.NDArray[np.bool_]:
    """(nx, ny) mask of grid points closer than clearance_m to a zone."""
    mask = np.zeros((xs_m.size, ys_m.size), dtype=bool)
    point = np.empty((1, 2))
    for zone in zones:
        z = np.ascontiguousarray(zone, dtype=np.float64)
        x_lo, x_hi = z[:, 0].min() - clearance_m, z[:, 0].max() + clearance_m
        y_lo, y_hi = z[:, 1].min() - clearance_m, z[:, 1].max() + clearance_m
        for i in np.nonzero((xs_m > x_lo) & (xs_m < x_hi))[0]:
            for j in np.nonzero((ys_m > y_lo) & (ys_m < y_hi))[0]:
                point[0, 0], point[0, 1] = xs_m[i], ys_m[j]
                if hull_zone_distance(point, z) < clearance_m:
                    mask[i, j] = True
    return mask


def leader_step_costs(
    xa: FloatArray,
    ya: FloatArray,
    xb: FloatArray,
    yb: FloatArray,
    length_m: float,
    *,
    zeta_s: float,
    zeta_h: float,
    cost_model: str,
    bumps: FloatArray,
    time_varying: bool,
    dt_s: float,
    gl_s: FloatArray,
    gl_w: FloatArray,
    gl_beta: FloatArray,
) -> FloatArray:
    """Relaxed cost of one leader stepping a -> b (arrays of steps of one length)."""
    cost = np.full(xa.shape, zeta_s * length_m)
    if zeta_h <= 0.0 or time_varying or bumps.shape[0] == 0:
        return cost
    if cost_model == "exposure":
        for s, w, beta in zip(gl_s, gl_w, gl_beta, strict=True):
            del s
            xq = (1.0 - beta) * xa + beta * xb
            yq = (1.0 - beta) * ya + beta * yb
            pr = np.array([presence_at(bumps, x, y, 0.0) for x, y in zip(xq, yq, strict=True)])
            cost += zeta_h * dt_s * w * pr
    else:
        pa = np.array([presence_at(bumps, x, y, 0.0) for x, y in zip(xa, ya, strict=True)])
        pb = np.array([presence_at(bumps, x, y, 0.0) for x, y in zip(xb, yb, strict=True)])
        cost += zeta_h * np.abs(pb - pa)
    return cost


def leader_cost_to_go(
    xs_m: FloatArray,
    ys_m: FloatArray,
    blocked: npt.NDArray[np.bool_],
    goals_idx: list[tuple[int, int]],
    **step_kwargs: object,
) -> FloatArray:
    """(3, nx, ny) tables H_l: relaxed cost from every grid point to leader l's target."""
    nx, ny = xs_m.size, ys_m.size
    node = np.arange(nx * ny).reshape(nx, ny)
    rows: list[npt.NDArray[np.int64]] = []
    cols: list[npt.NDArray[np.int64]] = []
    weights: list[FloatArray] = []
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    for di, dj in NEIGHBOURS:
        ia, ja = gx.ravel(), gy.ravel()
        ib, jb = ia + di, ja + dj
        ok = (ib >= 0) & (ib < nx) & (jb >= 0) & (jb < ny)
        ia, ja, ib, jb = ia[ok], ja[ok], ib[ok], jb[ok]
        ok = ~blocked[ia, ja] & ~blocked[ib, jb]
        ia, ja, ib, jb = ia[ok], ja[ok], ib[ok], jb[ok]
        dp = float(xs_m[1] - xs_m[0]) if nx > 1 else float(ys_m[1] - ys_m[0])
        length = dp * (np.sqrt(2.0) if di and dj else 1.0)
        w = leader_step_costs(
            xs_m[ia],
            ys_m[ja],
            xs_m[ib],
            ys_m[jb],
            length,
            **step_kwargs,  # type: ignore[arg-type]
        )
        rows.append(node[ia, ja])
        cols.append(node[ib, jb])
        weights.append(w)
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nx * ny, nx * ny),
    ).tocsr()
    goals = [int(node[i, j]) for i, j in goals_idx]
    dist = dijkstra(graph, directed=False, indices=goals)
    return np.ascontiguousarray(np.asarray(dist, dtype=np.float64).reshape(3, nx, ny))


def follower_exposure_lower_bound(
    xs_m: FloatArray,
    ys_m: FloatArray,
    zones: tuple[FloatArray, ...],
    clearance_m: float,
    alphas: FloatArray,
    leaders_start_xy_m: FloatArray,
    leaders_goal_xy_m: FloatArray,
    bumps: FloatArray,
    *,
    zeta_h: float,
    dt_s: float,
) -> float:
    """A lower bound of the followers' exposure cost over any valid plan (exposure model).

    The search's heuristic drops the followers' share of the cost; for the anytime bound this
    adds it back, one follower at a time (each is relaxed apart from the others). A follower
    with weights alpha_i >= 0 (inside the leaders' triangle) moves at most one grid step dp
    per axis per step, so its nearest grid node walks the 8-connected grid (rounding is
    monotone); its segment of each step lies in the box of half-width 1.5 dp about that node,
    so the step costs at least zeta_h dt times the least presence in the box (each bump at
    its farthest corner, from either end of its path, as it is radially decreasing). The
    node's cell must hold a point epsilon + delta from every zone and inside the bounds (the
    follower is inside the leaders' hull, which clears the zones: `_follower_blocked`). A
    Dijkstra from every follower's target then bounds its cost to go; the sum over the
    followers is the bound (the leaders' own exposure is in h).
    """
    n_leaders = 3
    followers = [i for i in range(n_leaders, alphas.shape[0]) if np.all(alphas[i] >= -1e-12)]
    if not followers or bumps.shape[0] == 0 or zeta_h <= 0.0:
        return 0.0
    dp = float(xs_m[1] - xs_m[0])
    nx, ny = xs_m.size, ys_m.size
    gx, gy = np.meshgrid(xs_m, ys_m, indexing="ij")
    floor = np.zeros((nx, ny))
    r = 1.5 * dp
    for k in range(bumps.shape[0]):
        peak, x0, y0, vx, vy, sigma, cutoff, t0, t1 = bumps[k]
        d_max = np.zeros((nx, ny))
        for cx, cy in ((x0, y0), (x0 + vx * (t1 - t0), y0 + vy * (t1 - t0))):
            for sx in (-r, r):
                for sy in (-r, r):
                    d_max = np.maximum(d_max, np.hypot(gx + sx - cx, gy + sy - cy))
        s2 = (d_max / sigma) ** 2
        cut = np.exp(-0.5 * cutoff**2)
        floor += np.where(s2 < cutoff**2, peak * (np.exp(-0.5 * s2) - cut) / (1.0 - cut), 0.0)
    step_cost = zeta_h * dt_s * np.minimum(floor, 1.0)
    blocked = _follower_blocked(xs_m, ys_m, zones, clearance_m)
    node = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    eps = 1e-9  # scipy's sparse graphs drop zero weights: every edge gets eps, removed below
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            ia, ja = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
            ib, jb = ia + di, ja + dj
            ok = (ib >= 0) & (ib < nx) & (jb >= 0) & (jb < ny)
            ia, ja, ib, jb = ia[ok], ja[ok], ib[ok], jb[ok]
            ok = ~blocked[ia, ja] & ~blocked[ib, jb]
            ia, ja, ib, jb = ia[ok], ja[ok], ib[ok], jb[ok]
            rows.append(node[ia, ja])
            cols.append(node[ib, jb])
            weights.append(step_cost[ia, ja] + eps)  # a step from a pays a's floor
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nx * ny, nx * ny),
    ).tocsr()
    starts = alphas[followers] @ leaders_start_xy_m
    goals = alphas[followers] @ leaders_goal_xy_m

    def nearest(xy: FloatArray) -> npt.NDArray[np.int64]:
        i = np.clip(np.rint((xy[:, 0] - xs_m[0]) / dp), 0, nx - 1).astype(np.int64)
        j = np.clip(np.rint((xy[:, 1] - ys_m[0]) / dp), 0, ny - 1).astype(np.int64)
        return np.asarray(node[i, j], dtype=np.int64)

    start_nodes, goal_nodes = nearest(starts), nearest(goals)
    # distances to each target: Dijkstra from it on the reversed graph
    dist = dijkstra(graph.T.tocsr(), directed=True, indices=goal_nodes)
    to_go = dist[np.arange(len(followers)), start_nodes]
    to_go = np.where(np.isfinite(to_go), to_go, 0.0)  # walled in: no claim (no bound)
    return float(np.maximum(to_go - eps * nx * ny, 0.0).sum())


def _follower_blocked(
    xs_m: FloatArray, ys_m: FloatArray, zones: tuple[FloatArray, ...], clearance_m: float
) -> npt.NDArray[np.bool_]:
    """(nx, ny) grid points that cannot be a follower's nearest node: every point of the
    node's cell (half-width dp / 2, clipped to the grid's bounds, where the leaders' hull and
    so every follower stays) is closer than clearance_m to the no-fly zones."""
    nx, ny = xs_m.size, ys_m.size
    if not zones:
        return np.zeros((nx, ny), dtype=bool)
    half = 0.5 * float(xs_m[1] - xs_m[0])
    gx, gy = np.meshgrid(xs_m, ys_m, indexing="ij")
    x0 = np.maximum(gx - half, xs_m[0])
    x1 = np.minimum(gx + half, xs_m[-1])
    y0 = np.maximum(gy - half, ys_m[0])
    y1 = np.minimum(gy + half, ys_m[-1])
    cells = shapely.box(x0.ravel(), y0.ravel(), x1.ravel(), y1.ravel())
    keep_out = shapely.union_all([shapely.Polygon(z).buffer(clearance_m) for z in zones])
    return np.asarray(shapely.covers(keep_out, cells).reshape(nx, ny), dtype=bool)
