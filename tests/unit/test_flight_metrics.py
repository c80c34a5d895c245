"""`sim.run.metrics.flight_metrics` in chunks: the same figures as over the flight at once."""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pytest

from ground_station.plan_io import plan_alphas
from ground_station.planner.planning import plan_deformation
from ground_station.safety import SafetyModel
from ground_station.scenario import Scenario, load_scenario
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory
from sim.run import metrics
from sim.run.metrics import FlightMetrics, flight_metrics

CASE1 = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "case1.toml"
START_S = 5.0


class Flight(NamedTuple):
    scenario: Scenario
    trajectory: LeaderTrajectory
    alphas: npt.NDArray[np.float64]
    t_s: npt.NDArray[np.float64]
    positions_enu_m: npt.NDArray[np.float64]

    def metrics(self, end_s: float, chunk: int = 1 << 40) -> FlightMetrics:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(metrics, "METRIC_UAV_SAMPLES_PER_CHUNK", chunk)
            return flight_metrics(
                self.scenario, self.trajectory, self.alphas, self.t_s, self.positions_enu_m,
                START_S, end_s,
            )  # fmt: skip


def _flight(seed: int) -> Flight:
    """Case 1's plan flown with noise: every UAV near its r_HT from START_S on."""
    scenario = load_scenario(CASE1)
    trajectory = build_leader_trajectory(plan_deformation(scenario, progress=False), scenario)
    alphas = plan_alphas(scenario)
    model = SafetyModel(trajectory, alphas, scenario.leaders_initial, scenario.zones, scenario.z_m)
    rng = np.random.default_rng(seed)
    t_s = np.arange(0.0, 60.0, 0.5)
    desired, _ = model.desired_state(np.maximum(t_s, START_S), START_S)
    return Flight(scenario, trajectory, alphas, t_s, desired + rng.normal(0.0, 0.3, desired.shape))


@pytest.mark.parametrize("chunk", [1, 18, 19, 100, 18 * 7 + 5])
@pytest.mark.parametrize("end_s", [40.0, math.nan])
def test_chunked_figures_are_the_whole_flights(chunk: int, end_s: float) -> None:
    flight = _flight(chunk)
    whole = flight.metrics(end_s)
    assert flight.metrics(end_s, chunk) == whole
    assert math.isfinite(whole.max_deviation_m) and whole.min_separation_m > 0


@pytest.mark.filterwarnings("ignore:invalid value encountered in distance")
def test_a_nan_sample_in_any_chunk_is_a_nan_figure() -> None:
    flight = _flight(0)
    flight.positions_enu_m[37, 4, 0] = math.nan
    whole, chunked = flight.metrics(math.nan), flight.metrics(math.nan, 18 * 3)
    assert math.isnan(whole.min_separation_m) and math.isnan(chunked.min_separation_m)
    assert math.isnan(whole.max_deviation_m) and math.isnan(chunked.max_deviation_m)
    assert chunked.nfz_violations == whole.nfz_violations
