"""Formation flight of a whole plan in one process, without a bus, recorded as if on one.

The vehicles are the bus run's own flight software: ONE `vehicle.host.VehicleHost` holds
every UAV (built by `vehicle.bus_link.build_host` from the launcher's fleet file), each its
own MAVLink system with its autopilot, endpoint and the batch closed loop, stepped at the
guidance period PERIOD_S in lockstep steps of `fleet_wire.clock.DEFAULT_PERIOD_S` (0.1 s)
exactly as the vehicle process steps it on the world's ticks. Followers in the one host hear
their leaders' setpoints and mission completion directly (the host's docstring). The ground
side is the bus run's own flight procedure (`ground_station.fleet.procedure.Procedure`, the
one place its gates are decided) on the in-memory link
(`ground_station.fleet.memory_link.MemoryLink`, MAVLink bytes to the host): at t = 0 (the
gate, the clock held) mission and fence upload and download check with the mission protocol
(the fence: the no-fly zones and the motion space, the bus ground station's own items, so the
vehicles enforce it as on the bus), arm, take-off altitude and take-off; at t_k1 (25 s), every
vehicle in HOLD, CMD_START_MISSION_AT for t_k1 + START_MARGIN_S; at t_k2 (plan end +
HOLD_AFTER_S), the leaders' missions complete, land; the run ends when every vehicle reports
disarmed on the ground (after a failure in the air: once the fleet, commanded to land, is
down). This module is the world: it steps the vehicles while the link's clock runs and holds
it at the procedure's pause steps. A GCS HEARTBEAT goes out every simulated second. The
mission items are the ground station's own (`ground_station.fleet.missions.fleet_missions`).
The procedure's timeline and gates go to LOG_DIR/ground_station.json, as the bus run's.

**What would have crossed the bus** is fed, in the order it would arrive, to the recorder's
pure core (`sim.record.recorder.FlightRecorder`) and written to DIR/run.mcap through the recorder's
writer (`sim.record.mcap_io.RecordWriter`, a `.part` file renamed at the end). The core runs in a
recorder process fed through a pipe (`RecorderProcess`; it costs about as much CPU as the
flight, and the bus run's recorder is its own process too); the flight is this process:

- at t = 0: one HEARTBEAT per vehicle (`cdf/mav/<sysid>/out`; on the bus the vehicles send
  them while the gate is closed), then the ground station's frames (`cdf/mav/<sysid>/in`),
  each followed by the vehicle's immediate answer (`.../out`);
- every lockstep step k: the world JSON (`cdf/sim/world`, `sim.world.process.world_state_json`, only
  for scenarios with moving people, at the world's cadence: before the tick, step 0's just
  before tick 1), the tick `ClockTick(k, t_k)` on `cdf/sim/clock`, then per vehicle (system
  id order) the bytes it sent during the step's substeps as one sample, then the ground
  station's frames at t_k and the answers to them.

Vehicle and ground samples carry their simulated send time (`sent_t_ns`: t_k, or t = 0 at
the gate); log times are the run's epoch (UTC ns when the run starts, `epoch_ns` in the
`run` metadata and summary.json) + that; publish times are wall ns. With `record`, each
vehicle's onboard log (`vehicle.onboard_log`, DIR/vehicle-<sysid>.ulg) is written too, as
the vehicle processes write it.

Measured against the plan (not against the vehicles' own guidance), from the true states
sampled every guidance period: the desired position of UAV i by the homogeneous
transformation, r_i,HT(t) = sum_l alpha_il P_l(t - t_start) at z (paper eq. globdespos), from
the planner's own `LeaderTrajectory`. The final position error is taken at t_k2 (the end of
the post-mission hold, when the landing is commanded). With `telemetry_digest` (`sim run
--in-process --telemetry-digest`) the vehicles' frames also go through the launcher's
telemetry core (`sim.run.telemetry.FleetTelemetry`) for summary.json's `telemetry_digest`, the
same digest of the periodic state messages as the bus run's (about 1.7 s of CPU on case1,
on the flight's core: off by default).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from fleet_wire.bus import CLOCK_KEY, WORLD_KEY, vehicle_in_key, vehicle_out_key
from fleet_wire.clock import DEFAULT_PERIOD_S as CLOCK_PERIOD_S
from fleet_wire.clock import ClockTick, step_time_s
from fleet_wire.ids import network_count
from ground_station.fleet.missions import DEFAULT_MISSION_FRAME, MissionFrame
from ground_station.fleet.procedure import HOLD_AFTER_S, LAND_TIMEOUT_S, START_MARGIN_S
from ground_station.plan_io import build_plan_document, load_plan, write_json_atomic
from ground_station.planner.planning import plan_deformation
from ground_station.scenario import Scenario, load_scenario, scenario_to_dict
from ground_station.trajectory import LeaderTrajectory, build_leader_trajectory
from sim.errors import SimError as SimError  # re-exported (sim.run.inprocess.SimError)
from sim.errors import SimInputError, SimRunError
from sim.run.files import fleet_file
from sim.run.metrics import (
    FlightSummary,
    flight_metrics,
    scenario_targets,
)
from sim.run.progress import progress
from vehicle.host import GUIDANCE_PERIOD_S

if TYPE_CHECKING:
    from ground_station.fleet.missions import FlightPlan
    from ground_station.fleet.procedure import GateSchedule, Procedure, ProcedureConfig
    from sim.run.telemetry import FleetTelemetry
    from vehicle.autopilot import AutopilotEvent
    from vehicle.host import VehicleHost

FloatArray = npt.NDArray[np.float64]
_LOG = logging.getLogger(__name__)

# The run's constants have one source each: the guidance period (50 Hz; physics substeps at
# the flight core's 200 Hz inside it) is the vehicles' (`vehicle.host`), the gate margins
# are the ground station's procedure's (`ground_station.fleet.procedure`), as in the bus run.
PERIOD_S = GUIDANCE_PERIOD_S
TIMEOUT_MARGIN_S = LAND_TIMEOUT_S
"""A run that has not landed this long (s) after the landing gate t_k2 is aborted."""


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
    progress(
        _LOG,
        "planning %s (the first plan on a machine compiles the planner's kernels: 20-40 s)",
        scenario_path,
    )
    t0 = time.perf_counter()
    result = plan_deformation(scenario)
    progress(
        _LOG,
        "planned in %.1f s (%.2f s of search, cost %.3f)",
        time.perf_counter() - t0,
        result.planning_time_s,
        result.cost,
    )
    trajectory = build_leader_trajectory(result, scenario)
    return scenario, trajectory, build_plan_document(scenario, result, trajectory)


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


SampleSink = Callable[[str, bytes, int, "int | None"], None]
"""Where the samples that would have crossed the bus go: sink(key, data, wall_ns, sent_t_ns)
in arrival order (`FlightRecorder.on_sample`'s arguments; sent_t_ns None for clock ticks and
world documents, which the recorder stamps with the last tick, as on the bus)."""


class _Wire:
    """The bus as the in-process run would have used it: keys, send times, wall stamps."""

    def __init__(self, sink: SampleSink, sysids: tuple[int, ...]) -> None:
        self._sink = sink
        self._out = {s: vehicle_out_key(s) for s in sysids}
        self._in = {s: vehicle_in_key(s) for s in sysids}

    def vehicle(self, sysid: int, data: bytes, t_s: float) -> None:
        """Bytes vehicle `sysid` sent at simulated time t_s (cdf/mav/<sysid>/out)."""
        self._sink(self._out[sysid], data, time.time_ns(), round(t_s * 1e9))

    def ground(self, sysid: int, data: bytes, t_s: float) -> None:
        """Bytes the ground station sent vehicle `sysid` at t_s (cdf/mav/<sysid>/in)."""
        self._sink(self._in[sysid], data, time.time_ns(), round(t_s * 1e9))

    def tick(self, step: int, t_s: float) -> None:
        self._sink(CLOCK_KEY, ClockTick(step, t_s).encode(), time.time_ns(), None)

    def world(self, data: bytes) -> None:
        self._sink(WORLD_KEY, data, time.time_ns(), None)


class _EventTee:
    """The host as the onboard log sees it, keeping the autopilot events it drains for
    events.jsonl too (both read `drain_logged_events`, which empties the host's queue)."""

    def __init__(self, host: VehicleHost) -> None:
        self._host = host
        self.drained: list[tuple[int, AutopilotEvent]] = []

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._host, name)
        if callable(value):  # bound methods once (the log calls some every step)
            setattr(self, name, value)
        return value

    def drain_logged_events(self) -> list[tuple[int, AutopilotEvent]]:
        events = self._host.drain_logged_events()
        self.drained.extend(events)
        return events


