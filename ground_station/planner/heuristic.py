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

from dataclasses import dataclass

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


def grid_edges(
    blocked: npt.NDArray[np.bool_], di: int, dj: int
) -> tuple[npt.NDArray[np.int64], ...]:
    """(ia, ja, ib, jb): every grid step (ia, ja) -> (ib, jb) = (ia + di, ja + dj) inside the
    (nx, ny) grid of the mask with neither end blocked, in row-major order of the start."""
    nx, ny = blocked.shape
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ia, ja = gx.ravel(), gy.ravel()
    ib, jb = ia + di, ja + dj
    ok = (ib >= 0) & (ib < nx) & (jb >= 0) & (jb < ny)
    ia, ja, ib, jb = ia[ok], ja[ok], ib[ok], jb[ok]
    ok = ~blocked[ia, ja] & ~blocked[ib, jb]
    return ia[ok], ja[ok], ib[ok], jb[ok]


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
    for di, dj in NEIGHBOURS:
        ia, ja, ib, jb = grid_edges(blocked, di, dj)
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


def nearest_node(
    xy_m: FloatArray, x0_m: float, y0_m: float, dp_m: float, nx: int, ny: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(i, j) grid indices of the nearest node of each point (N, 2), by floor(x / dp + 1/2):
    rounding half up, monotone, so a point that moves at most dp per axis moves its node at
    most one step (numpy's round-half-even can jump two), clipped to the grid."""
    i = np.clip(np.floor((xy_m[:, 0] - x0_m) / dp_m + 0.5), 0, nx - 1).astype(np.int64)
    j = np.clip(np.floor((xy_m[:, 1] - y0_m) / dp_m + 0.5), 0, ny - 1).astype(np.int64)
    return i, j


@dataclass(frozen=True)
class FollowersToGo:
    """rows: (n_f,) the followers' rows of the alpha matrix; tables: (n_f, nx, ny) each one's
    relaxed exposure cost to go from every grid node (inf: walled in); x0_m, y0_m, dp_m: the
    grid's first node and spacing."""

    rows: npt.NDArray[np.int64]
    tables: FloatArray
    x0_m: float
    y0_m: float
    dp_m: float

    def at(self, alphas: FloatArray, leaders_xy_m: FloatArray) -> FloatArray:
        """(n_f,) each follower's cost to go from its nearest node, for leaders (3, 2)."""
        nx, ny = self.tables.shape[1:]
        xy = alphas[self.rows] @ leaders_xy_m
        i, j = nearest_node(xy, self.x0_m, self.y0_m, self.dp_m, nx, ny)
        return np.asarray(self.tables[np.arange(self.rows.size), i, j], dtype=np.float64)

    def lower_bound(self, alphas: FloatArray, leaders_xy_m: FloatArray) -> float:
        """The followers' exposure every plan from the leaders (3, 2) pays at least: the sum
        of `at` (a walled-in follower counts 0: no claim)."""
        to_go = self.at(alphas, leaders_xy_m)
        return float(np.where(np.isfinite(to_go), to_go, 0.0).sum())


def follower_cost_to_go(
    xs_m: FloatArray,
    ys_m: FloatArray,
    zones: tuple[FloatArray, ...],
    clearance_m: float,
    alphas: FloatArray,
    leaders_goal_xy_m: FloatArray,
    bumps: FloatArray,
    *,
    zeta_h: float,
    dt_s: float,
    gl_w: FloatArray,
    gl_beta: FloatArray,
) -> FollowersToGo:
    """Each follower's relaxed exposure cost to go (FollowersToGo; none without followers
    inside the triangle or without presence).

    The search's heuristic drops the followers' share of the cost; for the anytime bound this
    adds it back, one follower at a time (each is relaxed apart from the others). A follower
    with weights alpha_i >= 0 (inside the leaders' triangle) moves at most one grid step dp
    per axis per step, so its nearest grid node walks the 8-connected grid (`nearest_node`:
    rounding half up is monotone). A step's exposure is zeta_h dt sum_q w_q Pr at three
    Gauss-Legendre points at beta(s_q) of the way (kernel.GL_S, GL_BETA): the first within
    beta(s_1) dp of the step's start, so within dp (1/2 + beta(s_1)) of its node per axis, the
    last as close to its end, the middle one within dp / 2 of the middle of the two nodes;
    each point costs at least the least presence in its box (`presence_floor`). The node's
    cell must hold a point epsilon + delta from every zone and inside the bounds (the
    follower is inside the leaders' hull, which clears the zones: `_follower_blocked`). A
    Dijkstra from every follower's target then bounds its cost to go from any node (inf:
    walled in, 0 for a follower with a negative weight, which this does not bound); the sum
    over the followers from their start is the bound (the leaders' own exposure is in h).
    """
    n_leaders = 3
    followers = [i for i in range(n_leaders, alphas.shape[0]) if np.all(alphas[i] >= -1e-12)]
    dp = float(xs_m[1] - xs_m[0])
    nx, ny = xs_m.size, ys_m.size
    x0, y0 = float(xs_m[0]), float(ys_m[0])
    if not followers or bumps.shape[0] == 0 or zeta_h <= 0.0:
        return FollowersToGo(np.zeros(0, dtype=np.int64), np.zeros((0, nx, ny)), x0, y0, dp)
    gx, gy = np.meshgrid(xs_m, ys_m, indexing="ij")
    # Gauss-Legendre nodes of the step's exposure (kernel.GL_S): at beta(s) of the way, so the
    # first and last lie within beta(s_1) dp of the step's ends, the middle one at its middle.
    w_end, w_mid = float(gl_w[0]), float(gl_w[1])
    end_half_m = dp * (0.5 + float(gl_beta[0]))
    node_floor = presence_floor(gx, gy, end_half_m, bumps)
    hx, hy = np.meshgrid(
        xs_m[0] + 0.5 * dp * np.arange(2 * nx - 1),
        ys_m[0] + 0.5 * dp * np.arange(2 * ny - 1),
        indexing="ij",
    )
    mid_floor = presence_floor(hx, hy, 0.5 * dp, bumps)
    blocked = _follower_blocked(xs_m, ys_m, zones, clearance_m)
    node = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    eps = 1e-9  # scipy's sparse graphs drop zero weights: every edge gets eps, removed below
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            ia, ja, ib, jb = grid_edges(blocked, di, dj)
            rows.append(node[ia, ja])
            cols.append(node[ib, jb])
            presence = (
                w_end * node_floor[ia, ja]
                + w_mid * mid_floor[ia + ib, ja + jb]
                + w_end * node_floor[ib, jb]
            )
            weights.append(zeta_h * dt_s * presence + eps)
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nx * ny, nx * ny),
    ).tocsr()
    i, j = nearest_node(alphas[followers] @ leaders_goal_xy_m, x0, y0, dp, nx, ny)
    # distances to each target: Dijkstra from it on the reversed graph
    dist = dijkstra(graph.T.tocsr(), directed=True, indices=node[i, j])
    dist = np.maximum(dist - eps * nx * ny, 0.0)  # the eps of at most nx * ny edges
    tables = dist.reshape(len(followers), nx, ny)
    return FollowersToGo(np.array(followers, dtype=np.int64), tables, x0, y0, dp)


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


