"""How long live supervision takes to detect a disarm or a mode change on a lossy link.

The real pieces, no sockets: leader 1 of the failsafe tests' formation
(`tests.contract.test_failsafes`: its `Ground` scripted ground station and `VehicleHost`)
flies its mission; every frame it sends passes through the real downlink `LossyChannel`
(loss, 5% duplicated, 5% reordered when lossy) into the real `TelemetryState` with the real
`Supervisor` (`SupervisionConfig.for_link_loss(loss)`, delta 0.5 m as case1), fed as the
link's feeder feeds them (every frame refreshes the link age, the watched messages decoded,
a setpoint decoded only while the supervisor wants it), with a clock tick every 0.02 s step.
Deviation is the vehicle's distance from its planned position (the quintic law of its timed
waypoints) at each report's time stamp, as the FleetMonitor computes it per report.

One trial: the flight is copied at 3 s into the mission, flown a seeded 0-2 s further (so
the change falls anywhere in the 1 Hz HEARTBEAT schedule), then someone else (a lossless
commander: the scripted ground station) either force-disarms the vehicle
(MAV_CMD_COMPONENT_ARM_DISARM, 21196) or sets it to AUTO.LOITER (HOLD: the plan still
moves, so a mode it was not told to fly). The latency is the simulated time from that
command (the vehicle's change) to the supervisor's fault for the vehicle; a trial without a
fault within `TIMEOUT_S` counts as inf. A fault before the change (a false alarm) fails the
trial.

`python -m tests.contract.link_detection [--trials N] [--losses 0,0.3,0.5]` prints the
figures (median, p95, max, fraction over 1 s, per cause and loss) as a markdown table and
one JSON line; `tests/contract/test_link_loss_detection.py` asserts a bound on a smaller
set of seeds.
"""

from __future__ import annotations

import argparse
import copy
import copyreg
import json
import math
import random
import statistics
import struct
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fleet_wire.clock import ClockTick
from fleet_wire.decoder import WireDecoder
from fleet_wire.mavlink import (
    PX4_AUTO_LOITER,
    PX4_MAIN_MODE_AUTO,
    mav,
)
from ground_station.fleet.link import SETPOINT_ID, WATCHED_IDS, TelemetryState
from ground_station.fleet.link_loss import LinkLossConfig, LossyChannel
from ground_station.fleet.supervision import (
    SupervisionConfig,
    SupervisionWindow,
    Supervisor,
)
from tests.contract.test_failsafes import (
    AUTOPILOT,
    FORMATION,
    Ground,
    fly_into_formation,
    planned_leader_position,
)
from vehicle.host import VehicleHost

SYSID = 1
"""The vehicle watched: leader 1 (12 m east in 12 s, then 6 m north in 8 s)."""
DELTA_M = 0.5
"""case1's delta (m)."""
CAUSE_DISARM = "disarm"
CAUSE_HOLD = "hold"
TRIAL_CAUSES = (CAUSE_DISARM, CAUSE_HOLD)
SNAPSHOT_MISSION_S = 3.0
"""Mission time (s) of the flight every trial is copied from."""
OFFSET_MAX_S = 2.0
"""Each trial flies a seeded uniform 0..OFFSET_MAX_S s on before the change."""
TIMEOUT_S = 4.0
"""Simulated seconds after the change a trial waits for the fault."""
DUPLICATE = 0.05
REORDER = 0.05

# A VehicleHost is copied per trial (copy.deepcopy); its codecs hold struct.Struct objects,
# which copy does not know how to copy: rebuilt from their format.
copyreg.pickle(struct.Struct, lambda s: (struct.Struct, (s.format,)))


def _velocity(k: int, t_mission_s: float, h_s: float = 1e-3) -> tuple[float, float, float]:
    a = planned_leader_position(k, t_mission_s - h_s)
    b = planned_leader_position(k, t_mission_s + h_s)
    return (
        (b[0] - a[0]) / (2 * h_s),
        (b[1] - a[1]) / (2 * h_s),
        (b[2] - a[2]) / (2 * h_s),
    )


