"""The planner's infeasibility proofs (issue 14, point 2): sound, fast, naming the constraint.

Soundness is checked three ways: the geometric lemmas the proofs rest on (a valid triangle
holds the disk of radius lambda_min x inradius and is at least lambda_min x width(T0) wide),
small gates where the exhaustive search (with the proof bypassed) confirms every refusal,
and feasible instances (the case studies, gates the planner flies) never refused.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ground_station.deformation import safety_bounds
from ground_station.errors import NoValidDeformationError
from ground_station.planner import astar, planning
from ground_station.planner.feasibility import (
    incircle,
    prove_infeasible,
    triangle_width_m,
)
from ground_station.presence import PresenceField
from ground_station.scenario import (
    Airframe,
    Bounds,
    Home,
    PlannerLimits,
    Scenario,
    load_scenario,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"


def _lambda_min(s: Scenario) -> float:
    return safety_bounds(s.leaders_initial, s.followers_initial, s.epsilon_m, s.delta_m).lambda_min


def _edge_distances(tri: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Signed distance of a point from each edge line of a counter-clockwise triangle."""
    out = []
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        e = b - a
        out.append((e[0] * (point[1] - a[1]) - e[1] * (point[0] - a[0])) / np.linalg.norm(e))
    return np.array(out)


def test_incircle_and_width_of_a_3_4_5_triangle() -> None:
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    c = incircle(tri)
    assert c.radius_m == pytest.approx(1.0)
    np.testing.assert_allclose(c.centre_of(tri), [1.0, 1.0])
    assert triangle_width_m(tri) == pytest.approx(2.4)  # 2 x area 6 / longest side 5


def test_every_valid_triangle_holds_the_disk_and_the_width() -> None:
    """The lemmas: T = Q T0 + d with sigma_min(Q) >= lam holds the disk of radius lam r0 about
    the image of T0's incentre, and is at least lam x width(T0) wide."""
    rng = np.random.default_rng(14)
    for _ in range(2000):
        t0 = rng.uniform(-10, 10, (3, 2))
        e1, e2 = t0[1] - t0[0], t0[2] - t0[0]
        if e1[0] * e2[1] - e1[1] * e2[0] <= 1.0:
            continue  # counter-clockwise, not degenerate
        lam = rng.uniform(0.05, 1.0)
        s_min = lam * rng.uniform(1.0, 1.5)
        s_max = s_min * rng.uniform(1.0, 4.0)
        r1, r2 = (rng.uniform(0, 2 * np.pi) for _ in range(2))
        rot = [np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]]) for r in (r1, r2)]
        q = rot[0] @ np.diag([s_min, s_max]) @ rot[1]
        t = t0 @ q.T + rng.uniform(-50, 50, 2)
        c = incircle(t0)
        inside = _edge_distances(t, c.centre_of(t))
        assert np.all(inside >= lam * c.radius_m - 1e-9)
        assert triangle_width_m(t) >= lam * triangle_width_m(t0) - 1e-9


def _small_gate(gap_m: float) -> Scenario:
    """A 14 x 8 m map, a wall of two blocks at x 6..8 with a gap centred on y = 4; lambda_min
    0.60, initial width 3 m: the gate proof needs a clear part under 1.8 m (gap < 3 m)."""
    lo, hi = 4.0 - gap_m / 2, 4.0 + gap_m / 2
    return Scenario(
        name="small-gate",
        leaders_initial_xy_m=((1.0, 2.0), (4.0, 4.0), (1.0, 6.0)),
        leaders_target_xy_m=((10.0, 2.0), (13.0, 4.0), (10.0, 6.0)),
        followers_initial_xy_m=((2.0, 4.0),),
        z_m=10.0,
        epsilon_m=0.3,
        delta_m=0.3,
        dp_m=1.0,
        dt_s=1.0,
        zeta_s=1.0,
        zeta_h=0.0,
        cost_model="exposure",
        bounds=Bounds(0.0, 14.0, 0.0, 8.0),
        no_fly_zones=(
            ((6.0, 0.0), (8.0, 0.0), (8.0, lo), (6.0, lo)),
            ((6.0, hi), (8.0, hi), (8.0, 8.0), (6.0, 8.0)),
        ),
        presence=PresenceField(()),
        airframe=Airframe(1.5, 30.0, 0.5, 5.0, 3.0, 2.0),
        home=Home(42.0, -83.0, 260.0),
        planner=PlannerLimits(3_000_000, 600.0, True),
        no_fly_zone_names=("south", "north"),
    )


