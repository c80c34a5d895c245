"""Scenario files and their validated loader (ground_station.scenario)."""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.errors import ScenarioError
from ground_station.scenario import (
    Scenario,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

pytestmark = pytest.mark.unit

SCENARIOS = Path(__file__).resolve().parents[2] / "sim" / "scenarios"
CASES = ("case1", "case2")


def _case1_data() -> dict[str, Any]:
    with (SCENARIOS / "case1.toml").open("rb") as fh:
        return tomllib.load(fh)


CASE1 = _case1_data()


# The mutation tests start from case 1 with one tall "tower" (x 24..30, y 14..40) as the only
# zone, so that their zone coordinates do not depend on how the shipped file is tuned.
TOWER = [[24.0, 14.0], [30.0, 14.0], [30.0, 40.0], [24.0, 40.0]]


def fresh() -> dict[str, Any]:
    data = copy.deepcopy(CASE1)
    data["no_fly_zones"] = [{"name": "tower", "vertices_xy_m": copy.deepcopy(TOWER)}]
    return data


def lattice_followers(tri: np.ndarray) -> list[list[float]]:
    out = []
    for i in range(5, 0, -1):
        for j in range(6 - i, 0, -1):
            k = 7 - i - j
            p = (i * tri[0] + j * tri[1] + k * tri[2]) / 7.0
            out.append([round(float(p[0]), 4), round(float(p[1]), 4)])
    return out


# ---- the shipped scenarios -------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES)
def test_shipped_scenario_loads_and_satisfies_theorem_1(case: str) -> None:
    s = load_scenario(SCENARIOS / f"{case}.toml")
    assert isinstance(s, Scenario)
    assert s.name == case
    assert s.n_uavs == 18
    assert len(s.followers_initial_xy_m) == 15
    alphas = alpha_weights(s.leaders_initial, s.followers_initial)
    assert np.all(alphas > 1e-9), "followers strictly inside the initial triangle"
    sb = safety_bounds(s.leaders_initial, s.followers_initial, s.epsilon_m, s.delta_m)
    assert sb.delta_max_m > 0.0
    assert sb.lambda_min < 0.82
    q, _ = jacobian_and_displacement(s.leaders_target, s.leaders_initial)
    lam1, lam2 = (float(v) for v in deformation_eigenvalues(q))
    assert lam1 >= sb.lambda_min
    assert lam1 == pytest.approx(0.825, abs=1e-3)
    assert lam2 == pytest.approx(0.909, abs=1e-3)


@pytest.mark.parametrize("case", CASES)
def test_shipped_scenario_values(case: str) -> None:
    s = load_scenario(SCENARIOS / f"{case}.toml")
    assert s.followers_initial_xy_m == tuple(tuple(p) for p in lattice_followers(s.leaders_initial))
    assert s.leaders_target_xy_m == ((50.0, 5.0), (50.0, 20.0), (35.0, 15.0))
    assert (s.z_m, s.epsilon_m, s.delta_m, s.dp_m, s.dt_s) == (10.0, 0.35, 0.5, 1.0, 4.0)
    assert s.cost_model == "paper"
    assert s.zeta_h == 10.0
    # Two buildings leaving a 14 m canyon (12.3 m once inflated by epsilon + delta).
    south, north = s.no_fly_zones
    assert north[0][1] - south[2][1] == pytest.approx(14.0)
    assert (south[0][0], south[1][0]) == (24.0, 30.0)
    assert s.airframe.max_tilt_rad == pytest.approx(math.radians(30.0))
    assert (s.home.lat_deg, s.home.lon_deg, s.home.alt_m) == (42.2936, -83.7166, 260.0)
    assert s.planner.max_expansions == 2_000_000
    if case == "case1":
        assert s.leaders_initial_xy_m == ((5.0, 5.0), (20.0, 15.0), (5.0, 25.0))
        assert not s.presence.time_varying
        assert len(s.presence.bumps) == 3
    else:
        assert s.leaders_initial_xy_m == ((5.0, 10.0), (20.0, 20.0), (5.0, 30.0))
        assert s.presence.time_varying
        (walker,) = s.presence.bumps
        assert walker.centre_at(200.0) == pytest.approx((5.0, 25.0))


@pytest.mark.parametrize("case", CASES)
def test_round_trip_through_json(case: str) -> None:
    s = load_scenario(SCENARIOS / f"{case}.toml")
    d = scenario_to_dict(s)
    text = json.dumps(d, allow_nan=False)
    assert scenario_from_dict(json.loads(text)) == s
    assert scenario_from_dict(d) == s
    assert d["no_fly_zones"][0][0] == [24.0, 0.0]
    assert d["cost_model"] == "paper"
    assert set(d["presence"]["bumps"][0]) >= {"peak", "centre_xy_m", "sigma_m", "t_end_s"}


def test_from_dict_rejects_bad_resolved_data() -> None:
    d = scenario_to_dict(load_scenario(SCENARIOS / "case1.toml"))
    d["bounds"]["colour"] = "red"
    d["dt_s"] = "4.0"
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(d)
    fields = {p.field for p in exc.value.problems}
    assert {"bounds.colour", "dt_s"} <= fields


def test_ints_accepted_for_floats_and_clockwise_zone_normalised() -> None:
    data = fresh()
    data["safety"]["delta_m"] = 0.5
    data["grid"]["dp_m"] = 1
    data["no_fly_zones"][0]["vertices_xy_m"] = [[24, 14], [24, 40], [30, 40], [30, 14]]
    s = parse_scenario(data, "test")
    assert s.dp_m == 1.0 and isinstance(s.dp_m, float)
    (zone,) = s.zones
    x, y = zone[:, 0], zone[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert signed_area > 0.0, "normalised to counter-clockwise"


def test_optional_tables_default() -> None:
    data = fresh()
    del data["planner"]
    del data["presence"]
    del data["no_fly_zones"]
    s = parse_scenario(data, "test")
    assert s.planner.max_expansions == 2_000_000 and s.planner.merge_collinear
    assert s.planner.time_limit_s == 60.0 and s.planner.max_memory_mb == 2048.0
    assert s.planner.mode == "exact" and s.planner.anytime_budget_s == 1.0
    assert s.presence.bumps == ()
    assert s.no_fly_zones == ()


def test_cost_model_defaults_to_exposure() -> None:
    """README and the case files say `exposure` is the model when cost.model is omitted."""
    data = fresh()
    data["cost"]["model"] = "paper"
    assert parse_scenario(data, "test").cost_model == "paper"
    del data["cost"]["model"]
    assert parse_scenario(data, "test").cost_model == "exposure"


# ---- bad scenarios: one mutation each ----------------------------------------------------------


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node: Any = d
        for p in parents:
            node = node[int(p)] if p.isdigit() else node[p]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


def _delete(table: str, key: str) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        del d[table][key]

    return mutate


def _add_follower(xy: list[float]) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        d["formation"]["followers_initial_xy_m"].append(xy)

    return mutate


def _both(
    a: Callable[[dict[str, Any]], None], b: Callable[[dict[str, Any]], None]
) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        a(d)
        b(d)

    return mutate


HALF_TARGET = [[50.0, 5.0], [50.0, 13.0], [42.0, 10.0]]
L_SHAPE = [[24.0, 14.0], [30.0, 14.0], [30.0, 20.0], [27.0, 20.0], [27.0, 40.0], [24.0, 40.0]]

# (id, mutation, expected dotted field, expected offending value as it appears in the message)
BAD: list[tuple[str, Callable[[dict[str, Any]], None], str, str]] = [
    ("missing_key", _delete("safety", "delta_m"), "safety.delta_m", "None"),
    ("missing_table", lambda d: d.pop("home"), "home", "None"),
    ("unknown_key", _set("formation.colour", "red"), "formation.colour", "'red'"),
    ("unknown_top_key", _set("speed", 3), "speed", "3"),
    ("wrong_type", _set("grid.dp_m", "1.0"), "grid.dp_m", "'1.0'"),
    ("bool_for_number", _set("formation.z_m", True), "formation.z_m", "True"),
    ("non_finite", _set("formation.z_m", math.inf), "formation.z_m", "inf"),
    ("nan", _set("airframe.mass_kg", math.nan), "airframe.mass_kg", "nan"),
    ("negative_epsilon", _set("safety.epsilon_m", -0.35), "safety.epsilon_m", "-0.35"),
    ("zero_dp", _set("grid.dp_m", 0.0), "grid.dp_m", "0.0"),
    ("zero_dt", _set("timing.dt_s", 0), "timing.dt_s", "0"),
    ("negative_zeta_h", _set("cost.zeta_h", -0.1), "cost.zeta_h", "-0.1"),
    ("zero_zeta_s", _set("cost.zeta_s", 0.0), "cost.zeta_s", "0.0"),
    ("zero_mass", _set("airframe.mass_kg", 0.0), "airframe.mass_kg", "0.0"),
    ("peak_above_one", _set("presence.bumps.1.peak", 1.5), "presence.bumps[1].peak", "1.5"),
    ("zero_sigma", _set("presence.bumps.2.sigma_m", 0.0), "presence.bumps[2].sigma_m", "0.0"),
    (
        "bump_ends_before_start",
        _set("presence.bumps.0.t_end_s", -5.0),
        "presence.bumps[0].t_end_s",
        "-5.0",
    ),
    ("bounds_min_ge_max", _set("grid.x_max_m", 0.0), "grid.x_max_m", "0.0"),
    (
        "two_leaders",
        _set("formation.leaders_target_xy_m", [[50.0, 5.0], [50.0, 20.0]]),
        "formation.leaders_target_xy_m",
        "[[50.0, 5.0], [50.0, 20.0]]",
    ),
    (
        "leader_not_a_pair",
        _set("formation.leaders_initial_xy_m.1", [20.0]),
        "formation.leaders_initial_xy_m[1]",
        "[20.0]",
    ),
    (
        "follower_string",
        _set("formation.followers_initial_xy_m.3", [11.4286, "x"]),
        "formation.followers_initial_xy_m[3][1]",
        "'x'",
    ),
    (
        "follower_outside",
        _set("formation.followers_initial_xy_m.3", [30.0, 30.0]),
        "formation.followers_initial_xy_m[3]",
        "[30.0, 30.0]",
    ),
    (
        "follower_on_edge",
        _set("formation.followers_initial_xy_m.5", [5.0, 15.0]),
        "formation.followers_initial_xy_m[5]",
        "[5.0, 15.0]",
    ),
    (
        "degenerate_target",
        _set("formation.leaders_target_xy_m", [[50.0, 5.0], [50.0, 20.0], [50.0, 35.0]]),
        "formation.leaders_target_xy_m",
        "[[50.0, 5.0], [50.0, 20.0], [50.0, 35.0]]",
    ),
    (
        "degenerate_initial",
        _set("formation.leaders_initial_xy_m", [[5.0, 5.0], [5.0, 15.0], [5.0, 25.0]]),
        "formation.leaders_initial_xy_m",
        "[[5.0, 5.0], [5.0, 15.0], [5.0, 25.0]]",
    ),
    (
        "flipped_target",
        _set("formation.leaders_target_xy_m", [[50.0, 5.0], [35.0, 15.0], [50.0, 20.0]]),
        "formation.leaders_target_xy_m",
        "[[50.0, 5.0], [35.0, 15.0], [50.0, 20.0]]",
    ),
    (
        "target_off_grid",
        _set("formation.leaders_target_xy_m.2", [35.5, 15.0]),
        "formation.leaders_target_xy_m[2]",
        "[35.5, 15.0]",
    ),
    (
        "initial_outside_bounds",
        _set("formation.leaders_initial_xy_m.0", [5.0, -1.0]),
        "formation.leaders_initial_xy_m[0]",
        "[5.0, -1.0]",
    ),
    (
        "target_in_zone",
        _set("formation.leaders_target_xy_m.2", [27.0, 20.0]),
        "formation.leaders_target_xy_m[2]",
        "[27.0, 20.0]",
    ),
    (
        "target_too_close_to_zone",
        _both(_set("safety.delta_m", 0.7), _set("formation.leaders_target_xy_m.2", [31.0, 20.0])),
        "formation.leaders_target_xy_m[2]",
        "[31.0, 20.0]",
    ),
    (
        "target_triangle_crosses_zone",
        _set("formation.leaders_target_xy_m", [[20.0, 5.0], [40.0, 5.0], [35.0, 20.0]]),
        "formation.leaders_target_xy_m",
        "[[20.0, 5.0], [40.0, 5.0], [35.0, 20.0]]",
    ),
    (
        "followers_too_close_d_s",
        _add_follower([7.4429, 9.2857]),
        "formation.followers_initial_xy_m",
        "0.3",
    ),
    (
        "follower_near_side_d_b",
        _add_follower([5.2, 15.0]),
        "formation.followers_initial_xy_m",
        "0.2",
    ),
    ("delta_above_delta_max", _set("safety.delta_m", 1.0), "safety.delta_m", "1.0"),
    (
        "target_violates_lambda_min",
        _set("formation.leaders_target_xy_m", HALF_TARGET),
        "formation.leaders_target_xy_m",
        repr(HALF_TARGET),
    ),
    (
        "non_convex_zone",
        _set("no_fly_zones.0.vertices_xy_m", L_SHAPE),
        "no_fly_zones[0].vertices_xy_m",
        repr(L_SHAPE),
    ),
    (
        "self_intersecting_zone",
        _set(
            "no_fly_zones.0.vertices_xy_m", [[24.0, 14.0], [30.0, 40.0], [30.0, 14.0], [24.0, 40.0]]
        ),
        "no_fly_zones[0].vertices_xy_m",
        "[[24.0, 14.0], [30.0, 40.0], [30.0, 14.0], [24.0, 40.0]]",
    ),
    (
        "two_vertex_zone",
        _set("no_fly_zones.0.vertices_xy_m", [[24.0, 14.0], [30.0, 14.0]]),
        "no_fly_zones[0].vertices_xy_m",
        "[[24.0, 14.0], [30.0, 14.0]]",
    ),
    ("dt_too_small", _set("timing.dt_s", 1.0), "timing.dt_s", "1.0"),
    ("cannot_hover", _set("airframe.max_thrust_n", 10.0), "airframe.max_thrust_n", "10.0"),
    ("unknown_cost_model", _set("cost.model", "fastest"), "cost.model", "'fastest'"),
    ("zero_expansions", _set("planner.max_expansions", 0), "planner.max_expansions", "0"),
    ("float_expansions", _set("planner.max_expansions", 2.5), "planner.max_expansions", "2.5"),
    ("zero_time_limit", _set("planner.time_limit_s", 0.0), "planner.time_limit_s", "0.0"),
    ("zero_memory_limit", _set("planner.max_memory_mb", 0), "planner.max_memory_mb", "0"),
    ("negative_memory_limit", _set("planner.max_memory_mb", -1.5), "planner.max_memory_mb", "-1.5"),
    ("string_memory_limit", _set("planner.max_memory_mb", "2GB"), "planner.max_memory_mb", "'2GB'"),
    ("unknown_planner_mode", _set("planner.mode", "fast"), "planner.mode", "'fast'"),
    ("zero_anytime_budget", _set("planner.anytime_budget_s", 0), "planner.anytime_budget_s", "0"),
    ("latitude", _set("home.lat_deg", 95.0), "home.lat_deg", "95.0"),
    ("empty_name", _set("name", ""), "name", "''"),
]


@pytest.mark.parametrize(
    ("mutate", "field", "value"), [b[1:] for b in BAD], ids=[b[0] for b in BAD]
)
def test_bad_scenario_names_field_and_value(
    mutate: Callable[[dict[str, Any]], None], field: str, value: str
) -> None:
    data = fresh()
    mutate(data)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "case1-mutated")
    message = str(exc.value)
    assert message.startswith("case1-mutated: ")
    matching = [p for p in exc.value.problems if p.field == field]
    assert matching, f"no problem on {field!r} in: {message}"
    assert f"{field}: " in message
    assert any(f"(got {value})" in str(p) for p in matching), message


def test_bad_messages_say_why() -> None:
    cases = {
        ("timing.dt_s", 1.0): "dt_s >= 1.65",
        ("safety.delta_m", 1.0): "lambda_min",
        ("formation.leaders_target_xy_m", "half"): "lambda_1 = 0.4436 < lambda_min = 0.6601",
    }
    for (path, value), needle in cases.items():
        data = fresh()
        if value == "half":
            data["formation"]["leaders_target_xy_m"] = HALF_TARGET
        else:
            _set(path, value)(data)
        with pytest.raises(ScenarioError) as exc:
            parse_scenario(data, "x")
        assert needle in str(exc.value)
    data = fresh()
    _add_follower([7.4429, 9.2857])(data)
    with pytest.raises(ScenarioError, match=re.escape("d_s = 0.3 m")):
        parse_scenario(data, "x")
    data = fresh()
    _add_follower([5.2, 15.0])(data)
    with pytest.raises(ScenarioError, match=re.escape("d_b = 0.2 m")):
        parse_scenario(data, "x")


def test_two_bad_fields_both_reported() -> None:
    """A structural error in one table does not hide a semantic error in another."""
    data = fresh()
    data["airframe"]["mass_kg"] = "heavy"
    data["formation"]["followers_initial_xy_m"][3] = [30.0, 30.0]
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "two")
    fields = {p.field: p.value for p in exc.value.problems}
    assert fields["airframe.mass_kg"] == "heavy"
    assert fields["formation.followers_initial_xy_m[3]"] == [30.0, 30.0]
    assert "'heavy'" in str(exc.value) and "[30.0, 30.0]" in str(exc.value)


