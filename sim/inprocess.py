"""Formation flight of a whole plan in one process, without a bus (issue 3, section 2).

Every UAV runs the vehicle's own flight software: its autopilot (`vehicle.autopilot`: modes,
arming checks, take-off, mission, landing) and its closed loop (`vehicle.flight_core`: the
14-state model of paper Section VII under the outer and inner loops of Section VIII). The
missions are the ones the ground station would upload: each leader's timed waypoints and
each follower's alpha-weights and leader ids, encoded as MISSION_ITEM_INT fields and decoded
back by the vehicle's decoder (`fleet_wire.mission_items`, `vehicle.mission_protocol`), so
the in-process flight exercises the same mission content as a flight over the bus.

Followers read their leaders' desired states (what a leader broadcasts in
POSITION_TARGET_LOCAL_NED) from the leaders' autopilots in the same period, and combine them
with their alpha-weights (paper Section VI-B), as they will from the bus.

Flight sequence, all in simulated time t_s (s from the start of the run), one guidance
period PERIOD_S at a time: every UAV arms on the ground at its initial position and takes off
to z; once all hold, the mission starts for all at one common time (START_MARGIN_S ahead);
leaders fly their waypoints and report completion, and followers complete when all their
leaders have; every UAV holds for HOLD_AFTER_S, then lands and disarms.

Measured against the plan (not against the vehicles' own guidance): the desired position of
UAV i by the homogeneous transformation, r_i,HT(t) = sum_l alpha_il P_l(t - t_start) at z
(paper eq. globdespos), from the planner's own `LeaderTrajectory`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely

from ground_station.plan_io import build_plan_document, load_plan, write_json_atomic
from ground_station.planner.astar import plan_deformation
from ground_station.scenario import Scenario, load_scenario, scenario_to_dict
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory
from vehicle.airframe import AirframeParams, ControlGains
from vehicle.autopilot import Autopilot, AutopilotConfig, FlightMode
from vehicle.flight_core import advance, hover_state, kinematic_state, pack_setpoints
from vehicle.mission import FollowerMission, LeaderMission, Mission, TimedWaypoint
from vehicle.mission_protocol import items_from_mission, mission_from_items
from vehicle.setpoint import Setpoint

FloatArray = npt.NDArray[np.float64]

# Guidance / autopilot period (s): 50 Hz, as PX4's position controller; physics substeps
# at the flight core's 200 Hz inside each period.
PERIOD_S = 0.02
# The common mission start is this far (s) after the last UAV reached its take-off altitude.
START_MARGIN_S = 1.0
# Hold at the target this long (s) after the mission before landing; the final position
# error is measured at the end of this hold.
HOLD_AFTER_S = 3.0
# A run that has not landed this long (s) after the planned end of the mission is aborted.
TIMEOUT_MARGIN_S = 120.0


class SimError(Exception):
    """Base class of the simulator's errors (bad input to `sim run`)."""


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

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in self.__dict__.items():
            out[key] = None if isinstance(value, float) and not math.isfinite(value) else value
        return out


def resolve_plan(
    scenario_path: str | None, plan_path: str | None
) -> tuple[Scenario, LeaderTrajectory, dict[str, Any]]:
    """The scenario, the leaders' trajectory and the plan document of a run.

    With a plan file, the plan is flown as it is (its embedded scenario); a scenario file
    given as well must be the one the plan was made for. Without one, the scenario is planned.
    """
    if plan_path is not None:
        scenario, trajectory, doc = load_plan(plan_path)
        if scenario_path is not None:
            given = scenario_to_dict(load_scenario(scenario_path))
            if given != scenario_to_dict(scenario):
                raise SimError(
                    f"--plan {plan_path}: planned for scenario {scenario.name!r}, "
                    f"not for {scenario_path}"
                )
        return scenario, trajectory, doc
    if scenario_path is None:
        raise SimError("scenario: give a scenario file or --plan plan.json")
    scenario = load_scenario(scenario_path)
    result = plan_deformation(scenario)
    trajectory = build_leader_trajectory(result, scenario)
    return scenario, trajectory, build_plan_document(scenario, result, trajectory)


