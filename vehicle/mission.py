"""The mission a vehicle flies, as the autopilot sees it once the upload is complete.

A leader flies timed waypoints; a follower flies "formation follow": its desired position is
the alpha-weighted combination of its three leaders' desired positions (paper Section VI-B),
which it reads from their POSITION_TARGET_LOCAL_NED broadcasts. How these map onto
MISSION_ITEM_INT fields is defined in `fleet_wire.mission_items`; this module holds the
decoded, validated content only. Positions are in the paper's ground frame (x east, y north,
z up, metres, relative to the home position); times are seconds after the mission start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vehicle.errors import MissionError

# Alpha-weights must sum to 1 within this tolerance (they are sent as float32).
ALPHA_SUM_TOLERANCE = 1e-5


@dataclass(frozen=True)
class TimedWaypoint:
    """A leader waypoint: reach position_enu_m (x east, y north, z up, m) at t_s after start."""

    t_s: float
    position_enu_m: tuple[float, float, float]


@dataclass(frozen=True)
class LeaderMission:
    """Timed waypoints, t_s strictly increasing, the first at t_s = 0 (the start position)."""

    waypoints: tuple[TimedWaypoint, ...]

    def __post_init__(self) -> None:
        if not self.waypoints:
            raise MissionError("leader mission has no waypoints")
        for k, wp in enumerate(self.waypoints):
            values = (wp.t_s, *wp.position_enu_m)
            if not all(math.isfinite(v) for v in values):
                raise MissionError(f"waypoint {k} has a non-finite value {values}")
            if k and wp.t_s <= self.waypoints[k - 1].t_s:
                raise MissionError(
                    f"waypoint {k} time {wp.t_s:g} s does not increase "
                    f"(previous {self.waypoints[k - 1].t_s:g} s)"
                )
        if self.waypoints[0].t_s != 0.0:
            raise MissionError(f"first waypoint time must be 0 s, got {self.waypoints[0].t_s:g}")

    @property
    def duration_s(self) -> float:
        return self.waypoints[-1].t_s


@dataclass(frozen=True)
class FollowerMission:
    """Formation follow: alphas (sum 1, each >= 0) of the leaders with these system ids."""

    leader_sysids: tuple[int, int, int]
    alphas: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.leader_sysids) != 3 or len(set(self.leader_sysids)) != 3:
            raise MissionError(f"follower needs 3 distinct leader ids, got {self.leader_sysids}")
        if not all(1 <= s <= 255 for s in self.leader_sysids):
            raise MissionError(f"leader system ids must be 1..255, got {self.leader_sysids}")
        if len(self.alphas) != 3 or not all(math.isfinite(a) for a in self.alphas):
            raise MissionError(f"alpha-weights must be 3 finite numbers, got {self.alphas}")
        if min(self.alphas) < 0.0:
            raise MissionError(f"alpha-weights must be >= 0, got {self.alphas}")
        if abs(sum(self.alphas) - 1.0) > ALPHA_SUM_TOLERANCE:
            raise MissionError(f"alpha-weights must sum to 1, got sum {sum(self.alphas):.9g}")


Mission = LeaderMission | FollowerMission