def test_every_problem_collected() -> None:
    data = fresh()
    data["safety"]["epsilon_m"] = -1.0
    data["cost"]["model"] = "x"
    data["formation"]["leaders_target_xy_m"][2] = [35.5, 15.0]
    data["timing"]["dt_s"] = 0.5
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "many")
    fields = {p.field for p in exc.value.problems}
    assert {
        "safety.epsilon_m",
        "cost.model",
        "formation.leaders_target_xy_m[2]",
        "timing.dt_s",
    } <= fields


# ---- files -------------------------------------------------------------------------------------


def test_toml_syntax_error(tmp_path: Path) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[formation\nz_m = 10\n')
    with pytest.raises(ScenarioError) as exc:
        load_scenario(bad)
    (problem,) = exc.value.problems
    assert problem.field == "file"
    assert "TOML" in problem.reason
    assert str(bad) in str(exc.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path / "nope.toml")
    assert exc.value.problems[0].field == "file"


def test_binary_file(tmp_path: Path) -> None:
    bad = tmp_path / "binary.toml"
    bad.write_bytes(b"\xff\xfe\x00name")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(bad)
    assert exc.value.problems[0].field == "file"


def test_load_equals_parse(tmp_path: Path) -> None:
    s = load_scenario(SCENARIOS / "case1.toml")
    assert parse_scenario(copy.deepcopy(CASE1), str(SCENARIOS / "case1.toml")) == s


# ---- followers_lattice: the follower placement generated from the leaders ----------------


def test_lattice_7_is_case1s_own_follower_list() -> None:
    data = copy.deepcopy(CASE1)
    explicit = load_scenario(SCENARIOS / "case1.toml").followers_initial_xy_m
    del data["formation"]["followers_initial_xy_m"]
    data["formation"]["followers_lattice"] = 7
    assert parse_scenario(data, "lattice").followers_initial_xy_m == explicit


@pytest.mark.parametrize("n", [3, 4, 7, 12, 30])
def test_lattice_points_are_inside_evenly_weighted_and_counted(n: int) -> None:
    from ground_station.scenario import follower_lattice

    tri = np.asarray(CASE1["formation"]["leaders_initial_xy_m"], dtype=np.float64)
    points = follower_lattice(tri, n)
    assert points.shape == ((n - 1) * (n - 2) // 2, 2)
    alphas = alpha_weights(tri, points)
    np.testing.assert_allclose(alphas.sum(axis=1), 1.0, atol=1e-9)
    # every alpha-weight a multiple of 1/n (to the 4-decimal rounding), the smallest 1/n
    assert np.all(np.abs(alphas * n - np.round(alphas * n)) < 1e-3 * n)
    assert alphas.min() > 1.0 / n - 1e-3
    assert len({tuple(p) for p in points.tolist()}) == len(points)  # no two alike


@pytest.mark.parametrize(
    ("formation_edit", "message"),
    [
        ({"followers_lattice": 7}, "not both"),
        ({"followers_initial_xy_m": None}, "one is required"),
        ({"followers_initial_xy_m": None, "followers_lattice": 2}, "greater than or equal to 3"),
        ({"followers_initial_xy_m": None, "followers_lattice": 7.0}, "valid integer"),
        ({"followers_initial_xy_m": None, "followers_lattice": "7"}, "valid integer"),
    ],
)
def test_lattice_bad_values_name_the_field(formation_edit: dict[str, Any], message: str) -> None:
    data = copy.deepcopy(CASE1)
    for key, value in formation_edit.items():
        if value is None:
            del data["formation"][key]
        else:
            data["formation"][key] = value
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "s.toml")
    text = str(info.value)
    assert "formation.followers_lattice" in text and message in text, text


def test_a_lattice_too_dense_for_the_safety_bounds_is_refused_by_theorem_1() -> None:
    data = copy.deepcopy(CASE1)
    del data["formation"]["followers_initial_xy_m"]
    data["formation"]["followers_lattice"] = 12  # d_s 1.5 m: case1's delta 0.5 m is too big
    with pytest.raises(ScenarioError, match=r"safety\.delta_m"):
        parse_scenario(data, "s.toml")


@pytest.mark.slow
def test_the_shipped_lattice_scenario_validates_and_plans() -> None:
    """sim/scenarios/case1_lattice10.toml, the README's "your own scenario with N UAVs"."""
    from ground_station.planner.planning import plan_deformation

    scenario = load_scenario(SCENARIOS / "case1_lattice10.toml")
    assert len(scenario.followers_initial_xy_m) == 36
    result = plan_deformation(scenario, progress=False)
    assert result.cost > 0 and result.configurations_xy_m.shape[0] > 2
