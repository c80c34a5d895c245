"""No-fly-zone clearance of the formation (paper notes 4), planar, metres.

Every UAV lies in its leading triangle, and every triangle of a segment (common beta) lies in
the convex hull of the segment's start and end triangles. So "the hull of the six vertices is
at least epsilon + delta away from every zone" is a sufficient test that no UAV, follower or
leader, comes within epsilon + delta of a zone anywhere along the segment.

A zone is a convex polygon, vertices (m, 2) in counter-clockwise order. The distance between
the hull of k points and a zone is 0 when they intersect (decided by separating axes: the zone's
edge normals and the normals of every pair of points, a superset of the hull's edges) and
otherwise the smallest vertex-to-edge distance between the two.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

FloatArray = npt.NDArray[np.float64]


@njit(cache=True)
def _point_segment_distance(
    px: float, py: float, ax: float, ay: float, bx: float, by: float
) -> float:  # pragma: no cover - compiled
    abx = bx - ax
    aby = by - ay
    den = abx * abx + aby * aby
    t = 0.0
    if den > 0.0:
        t = ((px - ax) * abx + (py - ay) * aby) / den
        t = min(1.0, max(0.0, t))
    dx = px - (ax + t * abx)
    dy = py - (ay + t * aby)
    return float(np.sqrt(dx * dx + dy * dy))


@njit(cache=True)
def _separated_on_axis(
    points: FloatArray, zone: FloatArray, nx: float, ny: float
) -> bool:  # pragma: no cover
    if nx == 0.0 and ny == 0.0:
        return False
    pmin = np.inf
    pmax = -np.inf
    for i in range(points.shape[0]):
        s = points[i, 0] * nx + points[i, 1] * ny
        pmin = min(pmin, s)
        pmax = max(pmax, s)
    zmin = np.inf
    zmax = -np.inf
    for j in range(zone.shape[0]):
        s = zone[j, 0] * nx + zone[j, 1] * ny
        zmin = min(zmin, s)
        zmax = max(zmax, s)
    return pmax < zmin or zmax < pmin


@njit(cache=True)
def hull_zone_distance(points: FloatArray, zone: FloatArray) -> float:  # pragma: no cover
    """Distance (m) between the convex hull of `points` (k, 2) and the convex `zone` (m, 2)."""
    k = points.shape[0]
    m = zone.shape[0]
    intersect = True
    for j in range(m):
        jn = (j + 1) % m
        ex = zone[jn, 0] - zone[j, 0]
        ey = zone[jn, 1] - zone[j, 1]
        if _separated_on_axis(points, zone, -ey, ex):
            intersect = False
            break
    if intersect:
        for a in range(k):
            for b in range(a + 1, k):
                ex = points[b, 0] - points[a, 0]
                ey = points[b, 1] - points[a, 1]
                if _separated_on_axis(points, zone, -ey, ex):
                    intersect = False
                    break
            if not intersect:
                break
    if intersect:
        return 0.0
    best = np.inf
    for i in range(k):
        for j in range(m):
            jn = (j + 1) % m
            d = _point_segment_distance(
                points[i, 0], points[i, 1], zone[j, 0], zone[j, 1], zone[jn, 0], zone[jn, 1]
            )
            best = min(best, d)
    for j in range(m):
        for a in range(k):
            for b in range(a + 1, k):
                d = _point_segment_distance(
                    zone[j, 0], zone[j, 1], points[a, 0], points[a, 1], points[b, 0], points[b, 1]
                )
                best = min(best, d)
        if k == 1:
            best = min(
                best,
                float(np.sqrt((zone[j, 0] - points[0, 0]) ** 2 + (zone[j, 1] - points[0, 1]) ** 2)),
            )
    return float(best)


def hull_zones_clearance_m(points_xy_m: FloatArray, zones: tuple[FloatArray, ...]) -> float:
    """Smallest distance (m) from the hull of the points to any zone; +inf with no zones."""
    pts = np.ascontiguousarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    best = float("inf")
    for zone in zones:
        best = min(best, float(hull_zone_distance(pts, np.ascontiguousarray(zone, np.float64))))
    return best


def segment_clearance_m(
    triangle_start_xy_m: FloatArray, triangle_end_xy_m: FloatArray, zones: tuple[FloatArray, ...]
) -> float:
    """Clearance (m) of the swept formation of one segment: hull of the 6 vertices to the zones."""
    six = np.vstack([np.asarray(triangle_start_xy_m), np.asarray(triangle_end_xy_m)])
    return hull_zones_clearance_m(six, zones)
