"""The autopilot: flight modes, arming checks and mission execution (pure, driven by t_s).

INTERFACE SKELETON (to be implemented): the signatures below are the contract between the
MAVLink endpoint (`vehicle.endpoint`), the in-process simulator and this module.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from vehicle.mission import Mission
from vehicle.setpoint import KinematicState, Setpoint


class FlightMode(enum.Enum):
    """Flight modes. Armed/disarmed is a separate flag, as in PX4."""

    STANDBY = "standby"  # on the ground, disarmed or armed and idle
    TAKEOFF = "takeoff"  # climbing to the takeoff altitude above the current position
    HOLD = "hold"  # holding the current (or last commanded) position
    MISSION = "mission"  # flying the uploaded mission (leader waypoints or formation follow)
    LAND = "land"  # descending at the current horizontal position, disarms on touchdown
    FAILSAFE = "failsafe"  # link or leader lost: lands in place; only disarm/land accepted


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: accepted, or refused with a reason (sent in STATUSTEXT)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class AutopilotEvent:
    """Something the link reports: kind in {"mode", "item_reached", "rejected", "info",
    "mission_complete"}, a human text, and the mission item index where relevant."""

    t_s: float
    kind: str
    text: str
    item: int = -1


class Autopilot:
    """One vehicle's autopilot.

    Calls: set_mission / arm / disarm / takeoff / start_mission / hold / land (from commands),
    then update() once per control period, which returns the setpoint the controller tracks.
    """

    def __init__(self, sysid: int, takeoff_altitude_m: float) -> None:
        raise NotImplementedError

    @property
    def mode(self) -> FlightMode:
        raise NotImplementedError

    @property
    def armed(self) -> bool:
        raise NotImplementedError

    @property
    def mission(self) -> Mission | None:
        raise NotImplementedError

    @property
    def mission_current(self) -> int:
        """Index of the mission item being flown (MISSION_CURRENT.seq)."""
        raise NotImplementedError

    def set_mission(self, mission: Mission | None, t_s: float) -> CommandResult:
        raise NotImplementedError

    def arm(self, t_s: float, state: KinematicState) -> CommandResult:
        raise NotImplementedError

    def disarm(self, t_s: float, state: KinematicState, force: bool = False) -> CommandResult:
        raise NotImplementedError

    def takeoff(self, t_s: float, state: KinematicState, altitude_m: float | None) -> CommandResult:
        raise NotImplementedError

    def start_mission(
        self, t_s: float, state: KinematicState, start_at_s: float | None = None
    ) -> CommandResult:
        raise NotImplementedError

    def hold(self, t_s: float, state: KinematicState) -> CommandResult:
        raise NotImplementedError

    def land(self, t_s: float, state: KinematicState) -> CommandResult:
        raise NotImplementedError

    def update(
        self, t_s: float, state: KinematicState, leader_setpoints: Mapping[int, Setpoint]
    ) -> Setpoint | None:
        raise NotImplementedError

    def drain_events(self) -> list[AutopilotEvent]:
        raise NotImplementedError