@dataclass(frozen=True)
class InProcessFleet:
    """What an in-process run flies: the ground station's plan (`flight_plan`: missions and
    fence), the one host of every vehicle, the procedure's configuration (the bus ground
    station's, without the live supervision: nothing here feeds it) and its gates."""

    plan: FlightPlan
    host: VehicleHost
    config: ProcedureConfig
    schedule: GateSchedule


def in_process_fleet(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME,
    epoch_ns: int | None = None,
    network: int = 0,
) -> InProcessFleet:
    """The vehicles and the ground station of one MAVLink network of an in-process run (the
    whole fleet up to 244 UAVs; `fleet_wire.ids.vehicle_address`), as they are at t = 0 (the
    leaders' waypoints in `mission_frame`, as `fly --mission-frame` sends them; the
    vehicles' SYSTEM_TIME tells epoch_ns + simulated time, as on the bus)."""
    from ground_station.fleet.missions import flight_plan
    from ground_station.fleet.procedure import ProcedureConfig, gate_schedule
    from vehicle.bus_link import build_host
    from vehicle.fleet_config import fleet_config_from_mapping

    plan = flight_plan(scenario, trajectory, alphas, mission_frame, network)
    fleet = fleet_config_from_mapping(fleet_file(scenario, PERIOD_S, network))
    host = build_host(fleet, tuple(v.sysid for v in fleet.vehicles), epoch_ns=epoch_ns)
    config = ProcedureConfig(
        sysids=plan.sysids,
        leader_sysids=plan.leader_sysids,
        z_m=plan.z_m,
        duration_s=plan.duration_s,
        period_s=CLOCK_PERIOD_S,
        start_margin_s=START_MARGIN_S,
        hold_s=HOLD_AFTER_S,
        land_timeout_s=TIMEOUT_MARGIN_S,
        supervise=False,
    )
    return InProcessFleet(plan, host, config, gate_schedule(config))


