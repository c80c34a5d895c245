"""Proof of infeasibility before the search: the formation must fit through the passages.

A necessary condition that every valid plan meets, tested in a fraction of a second, so that an
instance the formation cannot fly is refused with the blocking constraint named instead of
running until a limit (issue 14, point 2).

The argument (every step the search accepts meets it, so every plan does):
  * The leader triangle at any instant of a step is T = Q T0 + d, with T0 the initial triangle
    and Q the linear interpolation of the step's end Jacobians; the search accepts a step only
    if lambda_1(Q) = sigma_min(Q) >= lambda_min over the whole segment (Theorem 1, paper notes 3)
    and only if the hull of the step's six vertices, which contains every such T, is at least
    epsilon + delta from every no-fly zone (paper notes 4); the leaders stay on the grid, so T
    stays inside the grid's bounds.
  * T0's inscribed circle (centre i0, radius r0) maps to an ellipse centred at Q i0 + d whose
    semi-axes are sigma_min(Q) r0 and sigma_max(Q) r0, so T contains the disk of radius
    rho = lambda_min r0 about that centre, at every instant.
  * That centre moves continuously from the initial triangle's incentre to the image of i0 in
    the target triangle, and along the way the disk of radius rho stays inside the bounds and
    epsilon + delta from every zone: the centre stays in the free set
    F = {x : clearance(x) >= rho}, clearance(x) = min(distance to each zone - (epsilon +
    delta), distance to each edge of the bounds).
So if the two centres are not connected in F, no plan exists: the disk proof. It runs on a
grid of cells of side h and is conservative: clearance is 1-Lipschitz, so a cell whose centre
has clearance < rho - h / sqrt(2) holds no point of F; the rest are kept, and a continuous
path in F visits a chain of 8-connected kept cells, so kept cells that do not connect the
two centres prove infeasibility. The widest passage is then found by bisection on the
threshold, and the refusal names the zones (or bounds edges) on either side of its narrowest
point, the passage's width there and the lambda_1 that passing would need.

A single gate is tested more tightly: the gate proof. Let G be the shortest segment between
two obstacles (two zones, or a zone and a bounds edge) and F_c the points at least
epsilon + delta from every zone inside the bounds (shapely; its buffers are inscribed
polygons, so F_c is if anything too large, which keeps the proof sound). If G cuts F_c so
that the start and target triangles lie in different pieces, a vertex changes piece only by
crossing G. The number of vertices in the target's piece goes from 0 to 3 one vertex at a
time, so at some instant a vertex v is on G while one other vertex is in the target's piece
and the third is not; the edge between those two crosses G as well, so the triangle holds a
chord of G from v to its opposite edge (or, with two vertices on G at once, a whole edge along
G). Either is at least the triangle's smallest altitude, its width, and
width(Q T0) >= sigma_min(Q) width(T0) >= lambda_min width(T0). A gate whose clear part
(G inside F_c) is shorter than that cannot be crossed.

Both are necessary conditions, not sufficient ones: a passage that admits the disk but not the
triangle (the triangle's width is up to 3 times its inradius) is caught only where one gate
is the sole way through, and the grid's own limits (a gate narrower than the leaders'
lattice allows) are left to the search.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
import shapely.ops
from scipy import ndimage

from ground_station.scenario import Scenario

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

MAX_CELLS = 400_000
"""Cells of the clearance grid at most; the side h is dp / 4 or larger to stay within this."""

COARSE_CELLS = 20_000
"""Cells at most of the coarse grid that accepts a clearly passable map quickly (side >= dp)."""

_EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)

WEST, EAST, SOUTH, NORTH = (
    "the bounds' west edge x_min_m",
    "the bounds' east edge x_max_m",
    "the bounds' south edge y_min_m",
    "the bounds' north edge y_max_m",
)
"""How a refusal names the edges of the bounds (the disk and the gate proofs alike)."""


@dataclass(frozen=True)
class Incircle:
    """Inscribed circle of a triangle: barycentric weights of its centre and its radius (m)."""

    weights: FloatArray
    radius_m: float

    def centre_of(self, triangle_xy_m: FloatArray) -> FloatArray:
        """The point with these barycentric weights in another triangle (3, 2), metres."""
        return np.asarray(self.weights @ triangle_xy_m, dtype=np.float64)


def _area_m2(p: FloatArray) -> float:
    """Area of the triangle p (3, 2), m^2."""
    e1, e2 = p[1] - p[0], p[2] - p[0]
    return 0.5 * abs(float(e1[0] * e2[1] - e1[1] * e2[0]))


def incircle(triangle_xy_m: FloatArray) -> Incircle:
    """Incentre weights (side lengths opposite each vertex, normalised) and inradius 2A / P."""
    p = np.asarray(triangle_xy_m, dtype=np.float64)
    sides = np.array(
        [
            np.linalg.norm(p[1] - p[2]),
            np.linalg.norm(p[0] - p[2]),
            np.linalg.norm(p[0] - p[1]),
        ]
    )
    perimeter = float(sides.sum())
    return Incircle(weights=sides / perimeter, radius_m=2.0 * _area_m2(p) / perimeter)


@dataclass(frozen=True)
class Obstacle:
    """One thing a disk centre keeps clear of: a no-fly zone or an edge of the bounds."""

    label: str
    clearance_m: FloatArray
    """(ny, nx) clearance of every cell centre from this obstacle (m)."""
    keep_out_m: float
    """What the clearance discounts: epsilon + delta for a zone, 0 for a bounds edge (m)."""


@dataclass(frozen=True)
class InfeasibilityProof:
    """Why no plan exists: a passage too narrow for every formation lambda_min allows."""

    kind: str
    """"disk" (no passage admits the inscribed disk) or "gate" (the only gate is too narrow)."""
    blocking: tuple[str, str]
    """The obstacles on either side of the narrowest point: zone labels or bounds edges."""
    location_xy_m: tuple[float, float]
    passage_width_m: float
    """Distance between the two blocking obstacles there (m)."""
    lambda_needed: float
    """Passing would need lambda_1 <= this, below lambda_min."""
    lambda_min: float
    detail: str
    """What the formation needs and the passage offers, for the message."""

    def message(self) -> str:
        """One line for the terminal: the blocking constraint, the width, the lambda needed."""
        x, y = self.location_xy_m
        return (
            f"no formation with lambda_1 >= lambda_min {self.lambda_min:.3f} can pass between "
            f"{self.blocking[0]} and {self.blocking[1]} near ({x:.1f}, {y:.1f}) m: the passage "
            f"there is {self.passage_width_m:.2f} m wide; {self.detail}; passing would need "
            f"lambda_1 <= {self.lambda_needed:.3f}"
        )


def triangle_width_m(triangle_xy_m: FloatArray) -> float:
    """Smallest altitude of a triangle (its minimum width), 2 A / longest side (m)."""
    p = np.asarray(triangle_xy_m, dtype=np.float64)
    longest = max(float(np.linalg.norm(p[i] - p[(i + 1) % 3])) for i in range(3))
    return 2.0 * _area_m2(p) / longest


def _zone_label(scenario: Scenario, index: int) -> str:
    names = scenario.no_fly_zone_names
    name = names[index] if index < len(names) else ""
    return f"no-fly zone {name!r} (no_fly_zones[{index}])" if name else f"no_fly_zones[{index}]"


def _obstacles(
    scenario: Scenario, xs_m: FloatArray, ys_m: FloatArray, clearance_m: float
) -> list[Obstacle]:
    """Clearance of every cell centre from each zone (minus epsilon + delta) and bounds edge."""
    gx, gy = np.meshgrid(xs_m, ys_m)
    points = shapely.points(gx.ravel(), gy.ravel())
    b = scenario.bounds
    out = [
        Obstacle(WEST, gx - b.x_min_m, 0.0),
        Obstacle(EAST, b.x_max_m - gx, 0.0),
        Obstacle(SOUTH, gy - b.y_min_m, 0.0),
        Obstacle(NORTH, b.y_max_m - gy, 0.0),
    ]
    for k, zone in enumerate(scenario.zones):
        d = shapely.distance(points, shapely.Polygon(zone)).reshape(gx.shape)
        out.append(Obstacle(_zone_label(scenario, k), d - clearance_m, clearance_m))
    return out


def _connected(kept: BoolArray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    if not (kept[a] and kept[b]):
        return False
    labels, _ = ndimage.label(kept, structure=_EIGHT_CONNECTED)
    return bool(labels[a] == labels[b])


def _cell(xs_m: FloatArray, ys_m: FloatArray, xy_m: FloatArray) -> tuple[int, int]:
    """(row, column) of the cell whose centre is nearest to xy_m."""
    h = float(xs_m[1] - xs_m[0])
    col = int(np.clip(np.rint((xy_m[0] - xs_m[0]) / h), 0, xs_m.size - 1))
    row = int(np.clip(np.rint((xy_m[1] - ys_m[0]) / h), 0, ys_m.size - 1))
    return row, col


def prove_infeasible(scenario: Scenario, lambda_min: float) -> InfeasibilityProof | None:
    """The proof that no plan exists (see the module docstring), or None when it cannot tell.

    None does not mean a plan exists: both tests are necessary conditions only.
    """
    return disk_proof(scenario, lambda_min) or gate_proof(scenario, lambda_min)


def _cell_grid(scenario: Scenario, side_m: float) -> tuple[FloatArray, FloatArray, float]:
    """Cell centres (xs, ys) covering the bounds at a side of at least side_m, and the margin
    h / sqrt(2) (+ 1e-9) within which a cell's points lie of its centre."""
    b = scenario.bounds
    width_m, height_m = b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m
    nx, ny = math.ceil(width_m / side_m) + 1, math.ceil(height_m / side_m) + 1
    h = max(width_m / (nx - 1), height_m / (ny - 1))
    xs: FloatArray = b.x_min_m + h * np.arange(nx, dtype=np.float64)
    ys: FloatArray = b.y_min_m + h * np.arange(ny, dtype=np.float64)
    return xs, ys, h / math.sqrt(2.0) + 1e-9


