"""The formation the vehicle-host contract tests fly, built in one place.

Three leaders (system ids 1, 2, 3) start on the ground at LEADER_START_ENU_M and translate
by `shifts_m` ((east, north, mission time t_s) from their start: timed waypoints at
`altitude_m`); every follower starts on the ground at its alpha combination of the leaders'
starts and flies the formation item with those alphas. `Formation.host()` puts the vehicles
on one in-memory `VehicleHost` (or some of them, for a fleet split over several hosts);
`Formation.missions()` is every vehicle's mission items. tests/contract/test_vehicle_host.py,
test_vehicle_robustness.py and test_failsafes.py each fly their own `Formation`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fleet_wire.mission_items import (
    FormationSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_follower_mission,
    encode_leader_mission,
)
from vehicle.autopilot import AutopilotConfig
from vehicle.host import GUIDANCE_PERIOD_S, VehicleConfig, VehicleHost

LEADERS = (1, 2, 3)
LEADER_START_ENU_M = ((0.0, 0.0), (8.0, 0.0), (4.0, 6.0))
SHIFTS_M = ((0.0, 0.0, 0.0), (6.0, 0.0, 8.0), (6.0, 4.0, 14.0))
"""The leaders translate 6 m east in 8 s, then 4 m north in 6 s (mission time)."""

Alphas = tuple[float, float, float]


def combination(alphas: Alphas, points: Sequence[Sequence[float]]) -> list[float]:
    """sum_l alpha_l p_l of three 3-D points."""
    return [sum(a * p[j] for a, p in zip(alphas, points, strict=True)) for j in range(3)]


@dataclass(frozen=True)
class Formation:
    """Leaders 1-3 and the followers of `alphas` (follower sysid -> its alpha-weights).

    takeoff_altitude_m: every vehicle's MIS_TAKEOFF_ALT (None: `VehicleConfig`'s default);
    leaders_hear_leaders: the leaders' configs name leader_sysids too (False: theirs is left
    at None, as a vehicle that follows nobody); period_s: the host's guidance period.
    """

    alphas: Mapping[int, Alphas]
    altitude_m: float
    shifts_m: tuple[tuple[float, float, float], ...] = SHIFTS_M
    takeoff_altitude_m: float | None = None
    leaders_hear_leaders: bool = True
    period_s: float = GUIDANCE_PERIOD_S

    @property
    def followers(self) -> tuple[int, ...]:
        return tuple(self.alphas)

    @property
    def sysids(self) -> tuple[int, ...]:
        """Every vehicle, leaders first."""
        return (*LEADERS, *self.followers)

    def leader_waypoints(self, k: int) -> list[TimedWaypointSpec]:
        """Leader k's (0, 1, 2) timed waypoints."""
        x0, y0 = LEADER_START_ENU_M[k]
        return [
            TimedWaypointSpec(t, (x0 + dx, y0 + dy, self.altitude_m)) for dx, dy, t in self.shifts_m
        ]

    def start(self, sysid: int) -> tuple[float, float, float]:
        """Where vehicle `sysid` stands on the ground at the start."""
        if sysid in LEADERS:
            x, y = LEADER_START_ENU_M[LEADERS.index(sysid)]
            return (x, y, 0.0)
        c = combination(self.alphas[sysid], [(*p, 0.0) for p in LEADER_START_ENU_M])
        return (c[0], c[1], 0.0)

    def missions(self) -> dict[int, list[MissionItemInt]]:
        """Each vehicle's mission items (leaders' timed waypoints, followers' formation item)."""
        out = {s: encode_leader_mission(self.leader_waypoints(k)) for k, s in enumerate(LEADERS)}
        for f in self.followers:
            out[f] = encode_follower_mission(FormationSpec(LEADERS, self.alphas[f]))
        return out

    def config(self, sysid: int, autopilot: AutopilotConfig | None = None) -> VehicleConfig:
        """Vehicle `sysid`'s configuration (autopilot None: the defaults)."""
        extra: dict[str, Any] = {}
        if self.takeoff_altitude_m is not None:
            extra["takeoff_altitude_m"] = self.takeoff_altitude_m
        if sysid not in LEADERS or self.leaders_hear_leaders:
            extra["leader_sysids"] = frozenset(LEADERS)
        return VehicleConfig(sysid, self.start(sysid), autopilot=autopilot, **extra)

    def host(
        self, sysids: Iterable[int] | None = None, *, autopilot: AutopilotConfig | None = None
    ) -> VehicleHost:
        """A host of these vehicles (None: all of them), in the order given."""
        chosen = self.sysids if sysids is None else tuple(sysids)
        return VehicleHost([self.config(s, autopilot) for s in chosen], period_s=self.period_s)