class _Network:
    """One MAVLink network of the in-process flight: its vehicles' host, its ground station
    (the procedure on the in-memory link, `MemoryShell`) and the bytes between them, with
    the record's and the digest's taps (network 0 of a one-network fleet only)."""

    def __init__(
        self,
        fleet: InProcessFleet,
        wire: _Wire | None,
        telemetry: FleetTelemetry | None,
    ) -> None:
        from ground_station.fleet.memory_link import MemoryLink, MemoryLinkConfig, MemoryShell
        from ground_station.fleet.procedure import Procedure

        self.host = fleet.host
        self.procedure = Procedure(fleet.config)
        self._wire = wire
        self._telemetry = telemetry
        self._out_keys = {s: vehicle_out_key(s) for s in self.host.sysids}
        self.link = MemoryLink(MemoryLinkConfig(self.host.sysids), self._deliver)
        self.ground = MemoryShell(self.link, self.procedure, fleet.plan.missions, fleet.plan.fence)

    def sent_by_vehicle(self, sysid: int, data: bytes, t_s: float) -> None:
        if self._wire is not None:
            self._wire.vehicle(sysid, data, t_s)
        if self._telemetry is not None:
            self._telemetry.feed(self._out_keys[sysid], data)

    def _deliver(self, sysid: int, frame: bytes, t_s: float) -> bytes:
        """A ground station frame to vehicle `sysid`, answered at once."""
        if self._wire is not None:
            self._wire.ground(sysid, frame, t_s)
        reply = self.host.receive(sysid, frame, t_s)
        if reply:
            self.sent_by_vehicle(sysid, reply, t_s)
        return reply

    def from_vehicle(self, sysid: int, data: bytes, t_s: float) -> None:
        self.sent_by_vehicle(sysid, data, t_s)
        self.link.receive(sysid, data)


def _unrecorded_networks(n_uavs: int) -> SimInputError:
    """The one-line refusal to record a fleet of several MAVLink networks (not built yet)."""
    return SimInputError(
        f"record: a fleet of {n_uavs} UAVs flies as {network_count(n_uavs)} MAVLink networks, "
        "which are not recorded yet (fly it with --no-record)"
    )


LEADER_RELAY_SOURCE = "network 0 leaders"
"""The peer source under which the later networks' hosts hear the leaders (relayed)."""