def build_missions(
    scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray
) -> list[Mission]:
    """Each UAV's mission as it crosses the link (encoded to MISSION_ITEM_INT and decoded).

    UAV i has system id i + 1; the first three are the leaders. Leader waypoint times are
    relative to the mission start (the first waypoint, at t = 0, is the initial position).
    """
    t0 = float(trajectory.times_s[0])
    leader_sysids = (1, 2, 3)
    missions: list[Mission] = []
    for i in range(scenario.n_uavs):
        mission: Mission
        if i < 3:
            mission = LeaderMission(
                waypoints=tuple(
                    TimedWaypoint(
                        float(t) - t0, (float(p[i, 0]), float(p[i, 1]), float(scenario.z_m))
                    )
                    for t, p in zip(trajectory.times_s, trajectory.waypoints_xy_m, strict=True)
                )
            )
        else:
            a = alphas[i]
            mission = FollowerMission(
                leader_sysids=leader_sysids, alphas=(float(a[0]), float(a[1]), float(a[2]))
            )
        missions.append(
            mission_from_items(items_from_mission(mission), i + 1, frozenset(leader_sysids))
        )
    return missions


def _vehicle_airframe(scenario: Scenario) -> AirframeParams:
    af = scenario.airframe
    return AirframeParams(
        mass_kg=af.mass_kg,
        max_thrust_n=af.max_thrust_n,
        max_tilt_rad=af.max_tilt_rad,
        max_speed_mps=af.max_speed_mps,
        max_accel_mps2=af.max_accel_mps2,
        max_climb_mps=af.max_climb_mps,
    )


class _Recorder:
    """Positions of every UAV at every period, kept in one growing array."""

    def __init__(self, n: int) -> None:
        self._t = np.empty(4096)
        self._pos = np.empty((4096, n, 3))
        self.count = 0

    def add(self, t_s: float, positions_enu_m: FloatArray) -> None:
        if self.count == self._t.shape[0]:
            self._t = np.concatenate([self._t, np.empty_like(self._t)])
            self._pos = np.concatenate([self._pos, np.empty_like(self._pos)])
        self._t[self.count] = t_s
        self._pos[self.count] = positions_enu_m
        self.count += 1

    @property
    def t_s(self) -> FloatArray:
        return self._t[: self.count]

    @property
    def positions_enu_m(self) -> FloatArray:
        return self._pos[: self.count]


def min_pairwise_distance_m(positions_enu_m: FloatArray, chunk: int = 2048) -> float:
    """Smallest distance between two UAVs over all samples: positions (T, N, 3)."""
    n = positions_enu_m.shape[1]
    iu, ju = np.triu_indices(n, k=1)
    best = math.inf
    for k in range(0, positions_enu_m.shape[0], chunk):
        p = positions_enu_m[k : k + chunk]
        d = np.linalg.norm(p[:, iu] - p[:, ju], axis=-1)
        best = min(best, float(d.min()))
    return best


def zone_distances_m(scenario: Scenario, positions_enu_m: FloatArray) -> FloatArray:
    """Horizontal distance (m) of every sample (T, N) to the nearest no-fly zone (0 inside)."""
    flat = positions_enu_m.reshape(-1, 3)[:, :2]
    points = shapely.points(flat)
    best = np.full(flat.shape[0], np.inf)
    for zone in scenario.zones:
        best = np.minimum(best, shapely.distance(shapely.Polygon(zone), points))
    return np.asarray(best.reshape(positions_enu_m.shape[:2]), dtype=np.float64)


