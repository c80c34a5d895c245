"""No-fly-zone clearance of the swept formation (paper notes 4) against shapely.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from ground_station.geometry import hull_zones_clearance_m, segment_clearance_m

pytestmark = pytest.mark.unit

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-10.0, 10.0, allow_nan=False)


def _points(draw: st.DrawFn, n: int) -> np.ndarray:
    return np.array([[draw(coord), draw(coord)] for _ in range(n)])


def _area(tri: np.ndarray) -> float:
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    return 0.5 * float(e1[0] * e2[1] - e1[1] * e2[0])


@st.composite
def convex_zones(draw: st.DrawFn) -> np.ndarray:
    pts = _points(draw, draw(st.integers(3, 8)))
    hull = MultiPoint([tuple(p) for p in pts]).convex_hull
    assume(hull.geom_type == "Polygon" and hull.area > 0.1)
    xy = np.asarray(hull.exterior.coords)[:-1]  # shapely: ccw after orient? ensure ccw
    if _area(xy[:3]) < 0 or hull.exterior.is_ccw is False:
        xy = xy[::-1]
    return np.ascontiguousarray(xy)


@st.composite
def triangles(draw: st.DrawFn) -> np.ndarray:
    tri = _points(draw, 3)
    assume(abs(_area(tri)) > 0.5)
    return tri


BETAS = np.linspace(0.0, 1.0, 401)


@pytest.mark.slow
@SETTINGS
@given(
    start=triangles(),
    end=triangles(),
    zone=convex_zones(),
    weights=st.lists(
        st.tuples(st.floats(0.01, 1), st.floats(0.01, 1), st.floats(0.01, 1)),
        min_size=1,
        max_size=6,
    ),
    r=st.floats(0.0, 3.0),
)
def test_swept_hull_never_misses_a_sampled_uav(
    start: np.ndarray,
    end: np.ndarray,
    zone: np.ndarray,
    weights: list[tuple[float, float, float]],
    r: float,
) -> None:
    if np.sign(_area(start)) != np.sign(_area(end)):
        end = end[[0, 2, 1]]
    w = np.asarray(weights)
    w = w / w.sum(axis=1, keepdims=True)
    alphas = np.vstack([np.eye(3), w])
    leaders = (1 - BETAS)[:, None, None] * start + BETAS[:, None, None] * end  # (B, 3, 2)
    uavs = np.einsum("nl,blj->bnj", alphas, leaders).reshape(-1, 2)
    poly = MultiPoint([tuple(p) for p in zone]).convex_hull
    sampled = float(shapely.distance(poly, shapely.points(uavs)).min())
    c = segment_clearance_m(start, end, (zone,))
    assert c <= sampled + 1e-9
    if sampled < r:
        assert c < r


@pytest.mark.slow
@SETTINGS
@given(data=st.data(), zone=convex_zones(), n=st.integers(1, 8))
def test_hull_distance_matches_shapely(data: st.DataObject, zone: np.ndarray, n: int) -> None:
    pts = np.array([[data.draw(coord), data.draw(coord)] for _ in range(n)])
    expected = MultiPoint([tuple(p) for p in pts]).convex_hull.distance(
        MultiPoint([tuple(p) for p in zone]).convex_hull
    )
    got = hull_zones_clearance_m(pts, (zone,))
    assert got == pytest.approx(expected, abs=1e-9)


def test_intersecting_hull_has_zero_distance() -> None:
    zone = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    pts = np.array([[-1.0, 1.0], [3.0, 1.0], [1.0, 5.0]])  # crosses the square, no vertex inside
    assert hull_zones_clearance_m(pts, (zone,)) == 0.0
    assert hull_zones_clearance_m(pts, ()) == float("inf")