def fly_in_process(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    *,
    on_event: Callable[[dict[str, Any]], None] | None = None,
    sink: SampleSink | None = None,
    onboard_log_dir: Path | None = None,
    telemetry_digest: bool = False,
    on_procedure: Callable[[Procedure], None] | None = None,
    epoch_ns: int | None = None,
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME,
    until_s: float | None = None,
) -> FlightSummary:
    """Fly every UAV of a plan in simulated time (see the module docstring).

    on_event: called with every autopilot event ({"t_s", "sysid", "kind", "text", "item"},
    and "network" for a fleet of more than one MAVLink network);
    sink: gets every sample that would have crossed the bus, in arrival order (None: none);
    onboard_log_dir: where the vehicles' onboard logs go (None: none);
    telemetry_digest: take the bus run's digest of the vehicles' frames for the summary;
    on_procedure: called with each network's ground station procedure once the flight has
    ended (network 0 first);
    epoch_ns: the run's epoch (UTC ns of t = 0), the onboard logs' time reference;
    mission_frame: the frame of the leaders' waypoints (`ground_station.fleet.missions`);
    until_s: stop at this simulated time (s) whatever the phase (`sim bench flight --sim-s`:
    a window of the flight, then not complete; None: fly to the end).

    A fleet of more than 244 UAVs flies as several MAVLink networks (`fleet_wire.ids`), one
    host and one ground station each, on one lockstep clock: every substep, network 0's host
    steps first, its leaders' bytes are relayed to the other hosts (`receive_peer`), which
    then step, so that every follower hears its leaders' setpoints of the same substep, as
    in one host. Such a flight is not recorded yet (no sink, onboard logs or digest).
    """
    from ground_station.fleet.procedure import Phase
    from sim.run.telemetry import FleetTelemetry
    from sim.world.process import WorldConfig, moving_people, world_every_steps, world_state_json

    wall0 = time.perf_counter()
    n = scenario.n_uavs
    count = network_count(n)
    if count > 1 and (sink is not None or onboard_log_dir is not None or telemetry_digest):
        raise _unrecorded_networks(n)
    fleets = [
        in_process_fleet(scenario, trajectory, alphas, mission_frame, epoch_ns, k)
        for k in range(count)
    ]
    plan, host, schedule = fleets[0].plan, fleets[0].host, fleets[0].schedule
    sysids = host.sysids
    wire = _Wire(sink, sysids) if sink is not None else None
    # for the digest, as the launcher takes it off the bus
    telemetry = FleetTelemetry(sysids) if telemetry_digest else None
    for fleet in fleets:
        fleet.host.enable_event_log()
    networks = [_Network(fleets[0], wire, telemetry)]
    networks += [_Network(f, None, None) for f in fleets[1:]]
    hosts = [net.host for net in networks]
    people = moving_people(scenario.presence.bumps)
    world_period_s = next(f.default for f in fields(WorldConfig) if f.name == "world_period_s")
    world_every = world_every_steps(float(cast(float, world_period_s)), CLOCK_PERIOD_S)
    onboard: Any = None
    tee = _EventTee(host)
    if onboard_log_dir is not None:
        from vehicle.onboard_log import OnboardLog, OnboardLogConfig

        epoch_us = None if epoch_ns is None else epoch_ns // 1000
        onboard = OnboardLog(
            OnboardLogConfig(onboard_log_dir, run_epoch_utc_us=epoch_us), cast("VehicleHost", tee)
        )
    record = _Recorder(n)
    # live (k, 14) arrays, row order of sysids; the networks' rows in turn are the scenario's
    states = [h.control_arrays()[0] for h in hosts]
    failsafes = 0
    leaders = set(plan.leader_sysids)
    leaders_done: dict[int, float] = {}

    def positions() -> FloatArray:
        return states[0][:, 0:3] if count == 1 else np.vstack([s[:, 0:3] for s in states])

    def take_events() -> None:
        nonlocal failsafes
        for k, net in enumerate(networks):
            if onboard is None:
                events = net.host.drain_logged_events()
            else:
                events, tee.drained = tee.drained, []
            for sysid, ev in events:
                if ev.kind == "mode" and "-> failsafe" in ev.text.split(":")[0]:
                    failsafes += 1
                if ev.kind == "mission_complete" and k == 0 and sysid in leaders:
                    leaders_done.setdefault(sysid, ev.t_s)
                if on_event is not None:
                    event = {"t_s": round(ev.t_s, 6), "sysid": sysid, "kind": ev.kind,
                             "text": ev.text, "item": ev.item}  # fmt: skip
                    if count > 1:
                        event["network"] = k
                    on_event(event)

    # t = 0, the gate: every vehicle heard once, then the ground station's set-up
    t_s = 0.0
    record.add(t_s, positions())
    for net in networks:
        for sysid, data in net.host.keepalive().items():
            net.from_vehicle(sysid, data, t_s)
        net.ground.turn()
    take_events()

    deadline_s = schedule.t_k2_s + TIMEOUT_MARGIN_S
    final_error_m = math.nan
    step = 0
    timed_out = False
    target = np.column_stack([scenario_targets(scenario, alphas), np.full(n, scenario.z_m)])

    def flying() -> bool:
        active = [net for net in networks if net.ground.flying]
        return bool(active) and all(net.link.clock_running for net in active)

    while flying():
        if until_s is not None and t_s >= until_s - 1e-9:
            break
        if t_s >= deadline_s:
            timed_out = True
            break
        step += 1
        t_end = step_time_s(step, CLOCK_PERIOD_S)
        if wire is not None:
            if people and step == 1:
                wire.world(world_state_json(0.0, people))
            if people and step % world_every == 0:
                wire.world(world_state_json(t_end, people))
            wire.tick(step, t_end)
        for net in networks:
            net.link.tick(step, t_end)
        # the vehicle process's substeps (vehicle.bus_link.BusLink._advance_to)
        substeps = max(1, math.ceil((t_end - t_s) / PERIOD_S - 1e-9))
        sent: list[dict[int, bytearray]] = [{} for _ in networks]
        for j in range(1, substeps + 1):
            t = t_end if j == substeps else round(t_s + j * PERIOD_S, 9)
            for k, h in enumerate(hosts):
                out = h.step(t)
                if k == 0 and count > 1:  # the leaders, relayed into every other network
                    relayed = b"".join(out[s] for s in sorted(leaders) if s in out)
                    if relayed:
                        for other in hosts[1:]:
                            other.receive_peer(LEADER_RELAY_SOURCE, relayed, t)
                for sysid, data in out.items():
                    sent[k].setdefault(sysid, bytearray()).extend(data)
            if onboard is not None:
                onboard.after_step(t)
            record.add(t, positions())
            take_events()
        t_s = t_end
        for net, by_sysid in zip(networks, sent, strict=True):
            for sysid, joined in by_sysid.items():
                net.from_vehicle(sysid, bytes(joined), t_s)
        for net in networks:
            net.ground.turn()
        take_events()
        if math.isnan(final_error_m) and all(
            not math.isnan(net.link.final_t_s) for net in networks
        ):
            final_error_m = float(np.linalg.norm(positions() - target, axis=1).max())
    if onboard is not None:
        onboard.close()
    take_events()

    failure: str | None = None
    for k, net in enumerate(networks):
        procedure = net.procedure
        if timed_out and procedure.failure is None:
            procedure.fail(
                f"the flight had not ended at t = {t_s:g} s (phase {procedure.phase.value})"
            )
        if on_procedure is not None:
            on_procedure(procedure)
        if failure is None and procedure.failure is not None:
            failure = procedure.failure if count == 1 else f"network {k}: {procedure.failure}"
    mission_start_s = networks[0].procedure.start_at_s
    mission_end_s = max(leaders_done.values()) if len(leaders_done) == len(leaders) else math.nan
    complete = bool(
        all(net.procedure.phase is Phase.DONE for net in networks) and failure is None
        and len(leaders_done) == len(leaders) and failsafes == 0
    )  # fmt: skip
    metrics = flight_metrics(
        scenario, trajectory, alphas, record.t_s, record.positions_enu_m, mission_start_s,
        mission_end_s,
    )  # fmt: skip
    wall = time.perf_counter() - wall0
    return FlightSummary(
        mission_complete=complete,
        vehicles=n,
        sim_time_s=float(t_s),
        wall_time_s=wall,
        real_time_factor=float(t_s) / wall if wall > 0 else math.inf,
        **metrics.summary_fields(scenario),
        final_position_error_m=final_error_m,
        mission_start_s=mission_start_s,
        mission_end_s=mission_end_s,
        failsafes=failsafes,
        failure=failure,
        telemetry_digest=None if telemetry is None else telemetry.telemetry_digest(),
    )