@dataclass(frozen=True)
class PlanMonitor:
    """The plan of leader 1 started at `start_at_s` (clock s): the desired state for the
    supervisor's setpoint check, and each report's deviation (m) from it, in the
    FleetMonitor's interface (`add_position`, `vehicle_deviation_m`)."""

    start_at_s: float
    end_s: float

    def desired(self, t_s: float) -> Any:
        if not self.start_at_s <= t_s <= self.end_s:
            return None
        tau = t_s - self.start_at_s
        return ({SYSID: planned_leader_position(0, tau)}, {SYSID: _velocity(0, tau)})

    def add_position(self, sysid: int, t_s: float, position_enu_m: Any) -> bool:
        return False

    def vehicle_deviation_m(self, sysid: int, t_s: float, position_enu_m: Any) -> float:
        if not self.start_at_s <= t_s <= self.end_s:
            return math.nan
        return math.dist(position_enu_m, planned_leader_position(0, t_s - self.start_at_s))


@dataclass
class SupervisedGround(Ground):
    """The scripted ground station (lossless: it is the 'someone else' who commands), and
    beside it the supervising ground station's downlink: every vehicle frame through a
    `LossyChannel` into a `TelemetryState` with a `Supervisor`, ticked every step."""

    channel: LossyChannel[tuple[int, bytes]] | None = None
    state: TelemetryState | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self._wire = WireDecoder()
        self._parser = mav.MAVLink(None)

    def take(self, output: dict[int, bytes]) -> None:
        super().take(output)
        if self.state is None or self.channel is None:
            return
        items: list[tuple[int, bytes]] = []
        for sysid, data in output.items():
            buf, frames = self._wire.frames(f"cdf/mav/{sysid}/out", data)
            items += [(f.message_id, bytes(buf[f.start : f.end])) for f in frames]
        self._feed(self.channel.pass_frames(items))

    def _feed(self, passed: Sequence[tuple[int, bytes]]) -> None:
        state = self.state
        assert state is not None
        sup = state.supervisor
        now = self.t_s  # the feeder's wall time: unused with a clock
        for message_id, frame in passed:
            if sup is not None:
                sup.on_heard(SYSID, state.now_s(now))
            watched = message_id in WATCHED_IDS
            if message_id == SETPOINT_ID and sup is not None and sup.active:
                if sup.wants_setpoint(SYSID):
                    watched = True
                else:
                    state.on_setpoint_seen(SYSID, now)
            if watched:
                state.on_message(SYSID, self._parser.decode(bytearray(frame)), now)

    def step(self) -> None:
        if self.state is not None:
            period_s = self.hosts[0].period_s
            t = self.t_s + period_s
            self.state.on_tick(ClockTick(round(t / period_s), round(t, 9)), wall_s=t)
        super().step()


@dataclass(frozen=True)
class Flight:
    """The formation's leader 1 flown to `SNAPSHOT_MISSION_S` into its mission."""

    host: VehicleHost
    start_at_s: float


def snapshot() -> Flight:
    host = FORMATION.host([SYSID], autopilot=AUTOPILOT)
    ground = Ground([host])
    start_at_s = fly_into_formation(ground, (SYSID,))
    ground.run_until(
        "into the mission", lambda: ground.t_s >= start_at_s + SNAPSHOT_MISSION_S, 10.0
    )
    return Flight(host, start_at_s)


@dataclass(frozen=True)
class Trial:
    """One trial's outcome: latency (simulated s from the change to the fault; inf: none
    within TIMEOUT_S) and the fault's cause and detail."""

    cause: str
    loss: float
    seed: int
    latency_s: float
    fault_cause: str
    detail: str


