"""Continuum-deformation math of the leading triangle (paper Sections III, V; paper notes 1-5).

Frame: the paper's ground frame, x east, y north (metres); the formation flies at one altitude,
so everything here is planar. A *triangle* is an array of shape (..., 3, 2): the x/y positions
of leaders 1, 2, 3 in metres.

The homogeneous transformation maps every UAV's initial position R_i0 to its desired position
    r_i,HT = Q_CD R_i0 + D                                  (paper eq. maincontinum)
with Q_CD and D fixed by the three leaders (paper notes 1: the printed system is inverted):
    Q_CD = [P2-P1, P3-P1] [P2_0-P1_0, P3_0-P1_0]^-1,        D = P1 - Q_CD P1_0.
Polar decomposition Q_CD = R_CD U_CD; the eigenvalues lambda_1 <= lambda_2 of U_CD are the
singular values of Q_CD (paper notes 2).

For a 2x2 matrix Q = [[a, b], [c, d]] write u = (a + d, c - b) and w = (a - d, b + c). Then
    lambda_1 + lambda_2 = |u|,   lambda_2 - lambda_1 = |w|,   det Q = (|u|^2 - |w|^2) / 4,
so the *signed* smallest singular value (|u| - |w|) / 2 is lambda_1 when det Q > 0 and is
negative when the triangle has flipped. Along a segment the leaders interpolate linearly in a
common beta, so Q(beta) = (1 - beta) Q_c + beta Q_n and u, w are affine in beta: the exact
minimum of lambda_1 over the segment (paper notes 3) is found among the endpoints and the
real roots in (0, 1) of a quartic.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

FloatArray = npt.NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# alpha-weights and the homogeneous transformation
# --------------------------------------------------------------------------------------------


def alpha_weights(leaders_xy0_m: FloatArray, points_xy_m: FloatArray) -> FloatArray:
    """Barycentric alpha-weights of points in the initial leading triangle (paper eq. alphaa).

    Solves [[X1 X2 X3], [Y1 Y2 Y3], [1 1 1]] alpha = [X, Y, 1] for every point.
    Returns shape (n, 3); each row sums to 1 and reproduces its point exactly.
    """
    tri = np.asarray(leaders_xy0_m, dtype=np.float64)
    pts = np.atleast_2d(np.asarray(points_xy_m, dtype=np.float64))
    m = np.vstack([tri.T, np.ones(3)])
    rhs = np.vstack([pts.T, np.ones(pts.shape[0])])
    return np.asarray(np.linalg.solve(m, rhs).T, dtype=np.float64)


def edge_matrix(triangle_xy_m: FloatArray) -> FloatArray:
    """[P2 - P1, P3 - P1] as columns, shape (..., 2, 2)."""
    tri = np.asarray(triangle_xy_m, dtype=np.float64)
    return np.stack([tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]], axis=-1)


def jacobian_and_displacement(
    triangle_xy_m: FloatArray, initial_triangle_xy_m: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Q_CD (..., 2, 2) and D (..., 2) of the homogeneous transformation (paper notes 1)."""
    tri = np.asarray(triangle_xy_m, dtype=np.float64)
    tri0 = np.asarray(initial_triangle_xy_m, dtype=np.float64)
    q = edge_matrix(tri) @ np.linalg.inv(edge_matrix(tri0))
    d = tri[..., 0, :] - np.einsum("...ij,j->...i", q, tri0[0])
    return q, d


def transform(q: FloatArray, d: FloatArray, initial_xy_m: FloatArray) -> FloatArray:
    """r_HT = Q R_0 + D for every initial position; q (..., 2, 2), d (..., 2) -> (..., n, 2)."""
    r0 = np.asarray(initial_xy_m, dtype=np.float64)
    return np.asarray(
        np.einsum("...ij,nj->...ni", q, r0) + np.asarray(d)[..., None, :], dtype=np.float64
    )