def disk_proof(scenario: Scenario, lambda_min: float) -> InfeasibilityProof | None:
    """No passage from start to target admits the disk every valid triangle contains."""
    s = scenario
    b = s.bounds
    area_m2 = (b.x_max_m - b.x_min_m) * (b.y_max_m - b.y_min_m)
    circle = incircle(s.leaders_initial)
    rho = lambda_min * circle.radius_m
    required = s.epsilon_m + s.delta_m
    centres = (circle.centre_of(s.leaders_initial), circle.centre_of(s.leaders_target))
    # Quick acceptance on a coarse grid: cells whose every point clears rho (centre clearance
    # >= rho + margin) joining the two centres are a real passage, so no proof can exist.
    xs, ys, margin = _cell_grid(s, max(s.dp_m, math.sqrt(area_m2 / COARSE_CELLS)))
    clearance = np.min(np.stack([o.clearance_m for o in _obstacles(s, xs, ys, required)]), axis=0)
    start, goal = (_cell(xs, ys, c) for c in centres)
    if _connected(clearance >= rho + margin, start, goal):
        return None
    xs, ys, margin = _cell_grid(s, max(s.dp_m / 4.0, math.sqrt(area_m2 / MAX_CELLS)))
    obstacles = _obstacles(s, xs, ys, required)
    clearance = np.min(np.stack([o.clearance_m for o in obstacles]), axis=0)
    start, goal = (_cell(xs, ys, c) for c in centres)
    if _connected(clearance >= rho - margin, start, goal):
        return None
    # Widest passage: the largest threshold t at which the kept cells (clearance >= t - margin)
    # still connect start and goal, by bisection; below the smallest clearance all are kept.
    lo, hi = float(clearance.min()) - 1.0, rho
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _connected(clearance >= mid - margin, start, goal):
            lo = mid
        else:
            hi = mid
    widest = hi  # an upper bound: a passage of width W keeps cells >= W - margin connected
    labels, _ = ndimage.label(clearance >= hi - margin, structure=_EIGHT_CONNECTED)
    joined = (clearance >= lo - margin) & (clearance < hi - margin)
    near_start = ndimage.distance_transform_edt(labels != labels[start])
    near_goal = ndimage.distance_transform_edt(labels != labels[goal])
    score = np.where(joined, near_start + near_goal, np.inf)
    bottleneck = np.unravel_index(int(np.argmin(score)), score.shape)
    at = np.array([o.clearance_m[bottleneck] for o in obstacles])
    first, second = (int(k) for k in np.argsort(at)[:2])
    return InfeasibilityProof(
        kind="disk",
        blocking=(obstacles[first].label, obstacles[second].label),
        location_xy_m=(float(xs[bottleneck[1]]), float(ys[bottleneck[0]])),
        passage_width_m=sum(float(at[k]) + obstacles[k].keep_out_m for k in (first, second)),
        lambda_needed=widest / circle.radius_m,
        lambda_min=lambda_min,
        detail=(
            f"every valid leader triangle contains a disk of radius {rho:.3f} m (lambda_min x "
            f"the initial triangle's inradius {circle.radius_m:.3f} m) that must stay "
            f"epsilon + delta = {required:.3f} m from every zone, and the widest passage from "
            f"start to target takes a disk of radius <= {widest:.3f} m"
        ),
    )


