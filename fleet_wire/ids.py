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
- a fleet of more than 244 vehicles flies as several MAVLink networks (sub-fleets), each
  with its own system ids and its own ground-station link (`vehicle_address`): network 0
  holds the three leaders (systems 1..3) and the first 241 followers (4..244); network k >= 1
  holds the next 241 followers, again systems 4..244. The leaders' broadcasts (their
  setpoints and mission state, which every follower combines) are relayed into every
  network under their own ids 1..3, as a MAVLink router forwards between links, so a
  follower's mission names its leaders 1, 2, 3 in any network. A fleet of up to 244 is
  network 0 alone, vehicle i system i + 1, as before.
- every vehicle declares itself a quadrotor (MAV_TYPE_QUADROTOR) flown by a PX4-compatible
  autopilot (MAV_AUTOPILOT_PX4): MAVSDK then uses PX4's custom-mode encoding for flight modes
  (see `fleet_wire.mavlink`), PX4's command conventions (NaN for unused params, takeoff without
  a mode change) and the MISSION_ITEM_INT mission protocol.
"""

from __future__ import annotations

from typing import NamedTuple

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


LEADER_COUNT = 3
"""The leading triangle's vehicles: indices 0..2, systems 1..3 (in every network)."""

FOLLOWERS_PER_NETWORK = MAX_VEHICLES - LEADER_COUNT
"""Followers per MAVLink network (241): systems 4..244; the leaders keep 1..3."""


class VehicleAddress(NamedTuple):
    """Where a vehicle is on the wire: its MAVLink network (0-based) and its system id."""

    network: int
    sysid: int


def vehicle_address(index: int) -> VehicleAddress:
    """The network and system id of the vehicle with this 0-based index in the scenario
    (module docstring): (0, index + 1) for the leaders and the first 241 followers."""
    if index < 0:
        raise ValueError(f"vehicle index must be >= 0, got {index}")
    if index < LEADER_COUNT:
        return VehicleAddress(0, index + 1)
    network, offset = divmod(index - LEADER_COUNT, FOLLOWERS_PER_NETWORK)
    return VehicleAddress(network, LEADER_COUNT + 1 + offset)


def network_count(n_vehicles: int) -> int:
    """How many MAVLink networks a fleet of n_vehicles (leaders included) needs."""
    followers = max(0, n_vehicles - LEADER_COUNT)
    return max(1, -(-followers // FOLLOWERS_PER_NETWORK))


def network_indices(n_vehicles: int, network: int) -> range:
    """The scenario indices of the vehicles of one network, in system-id order (network 0:
    the leaders first)."""
    if not 0 <= network < network_count(n_vehicles):
        raise ValueError(
            f"network must be 0..{network_count(n_vehicles) - 1} for {n_vehicles} vehicles, "
            f"got {network}"
        )
    first = LEADER_COUNT + network * FOLLOWERS_PER_NETWORK
    return range(0 if network == 0 else first, min(n_vehicles, first + FOLLOWERS_PER_NETWORK))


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


def one_network_refusal(n_vehicles: int, who: str) -> str | None:
    """Why `who` (a ground station, the bus run) cannot fly a fleet of n_vehicles, which
    needs more MAVLink networks than its one (None: one network holds it). One line, for
    the bad-input error that refuses it before anything is sent."""
    count = network_count(n_vehicles)
    if count == 1:
        return None
    return (
        f"vehicles: {n_vehicles} UAVs need {count} MAVLink networks of up to {MAX_VEHICLES} "
        f"(system ids); {who} flies one network so far: fly it in-process "
        "(`sim run --in-process --no-record`)"
    )