def trial(flight: Flight, cause: str, loss: float, seed: int) -> Trial:
    """One seeded trial (see the module docstring)."""
    rng = random.Random(seed * 7919 + round(loss * 1000) + (0 if cause == CAUSE_DISARM else 1))
    host = copy.deepcopy(flight.host)
    config = LinkLossConfig(
        loss=loss, duplicate=DUPLICATE if loss else 0.0, reorder=REORDER if loss else 0.0,
        seed=seed,
    )  # fmt: skip
    plan = PlanMonitor(flight.start_at_s, flight.start_at_s + 20.0)
    state = TelemetryState((SYSID,), period_s=host.period_s)
    state.monitor = plan  # type: ignore[assignment]
    sup = Supervisor([SYSID], DELTA_M, SupervisionConfig.for_link_loss(loss), desired=plan.desired)
    state.supervisor = sup
    ground = SupervisedGround([host], channel=LossyChannel(config, stream=1), state=state)
    sup.start(SupervisionWindow(plan.start_at_s, plan.end_s), ground.t_s)
    ground.run(0.2 + rng.uniform(0.0, OFFSET_MAX_S))
    if sup.faults:
        f = sup.faults[0]
        raise AssertionError(f"false fault before the change (seed {seed}): {f.reason}")
    if cause == CAUSE_DISARM:
        result = ground.command(SYSID, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
    else:
        result = ground.command(
            SYSID,
            mav.MAV_CMD_DO_SET_MODE,
            float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(PX4_MAIN_MODE_AUTO),
            float(PX4_AUTO_LOITER),
        )
    assert result == mav.MAV_RESULT_ACCEPTED, (cause, result)
    changed_s = ground.t_s
    while not sup.faults and ground.t_s < changed_s + TIMEOUT_S:
        ground.step()
    if not sup.faults:
        return Trial(cause, loss, seed, math.inf, "", "")
    f = sup.faults[0]
    return Trial(cause, loss, seed, f.detected_t_s - changed_s, f.cause, f.detail)


@dataclass(frozen=True)
class Figures:
    """Latency figures of one cause at one loss (simulated s)."""

    cause: str
    loss: float
    trials: int
    median_s: float
    p95_s: float
    max_s: float
    over_1_s: float
    """Fraction of the trials detected later than 1 s after the change (or never)."""
    fault_causes: Mapping[str, int]

    def as_dict(self) -> dict[str, Any]:
        return {
            "cause": self.cause, "loss": self.loss, "trials": self.trials,
            "median_s": round(self.median_s, 3), "p95_s": round(self.p95_s, 3),
            "max_s": round(self.max_s, 3), "over_1_s": round(self.over_1_s, 4),
            "fault_causes": dict(self.fault_causes),
        }  # fmt: skip


def percentile(values: Sequence[float], q: float) -> float:
    """The q-quantile (0..1) of values, nearest rank (inf counts as the largest)."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def figures(trials: Sequence[Trial]) -> Figures:
    lat = [t.latency_s for t in trials]
    causes: dict[str, int] = {}
    for t in trials:
        causes[t.fault_cause or "none"] = causes.get(t.fault_cause or "none", 0) + 1
    return Figures(
        trials[0].cause,
        trials[0].loss,
        len(trials),
        statistics.median(lat),
        percentile(lat, 0.95),
        max(lat),
        sum(1 for x in lat if x > 1.0) / len(lat),
        causes,
    )


def measure(
    flight: Flight, cause: str, loss: float, seeds: Sequence[int]
) -> tuple[Figures, list[Trial]]:
    trials = [trial(flight, cause, loss, s) for s in seeds]
    return figures(trials), trials


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.contract.link_detection")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--losses", default="0,0.3,0.5")
    args = parser.parse_args(argv)
    flight = snapshot()
    rows = []
    print("| cause | loss | trials | median s | p95 s | max s | > 1 s | confirmed as |")
    print("|---|---|---|---|---|---|---|---|")
    for loss in (float(x) for x in args.losses.split(",")):
        for cause in TRIAL_CAUSES:
            fig, _ = measure(flight, cause, loss, range(1, args.trials + 1))
            rows.append(fig.as_dict())
            print(
                f"| {cause} | {loss:g} | {fig.trials} | {fig.median_s:.2f} | {fig.p95_s:.2f} "
                f"| {fig.max_s:.2f} | {100 * fig.over_1_s:.1f}% | {dict(fig.fault_causes)} |",
                flush=True,
            )
    print(json.dumps({"detection": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