def presence_floor(
    x_m: FloatArray, y_m: FloatArray, half_width_m: float, bumps: FloatArray
) -> FloatArray:
    """A lower bound of Pr over the boxes of half-width half_width_m about (x_m, y_m), at any
    time: each bump is radially decreasing, so it is least at the box corner farthest from
    its centre, and its centre moves on a segment, farthest at one of its ends (distance to
    a segment is convex); the sum is capped at 1 as presence_at does."""
    floor = np.zeros(np.shape(x_m))
    h = half_width_m
    for peak, x0, y0, vx, vy, sigma, cutoff, t0, t1 in bumps:
        d_max = np.zeros(np.shape(x_m))
        for cx, cy in ((x0, y0), (x0 + vx * (t1 - t0), y0 + vy * (t1 - t0))):
            for sx in (-h, h):
                for sy in (-h, h):
                    d_max = np.maximum(d_max, np.hypot(x_m + sx - cx, y_m + sy - cy))
        s2 = (d_max / sigma) ** 2
        cut = np.exp(-0.5 * cutoff**2)
        floor += np.where(s2 < cutoff**2, peak * (np.exp(-0.5 * s2) - cut) / (1.0 - cut), 0.0)
    return np.asarray(np.minimum(floor, 1.0), dtype=np.float64)
