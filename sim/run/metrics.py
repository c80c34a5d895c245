"""The figures a run is judged by: the summary it reports and the safety metrics behind it.

Both kinds of run score a flight here, so their summary.json files carry the same keys
computed the same way: the in-process run (`sim.run.inprocess`, positions sampled every guidance
period) and the multi-process run (`sim.run.launcher`, the downlinked LOCAL_POSITION_NED samples).

Units: distances in metres, times in seconds (simulated time unless named wall_*), positions
in the scenario's local ENU frame, arrays (T,) sample times and (T, N, 3) positions for N UAVs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ground_station.safety import SafetyModel
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FlightSummary:
    """What a run reports in summary.json; the multi-process run writes the same keys.

    Distances in metres, times in seconds. max_deviation_m is the largest |r_i - r_i,HT| over
    the mission window, all UAVs, in 3-D; nfz_violations counts samples (one per UAV per
    period, whole flight) inside a no-fly zone inflated by epsilon; min_nfz_clearance_m is the
    smallest horizontal distance of any UAV to any zone; final_position_error_m is the
    largest 3-D distance of a UAV from its target (at z) at the end of the post-mission hold.
    """

    mission_complete: bool
    vehicles: int
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    min_separation_m: float
    required_separation_m: float
    max_deviation_m: float
    delta_m: float
    nfz_violations: int
    min_nfz_clearance_m: float
    final_position_error_m: float
    mode: str = "in-process"
    mission_start_s: float = math.nan
    mission_end_s: float = math.nan
    failsafes: int = 0
    failure: str | None = None
    """Why the flight did not complete as commanded (None: it did), one line."""
    telemetry_digest: dict[str, Any] | None = None
    """`sim.run.telemetry.FleetTelemetry.telemetry_digest` of the vehicles' frames (None: not
    taken; the multi-process run adds its own from the bus to summary.json)."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in self.__dict__.items():
            out[key] = None if isinstance(value, float) and not math.isfinite(value) else value
        return out


@dataclass(frozen=True)
class FlightMetrics:
    """The safety figures of a flight, from sampled positions (see FlightSummary)."""

    min_separation_m: float
    max_deviation_m: float
    nfz_violations: int
    min_nfz_clearance_m: float

    def summary_fields(self, scenario: Scenario) -> dict[str, Any]:
        """The FlightSummary fields these figures fill, with the bounds they are judged by."""
        return {
            "min_separation_m": self.min_separation_m,
            "required_separation_m": 2.0 * scenario.epsilon_m,
            "max_deviation_m": self.max_deviation_m,
            "delta_m": scenario.delta_m,
            "nfz_violations": self.nfz_violations,
            "min_nfz_clearance_m": self.min_nfz_clearance_m,
        }


METRIC_UAV_SAMPLES_PER_CHUNK = 1 << 17
"""UAV-samples (samples x UAVs) whose figures `flight_metrics` computes at once: it bounds
the temporaries (a shapely point, the deviation and the clearance per UAV-sample: issue 15
measured 770 MB of peak RSS for a 94-UAV in-process flight), whatever the flight's length and
fleet; the figures are reductions (min, max, count), exact whatever the chunking."""


def flight_metrics(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    t_s: FloatArray,
    positions_enu_m: FloatArray,
    mission_start_s: float,
    mission_end_s: float,
) -> FlightMetrics:
    """Separation, deviation from the plan's r_HT in the mission window, no-fly zones.

    t_s (T,) sample times (s); positions_enu_m (T, N, 3). The same function scores the
    in-process flight (every guidance period) and the multi-process one (the downlinked
    LOCAL_POSITION_NED samples), with the figures of `ground_station.safety.SafetyModel`
    (the monitor's, the recorder's safety channel's, the rerun plots'): the mission window
    ends at mission_end_s (NaN: the last sample).
    """
    if not t_s.size:
        return FlightMetrics(math.nan, math.nan, 0, math.inf)
    model = SafetyModel(trajectory, alphas, scenario.leaders_initial, scenario.zones, scenario.z_m)
    end = mission_end_s if not math.isnan(mission_end_s) else float(t_s[-1])
    window = (mission_start_s, end)
    per_chunk = max(1, METRIC_UAV_SAMPLES_PER_CHUNK // max(1, positions_enu_m.shape[1]))
    separations, deviations, clearances = [], [], []
    violations = 0
    for lo in range(0, t_s.shape[0], per_chunk):
        fig = model.evaluate(t_s[lo : lo + per_chunk], positions_enu_m[lo : lo + per_chunk], window)
        separations.append(fig.min_separation_m.min())
        if fig.in_mission.any():
            deviations.append(fig.deviation_m[fig.in_mission].max())
        violations += int(np.count_nonzero(fig.nfz_clearance_m < scenario.epsilon_m))
        clearances.append(fig.nfz_clearance_m.min())
    # (numpy's min and max propagate a NaN, from any chunk, as over the whole flight at once)
    return FlightMetrics(
        min_separation_m=float(np.min(separations)),
        max_deviation_m=float(np.max(deviations)) if deviations else math.nan,
        nfz_violations=violations,
        min_nfz_clearance_m=float(np.min(clearances)),
    )


def scenario_targets(scenario: Scenario, alphas: FloatArray) -> FloatArray:
    """(N, 2) target positions of every UAV: alpha-weights applied to the leaders' targets."""
    return np.asarray(alphas @ scenario.leaders_target, dtype=np.float64)