def polar_decomposition(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Q = R U with R a rotation (det +1) and U symmetric positive definite, for det Q > 0.

    Works on stacks (..., 2, 2) through the SVD Q = W S V^T: R = W V^T, U = V S V^T.
    """
    w, s, vt = np.linalg.svd(np.asarray(q, dtype=np.float64))
    r = w @ vt
    u = np.swapaxes(vt, -1, -2) @ (s[..., :, None] * vt)
    return r, u


def deformation_eigenvalues(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(lambda_1, lambda_2) of U_CD, the singular values of Q_CD, lambda_1 <= lambda_2.

    lambda_1 is *signed*: negative when det Q < 0 (a flipped triangle), so a single test
    lambda_1 >= lambda_min > 0 also enforces the rank and orientation condition.
    """
    qa = np.asarray(q, dtype=np.float64)
    a, b, c, d = qa[..., 0, 0], qa[..., 0, 1], qa[..., 1, 0], qa[..., 1, 1]
    nu = np.hypot(a + d, c - b)
    nw = np.hypot(a - d, b + c)
    return 0.5 * (nu - nw), 0.5 * (nu + nw)


# --------------------------------------------------------------------------------------------
# Theorem 1
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SafetyBounds:
    """Theorem 1 quantities of an initial formation (paper notes 5).

    d_s_m: smallest distance between two UAVs at t0; d_b_m: smallest distance of a follower
    from a side of the leading triangle at t0; delta_max_m = min((d_s - 2 eps)/2, d_b - eps);
    lambda_min = (delta + eps) / (delta_max + eps), the smallest admissible lambda_1 of U_CD.
    """

    d_s_m: float
    d_b_m: float
    delta_max_m: float
    lambda_min: float


def point_to_segment_distance_m(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points p (..., 2) to segments a-b (..., 2), broadcasting."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(p - closest, axis=-1), dtype=np.float64)


def safety_bounds(
    leaders_xy0_m: FloatArray, followers_xy0_m: FloatArray, epsilon_m: float, delta_m: float
) -> SafetyBounds:
    """d_s, d_b, delta_max and lambda_min of Theorem 1 from the initial formation."""
    tri = np.asarray(leaders_xy0_m, dtype=np.float64)
    fol = np.asarray(followers_xy0_m, dtype=np.float64).reshape(-1, 2)
    everyone = np.vstack([tri, fol])
    diff = everyone[:, None, :] - everyone[None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    dist[np.diag_indices_from(dist)] = np.inf
    d_s = float(dist.min())
    if fol.shape[0] == 0:
        d_b = float("inf")
    else:
        sides = [(tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])]
        d_b = float(
            min(point_to_segment_distance_m(fol, a[None, :], b[None, :]).min() for a, b in sides)
        )
    delta_max = min(0.5 * (d_s - 2.0 * epsilon_m), d_b - epsilon_m)
    lam = (delta_m + epsilon_m) / (delta_max + epsilon_m) if delta_max > 0 else float("inf")
    return SafetyBounds(d_s_m=d_s, d_b_m=d_b, delta_max_m=delta_max, lambda_min=lam)


# --------------------------------------------------------------------------------------------
# Exact minimum of lambda_1 along a segment (paper notes 3)
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _uw(
    q00: float, q01: float, q10: float, q11: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    return q00 + q11, q10 - q01, q00 - q11, q01 + q10


@njit(cache=True)
def signed_lambda1_scalar(
    q00: float, q01: float, q10: float, q11: float
) -> float:  # pragma: no cover - compiled
    """Signed smallest singular value of [[q00, q01], [q10, q11]] (negative if det < 0)."""
    u0, u1, w0, w1 = _uw(q00, q01, q10, q11)
    return float(0.5 * (np.sqrt(u0 * u0 + u1 * u1) - np.sqrt(w0 * w0 + w1 * w1)))


@njit(cache=True)
def spectral_norm_scalar(
    q00: float, q01: float, q10: float, q11: float
) -> float:  # pragma: no cover - compiled
    """Largest singular value of [[q00, q01], [q10, q11]]."""
    u0, u1, w0, w1 = _uw(q00, q01, q10, q11)
    return float(0.5 * (np.sqrt(u0 * u0 + u1 * u1) + np.sqrt(w0 * w0 + w1 * w1)))


@njit(cache=True)
def _horner(c: FloatArray, n: int, x: float) -> float:  # pragma: no cover - compiled
    """Value at x of the polynomial c[0] x^(n-1) + ... + c[n-1] (first n coefficients)."""
    v = 0.0
    for i in range(n):
        v = v * x + c[i]
    return float(v)


@njit(cache=True)
def _monotone_root(c: FloatArray, n: int, lo: float, hi: float) -> float:  # pragma: no cover
    """Root in [lo, hi] of a polynomial monotone there; -1 if it does not change sign.

    Illinois variant of regula falsi (superlinear, and bracketing, so it cannot escape the
    interval), stopped once the bracket is narrower than 1e-13; a bisection step replaces a
    secant step that falls outside the bracket.
    """
    f_lo = _horner(c, n, lo)
    f_hi = _horner(c, n, hi)
    if f_lo == 0.0:
        return lo
    if f_hi == 0.0:
        return hi
    if (f_lo > 0.0) == (f_hi > 0.0):
        return -1.0
    side = 0
    for _ in range(200):
        if hi - lo <= 1e-13:
            break
        x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        f_x = _horner(c, n, x)
        if f_x == 0.0:
            return x
        if (f_x > 0.0) == (f_hi > 0.0):
            hi, f_hi = x, f_x
            if side == -1:
                f_lo *= 0.5
            side = -1
        else:
            lo, f_lo = x, f_x
            if side == 1:
                f_hi *= 0.5
            side = 1
    return 0.5 * (lo + hi)


@njit(cache=True)
def _quartic_candidates(p: FloatArray, out: FloatArray) -> int:  # pragma: no cover - compiled
    """Points of [0, 1] where a polynomial of degree <= 4 can vanish, in real arithmetic.

    p: 5 coefficients, highest first. Writes into out (>= 16 slots) the real roots in [0, 1],
    located by bisection on the intervals where the polynomial is monotone (bounded by the
    roots of its derivative, found the same way from the lowest derivative up), and the
    critical points themselves, so that a root where the polynomial only touches zero (a
    double root that rounding may lift off zero) is a candidate too. Returns the count. No
    complex eigenvalues are involved, so no root is lost to a tolerance on an imaginary part.
    """
    d = np.zeros((4, 5))  # derivatives D_0 = p .. D_3, highest coefficient first
    for i in range(5):
        d[0, i] = p[i]
    for k in range(1, 4):
        n_prev = 6 - k
        for i in range(n_prev - 1):
            d[k, i] = d[k - 1, i] * (n_prev - 1 - i)
    breaks = np.empty(6)
    breaks[0] = 0.0
    breaks[1] = 1.0
    nb = 2
    new = np.empty(6)
    m = 0
    for k in range(3, -1, -1):
        n_coef = 5 - k
        if k == 0:
            for j in range(nb):  # critical points of p (and the endpoints)
                out[m] = breaks[j]
                m += 1
        nn = 1
        new[0] = 0.0
        for j in range(nb - 1):  # D_k is monotone between consecutive breaks
            r = _monotone_root(d[k], n_coef, breaks[j], breaks[j + 1])
            if r >= 0.0:
                if k == 0:
                    out[m] = r
                    m += 1
                elif breaks[j] < r < breaks[j + 1]:
                    new[nn] = r
                    nn += 1
        new[nn] = 1.0
        nn += 1
        for j in range(nn):
            breaks[j] = new[j]
        nb = nn
    return m


@njit(cache=True)
def segment_min_lambda1_scalar(
    qc00: float,
    qc01: float,
    qc10: float,
    qc11: float,
    qn00: float,
    qn01: float,
    qn10: float,
    qn11: float,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Exact min over beta in [0, 1] of signed lambda_1((1 - beta) Q_c + beta Q_n).

    Returns (minimum, beta at the minimum). With u(beta) = u_c + beta du (same for w),
    f(beta) = (|u| - |w|)/2 and |u|^2 = A_u beta^2 + 2 B_u beta + C_u. Interior minima satisfy
    (A_u beta + B_u) |w| = (A_w beta + B_w) |u|; squaring gives the quartic
    (A_u beta + B_u)^2 |w|^2 - (A_w beta + B_w)^2 |u|^2 = 0. Its real roots in (0, 1), plus the
    two endpoints, contain the minimiser (spurious roots of the squaring only add candidates).
    Where w = 0 (a conformal Q) f has a kink, but a local maximum, never a minimum.
    """
    uc0, uc1, wc0, wc1 = _uw(qc00, qc01, qc10, qc11)
    un0, un1, wn0, wn1 = _uw(qn00, qn01, qn10, qn11)
    du0, du1, dw0, dw1 = un0 - uc0, un1 - uc1, wn0 - wc0, wn1 - wc1
    a_u = du0 * du0 + du1 * du1
    b_u = uc0 * du0 + uc1 * du1
    c_u = uc0 * uc0 + uc1 * uc1
    a_w = dw0 * dw0 + dw1 * dw1
    b_w = wc0 * dw0 + wc1 * dw1
    c_w = wc0 * wc0 + wc1 * wc1

    # Every candidate is evaluated from u and w themselves (not from the quadratic forms,
    # which cancel catastrophically near u = 0 or w = 0), so the minimum chosen is the value
    # reported.
    f_c = _f_uw(0.0, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
    f_n = _f_uw(1.0, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
    best = f_c
    best_beta = 0.0
    if f_n < best:
        best = f_n
        best_beta = 1.0

    # |u| has its minimum (a kink if u reaches 0, which happens only where det Q <= 0) at
    # -B_u / A_u; such a point can be the minimiser of f, so it is always a candidate.
    if a_u > 0.0:
        beta = -b_u / a_u
        if 0.0 < beta < 1.0:
            f = _f_uw(beta, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
            if f < best:
                best = f
                best_beta = beta

    # The quartic (A_u b + B_u)^2 |w|^2 - (A_w b + B_w)^2 |u|^2, highest power first.
    au2, aub, bu2 = a_u * a_u, 2.0 * a_u * b_u, b_u * b_u
    aw2, awb, bw2 = a_w * a_w, 2.0 * a_w * b_w, b_w * b_w
    poly = np.empty(5)
    poly[0] = au2 * a_w - aw2 * a_u
    poly[1] = au2 * 2.0 * b_w + aub * a_w - aw2 * 2.0 * b_u - awb * a_u
    poly[2] = au2 * c_w + aub * 2.0 * b_w + bu2 * a_w - aw2 * c_u - awb * 2.0 * b_u - bw2 * a_u
    poly[3] = aub * c_w + bu2 * 2.0 * b_w - awb * c_u - bw2 * 2.0 * b_u
    poly[4] = bu2 * c_w - bw2 * c_u
    scale = np.max(np.abs(poly))
    if scale > 1e-300:
        cand = np.empty(16)
        n_cand = _quartic_candidates(poly / scale, cand)
        for i in range(n_cand):
            beta = cand[i]
            f = _f_uw(beta, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
            if f < best:
                best = f
                best_beta = beta
    # The squared quartic is ill-conditioned where f is nearly flat (a near-double root, seen
    # on almost singular segments), costing up to sqrt(machine eps) in beta. So the sign
    # changes of the unsquared derivative f' on a fixed grid are bracketed and bisected too.
    n_grid = 16
    prev_beta = 0.0
    prev_d = _df_uw(0.0, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
    for g in range(1, n_grid + 1):
        beta_g = g / n_grid
        d_g = _df_uw(beta_g, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
        if prev_d < 0.0 <= d_g:  # f decreases then increases: a local minimum inside
            lo, hi = prev_beta, beta_g
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if mid <= lo or mid >= hi:
                    break
                if _df_uw(mid, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1) < 0.0:
                    lo = mid
                else:
                    hi = mid
            for beta in (lo, hi):
                f = _f_uw(beta, uc0, uc1, du0, du1, wc0, wc1, dw0, dw1)
                if f < best:
                    best = f
                    best_beta = beta
        prev_beta = beta_g
        prev_d = d_g
    return best, best_beta


@njit(cache=True)
def _df_uw(
    beta: float,
    uc0: float,
    uc1: float,
    du0: float,
    du1: float,
    wc0: float,
    wc1: float,
    dw0: float,
    dw1: float,
) -> float:  # pragma: no cover - compiled
    """d/dbeta of 2 lambda_1 = |u| - |w| (0 contribution from a term whose vector is 0)."""
    ux = uc0 + beta * du0
    uy = uc1 + beta * du1
    wx = wc0 + beta * dw0
    wy = wc1 + beta * dw1
    nu = np.sqrt(ux * ux + uy * uy)
    nw = np.sqrt(wx * wx + wy * wy)
    d = 0.0
    if nu > 0.0:
        d += (ux * du0 + uy * du1) / nu
    if nw > 0.0:
        d -= (wx * dw0 + wy * dw1) / nw
    return float(d)


@njit(cache=True)
def _f_uw(
    beta: float,
    uc0: float,
    uc1: float,
    du0: float,
    du1: float,
    wc0: float,
    wc1: float,
    dw0: float,
    dw1: float,
) -> float:  # pragma: no cover - compiled
    """Signed lambda_1 = (|u| - |w|) / 2 at beta, with u = u_c + beta du and w = w_c + beta dw."""
    ux = uc0 + beta * du0
    uy = uc1 + beta * du1
    wx = wc0 + beta * dw0
    wy = wc1 + beta * dw1
    return float(0.5 * (np.sqrt(ux * ux + uy * uy) - np.sqrt(wx * wx + wy * wy)))


def segment_min_lambda1(q_start: FloatArray, q_end: FloatArray) -> tuple[float, float]:
    """Exact minimum of lambda_1 of U_CD over a segment Q(beta) = (1-beta) Q_s + beta Q_e.

    Returns (lambda_1 minimum, beta where it occurs). Signed: negative if the triangle flips.
    """
    qs = np.asarray(q_start, dtype=np.float64)
    qe = np.asarray(q_end, dtype=np.float64)
    value, beta = segment_min_lambda1_scalar(
        qs[0, 0], qs[0, 1], qs[1, 0], qs[1, 1], qe[0, 0], qe[0, 1], qe[1, 0], qe[1, 1]
    )
    return float(value), float(beta)


# --------------------------------------------------------------------------------------------
# Desired states of every UAV (paper Section VI, followers' desired trajectories)
# --------------------------------------------------------------------------------------------


def desired_states(
    alphas: FloatArray,
    leaders_pos_xy_m: FloatArray,
    leaders_vel_xy_mps: FloatArray,
    leaders_acc_xy_mps2: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Desired position, velocity and acceleration of every UAV from the leaders' (eq. globdespos).

    alphas (n, 3); leader arrays (..., 3, 2). Each follower's desired state is the same convex
    combination of the leaders' desired states, with time-invariant weights.
    """
    a = np.asarray(alphas, dtype=np.float64)
    pos = np.einsum("nl,...lj->...nj", a, leaders_pos_xy_m)
    vel = np.einsum("nl,...lj->...nj", a, leaders_vel_xy_mps)
    acc = np.einsum("nl,...lj->...nj", a, leaders_acc_xy_mps2)
    return pos, vel, acc
