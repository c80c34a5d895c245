"""The vehicle's geofence: the polygons uploaded with the fence protocol, and the two tests on them.

A fence (`fleet_wire.mission_items.FenceSpec`, uploaded with mission_type FENCE) is horizontal
polygons in the paper frame (x east, y north, metres from home), each a prism over every
altitude: the vehicle must stay inside every inclusion polygon (the motion space) and outside
every exclusion polygon (the no-fly zones).

- `Geofence.path_violation(points)`: where a polyline of straight segments (a leader's
  waypoint path) first enters an exclusion polygon (touching its boundary counts) or leaves
  an inclusion polygon (its boundary is inside). Exact, with shapely; outside the hot path
  (mission and fence upload).
- `Geofence.breach(x_desired, y_desired, x_actual, y_actual)`: the index of a polygon the
  desired point (a predicted desired position) or the actual point (the vehicle's measured
  position) violates, or -1. Called by the autopilot every guidance period (50 Hz per
  vehicle), so it is plain floats: a bounding-box test first (exact for axis-aligned
  rectangles, the usual motion space), the even-odd crossing test only inside the box. The
  actual position may be up to `inclusion_tolerance_m` outside an inclusion polygon (the
  motion space bounds desired positions; tracking deviates from them), and is tested
  against exclusion polygons as they are (no tolerance: the zone is where no vehicle may be).
- `Geofence.exclusion_breach(x, y)`: the index of an exclusion polygon containing the point,
  or -1 (the autopilot's prediction from the measured motion: a vehicle pushed off its path).

Points exactly on an exclusion polygon's boundary may count either way in `breach` (the
crossing test's half-open edges); the planner keeps every desired position epsilon + delta
clear of the zones, far from that ambiguity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fleet_wire.mission_items import FencePolygon, FenceSpec
from vehicle.errors import VehicleConfigError

if TYPE_CHECKING:  # shapely is imported when a fence is built (vehicle start-up stays lean)
    import shapely

Xy = tuple[float, float]


@dataclass(frozen=True)
class FenceViolation:
    """Where a path violates the fence.

    segment: index k of the offending point or segment (segment k ends at point k; 0 for the
    first point itself); polygon: index of the fence polygon in `FenceSpec.polygons`;
    point_enu_m: the first violating point (x east, y north, m); reason: one line for
    STATUSTEXT.
    """

    segment: int
    polygon: int
    point_enu_m: Xy
    reason: str


class _FastPolygon:
    """One polygon for the hot test: bounding box, rectangle flag and edge list."""

    __slots__ = ("edges", "is_rectangle", "xmax", "xmin", "ymax", "ymin")

    def __init__(self, vertices: Sequence[Xy]) -> None:
        xs = [v[0] for v in vertices]
        ys = [v[1] for v in vertices]
        self.xmin, self.xmax = min(xs), max(xs)
        self.ymin, self.ymax = min(ys), max(ys)
        n = len(vertices)
        # (x1, y1, x2, y2) of every edge, closing the ring.
        self.edges = tuple(
            (vertices[k][0], vertices[k][1], vertices[(k + 1) % n][0], vertices[(k + 1) % n][1])
            for k in range(n)
        )
        self.is_rectangle = _axis_aligned_rectangle(vertices)

    def contains(self, x: float, y: float) -> bool:
        """Even-odd point-in-polygon (inside the bounding box first)."""
        if not (self.xmin <= x <= self.xmax and self.ymin <= y <= self.ymax):
            return False
        return self.is_rectangle or _crossing(self.edges, x, y)

    def check_row(self, index: int, inclusion: bool) -> _Check:
        """The polygon's row of the hot test's table."""
        edges = None if self.is_rectangle else self.edges
        return (index, inclusion, self.xmin, self.xmax, self.ymin, self.ymax, edges)


_Edges = tuple[tuple[float, float, float, float], ...]
_Check = tuple[int, bool, float, float, float, float, _Edges | None]


def _crossing(edges: _Edges, x: float, y: float) -> bool:
    """Even-odd crossing test of (x, y) against a closed ring of edges (x1, y1, x2, y2)."""
    inside = False
    for x1, y1, x2, y2 in edges:
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _axis_aligned_rectangle(vertices: Sequence[Xy]) -> bool:
    """Four vertices whose every edge is horizontal or vertical and which span a box."""
    if len(vertices) != 4:
        return False
    xs = {v[0] for v in vertices}
    ys = {v[1] for v in vertices}
    if len(xs) != 2 or len(ys) != 2:
        return False
    for k in range(4):
        a, b = vertices[k], vertices[(k + 1) % 4]
        if a[0] != b[0] and a[1] != b[1]:
            return False
    return True


def _fmt(point: Xy) -> str:
    return f"({point[0]:.2f}, {point[1]:.2f})"


class Geofence:
    """A vehicle's fence, ready for both tests (see the module docstring).

    spec: the uploaded fence; inclusion_tolerance_m: how far (m) the actual position may be
    outside an inclusion polygon before it is a breach (>= 0). Raises VehicleConfigError for
    a polygon shapely cannot make valid area of (e.g. all vertices on one line).
    """

    def __init__(self, spec: FenceSpec, inclusion_tolerance_m: float = 0.0) -> None:
        if not (math.isfinite(inclusion_tolerance_m) and inclusion_tolerance_m >= 0.0):
            raise VehicleConfigError(
                "fence_inclusion_tolerance_m", inclusion_tolerance_m, "must be finite and >= 0"
            )
        import shapely
        from shapely.geometry import Polygon

        self.spec = spec
        self.inclusion_tolerance_m = float(inclusion_tolerance_m)
        self._shapes: list[shapely.Geometry] = []
        for k, polygon in enumerate(spec.polygons):
            shape = Polygon(polygon.vertices_enu_m)
            if not shape.is_valid:
                shape = shapely.make_valid(shape)
            if shape.area <= 0.0:
                raise VehicleConfigError(
                    f"fence polygon {k}", polygon.vertices_enu_m, "encloses no area"
                )
            self._shapes.append(shape)
        # The hot test's tables, one row per polygon: (index, inclusion, xmin, xmax, ymin,
        # ymax, edges or None for an axis-aligned rectangle, where the box is the test).
        desired: list[_Check] = []
        actual: list[_Check] = []
        for k, polygon in enumerate(spec.polygons):
            fast = _FastPolygon(polygon.vertices_enu_m)
            desired.append(fast.check_row(k, polygon.inclusion))
            if polygon.inclusion and self.inclusion_tolerance_m > 0.0:
                grown = _grown(self._shapes[k], polygon, self.inclusion_tolerance_m)
                actual.append(grown.check_row(k, True))
            else:
                actual.append(fast.check_row(k, polygon.inclusion))
        self._desired: tuple[_Check, ...] = tuple(desired)
        self._actual: tuple[_Check, ...] = tuple(actual)

    @property
    def polygons(self) -> tuple[FencePolygon, ...]:
        """The fence's polygons, in upload order."""
        return self.spec.polygons

    def describe(self, polygon: int) -> str:
        """'exclusion polygon 1' / 'inclusion polygon 0' (index in the upload order)."""
        kind = "inclusion" if self.spec.polygons[polygon].inclusion else "exclusion"
        return f"{kind} polygon {polygon}"

    # --- the hot test ----------------------------------------------------------------------

    def breach(self, x_desired: float, y_desired: float, x_actual: float, y_actual: float) -> int:
        """Index of the first polygon the desired or the actual point violates, else -1.

        The desired point is tested exactly; the actual point with the inclusion tolerance.
        The desired point's violation is reported first (`desired_breach` tells which).
        Inline bounding-box tests (hot path: about 1 us for a few polygons).
        """
        x, y = x_desired, y_desired
        for k, inclusion, xmin, xmax, ymin, ymax, edges in self._desired:
            if xmin <= x <= xmax and ymin <= y <= ymax:
                if (edges is None or _crossing(edges, x, y)) is not inclusion:
                    return k
            elif inclusion:
                return k
        x, y = x_actual, y_actual
        for k, inclusion, xmin, xmax, ymin, ymax, edges in self._actual:
            if xmin <= x <= xmax and ymin <= y <= ymax:
                if (edges is None or _crossing(edges, x, y)) is not inclusion:
                    return k
            elif inclusion:
                return k
        return -1

    def exclusion_breach(self, x: float, y: float) -> int:
        """Index of the first exclusion polygon (no-fly zone) containing the point, else -1
        (the autopilot's test of the position its measured motion predicts)."""
        for k, inclusion, xmin, xmax, ymin, ymax, edges in self._actual:
            if (
                not inclusion
                and xmin <= x <= xmax
                and ymin <= y <= ymax
                and (edges is None or _crossing(edges, x, y))
            ):
                return k
        return -1

    def desired_breach(self, x: float, y: float) -> int:
        """Index of the first polygon a desired point violates, else -1 (exact)."""
        for k, inclusion, xmin, xmax, ymin, ymax, edges in self._desired:
            inside = xmin <= x <= xmax and ymin <= y <= ymax
            if inside and edges is not None:
                inside = _crossing(edges, x, y)
            if inside is not inclusion:
                return k
        return -1

    # --- paths (outside the hot path) -------------------------------------------------------

    def path_violation(self, points: Sequence[Xy]) -> FenceViolation | None:
        """The first place where the straight segments through `points` violate the fence.

        Point 0 itself is tested first, then segment k (from point k - 1 to point k) for
        k = 1, 2, ...; within a segment, the violating point nearest its start is reported.
        """
        from shapely.geometry import LineString, Point

        for k in range(len(points)):
            a = points[k - 1] if k > 0 else points[0]
            b = points[k]
            path = Point(b) if a == b else LineString([a, b])
            for index, shape in enumerate(self._shapes):
                inclusion = self.spec.polygons[index].inclusion
                if inclusion:
                    if shape.covers(path):
                        continue
                    outside = path.difference(shape)
                    where = _nearest_point(outside, a)
                    what = "leaves"
                else:
                    if not shape.intersects(path):
                        continue
                    where = _nearest_point(path.intersection(shape), a)
                    what = "enters"
                if k == 0 or a == b:
                    text = (
                        f"waypoint {k} at {_fmt(b)} is outside"
                        if inclusion
                        else (f"waypoint {k} at {_fmt(b)} is inside")
                    )
                    reason = f"{text} fence {self.describe(index)}"
                else:
                    reason = (
                        f"path from waypoint {k - 1} {_fmt(a)} to {k} {_fmt(b)} {what} "
                        f"fence {self.describe(index)} at {_fmt(where)}"
                    )
                return FenceViolation(k, index, where, reason)
        return None


def _grown(shape: shapely.Geometry, polygon: FencePolygon, margin_m: float) -> _FastPolygon:
    """The inclusion polygon grown outwards by margin_m (mitred corners: a rectangle stays a
    rectangle), as a hot-path polygon."""
    from shapely.geometry import Polygon

    grown = shape.buffer(margin_m, join_style="mitre", mitre_limit=10.0)
    if not isinstance(grown, Polygon):  # pragma: no cover - growing a valid area stays one
        grown = grown.convex_hull
    coords = [(float(x), float(y)) for x, y in list(grown.exterior.coords)[:-1]]
    return _FastPolygon(coords)


def _nearest_point(geometry: shapely.Geometry, origin: Xy) -> Xy:
    """The coordinate of `geometry` nearest `origin` (where a segment first violates)."""
    import shapely

    coords = shapely.get_coordinates(geometry)
    if len(coords) == 0:  # pragma: no cover - only called on a non-empty violation
        return origin
    best = min(coords, key=lambda c: (c[0] - origin[0]) ** 2 + (c[1] - origin[1]) ** 2)
    return (float(best[0]), float(best[1]))