def _bounds_edges(scenario: Scenario) -> list[tuple[str, shapely.LineString]]:
    b = scenario.bounds
    x0, x1, y0, y1 = b.x_min_m, b.x_max_m, b.y_min_m, b.y_max_m
    return [
        (WEST, shapely.LineString([(x0, y0), (x0, y1)])),
        (EAST, shapely.LineString([(x1, y0), (x1, y1)])),
        (SOUTH, shapely.LineString([(x0, y0), (x1, y0)])),
        (NORTH, shapely.LineString([(x0, y1), (x1, y1)])),
    ]


def _extended(line: shapely.LineString, by_m: float) -> shapely.LineString:
    """The segment lengthened by by_m at both ends (into the obstacles it joins)."""
    (ax, ay), (bx, by) = line.coords
    length = math.hypot(bx - ax, by - ay)
    ux, uy = (bx - ax) / length, (by - ay) / length
    return shapely.LineString([(ax - by_m * ux, ay - by_m * uy), (bx + by_m * ux, by + by_m * uy)])


def _piece_of(pieces: list[shapely.Polygon], triangle: shapely.Polygon) -> int:
    """Index of the piece holding the triangle's interior, -1 if none holds all of it."""
    inner = triangle.representative_point()
    for k, piece in enumerate(pieces):
        if piece.covers(inner):
            return k if piece.buffer(1e-9).covers(triangle) else -1
    return -1


