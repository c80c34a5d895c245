"""Property tests of the continuum-deformation math (paper notes 1-5).

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    desired_states,
    jacobian_and_displacement,
    polar_decomposition,
    safety_bounds,
    segment_min_lambda1,
    transform,
)
from ground_station.planner.kernel import _convexity_bound

pytestmark = pytest.mark.unit

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


def signed_area(tri: np.ndarray) -> float:
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    return 0.5 * float(e1[0] * e2[1] - e1[1] * e2[0])


def min_side(tri: np.ndarray) -> float:
    return float(min(np.linalg.norm(tri[i] - tri[(i + 1) % 3]) for i in range(3)))


@st.composite
def triangles(draw: st.DrawFn, orientation: int = 0) -> np.ndarray:
    """Non-degenerate triangle (3, 2); orientation +1 ccw, -1 cw, 0 either."""
    pts = np.array([[draw(coord), draw(coord)] for _ in range(3)])
    area = signed_area(pts)
    side = min_side(pts)
    # well-conditioned: not degenerate, sides not tiny, not a sliver
    from hypothesis import assume

    assume(side > 0.5)
    assume(
        abs(area)
        > 0.05 * max(np.linalg.norm(pts[i] - pts[j]) for i in range(3) for j in range(3)) ** 2
    )
    if orientation and np.sign(area) != orientation:
        pts = pts[[0, 2, 1]]
    return pts


@st.composite
def interior_weights(draw: st.DrawFn, n_max: int = 8, lo: float = 0.02) -> np.ndarray:
    n = draw(st.integers(1, n_max))
    raw = np.array(
        [[draw(st.floats(lo, 1.0)) for _ in range(3)] for _ in range(n)], dtype=np.float64
    )
    return np.asarray(raw / raw.sum(axis=1, keepdims=True))


@st.composite
def matrices(draw: st.DrawFn) -> np.ndarray:
    return np.array([[draw(st.floats(-3.0, 3.0)) for _ in range(2)] for _ in range(2)])


# --------------------------------------------------------------------------------------------
# alpha-weights, homogeneous transformation, desired states
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@SETTINGS
@given(tri=triangles(), w=interior_weights())
def test_alpha_rows_sum_to_one_and_reproduce_points(tri: np.ndarray, w: np.ndarray) -> None:
    pts = w @ tri
    alpha = alpha_weights(tri, pts)
    assert alpha.shape == (pts.shape[0], 3)
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(alpha @ tri, pts, atol=1e-8)
    np.testing.assert_allclose(alpha, w, atol=1e-8)


@pytest.mark.slow
@SETTINGS
@given(tri0=triangles(), tri=triangles())
def test_transformation_reproduces_leaders(tri0: np.ndarray, tri: np.ndarray) -> None:
    q, d = jacobian_and_displacement(tri, tri0)
    np.testing.assert_allclose(transform(q, d, tri0), tri, atol=1e-8)


@pytest.mark.slow
@SETTINGS
@given(tri0=triangles(), tri=triangles(), w=interior_weights())
def test_desired_states_of_leaders_and_followers(
    tri0: np.ndarray, tri: np.ndarray, w: np.ndarray
) -> None:
    everyone0 = np.vstack([tri0, w @ tri0])
    alpha = alpha_weights(tri0, everyone0)
    vel = tri[::-1].copy()
    acc = 2.0 * tri
    pos, v, a = desired_states(alpha, tri, vel, acc)
    np.testing.assert_allclose(pos[:3], tri, atol=1e-8)
    np.testing.assert_allclose(v[:3], vel, atol=1e-8)
    np.testing.assert_allclose(a[:3], acc, atol=1e-8)
    # the follower desired positions are the homogeneous transformation of the initial ones
    q, d = jacobian_and_displacement(tri, tri0)
    np.testing.assert_allclose(pos, transform(q, d, everyone0), atol=1e-7)


@pytest.mark.slow
@SETTINGS
@given(tri0=triangles(orientation=1), tri=triangles(orientation=1), w=interior_weights())
def test_followers_stay_strictly_inside(tri0: np.ndarray, tri: np.ndarray, w: np.ndarray) -> None:
    """Same orientation: every follower maps strictly inside the target triangle."""
    fol0 = w @ tri0
    q, d = jacobian_and_displacement(tri, tri0)
    assert np.linalg.det(q) > 0
    mapped = transform(q, d, fol0)
    bary = alpha_weights(tri, mapped)
    np.testing.assert_allclose(bary, w, atol=1e-7)
    assert np.all(bary > 0.0)
    # strictly inside: on the inner side of every edge (ccw triangle -> positive cross products)
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        cross = (b[0] - a[0]) * (mapped[:, 1] - a[1]) - (b[1] - a[1]) * (mapped[:, 0] - a[0])
        assert np.all(cross > 0.0)


# --------------------------------------------------------------------------------------------
# polar decomposition and eigenvalues
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@SETTINGS
@given(q=matrices())
def test_polar_decomposition(q: np.ndarray) -> None:
    from hypothesis import assume

    assume(np.linalg.det(q) > 1e-3)
    r, u = polar_decomposition(q)
    np.testing.assert_allclose(r @ r.T, np.eye(2), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(u, u.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(0.5 * (u + u.T)) > 0.0)
    np.testing.assert_allclose(r @ u, q, atol=1e-9)


@pytest.mark.slow
@SETTINGS
@given(q=matrices())
def test_eigenvalues_are_signed_singular_values(q: np.ndarray) -> None:
    from hypothesis import assume

    det = float(np.linalg.det(q))
    assume(abs(det) > 1e-9)
    lam1, lam2 = deformation_eigenvalues(q)
    sv = np.linalg.svd(q, compute_uv=False)
    assert float(lam2) == pytest.approx(sv[0], abs=1e-9)
    assert abs(float(lam1)) == pytest.approx(sv[1], abs=1e-9)
    assert (float(lam1) < 0) == (det < 0)
    if det > 0:
        _, u = polar_decomposition(q)
        np.testing.assert_allclose(
            np.sort(np.linalg.eigvalsh(0.5 * (u + u.T))), [float(lam1), float(lam2)], atol=1e-9
        )


# --------------------------------------------------------------------------------------------
# Theorem 1
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@SETTINGS
@given(
    tri0=triangles(orientation=1),
    w=interior_weights(n_max=6, lo=0.1),
    eps_frac=st.floats(0.02, 0.3),
    delta_frac=st.floats(0.0, 0.9),
    angle=st.floats(-np.pi, np.pi),
    s1=st.floats(0.0, 1.0),
    s2=st.floats(1.0, 3.0),
    shear_angle=st.floats(-np.pi, np.pi),
    shift=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
)
def test_theorem1_separation(
    tri0: np.ndarray,
    w: np.ndarray,
    eps_frac: float,
    delta_frac: float,
    angle: float,
    s1: float,
    s2: float,
    shear_angle: float,
    shift: tuple[float, float],
) -> None:
    from hypothesis import assume

    fol0 = w @ tri0
    b0 = safety_bounds(tri0, fol0, 0.0, 0.0)
    eps = eps_frac * min(b0.d_s_m / 2.0, b0.d_b_m)
    b_eps = safety_bounds(tri0, fol0, eps, 0.0)
    assume(b_eps.delta_max_m > 1e-6)
    delta = delta_frac * b_eps.delta_max_m
    bounds = safety_bounds(tri0, fol0, eps, delta)
    lam_min = bounds.lambda_min
    assert 0.0 < lam_min <= 1.0 + 1e-12
    # Q = R(angle) V diag(sv) V^T with sigma_min(Q) >= lambda_min
    sv = np.array([lam_min + s1 * (1.0 - lam_min) * 2.0, lam_min * s2])
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    cv, sv_ = np.cos(shear_angle), np.sin(shear_angle)
    v = np.array([[cv, -sv_], [sv_, cv]])
    q = rot @ v @ np.diag(sv) @ v.T
    assert np.linalg.svd(q, compute_uv=False).min() >= lam_min * (1 - 1e-12)
    everyone0 = np.vstack([tri0, fol0])
    pos = transform(q, np.asarray(shift), everyone0)
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    dist[np.diag_indices_from(dist)] = np.inf
    d_min = float(dist.min())
    assert d_min >= lam_min * bounds.d_s_m * (1 - 1e-9)
    assert d_min >= 2.0 * (eps + delta) - 1e-9
    # followers stay inside the mapped leading triangle by at least delta + eps
    tri = pos[:3]
    for i in range(3):
        a, bb = tri[i], tri[(i + 1) % 3]
        edge = bb - a
        cross = edge[0] * (pos[3:, 1] - a[1]) - edge[1] * (pos[3:, 0] - a[0])
        dist_side = cross / np.linalg.norm(edge)
        assert np.all(dist_side >= lam_min * bounds.d_b_m * (1 - 1e-9) - 1e-12)
        assert np.all(dist_side >= eps + delta - 1e-9)


# --------------------------------------------------------------------------------------------
# exact minimum of lambda_1 over a segment
# --------------------------------------------------------------------------------------------


def _signed_lambda1(q: np.ndarray) -> np.ndarray:
    sv = np.linalg.svd(q, compute_uv=False)
    return np.asarray(np.sign(np.linalg.det(q)) * sv[..., -1])


def _rotation(theta: float, scale: float = 1.0) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.asarray(scale * np.array([[c, -s], [s, c]]))


@st.composite
def segment_pairs(draw: st.DrawFn, kind: str) -> tuple[np.ndarray, np.ndarray]:
    if kind == "random":
        return draw(matrices()), draw(matrices())
    if kind == "rotation":
        a = draw(st.floats(-np.pi, np.pi))
        b = draw(st.floats(-np.pi, np.pi))
        return _rotation(a, draw(st.floats(0.3, 2.0))), _rotation(b, draw(st.floats(0.3, 2.0)))
    if kind == "near_rotation":
        a = draw(st.floats(-np.pi, np.pi))
        b = a + draw(st.floats(-2.5, 2.5))
        p1 = np.array([[draw(st.floats(-0.05, 0.05)) for _ in range(2)] for _ in range(2)])
        p2 = np.array([[draw(st.floats(-0.05, 0.05)) for _ in range(2)] for _ in range(2)])
        return _rotation(a) + p1, _rotation(b) + p2
    q = draw(matrices())
    flip = np.array([[1.0, 0.0], [0.0, -1.0]])
    return q, _rotation(draw(st.floats(-np.pi, np.pi))) @ flip @ np.diag(
        [draw(st.floats(0.2, 2.0)), draw(st.floats(0.2, 2.0))]
    )


BETAS = np.linspace(0.0, 1.0, 4001)


def _check_segment_min(pair: tuple[np.ndarray, np.ndarray]) -> None:
    qc, qn = pair
    value, beta_star = segment_min_lambda1(qc, qn)
    assert 0.0 <= beta_star <= 1.0
    qs = (1.0 - BETAS)[:, None, None] * qc + BETAS[:, None, None] * qn
    sampled = _signed_lambda1(qs)
    assert value <= sampled.min() + 1e-12
    # value is attained at the returned beta
    q_at = (1.0 - beta_star) * qc + beta_star * qn
    assert value == pytest.approx(float(_signed_lambda1(q_at[None])[0]), abs=1e-9)
    # refined dense minimum
    i = int(np.argmin(sampled))
    lo, hi = BETAS[max(i - 1, 0)], BETAS[min(i + 1, BETAS.size - 1)]

    def f(b: float) -> float:
        return float(_signed_lambda1(((1.0 - b) * qc + b * qn)[None])[0])

    refined = sampled.min()
    if hi > lo:
        res = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
        refined = min(refined, float(res.fun))
    assert value >= refined - 1e-6
    assert abs(value - refined) <= 1e-6


@pytest.mark.slow
@SETTINGS
@given(pair=segment_pairs("random"))
def test_segment_min_lambda1_is_exact_random(pair: tuple[np.ndarray, np.ndarray]) -> None:
    _check_segment_min(pair)


@pytest.mark.slow
@SETTINGS
@given(pair=segment_pairs("near_rotation"))
def test_segment_min_lambda1_is_exact_near_rotation(pair: tuple[np.ndarray, np.ndarray]) -> None:
    _check_segment_min(pair)


@pytest.mark.slow
@SETTINGS
@given(pair=segment_pairs("flip"))
def test_segment_min_lambda1_is_exact_flip(pair: tuple[np.ndarray, np.ndarray]) -> None:
    _check_segment_min(pair)


@pytest.mark.slow
@SETTINGS
@given(pair=segment_pairs("rotation"))
def test_segment_min_lambda1_is_exact_scaled_rotations(pair: tuple[np.ndarray, np.ndarray]) -> None:
    """Both ends conformal (rotation times scale): w(beta) = 0 along the whole segment."""
    _check_segment_min(pair)


def test_segment_min_of_rotation_interpolation_dips() -> None:
    """Linear interpolation of two rotations 90 degrees apart shrinks to cos(45 deg)."""
    value, beta = segment_min_lambda1(np.eye(2), _rotation(np.pi / 2))
    assert value == pytest.approx(np.sqrt(0.5), abs=1e-9)
    assert beta == pytest.approx(0.5, abs=1e-6)
    # deformation_eigenvalues agrees at the endpoints
    assert float(deformation_eigenvalues(np.eye(2))[0]) == pytest.approx(1.0)


@pytest.mark.slow
@SETTINGS
@given(
    q=matrices(),
    step=st.lists(st.floats(-0.3, 0.3), min_size=4, max_size=4),
)
def test_convexity_bound_never_above_the_segment_minimum(q: np.ndarray, step: list[float]) -> None:
    """The planner's cheap lower bound (planner.kernel._convexity_bound) is a lower bound."""
    qn = q + np.array(step).reshape(2, 2)
    ends = _signed_lambda1(np.stack([q, qn]))
    if ends.min() <= 1e-3:
        return  # the bound is used only between two valid (lambda_1 > 0) configurations
    uc = (q[0, 0] + q[1, 1], q[1, 0] - q[0, 1], q[0, 0] - q[1, 1], q[0, 1] + q[1, 0])
    un = (qn[0, 0] + qn[1, 1], qn[1, 0] - qn[0, 1], qn[0, 0] - qn[1, 1], qn[0, 1] + qn[1, 0])
    bound = _convexity_bound(*uc, *un)
    qs = (1.0 - BETAS)[:, None, None] * q + BETAS[:, None, None] * qn
    assert bound <= _signed_lambda1(qs).min() + 1e-12
    exact, _ = segment_min_lambda1(q, qn)
    assert bound <= exact + 1e-12
