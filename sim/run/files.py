"""The files a run writes for its hosts: the fleet file (`vehicle.fleet_config`).

The fleet file tells the vehicle hosts the home position, the airframe limits, the guidance
period and where every vehicle starts; the multi-process run (`sim.run.launcher`) writes it as
fleet.json in the run folder, the in-process run (`sim.run.inprocess`) builds its vehicles from the
same mapping, so the two fly the same fleet. Units: degrees and metres for the home position,
kg, N, rad, m/s and m/s^2 for the airframe, metres (ENU) for positions, seconds for the period.
"""

from __future__ import annotations

from typing import Any

from ground_station.scenario import Scenario


def fleet_file(scenario: Scenario, period_s: float = 0.02) -> dict[str, Any]:
    """The fleet file (`vehicle.fleet_config`) of a scenario: vehicle i is system i + 1."""
    af = scenario.airframe
    return {
        "home": {
            "lat_deg": scenario.home.lat_deg,
            "lon_deg": scenario.home.lon_deg,
            "alt_m": scenario.home.alt_m,
        },
        "airframe": {
            "mass_kg": af.mass_kg,
            "max_thrust_n": af.max_thrust_n,
            "max_tilt_rad": af.max_tilt_rad,
            "max_speed_mps": af.max_speed_mps,
            "max_accel_mps2": af.max_accel_mps2,
            "max_climb_mps": af.max_climb_mps,
        },
        "takeoff_altitude_m": scenario.z_m,
        "period_s": period_s,
        "leader_sysids": [1, 2, 3],
        "vehicles": [
            {"sysid": i + 1, "initial_position_enu_m": [float(p[0]), float(p[1]), 0.0]}
            for i, p in enumerate(scenario.everyone_initial)
        ],
    }
