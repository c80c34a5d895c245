"""MAVLink identities of the fleet: system and component ids, and what each vehicle declares.

MAVLink addresses a message by (system id, component id). The fleet uses:

- the ground station: system 245, component 190 (MAV_COMP_ID_MISSIONPLANNER). 245/190 is what
  MAVSDK uses by default for a ground-station configuration (`MavsdkImpl::DEFAULT_SYSTEM_ID_GCS`,
  `DEFAULT_COMPONENT_ID_GCS`); QGroundControl uses 255/190. Vehicles accept commands from any
  system id and do not depend on these numbers; they are here so that both sides agree on
  what the fleet's own ground station calls itself.
- vehicle i (0-based index in the scenario) is system i + 1, component 1
  (MAV_COMP_ID_AUTOPILOT1), so system ids 1..244 are available and never collide with the
  ground stations above.
- every vehicle declares itself a quadrotor (MAV_TYPE_QUADROTOR) flown by a PX4-compatible
  autopilot (MAV_AUTOPILOT_PX4): MAVSDK then uses PX4's custom-mode encoding for flight modes
  (see `fleet_wire.mavlink`), PX4's command conventions (NaN for unused params, takeoff without
  a mode change) and the MISSION_ITEM_INT mission protocol.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as _mav

GCS_SYSTEM_ID = 245
"""System id of the fleet's ground station (MAVSDK's default for a ground station)."""

GCS_COMPONENT_ID: int = _mav.MAV_COMP_ID_MISSIONPLANNER
"""Component id of the ground station (190)."""

QGC_SYSTEM_ID = 255
"""System id QGroundControl uses by default; listed so that a bridge can tell them apart."""

VEHICLE_COMPONENT_ID: int = _mav.MAV_COMP_ID_AUTOPILOT1
"""Component id of every vehicle's autopilot (1)."""

VEHICLE_MAV_TYPE: int = _mav.MAV_TYPE_QUADROTOR
"""HEARTBEAT.type every vehicle declares (2)."""

VEHICLE_MAV_AUTOPILOT: int = _mav.MAV_AUTOPILOT_PX4
"""HEARTBEAT.autopilot every vehicle declares (12): PX4 custom modes and conventions."""

MAX_VEHICLES = 244
"""System ids 1..244 are vehicles; 245..255 are left to ground stations."""


def vehicle_sysid(index: int) -> int:
    """System id of the vehicle with this 0-based index in the scenario (index + 1)."""
    if not 0 <= index < MAX_VEHICLES:
        raise ValueError(f"vehicle index must be 0..{MAX_VEHICLES - 1}, got {index}")
    return index + 1


def vehicle_index(sysid: int) -> int:
    """The 0-based scenario index of the vehicle with this system id (sysid - 1)."""
    if not 1 <= sysid <= MAX_VEHICLES:
        raise ValueError(f"vehicle system id must be 1..{MAX_VEHICLES}, got {sysid}")
    return sysid - 1


def is_vehicle_sysid(sysid: int) -> bool:
    """True for the system ids the fleet gives to vehicles (1..244)."""
    return 1 <= sysid <= MAX_VEHICLES