def procedure_report(procedure: Procedure) -> dict[str, Any]:
    """LOG_DIR/ground_station.json of an in-process run: the procedure's outcome, its gates
    and its timeline (phase entries with simulated time `t_s` and the modelled wall time
    `wall_s` of `ground_station.fleet.memory_link`), under the bus run's keys."""
    sched = procedure.schedule
    return {
        "mode": "in-process",
        "mission_complete": procedure.mission_complete,
        "failure": procedure.failure,
        "gate": {
            "used": procedure.gate,
            "honoured": procedure.gate_honoured,
            "k1": sched.k1,
            "t_k1_s": sched.t_k1_s,
            "start_at_s": None if math.isnan(procedure.start_at_s) else procedure.start_at_s,
            "mission_end_s": sched.mission_end_s,
            "k2": sched.k2,
            "t_k2_s": sched.t_k2_s,
        },
        "phases": procedure.timeline,
    }


def run_in_process(
    scenario_path: str | None,
    plan_path: str | None,
    log_dir: str | Path,
    *,
    figures: bool = True,
    record: bool = True,
    rerun: Sequence[str] = ("save",),
    telemetry_digest: bool = False,
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME,
) -> FlightSummary:
    """`sim run --in-process`: plan (or load the plan), fly, write the run folder.

    rerun: the live view's sink, as `sim run --rerun` (`save` alone: LOG_DIR/run.rrd; `off`);
    it runs inside the recorder process, so only with `record`. mission_frame: the frame of
    the leaders' waypoints (`sim run --mission-frame`).

    Writes LOG_DIR/plan.json, the plan's figures (unless figures=False), LOG_DIR/events.jsonl
    (every autopilot event, one JSON object per line, in simulated time), with `record`
    LOG_DIR/run.mcap (what would have crossed the bus, as the recorder writes it: plan.json
    and the scenario file attached) and the onboard logs LOG_DIR/vehicle-<sysid>.ulg,
    LOG_DIR/ground_station.json (`procedure_report`) and LOG_DIR/summary.json (atomically,
    last).
    """
    scenario, trajectory, doc = resolve_plan(scenario_path, plan_path)
    if record and network_count(scenario.n_uavs) > 1:  # refused before anything is written
        raise _unrecorded_networks(scenario.n_uavs)
    out = Path(log_dir)
    out.mkdir(parents=True, exist_ok=True)
    epoch_ns = time.time_ns()  # the run's epoch: run.mcap's log times are epoch + simulated
    plan_file = write_json_atomic(out / "plan.json", doc)
    if figures:
        from ground_station.figures import write_figures

        write_figures(scenario, trajectory, doc, out)
    alphas = np.asarray(doc["alphas"], dtype=np.float64)
    events_path = out / "events.jsonl"
    tmp = events_path.with_suffix(".jsonl.partial")
    with tmp.open("w", encoding="utf-8") as events:

        def write_event(event: dict[str, Any]) -> None:
            events.write(json.dumps(event) + "\n")

        procedures: list[Procedure] = []

        if record:
            from sim.view.pipeline import run_folder_sink

            view = run_folder_sink(rerun, out)
            summary = fly_recorded(
                scenario, trajectory, alphas, out, str(plan_file), scenario_path, write_event,
                view, telemetry_digest, procedures.append, epoch_ns, mission_frame,
            )  # fmt: skip
        else:
            summary = fly_in_process(
                scenario, trajectory, alphas, on_event=write_event,
                telemetry_digest=telemetry_digest, on_procedure=procedures.append,
                mission_frame=mission_frame,
            )  # fmt: skip
    tmp.replace(events_path)
    if procedures:
        write_json_atomic(out / "ground_station.json", procedure_report(procedures[0]))
    doc_out = summary.to_dict()
    doc_out["scenario"] = scenario.name
    doc_out["period_s"] = PERIOD_S
    doc_out["epsilon_m"] = scenario.epsilon_m
    doc_out["epoch_ns"] = epoch_ns if record else None
    write_json_atomic(out / "summary.json", doc_out)
    return summary


