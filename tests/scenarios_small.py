"""Small, fast scenarios shared by the tests (plan in well under a second once compiled).

Six UAVs on a 16 m x 12 m grid with dp = 1 m: leaders (2, 2), (8, 4), (2, 9) deform to
(14, 3), (14, 9), (9, 6) (same orientation; target lambda_1 = 0.734 relative to the initial
triangle), three followers strictly inside the initial triangle. epsilon = 0.3 m and
delta = 0.3 m give lambda_min = 0.666. One static presence bump sits north of the path and one
small no-fly zone in the north-east corner. zeta_h is 0 by default: the search then needs about
20 expansions (any zeta_h > 0 makes it expand ~3000 nodes, ~0.6 s).

`small_scenario_toml()` is the scenario file text (for the command line tests) and
`small_scenario(**overrides)` the validated `Scenario` built from it, with any dataclass field
replaced (e.g. `no_fly_zones=()`, `zeta_h=0.0`).
"""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any

from ground_station.presence import PresenceBump, PresenceField
from ground_station.scenario import Scenario, parse_scenario

_SMALL_TOML = """\
name = "small"
description = "six UAVs on a 16 m x 12 m grid (tests)"

[formation]
leaders_initial_xy_m = [[2.0, 2.0], [8.0, 4.0], [2.0, 9.0]]
leaders_target_xy_m = [[14.0, 3.0], [14.0, 9.0], [9.0, 6.0]]
followers_initial_xy_m = [[3.5, 4.0], [5.0, 5.0], [3.5, 6.5]]
z_m = 10.0

[safety]
epsilon_m = 0.3
delta_m = 0.3

[grid]
dp_m = 1.0
x_min_m = 0.0
x_max_m = 16.0
y_min_m = 0.0
y_max_m = 12.0

[timing]
dt_s = 2.0

[cost]
model = "exposure"
zeta_s = 1.0
zeta_h = {zeta_h}
{zones}
[[presence.bumps]]
name = "crowd"
peak = 0.8
centre_xy_m = [8.0, 8.0]
sigma_m = 1.5
cutoff_sigmas = 3.0

[airframe]
mass_kg = 1.5
max_thrust_n = 30.0
max_tilt_deg = 30.0
max_speed_mps = 5.0
max_accel_mps2 = 3.0
max_climb_mps = 2.0

[home]
lat_deg = 42.2936
lon_deg = -83.7166
alt_m = 260.0

[planner]
max_expansions = 200000
time_limit_s = 30.0
merge_collinear = true
"""

_SMALL_ZONE = """
[[no_fly_zones]]
name = "kiosk"
vertices_xy_m = [[10.0, 10.5], [12.0, 10.5], [12.0, 12.0], [10.0, 12.0]]
"""


def small_scenario_toml(*, zeta_h: float = 0.0, with_zone: bool = True) -> str:
    """The small scenario as TOML text (a valid scenario file)."""
    return _SMALL_TOML.format(zeta_h=repr(float(zeta_h)), zones=_SMALL_ZONE if with_zone else "")


def small_scenario(**overrides: Any) -> Scenario:
    """The small scenario, validated by the loader, with dataclass fields replaced."""
    base = parse_scenario(tomllib.loads(small_scenario_toml()), "<small scenario>")
    return dataclasses.replace(base, **overrides) if overrides else base


def walker_presence(t_end_s: float = 30.0) -> PresenceField:
    """A person walking west along y = 6 m from x = 15 m to x = 1 m during [0, t_end_s] s."""
    return PresenceField(
        bumps=(
            PresenceBump(
                peak=1.0,
                centre_xy_m=(15.0, 6.0),
                sigma_m=1.0,
                velocity_xy_mps=(-14.0 / t_end_s, 0.0),
                cutoff_sigmas=3.0,
                t_start_s=0.0,
                t_end_s=t_end_s,
            ),
        )
    )