@pytest.mark.parametrize(("gap_m", "kind"), [(2.0, "disk"), (2.5, "gate"), (2.9, "gate")])
def test_small_gates_too_narrow_are_refused_before_the_search(gap_m: float, kind: str) -> None:
    s = _small_gate(gap_m)
    lam = _lambda_min(s)
    proof = prove_infeasible(s, lam)
    assert proof is not None and proof.kind == kind
    assert set(proof.blocking) == {
        "no-fly zone 'south' (no_fly_zones[0])",
        "no-fly zone 'north' (no_fly_zones[1])",
    }
    assert proof.lambda_needed < lam
    assert proof.passage_width_m == pytest.approx(gap_m, abs=0.3)
    with pytest.raises(NoValidDeformationError) as err:
        astar.build_problem(s)
    assert err.value.reason == "infeasible"
    assert "north" in str(err.value) and "south" in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize("gap_m", [2.0, 2.5, 2.9])
def test_the_exhaustive_search_confirms_every_refusal(
    gap_m: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the proof bypassed, the search explores every reachable configuration (about
    240,000) and finds none at the target: the refusal was right."""
    monkeypatch.setattr(astar, "prove_infeasible", lambda *_: None)
    with pytest.raises(NoValidDeformationError) as err:
        planning.plan_deformation(_small_gate(gap_m), progress=False)
    assert err.value.reason == "search_exhausted"


@pytest.mark.parametrize("gap_m", [3.5, 4.0, 5.0])
def test_small_gates_the_formation_can_pass_are_planned(gap_m: float) -> None:
    s = _small_gate(gap_m)
    assert prove_infeasible(s, _lambda_min(s)) is None
    result = planning.plan_deformation(s, progress=False)
    np.testing.assert_allclose(result.configurations_xy_m[-1], s.leaders_target)


@pytest.mark.parametrize("name", ["case1.toml", "case2.toml", "case1_lattice10.toml"])
def test_the_case_studies_are_not_refused(name: str) -> None:
    s = load_scenario(SCENARIOS / name)
    assert prove_infeasible(s, _lambda_min(s)) is None


def _bench_gate(gap_m: float) -> Scenario:
    base = load_scenario(SCENARIOS / "bench" / "gate_infeasible.toml")
    lo, hi = 30.0 - gap_m / 2, 30.0 + gap_m / 2
    zones = (
        ((48.0, 0.0), (52.0, 0.0), (52.0, lo), (48.0, lo)),
        ((48.0, hi), (52.0, hi), (52.0, 60.0), (48.0, 60.0)),
    )
    return dataclasses.replace(base, no_fly_zones=zones)


def test_the_bench_gate_names_its_blocks_and_the_lambda_needed() -> None:
    s = load_scenario(SCENARIOS / "bench" / "gate_infeasible.toml")
    with pytest.raises(NoValidDeformationError) as err:
        planning.plan_deformation(s, progress=False)
    text = str(err.value)
    assert err.value.reason == "infeasible"
    assert "'south-block'" in text and "'north-block'" in text
    assert "8.00 m wide" in text and "passing would need lambda_1 <=" in text


@pytest.mark.parametrize(
    ("gap_m", "kind"), [(6.0, "disk"), (8.0, "disk"), (9.0, "gate"), (11.5, "gate"), (12.0, None)]
)
def test_bench_gates_by_width(gap_m: float, kind: str | None) -> None:
    """18 UAVs, lambda_min 0.660, initial width 15 m: the disk needs 2 x (3.53 + 0.85) =
    8.76 m, a full altitude 9.90 m + 2 x 0.85 m = 11.60 m."""
    s = _bench_gate(gap_m)
    proof = prove_infeasible(s, _lambda_min(s))
    assert (proof.kind if proof else None) == kind
    if proof is not None:
        assert proof.lambda_needed < proof.lambda_min