def fly_recorded(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    alphas: FloatArray,
    out: Path,
    plan_path: str,
    scenario_path: str | None,
    on_event: Callable[[dict[str, Any]], None],
    rerun: tuple[str, ...] | None = None,
    telemetry_digest: bool = False,
    on_procedure: Callable[[Procedure], None] | None = None,
    epoch_ns: int = 0,
    mission_frame: MissionFrame = DEFAULT_MISSION_FRAME,
    until_s: float | None = None,
) -> FlightSummary:
    """fly_in_process recording DIR/run.mcap (in a recorder process, with the live rerun view
    if `rerun` names a sink; log times epoch_ns + simulated ns) and the onboard logs."""
    recorder = RecorderProcess(out / "run.mcap", plan_path, scenario_path, rerun, epoch_ns)
    try:
        summary = fly_in_process(
            scenario, trajectory, alphas, on_event=on_event, sink=recorder, onboard_log_dir=out,
            telemetry_digest=telemetry_digest, on_procedure=on_procedure, epoch_ns=epoch_ns,
            mission_frame=mission_frame, until_s=until_s,
        )  # fmt: skip
    except BaseException:
        recorder.abort()
        raise
    recorder.close()
    if recorder.gap_samples:
        _LOG.warning(
            "the recorder fell behind: %d samples lost (recorder_gap records in %s)",
            recorder.gap_samples,
            out / "run.mcap",
        )
    return summary