def fly_in_process(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    *,
    on_event: Callable[[dict[str, Any]], None] | None = None,
) -> FlightSummary:
    """Fly every UAV of a plan in simulated time; returns the flight's summary."""
    wall0 = time.perf_counter()
    n = scenario.n_uavs
    missions = build_missions(scenario, trajectory, alphas)
    airframe = _vehicle_airframe(scenario)
    gains = ControlGains()
    config = AutopilotConfig(
        takeoff_altitude_m=scenario.z_m,
        max_speed_mps=scenario.airframe.max_speed_mps,
        max_climb_mps=scenario.airframe.max_climb_mps,
        max_accel_mps2=scenario.airframe.max_accel_mps2,
        gcs_link_timeout_s=None,  # no ground station link in one process
    )
    pilots = [Autopilot(i + 1, scenario.z_m, config) for i in range(n)]
    initial = scenario.everyone_initial
    states = np.stack([hover_state((float(p[0]), float(p[1]), 0.0)) for p in initial])
    record = _Recorder(n)
    failsafes = 0
    leaders_done: set[int] = set()

    def emit(t_s: float, pilot: Autopilot) -> None:
        nonlocal failsafes
        for ev in pilot.drain_events():
            if ev.kind == "mode" and pilot.mode is FlightMode.FAILSAFE:
                failsafes += 1
            if ev.kind == "mission_complete" and pilot.sysid <= 3:
                leaders_done.add(pilot.sysid)
            if on_event is not None:
                on_event(
                    {"t_s": round(t_s, 6), "sysid": pilot.sysid, "kind": ev.kind,
                     "text": ev.text, "item": ev.item}
                )  # fmt: skip

    t_s = 0.0
    for pilot, mission, row in zip(pilots, missions, states, strict=True):
        kin = kinematic_state(row, t_s)
        for result in (
            pilot.set_mission(mission, t_s),
            pilot.arm(t_s, kin),
            pilot.takeoff(t_s, kin, scenario.z_m),
        ):
            if not result.accepted:
                raise SimError(f"UAV {pilot.sysid}: {result.reason}")
        emit(t_s, pilot)

    duration_s = trajectory.duration_s
    deadline_s = duration_s + TIMEOUT_MARGIN_S + 60.0
    mission_start_s = math.nan
    mission_end_s = math.nan
    hold_until_s = math.nan
    final_error_m = math.nan
    landing = False
    armed = np.zeros(n, dtype=np.bool_)
    zero = Setpoint(0.0, (0.0, 0.0, 0.0))
    while t_s < deadline_s:
        setpoints: list[Setpoint] = []
        leader_sp: dict[int, Setpoint] = {}
        for i, pilot in enumerate(pilots):
            sp = pilot.update(t_s, kinematic_state(states[i], t_s), leader_sp)
            if i < 3 and pilot.current_setpoint is not None:
                leader_sp[pilot.sysid] = pilot.current_setpoint
            armed[i] = pilot.armed and sp is not None
            setpoints.append(sp if sp is not None else zero)
            emit(t_s, pilot)
        record.add(t_s, states[:, 0:3])

        # Sequencing, as a ground station would command it.
        if math.isnan(mission_start_s) and all(p.mode is FlightMode.HOLD for p in pilots):
            mission_start_s = t_s + START_MARGIN_S
            for i, pilot in enumerate(pilots):
                result = pilot.start_mission(
                    t_s, kinematic_state(states[i], t_s), start_at_s=mission_start_s
                )
                if not result.accepted:
                    raise SimError(f"UAV {pilot.sysid}: {result.reason}")
                emit(t_s, pilot)
        if math.isnan(mission_end_s) and len(leaders_done) == 3:
            mission_end_s = t_s
            hold_until_s = t_s + HOLD_AFTER_S
            for pilot in pilots[3:]:
                for sysid in (1, 2, 3):
                    pilot.leader_mission_complete(t_s, sysid)
                emit(t_s, pilot)
        if not landing and not math.isnan(hold_until_s) and t_s >= hold_until_s:
            target = np.column_stack([scenario_targets(scenario, alphas), np.full(n, scenario.z_m)])
            final_error_m = float(np.linalg.norm(states[:, 0:3] - target, axis=1).max())
            landing = True
            for i, pilot in enumerate(pilots):
                pilot.land(t_s, kinematic_state(states[i], t_s))
                emit(t_s, pilot)
        if landing and all(p.mode is FlightMode.STANDBY and not p.armed for p in pilots):
            break
        if any(p.mode is FlightMode.FAILSAFE for p in pilots) and math.isnan(mission_end_s):
            landing = True  # failsafe lands by itself; wait for touchdown, then stop
        pos, vel, acc, yaw = pack_setpoints(setpoints)
        states = advance(states, pos, vel, acc, yaw, armed, PERIOD_S, airframe, gains)
        t_s = round(t_s + PERIOD_S, 9)

    landed = landing and all(p.mode is FlightMode.STANDBY and not p.armed for p in pilots)
    complete = bool(landed and len(leaders_done) == 3 and failsafes == 0)
    t = record.t_s
    positions = record.positions_enu_m
    metrics = flight_metrics(
        scenario, trajectory, alphas, t, positions, mission_start_s, mission_end_s
    )
    wall = time.perf_counter() - wall0
    return FlightSummary(
        mission_complete=complete,
        vehicles=n,
        sim_time_s=float(t_s),
        wall_time_s=wall,
        real_time_factor=float(t_s) / wall if wall > 0 else math.inf,
        min_separation_m=metrics.min_separation_m,
        required_separation_m=2.0 * scenario.epsilon_m,
        max_deviation_m=metrics.max_deviation_m,
        delta_m=scenario.delta_m,
        nfz_violations=metrics.nfz_violations,
        min_nfz_clearance_m=metrics.min_nfz_clearance_m,
        final_position_error_m=final_error_m,
        mission_start_s=mission_start_s,
        mission_end_s=mission_end_s,
        failsafes=failsafes,
    )


