"""The files a run writes for its hosts: the fleet file (`vehicle.fleet_config`).

The fleet file tells the vehicle hosts the home position, the airframe limits, the guidance
period and where every vehicle starts; the multi-process run (`sim.run.launcher`) writes it as
fleet.json in the run folder, the in-process run (`sim.run.inprocess`) builds its vehicles from the
same mapping, so the two fly the same fleet. Units: degrees and metres for the home position,
kg, N, rad, m/s and m/s^2 for the airframe, metres (ENU) for positions, seconds for the period.
"""

from __future__ import annotations

from typing import Any

from fleet_wire.ids import network_indices, vehicle_address
from ground_station.fleet.missions import LEADER_SYSIDS, scenario_home
from ground_station.scenario import Scenario
from vehicle.airframe import AirframeParams
from vehicle.fleet_config import FleetConfig, FleetVehicle
from vehicle.host import GUIDANCE_PERIOD_S


def fleet_config(
    scenario: Scenario, period_s: float = GUIDANCE_PERIOD_S, network: int = 0
) -> FleetConfig:
    """The vehicles of one MAVLink network of a scenario as the vehicle hosts see them
    (`fleet_wire.ids.vehicle_address`: vehicle i is system i + 1 in a fleet of up to 244),
    every one on the ground at its initial position (m, ENU from home), the leaders the
    ground station's (`LEADER_SYSIDS`), stepped at `period_s` (the guidance period)."""
    af = scenario.airframe
    everyone = scenario.everyone_initial
    return FleetConfig(
        home=scenario_home(scenario),
        airframe=AirframeParams(
            mass_kg=af.mass_kg,
            max_thrust_n=af.max_thrust_n,
            max_tilt_rad=af.max_tilt_rad,
            max_speed_mps=af.max_speed_mps,
            max_accel_mps2=af.max_accel_mps2,
            max_climb_mps=af.max_climb_mps,
        ),
        takeoff_altitude_m=scenario.z_m,
        period_s=period_s,
        leader_sysids=LEADER_SYSIDS,
        vehicles=tuple(
            FleetVehicle(
                vehicle_address(i).sysid, (float(everyone[i, 0]), float(everyone[i, 1]), 0.0)
            )
            for i in network_indices(scenario.n_uavs, network)
        ),
    )


def fleet_file(
    scenario: Scenario, period_s: float = GUIDANCE_PERIOD_S, network: int = 0
) -> dict[str, Any]:
    """The fleet file (`vehicle.fleet_config`, fleet.json) of one network of a scenario:
    `fleet_config` in its JSON form (what `vehicle.fleet_config.fleet_config_from_mapping`
    reads back)."""
    return fleet_config(scenario, period_s, network).to_dict()