RECORDER_BATCH_SAMPLES = 256
"""Samples per message to the recorder process (a lockstep step of 18 vehicles is ~20)."""
RECORDER_CLOSE_TIMEOUT_S = 300.0
"""Wall time (s) the recorder process may take to write what it was sent and finish."""
RECORDER_BACKLOG_BYTES = 256 * 2**20
"""Sample bytes waiting for a slow recorder process at most; beyond, batches are dropped and
the gap is recorded (a `recorder_gap.<k>` metadata record in the MCAP)."""

Batch = list[tuple[str, bytes, int, int | None]]


class RecorderProcess:
    """The recorder's core (`sim.record.recorder.FlightRecorder`,
    `sim.record.mcap_io.RecordWriter`) in a child process, fed through a pipe: a `SampleSink`.

    The flight stays in this process; the recording, which costs about as much CPU as the
    flight (the decoded channels, the MCAP writer), runs on another core, as the recorder is
    its own process in the bus run. Samples go in batches of RECORDER_BATCH_SAMPLES, in
    order, through a backlog that a sender thread empties into the pipe: the flight never
    waits for the recorder (issue 15: a starved recorder slowed a 48-UAV flight from 8.1x to
    1.1x real time). A recorder that falls behind lags and catches up; one that falls more
    than RECORDER_BACKLOG_BYTES behind loses the batches that do not fit, and the gap (how
    many samples, between which wall times) is written into the record as a metadata record
    `recorder_gap.<k>` (k = 1, 2, ...), at its place in the order, and counted in
    `gap_samples`. The child
    writes MCAP_PATH.part (plan.json and the scenario file attached,
    `sim.record.recorder.load_context`; log times epoch_ns, the run's epoch, + simulated
    ns) and renames it to MCAP_PATH after `close()`; after
    `abort()` (an interrupted or failed flight) the .part file stays, complete up to its last
    chunk, as a killed recorder's.
    """

    def __init__(
        self,
        mcap_path: Path,
        plan_path: str | None,
        scenario_path: str | None,
        rerun: tuple[str, ...] | None = None,
        epoch_ns: int = 0,
    ) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # no fork of a process with numba threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_recorder_main,
            args=(child, str(mcap_path), plan_path, scenario_path, rerun, epoch_ns),
            name="recorder",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._batch: Batch = []
        self._batch_bytes = 0
        self.counts = ""
        self.gap_samples = 0
        """Samples dropped because the recorder process fell too far behind."""
        self._backlog: deque[object] = deque()
        self._backlog_bytes = 0
        self._gap: list[int] | None = None  # [samples, first wall ns, last wall ns]
        self._cond = threading.Condition()
        self._send_error: str | None = None
        self._sender = threading.Thread(target=self._send_loop, name="recorder-feed", daemon=True)
        self._sender.start()

    @property
    def child_pid(self) -> int:
        """The recorder process's pid."""
        pid = self._proc.pid
        assert pid is not None  # started in __init__
        return pid

    def __call__(self, key: str, data: bytes, wall_ns: int, sent_t_ns: int | None) -> None:
        self._batch.append((key, data, wall_ns, sent_t_ns))
        self._batch_bytes += len(data)
        if len(self._batch) >= RECORDER_BATCH_SAMPLES:
            self._enqueue(self._batch, self._batch_bytes)
            self._batch, self._batch_bytes = [], 0

    def _enqueue(self, batch: Batch, size: int) -> None:
        """Put a batch in the backlog, or drop it into the gap if the backlog is full."""
        with self._cond:
            if self._send_error is not None:
                raise SimRunError(f"recorder process failed: {self._send_error}")
            if self._backlog_bytes + size > RECORDER_BACKLOG_BYTES and self._backlog:
                first, last = batch[0][2], batch[-1][2]
                if self._gap is None:
                    self._gap = [0, first, last]
                self._gap[0] += len(batch)
                self._gap[2] = last
                self.gap_samples += len(batch)
                return
            self._flush_gap()
            self._backlog.append((batch, size))
            self._backlog_bytes += size
            self._cond.notify()

    def _flush_gap(self) -> None:
        """Queue the pending gap's marker, at its place in the order (hold `_cond`)."""
        if self._gap is not None:
            self._backlog.append(("gap", *self._gap))
            self._gap = None

    def _send_loop(self) -> None:
        """The sender thread: the backlog into the pipe, in order, until the end marker."""
        while True:
            with self._cond:
                while not self._backlog:
                    self._cond.wait()
                item = self._backlog.popleft()
            if isinstance(item, tuple) and len(item) == 2:  # (batch, bytes)
                batch, size = item
                sent: object = batch
            else:
                sent, size = item, 0
            try:
                self._conn.send(sent)
            except OSError:  # BrokenPipeError: the child is gone
                with self._cond:
                    self._send_error = self._child_error()
                return
            with self._cond:
                self._backlog_bytes -= size
            if sent is None:
                return

    def _child_error(self) -> str:
        try:
            if self._conn.poll(5.0):
                _, text = self._conn.recv()
                return str(text)
        except (EOFError, OSError):
            pass
        self._proc.join(5.0)
        return f"it exited with status {self._proc.exitcode}"

    def close(self) -> None:
        """Send the rest, let the child finish the file; SimError if it could not."""
        if self._batch:
            self._enqueue(self._batch, self._batch_bytes)
            self._batch, self._batch_bytes = [], 0
        with self._cond:
            self._flush_gap()  # the last batches were dropped: say so at the end
            self._backlog.append(None)
            self._cond.notify()
        self._sender.join(RECORDER_CLOSE_TIMEOUT_S)
        if self._send_error is not None or self._sender.is_alive():
            self._proc.kill()
            raise SimRunError(f"recorder process failed: {self._send_error or 'stalled'}")
        try:
            ready = self._conn.poll(RECORDER_CLOSE_TIMEOUT_S)
            status, text = self._conn.recv() if ready else ("error", "no answer")
        except (EOFError, OSError):
            status, text = "error", f"it exited with status {self._proc.exitcode}"
        self._proc.join(RECORDER_CLOSE_TIMEOUT_S)
        self._conn.close()
        if status != "ok":
            self._proc.kill()
            raise SimRunError(f"recorder process failed: {text}")
        self.counts = str(text)

    def abort(self) -> None:
        """Stop without finishing: the child writes what it has and keeps the .part file."""
        self._conn.close()
        with self._cond:  # the sender thread ends at once (its next send fails)
            self._backlog.clear()
            self._backlog.append(None)
            self._cond.notify()
        self._proc.join(30.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()


def _recorder_main(
    conn: Any,
    mcap_path: str,
    plan_path: str | None,
    scenario_path: str | None,
    rerun: tuple[str, ...] | None,
    epoch_ns: int = 0,
) -> None:
    """The recorder process: batches of samples in, DIR/run.mcap out (see RecorderProcess);
    with `rerun`, the same samples also stream into rerun (`sim.record.recorder.LiveView`)."""
    import signal

    from sim.record.mcap_io import RecordWriter, WriterConfig
    from sim.record.recorder import FlightRecorder, LiveView, load_context, part_path

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent ends it (Ctrl-C reaches both)
    live: LiveView | None = None
    try:
        context = load_context(plan_path, scenario_path)
        if rerun is not None and context is not None:
            live = LiveView(context, rerun, 1.0, epoch_ns or None)
        final = Path(mcap_path)
        part = part_path(final)
        complete = False
        with part.open("wb") as stream:
            writer = RecordWriter(stream, WriterConfig())
            core = FlightRecorder(writer, context, epoch_ns=epoch_ns)
            core.write_header(time.time_ns())
            writer.flush(time.time_ns())
            on_sample = core.on_sample
            gaps = n_gaps = 0
            while True:
                try:
                    batch = conn.recv()
                except EOFError:  # the parent gave up: keep what arrived, as a .part file
                    break
                if batch is None:
                    complete = True
                    break
                if isinstance(batch, tuple):  # ("gap", samples, first wall ns, last wall ns)
                    _, n, first_ns, last_ns = batch
                    gaps += int(n)
                    n_gaps += 1
                    writer.metadata(
                        f"recorder_gap.{n_gaps}",
                        {
                            "samples": str(n),
                            "from_wall_ns": str(first_ns),
                            "to_wall_ns": str(last_ns),
                        },
                    )
                    continue
                for key, data, wall_ns, sent_t_ns in batch:
                    log_ns = on_sample(key, data, wall_ns, sent_t_ns=sent_t_ns)
                    if live is not None:
                        live.feed(key, data, log_ns)
                if live is not None:
                    live.tick()
            if live is not None:
                live.close()
                live = None
            if complete:
                writer.finish()
            else:
                writer.flush(time.time_ns())
            stream.flush()
            os.fsync(stream.fileno())
        if complete:
            os.replace(part, final)
        line = core.counts.line()
        conn.send(("ok", line if not gaps else f"{line}, {gaps} samples lost in recorder gaps"))
    except Exception as exc:  # reported to the parent as one line
        with contextlib.suppress(OSError):
            conn.send(("error", f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
    finally:
        if live is not None:  # a failed recording: still flush what the view has
            with contextlib.suppress(Exception):
                live.close()
