"""`sim bench flight`'s fleets: case 1 scaled to N UAVs with Theorem 1's bounds kept."""

from __future__ import annotations

import pytest

from ground_station.deformation import safety_bounds
from ground_station.scenario import load_scenario, scenario_to_dict
from sim.bench_flight import CASE1, fleet_size, lattice_for, scaled_case1
from sim.errors import SimInputError


def test_the_requested_sizes_map_to_the_nearest_lattice() -> None:
    assert [fleet_size(k) for k in (7, 15, 23, 46)] == [18, 94, 234, 993]
    assert [lattice_for(n) for n in (18, 94, 234, 1000)] == [7, 15, 23, 46]
    for n in range(4, 1200):
        lattice = lattice_for(n)
        assert all(abs(fleet_size(lattice) - n) <= abs(fleet_size(k) - n) for k in range(3, 60)), n
    with pytest.raises(SimInputError, match="vehicles: at least 4"):
        lattice_for(3)


def test_lattice_7_is_case_1() -> None:
    mine, case1 = scenario_to_dict(scaled_case1(7)), scenario_to_dict(load_scenario(CASE1))
    for key in ("name", "description"):
        mine.pop(key), case1.pop(key)
    assert mine == case1


@pytest.mark.parametrize("lattice", [10, 15, 23])
def test_scaling_keeps_theorem_1s_bounds(lattice: int) -> None:
    """The lattice keeps its spacing, so d_s, d_b and lambda_min are case 1's."""

    def bounds(s: object) -> tuple[float, ...]:
        sc = scaled_case1(s) if isinstance(s, int) else load_scenario(CASE1)
        b = safety_bounds(sc.leaders_initial, sc.followers_initial, sc.epsilon_m, sc.delta_m)
        return b.d_s_m, b.d_b_m, b.lambda_min

    scenario = scaled_case1(lattice)
    assert scenario.n_uavs == fleet_size(lattice)
    # (case1.toml prints its followers to 4 decimals)
    assert bounds(lattice) == pytest.approx(bounds(None), rel=1e-4)


def test_the_readme_table_has_a_row_per_record() -> None:
    from sim.bench_flight import TABLE_HEADER, table_rows

    flown = {
        "variant": "bus", "vehicles": 94, "networks": 1, "sim_s": 404.7,
        "real_time_factor": 1.66, "cpu_ms_per_vehicle_s": 9.6656,
        "floor_cpu_ms_per_vehicle_s": 0.1216, "ratio_to_floor": 79.53, "peak_rss_mb": 554.7,
        "mission_complete": True, "failure": None, "max_deviation_m": 0.0554, "delta_m": 0.5,
        "frames_per_vehicle_s": {"out:ATTITUDE": 10.0, "out:HEARTBEAT": 1.1, "in:PING": 0.02},
    }  # fmt: skip
    failed = dict(flown, mission_complete=False, failure="take-off TIMEOUT")
    skipped = {"variant": "bus", "vehicles_requested": 1000, "skipped": "5 MAVLink networks"}
    rows = table_rows([flown, failed, skipped])
    columns = TABLE_HEADER.splitlines()[0].count("|")
    assert [row.count("|") for row in rows] == [columns] * 3
    assert (
        "| 94 | 1 | bus | 405 s | 1.66x | 9.67 | 0.122 | 79.5x | 11.1 / 0.02 | 555 MB |" in rows[0]
    )
    assert "not complete: take-off TIMEOUT" in rows[1] and "not flown: 5 MAVLink" in rows[2]