def gate_proof(scenario: Scenario, lambda_min: float) -> InfeasibilityProof | None:
    """A single gate that every path crosses is narrower than the narrowest valid triangle."""
    s = scenario
    if not s.zones:
        return None
    b = s.bounds
    required = s.epsilon_m + s.delta_m
    zones = [shapely.Polygon(z) for z in s.zones]
    width0 = triangle_width_m(s.leaders_initial)
    needed = lambda_min * width0
    named = [(_zone_label(s, k), z) for k, z in enumerate(zones)]
    # (label a, label b, gate, zone ends): a gate's clear part is at most its length less
    # epsilon + delta at each end on a zone (a bounds edge needs no clearance)
    gates = [
        (a, b_, shapely.shortest_line(za, zb), 2)
        for (a, za), (b_, zb) in itertools.combinations(named, 2)
    ]
    gates += [
        (a, e, shapely.shortest_line(za, edge), 1)
        for a, za in named
        for e, edge in _bounds_edges(s)
    ]
    gates = [g for g in gates if g[2] is not None and g[2].length > 0.0]
    gates = [g for g in gates if g[2].length - required * g[3] < needed]
    if not gates:
        return None
    free = shapely.box(b.x_min_m, b.y_min_m, b.x_max_m, b.y_max_m).difference(
        shapely.union_all([z.buffer(required) for z in zones])
    )
    start = shapely.Polygon(s.leaders_initial)
    target = shapely.Polygon(s.leaders_target)
    candidates = []
    for name_a, name_b, gate, _ in gates:
        clear = shapely.intersection(gate, free)
        parts = list(getattr(clear, "geoms", [clear]))
        clear_m = max((part.length for part in parts), default=0.0)
        if clear_m < needed - 1e-9:
            candidates.append((clear_m, name_a, name_b, gate))
    for clear_m, name_a, name_b, gate in sorted(candidates, key=lambda c: c[0]):
        if start.intersects(gate) or target.intersects(gate):
            continue
        cut = shapely.ops.split(free, _extended(gate, 1e-6))
        pieces = [g for g in getattr(cut, "geoms", [cut]) if isinstance(g, shapely.Polygon)]
        k_start, k_target = _piece_of(pieces, start), _piece_of(pieces, target)
        if k_start < 0 or k_target < 0 or k_start == k_target:
            continue
        mid = gate.interpolate(0.5, normalized=True)
        return InfeasibilityProof(
            kind="gate",
            blocking=(name_a, name_b),
            location_xy_m=(float(mid.x), float(mid.y)),
            passage_width_m=float(gate.length),
            lambda_needed=clear_m / width0,
            lambda_min=lambda_min,
            detail=(
                f"it is the only way from start to target and {clear_m:.2f} m of it is at "
                f"least epsilon + delta = {required:.3f} m from every zone, but every valid "
                f"leader triangle crosses it with a full altitude of at least {needed:.3f} m "
                f"(lambda_min x the initial triangle's width {width0:.3f} m)"
            ),
        )
    return None
