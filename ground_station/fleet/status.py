"""Live status of a flight on stderr.

On a terminal the block below is redrawn in place about twice a second (plain ANSI: cursor
up and clear to the end of the screen); otherwise one line is printed per phase change
(logs stay readable). Per vehicle: link age (clock seconds), mode, mission item, deviation
from the plan; fleet: min separation vs 2 epsilon, lambda_1 vs lambda_min, no-fly-zone
clearance.

    phase mission  t 31.24 s  wall 12.3 s  gate k1 1250 k2 2100
    fleet  sep 2.41 m (>= 0.60)  lambda1 0.912 (>= 0.666)  nfz 3.20 m  samples 812
     id  link   mode     item   dev m
      1  0.0s   MISSION  3/5    0.042
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TextIO

from ground_station.fleet.link import TelemetryState
from ground_station.fleet.procedure import Observation, Procedure
from ground_station.monitor import FleetStatus


@dataclass(frozen=True)
class StatusConfig:
    """What the status compares against: 2 epsilon, lambda_min (from the plan)."""

    required_separation_m: float
    lambda_min: float


def _num(value: float, spec: str = ".3f", unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{format(value, spec)}{unit}"


def status_lines(
    procedure: Procedure,
    obs: Observation,
    state: TelemetryState,
    fleet: FleetStatus,
    config: StatusConfig,
    wall0_s: float,
) -> list[str]:
    """The status block (pure): one header, one fleet line, one line per vehicle."""
    sched = procedure.schedule
    t = "-" if obs.clock_t_s is None else f"{obs.clock_t_s:.2f} s"
    gate = {True: f"gate k1 {sched.k1} k2 {sched.k2}", False: "no clock (wall time)", None: ""}
    lines = [
        f"phase {procedure.phase.value:<8} t {t}  wall {obs.wall_s - wall0_s:.1f} s  "
        f"{gate[procedure.gate]}".rstrip(),
        f"fleet  sep {_num(fleet.min_separation_m, '.2f', ' m')} "
        f"(>= {config.required_separation_m:.2f})  "
        f"lambda1 {_num(fleet.lambda1)} (>= {config.lambda_min:.3f})  "
        f"nfz {_num(fleet.nfz_clearance_m, '.2f', ' m')}  samples {fleet.fleet_samples}",
        " id  link    mode      item    dev m",
    ]
    deviations: Mapping[int, float] = fleet.deviation_m
    for sid, v in state.vehicles.items():
        view = obs.vehicles.get(sid)
        age = view.link_age_s if view is not None else math.inf
        item = f"{v.mission_seq}/{v.mission_total}" if v.mission_seq >= 0 else "-"
        if v.mission_complete:
            item += " done"
        lines.append(
            f"{sid:3d}  {_num(age, '.1f', 's'):<6}  {v.mode:<8}  {item:<7} "
            f"{_num(deviations.get(sid, math.nan))}"
        )
    if procedure.fault is not None and not procedure.failure:
        lines.append(f"FAULT: {procedure.fault.fault.reason}")
    if procedure.failure:
        lines.append(f"FAILED: {procedure.failure}")
    return lines


class StatusPrinter:
    """Writes the status to `stream`: redrawn in place on a terminal (every `period_s`),
    one line per phase change otherwise. `enabled=False` prints nothing."""

    def __init__(
        self,
        config: StatusConfig,
        *,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        live: bool | None = None,
        period_s: float = 0.5,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        is_tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = is_tty if enabled is None else enabled
        self.live = is_tty if live is None else live
        self.config = config
        self.period_s = period_s
        self._drawn = 0
        self._last_draw_s = -math.inf
        self._last_phase: str | None = None
        self._wall0_s = time.monotonic()

    def update(
        self, procedure: Procedure, obs: Observation, state: TelemetryState, fleet: FleetStatus
    ) -> None:
        if not self.enabled:
            return
        phase = procedure.phase.value
        if not self.live:
            if phase != self._last_phase:
                self._last_phase = phase
                t = "-" if obs.clock_t_s is None else f"{obs.clock_t_s:.2f} s"
                text = f"fly: phase {phase}  t {t}  wall {obs.wall_s - self._wall0_s:.1f} s"
                if procedure.failure:
                    text += f"  ({procedure.failure})"
                print(text, file=self.stream, flush=True)
            return
        finished = procedure.finished
        if not finished and obs.wall_s - self._last_draw_s < self.period_s:
            return
        self._last_draw_s = obs.wall_s
        lines = status_lines(procedure, obs, state, fleet, self.config, self._wall0_s)
        out = []
        if self._drawn:
            out.append(f"\x1b[{self._drawn}F\x1b[J")
        out.append("\n".join(lines) + "\n")
        self.stream.write("".join(out))
        self.stream.flush()
        self._drawn = len(lines)