@dataclass(frozen=True)
class FlightMetrics:
    """The safety figures of a flight, from sampled positions (see FlightSummary)."""

    min_separation_m: float
    max_deviation_m: float
    nfz_violations: int
    min_nfz_clearance_m: float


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
    LOCAL_POSITION_NED samples).
    """
    deviation = math.nan
    if not math.isnan(mission_start_s) and t_s.size:
        end = mission_end_s if not math.isnan(mission_end_s) else float(t_s[-1])
        window = (t_s >= mission_start_s) & (t_s <= end)
        if window.any():
            pos_l, _, _ = trajectory.sample(t_s[window] - mission_start_s + trajectory.times_s[0])
            desired_xy = np.einsum("nl,tlj->tnj", alphas, pos_l)
            desired = np.concatenate(
                [desired_xy, np.full((*desired_xy.shape[:2], 1), scenario.z_m)], axis=-1
            )
            deviation = float(np.linalg.norm(positions_enu_m[window] - desired, axis=-1).max())
    if scenario.zones and t_s.size:
        nfz_d = zone_distances_m(scenario, positions_enu_m)
    else:
        nfz_d = np.full(1, np.inf)
    return FlightMetrics(
        min_separation_m=min_pairwise_distance_m(positions_enu_m) if t_s.size else math.nan,
        max_deviation_m=deviation,
        nfz_violations=int(np.count_nonzero(nfz_d < scenario.epsilon_m)),
        min_nfz_clearance_m=float(nfz_d.min()),
    )


def scenario_targets(scenario: Scenario, alphas: FloatArray) -> FloatArray:
    """(N, 2) target positions of every UAV: alpha-weights applied to the leaders' targets."""
    return np.asarray(alphas @ scenario.leaders_target, dtype=np.float64)


def run_in_process(
    scenario_path: str | None,
    plan_path: str | None,
    log_dir: str | Path,
    *,
    figures: bool = True,
) -> FlightSummary:
    """`sim run --in-process`: plan (or load the plan), fly, write the run folder.

    Writes LOG_DIR/plan.json, the plan's figures (unless figures=False), LOG_DIR/events.jsonl
    (every autopilot event, one JSON object per line, in simulated time) and
    LOG_DIR/summary.json (atomically, last).
    """
    scenario, trajectory, doc = resolve_plan(scenario_path, plan_path)
    out = Path(log_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "plan.json", doc)
    if figures:
        from ground_station.figures import write_figures

        write_figures(scenario, trajectory, doc, out)
    alphas = np.asarray(doc["alphas"], dtype=np.float64)
    events_path = out / "events.jsonl"
    tmp = events_path.with_suffix(".jsonl.partial")
    with tmp.open("w", encoding="utf-8") as events:

        def write_event(event: dict[str, Any]) -> None:
            events.write(json.dumps(event) + "\n")

        summary = fly_in_process(scenario, trajectory, alphas, on_event=write_event)
    tmp.replace(events_path)
    record = summary.to_dict()
    record["scenario"] = scenario.name
    record["period_s"] = PERIOD_S
    record["epsilon_m"] = scenario.epsilon_m
    write_json_atomic(out / "summary.json", record)
    return summary
