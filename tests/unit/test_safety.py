"""The one safety computation against a plain-loop reference, and batch = one at a time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.safety import SafetyModel, min_separation_m
from ground_station.trajectory import LeaderTrajectory

pytestmark = pytest.mark.unit

LEADERS0 = np.array([[0.0, 0.0], [10.0, 1.0], [2.0, 9.0]])
ZONES = (
    np.array([[20.0, 20.0], [26.0, 20.0], [26.0, 25.0], [20.0, 25.0]]),
    np.array([[-15.0, 5.0], [-9.0, 2.0], [-11.0, 12.0]]),
)
Z_M = 10.0


def _model(rng: np.random.Generator, n: int, zones: tuple[np.ndarray, ...] = ZONES) -> SafetyModel:
    shift, end = np.array([6.0, 2.0]), np.array([12.0, 0.0])
    wp = np.stack([LEADERS0, LEADERS0 + shift, LEADERS0 * 0.8 + end])
    traj = LeaderTrajectory(waypoints_xy_m=wp, times_s=np.array([3.0, 13.0, 25.0]), merged=True)
    alphas = np.vstack([np.eye(3), rng.dirichlet(np.ones(3), size=n - 3)])
    return SafetyModel(traj, alphas, LEADERS0, zones, Z_M)


def _positions(rng: np.random.Generator, t: int, n: int) -> np.ndarray:
    p = rng.uniform(-20.0, 30.0, size=(t, n, 3))
    p[..., 2] = rng.normal(Z_M, 0.5, size=(t, n))
    return p


# ---- the reference: one sample, one vehicle, one pair at a time ------------------------------


def _point_polygon_distance(x: float, y: float, poly: np.ndarray) -> float:
    inside = False
    m = len(poly)
    best = math.inf
    for k in range(m):
        (ax, ay), (bx, by) = poly[k], poly[(k + 1) % m]
        if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
            inside = not inside
        dx, dy = bx - ax, by - ay
        u = min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(x - (ax + u * dx), y - (ay + u * dy)))
    return 0.0 if inside else best


def _lambdas(tri: np.ndarray) -> tuple[float, float]:
    e = np.array([[tri[1, 0] - tri[0, 0], tri[2, 0] - tri[0, 0]],
                  [tri[1, 1] - tri[0, 1], tri[2, 1] - tri[0, 1]]])  # fmt: skip
    e0 = np.array([[LEADERS0[1, 0] - LEADERS0[0, 0], LEADERS0[2, 0] - LEADERS0[0, 0]],
                   [LEADERS0[1, 1] - LEADERS0[0, 1], LEADERS0[2, 1] - LEADERS0[0, 1]]])  # fmt: skip
    q = e @ np.linalg.inv(e0)
    s = np.linalg.svd(q, compute_uv=False)  # descending
    return math.copysign(float(s[1]), float(np.linalg.det(q))), float(s[0])


def _reference(
    model: SafetyModel, t_s: np.ndarray, p: np.ndarray, start: float, end: float
) -> list[tuple[float, float, float, list[float], list[float]]]:
    rows = []
    n = p.shape[1]
    for k, t in enumerate(t_s):
        sep = min(math.dist(p[k, i], p[k, j]) for i in range(n) for j in range(i + 1, n))
        lam1, lam2 = _lambdas(p[k, :3, :2])
        clear = [min((_point_polygon_distance(p[k, i, 0], p[k, i, 1], z) for z in ZONES),
                     default=math.inf) for i in range(n)]  # fmt: skip
        dev = [math.nan] * n
        if start <= t <= end:
            lead, _, _ = model.trajectory.sample(np.array([t - start + 3.0]))
            for i in range(n):
                dx = sum(model.alphas[i, m] * lead[0, m, 0] for m in range(3))
                dy = sum(model.alphas[i, m] * lead[0, m, 1] for m in range(3))
                dev[i] = math.dist(p[k, i], (dx, dy, Z_M))
        rows.append((sep, lam1, lam2, clear, dev))
    return rows


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_the_loop_reference_on_random_fleets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, count = 9, 40
    model = _model(rng, n)
    t_s = np.sort(rng.uniform(0.0, 40.0, count))
    p = _positions(rng, count, n)
    p[0, 4, :2] = (23.0, 22.0)  # one UAV inside a zone
    start, end = 5.0, 30.0
    fig = model.evaluate(t_s, p, (start, end))
    ref = _reference(model, t_s, p, start, end)
    assert fig.in_mission.tolist() == [start <= t <= end for t in t_s]
    for k, (sep, lam1, lam2, clear, dev) in enumerate(ref):
        assert fig.min_separation_m[k] == pytest.approx(sep, rel=1e-12)
        assert fig.lambda1[k] == pytest.approx(lam1, rel=1e-9, abs=1e-12)
        assert fig.lambda2[k] == pytest.approx(lam2, rel=1e-9)
        np.testing.assert_allclose(fig.nfz_clearance_m[k], clear, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fig.deviation_m[k], dev, rtol=1e-12, atol=1e-12)
        if fig.in_mission[k]:
            assert fig.max_deviation_m[k] == pytest.approx(max(dev), rel=1e-12)
        else:
            assert math.isnan(fig.max_deviation_m[k])
    assert fig.nfz_clearance_m[0, 4] == 0.0
    assert fig.fleet_nfz_clearance_m[0] == 0.0


def test_a_batch_gives_bit_for_bit_the_figures_of_its_samples_one_at_a_time() -> None:
    """Why the monitor (one sample at a time) and the rerun plots / summary (batches) agree
    exactly: no figure depends on the batch it is computed in."""
    rng = np.random.default_rng(7)
    n, count = 15, 60
    model = _model(rng, n)
    t_s = np.linspace(0.0, 30.0, count)
    p = _positions(rng, count, n)
    window = (4.0, 26.0)
    batch = model.evaluate(t_s, p, window)
    for k in range(count):
        one = model.evaluate(t_s[k : k + 1], p[k : k + 1], window)
        for name in ("min_separation_m", "lambda1", "lambda2", "nfz_clearance_m", "deviation_m"):
            np.testing.assert_array_equal(getattr(one, name)[0], getattr(batch, name)[k])


def test_min_separation_is_exact_whatever_the_chunking(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    p = _positions(rng, 50, 8)
    whole = min_separation_m(p)
    monkeypatch.setattr("ground_station.safety.PAIR_VALUES_PER_CHUNK", 3 * 28 * 3)  # 3 rows
    np.testing.assert_array_equal(min_separation_m(p), whole)


@pytest.mark.parametrize("n", [64, 97, 300])
def test_min_separation_by_kd_tree_equals_every_pair(n: int) -> None:
    """From KD_TREE_MIN_UAVS UAVs on the k-d tree answers; it equals the every-pair minimum,
    with two UAVs at one point (0) and a sample with a NaN position (NaN, as the pairs say)."""
    from ground_station.safety import KD_TREE_MIN_UAVS, _pairs_min

    assert n >= KD_TREE_MIN_UAVS
    rng = np.random.default_rng(n)
    p = rng.uniform(-50.0, 50.0, size=(12, n, 3))
    p[3, 7] = p[3, 11]  # a collision
    p[5, 2, 1] = np.nan
    tree = min_separation_m(p)
    pairs = _pairs_min(p)
    np.testing.assert_allclose(tree, pairs, rtol=1e-12, atol=0.0)
    assert tree[3] == 0.0 and np.isnan(tree[5]) and np.isnan(pairs[5])


def test_no_window_no_zones_and_an_open_ended_window() -> None:
    rng = np.random.default_rng(5)
    model = _model(rng, 4, zones=())
    t_s = np.array([0.0, 10.0, 50.0])
    p = _positions(rng, 3, 4)
    fig = model.evaluate(t_s, p)
    assert not fig.in_mission.any() and np.isnan(fig.deviation_m).all()
    assert np.isinf(fig.nfz_clearance_m).all() and np.isinf(fig.fleet_nfz_clearance_m).all()
    open_ended = model.evaluate(t_s, p, (5.0, math.nan))
    assert open_ended.in_mission.tolist() == [False, True, True]


def test_the_plan_flown_exactly_has_zero_deviation_and_its_own_triangle() -> None:
    rng = np.random.default_rng(9)
    model = _model(rng, 7)
    start = 2.0
    t_s = np.linspace(start, start + 22.0, 23)
    desired, velocity = model.desired_state(t_s, start)
    fig = model.evaluate(t_s, desired, (start, start + 22.0))
    np.testing.assert_array_equal(fig.deviation_m, 0.0)
    assert np.all(velocity[..., 2] == 0.0)
    assert fig.lambda1[0] == pytest.approx(1.0) and fig.lambda2[0] == pytest.approx(1.0)
