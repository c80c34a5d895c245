"""A* optimality against an independent uniform-cost search (paper notes 8, 9) and limits.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from ground_station.deformation import (
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.errors import NoValidDeformationError
from ground_station.geometry import hull_zones_clearance_m
from ground_station.planner import astar, kernel
from ground_station.planner.astar import (
    build_problem,
    grid_indices,
    search,
    validate_all_successors,
)
from ground_station.presence import PresenceBump, PresenceField
from ground_station.scenario import (
    XY,
    Airframe,
    Bounds,
    Home,
    PlannerLimits,
    Scenario,
    load_scenario,
)
from tests.reference_planner import Reference, uniform_cost_search

pytestmark = pytest.mark.unit

UCS_NODE_LIMIT = 3000
SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"


def _xy(p: npt.NDArray[np.float64]) -> tuple[float, float]:
    """One (x, y) row as a scenario point."""
    x, y = p
    return (float(x), float(y))


def _triangle(t: npt.NDArray[np.float64]) -> tuple[XY, XY, XY]:
    """The three leader rows of a (3, 2) array as a scenario triangle."""
    a, b, c = t
    return (_xy(a), _xy(b), _xy(c))


def small_scenario(
    seed: int, cost_model: str = "exposure", zone: bool = False, bump: str | None = None
) -> Scenario:
    """Tiny random instance on a 0..5 x 0..5 grid, dp 1, with a valid random target."""
    n = 5
    eps = 0.05
    rng = np.random.default_rng(seed)
    lead = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, 3.0]]) + rng.integers(0, 2, size=2)
    fol: list[XY] = []
    for _ in range(2):
        w = 0.2 + 0.5 * rng.dirichlet([4, 4, 4])
        fol.append(_xy((w / w.sum()) @ lead))
    b0 = safety_bounds(lead, np.array(fol), eps, 0.0)
    lam = rng.uniform(0.45, 0.7)
    delta = lam * (b0.delta_max_m + eps) - eps
    bounds = safety_bounds(lead, np.array(fol), eps, delta)
    zones: tuple[tuple[tuple[float, float], ...], ...] = ()
    if zone:
        cx, cy = rng.uniform(2.5, 4.5, 2)
        zones = (
            (
                (cx - 0.3, cy - 0.3),
                (cx + 0.3, cy - 0.3),
                (cx + 0.3, cy + 0.3),
                (cx - 0.3, cy + 0.3),
            ),
        )
    zarr = tuple(np.array(z) for z in zones)
    target = lead
    for _ in range(2000):
        t = lead + rng.integers(-1, 4, size=(3, 2))
        if np.any(t < 0) or np.any(t > n) or np.allclose(t, lead):
            continue
        q, _ = jacobian_and_displacement(t, lead)
        if deformation_eigenvalues(q)[0] < bounds.lambda_min:
            continue
        if zones and hull_zones_clearance_m(t, zarr) < eps + delta:
            continue
        if zones and hull_zones_clearance_m(lead, zarr) < eps + delta:
            continue
        target = t
        break
    bumps: tuple[PresenceBump, ...] = ()
    if bump == "static":
        c = rng.uniform(1, 5, 2)
        bumps = (PresenceBump(peak=0.8, centre_xy_m=(float(c[0]), float(c[1])), sigma_m=1.0),)
    elif bump == "moving":
        bumps = (
            PresenceBump(
                peak=1.0,
                centre_xy_m=(6.0, 3.0),
                sigma_m=1.0,
                velocity_xy_mps=(-1.0, 0.0),
                t_start_s=0.0,
                t_end_s=3.0,
            ),
        )
    return Scenario(
        name=f"small{seed}",
        leaders_initial_xy_m=_triangle(lead),
        leaders_target_xy_m=_triangle(target),
        followers_initial_xy_m=tuple(fol),
        z_m=10.0,
        epsilon_m=eps,
        delta_m=float(delta),
        dp_m=1.0,
        dt_s=1.0,
        zeta_s=1.0,
        zeta_h=1.0 if bump else 0.0,
        cost_model=cost_model,  # type: ignore[arg-type]
        bounds=Bounds(0.0, float(n), 0.0, float(n)),
        no_fly_zones=zones,
        presence=PresenceField(bumps),
        airframe=Airframe(1.5, 30.0, 0.5, 5.0, 3.0, 2.0),
        home=Home(42.0, -83.0, 260.0),
        planner=PlannerLimits(100_000, 60.0, True),
    )


INSTANCES = [
    (3, "exposure", True, "static"),
    (3, "paper", True, "moving"),
    (4, "exposure", False, None),
    (1, "paper", False, "static"),
    (1, "exposure", False, "moving"),
    (2, "exposure", True, "static"),
]


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "cost_model", "zone", "bump"), INSTANCES)
def test_astar_matches_uniform_cost_search(
    seed: int, cost_model: str, zone: bool, bump: str | None
) -> None:
    scenario = small_scenario(seed, cost_model, zone, bump)
    ref = Reference(scenario)
    assert ref.time_varying == (bump == "moving")
    ucs_cost, ucs_path = uniform_cost_search(ref, UCS_NODE_LIMIT)
    problem = build_problem(scenario)
    result = search(problem, max_expansions=100_000, time_limit_s=60.0, progress=False)
    assert result.cost == pytest.approx(ucs_cost, rel=1e-9, abs=1e-12)
    conf = result.configurations_xy_m
    np.testing.assert_allclose(conf[0], scenario.leaders_initial, atol=1e-9)
    np.testing.assert_allclose(conf[-1], scenario.leaders_target, atol=1e-9)
    assert ref.path_cost(conf) == pytest.approx(result.cost, rel=1e-9, abs=1e-12)
    assert result.cost_distance + result.cost_presence == pytest.approx(result.cost, rel=1e-9)
    # the UCS path re-checks too (sanity of the reference itself)
    assert ref.path_cost(ref.positions(np.array(ucs_path))) == pytest.approx(ucs_cost, rel=1e-9)
    # admissible at the start
    h0 = float(kernel.heuristic(problem.h_tables, problem.start_idx))
    assert h0 == pytest.approx(result.heuristic_start)
    assert h0 <= ucs_cost + 1e-9
    # consistent on sampled valid edges from states along the optimal path and their successors
    rng = np.random.default_rng(seed)
    states = [(c, min(k, ref.nt - 1) if ref.time_varying else 0) for k, c in enumerate(ucs_path)]
    checked = 0
    for cfg, k in states:
        succ = ref.successors(cfg, k)
        for i in rng.permutation(len(succ))[:40]:
            nxt, _, cost = succ[i]
            h_c = float(kernel.heuristic(problem.h_tables, np.array(cfg, dtype=np.int64)))
            h_n = float(kernel.heuristic(problem.h_tables, np.array(nxt, dtype=np.int64)))
            assert h_c <= cost + h_n + 1e-9, (cfg, nxt, h_c, cost, h_n)
            checked += 1
    assert checked > 0


# --------------------------------------------------------------------------------------------
# limits and failure reasons
# --------------------------------------------------------------------------------------------


def test_node_limit_reports_closest_configuration() -> None:
    scenario = small_scenario(2, "exposure", True, "static")
    problem = build_problem(scenario)
    with pytest.raises(NoValidDeformationError) as info:
        search(problem, max_expansions=1, time_limit_s=60.0, progress=False)
    assert info.value.reason == "node_limit"
    assert "closest configuration" in str(info.value)


def test_node_limit_five_on_harder_instance() -> None:
    base = small_scenario(4, "exposure", True, "static")
    scenario = dataclasses.replace(
        base,
        bounds=Bounds(0.0, 12.0, 0.0, 12.0),
        leaders_target_xy_m=tuple(  # type: ignore[arg-type]
            (x + 7.0, y + 7.0) for x, y in base.leaders_initial_xy_m
        ),
        no_fly_zones=(),
    )
    problem = build_problem(scenario)
    with pytest.raises(NoValidDeformationError) as info:
        search(problem, max_expansions=5, time_limit_s=60.0, progress=False)
    assert info.value.reason == "node_limit"
    assert "closest configuration" in str(info.value)


@pytest.mark.slow
def test_zone_wall_is_proved_infeasible_and_exhausts_search(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    base = small_scenario(4, "exposure", False, None)
    lead = base.leaders_initial
    wall = ((-1.0, 4.6), (7.0, 4.6), (7.0, 4.9), (-1.0, 4.9))
    scenario = dataclasses.replace(
        base,
        bounds=Bounds(0.0, 6.0, 0.0, 9.0),
        leaders_target_xy_m=tuple((float(x), float(y) + 5.0) for x, y in lead),  # type: ignore[arg-type]
        no_fly_zones=(wall,),
    )
    # the wall must leave both triangles clear, and cut the grid
    clear = scenario.epsilon_m + scenario.delta_m
    assert hull_zones_clearance_m(scenario.leaders_initial, scenario.zones) >= clear
    assert hull_zones_clearance_m(scenario.leaders_target, scenario.zones) >= clear
    # refused before the search (planner.feasibility: the wall cuts the map in two) ...
    with pytest.raises(NoValidDeformationError) as info:
        build_problem(scenario)
    assert info.value.reason == "infeasible"
    # ... and rightly: with the proof bypassed the search exhausts the reachable space
    monkeypatch.setattr(astar, "prove_infeasible", lambda *_: None)
    with pytest.raises(NoValidDeformationError) as info:
        search(build_problem(scenario), max_expansions=400_000, time_limit_s=120.0, progress=False)
    assert info.value.reason == "search_exhausted"


def test_target_below_lambda_min_is_rejected() -> None:
    base = small_scenario(4, "exposure", False, None)
    lead = base.leaders_initial
    # shrink legs by half: lambda_1 = 0.5 < lambda_min, still on the grid (legs 2 -> 1)
    shrunk = lead[0] + 0.5 * (lead - lead[0])
    scenario = dataclasses.replace(
        base,
        leaders_target_xy_m=tuple((float(x), float(y)) for x, y in shrunk),  # type: ignore[arg-type]
    )
    assert Reference(scenario).lambda_min > 0.5
    with pytest.raises(NoValidDeformationError) as info:
        build_problem(scenario)
    assert info.value.reason == "target_violates_lambda_min"


# --------------------------------------------------------------------------------------------
# the kernel's validity test (with its prefilters) against the reference's plain checks
# --------------------------------------------------------------------------------------------


def _assert_batch_matches_reference(scenario: Scenario, states: np.ndarray) -> int:
    ref = Reference(scenario)
    problem = build_problem(scenario)
    valid = validate_all_successors(problem, states)
    assert valid.shape == (states.shape[0], problem.moves.shape[0])
    for s, cfg in enumerate(states):
        expected = {c for c, _, _ in ref.successors(tuple(int(v) for v in cfg), 0)}  # type: ignore[arg-type]
        got = {tuple(int(v) for v in cfg + problem.moves[m]) for m in np.flatnonzero(valid[s])}
        assert got == expected, (cfg.tolist(), sorted(got ^ expected)[:5])
    return int(valid.sum())


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "cost_model", "zone", "bump"), INSTANCES)
def test_batch_validation_matches_reference(
    seed: int, cost_model: str, zone: bool, bump: str | None
) -> None:
    scenario = small_scenario(seed, cost_model, zone, bump)
    _, ucs_path = uniform_cost_search(Reference(scenario), UCS_NODE_LIMIT)
    assert _assert_batch_matches_reference(scenario, np.array(ucs_path, dtype=np.int64)) > 0


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_batch_validation_matches_reference_on_case_paths(case: str) -> None:
    """Along the case plans the formation grazes lambda_min and the canyon's walls: the regime
    where the Weyl and convexity bounds and the far-from-zones shortcut must not err."""
    scenario = load_scenario(SCENARIOS / f"{case}.toml")
    problem = build_problem(scenario)
    result = search(problem, max_expansions=200_000, time_limit_s=60.0, progress=False)
    states = grid_indices(problem, result.configurations_xy_m)
    picks = np.unique(np.linspace(0, states.shape[0] - 1, 12).round().astype(int))
    assert _assert_batch_matches_reference(scenario, states[picks]) > 0
