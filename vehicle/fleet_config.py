"""The fleet file a vehicle process reads: which vehicles exist, where they start, their airframe.

The launcher writes it from the scenario (vehicles never read the planner's scenario format);
a user starting vehicle processes by hand writes it once for the fleet. JSON:

    {
      "home": {"lat_deg": 42.29, "lon_deg": -83.71, "alt_m": 260.0},
      "airframe": {"mass_kg": 1.5, "max_thrust_n": 30.0, "max_tilt_rad": 0.52,
                   "max_speed_mps": 5.0, "max_accel_mps2": 3.0, "max_climb_mps": 2.0},
      "takeoff_altitude_m": 10.0,
      "period_s": 0.02,
      "leader_sysids": [1, 2, 3],
      "vehicles": [{"sysid": 1, "initial_position_enu_m": [5.0, 5.0, 0.0]}, ...]
    }

Positions are in the paper frame (x east, y north, z up, metres from home); z = 0 is on the
ground. Every field is checked; a bad one raises VehicleConfigError naming it and its value.
The leaders are vehicles of the file, or none of them is: the file of a later MAVLink network
of a fleet larger than 244 (`fleet_wire.ids`), whose followers hear the leaders relayed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet_wire.mavlink import GeodeticHome
from vehicle.airframe import AirframeParams, airframe_from_mapping
from vehicle.errors import VehicleConfigError
from vehicle.setpoint import Vec3

_KEYS = {"home", "airframe", "takeoff_altitude_m", "period_s", "leader_sysids", "vehicles"}


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle of the fleet: its system id and start position (m, paper frame)."""

    sysid: int
    initial_position_enu_m: Vec3


@dataclass(frozen=True)
class FleetConfig:
    """The whole fleet as every vehicle process sees it."""

    home: GeodeticHome
    airframe: AirframeParams
    takeoff_altitude_m: float
    period_s: float
    leader_sysids: tuple[int, ...]
    vehicles: tuple[FleetVehicle, ...]

    def vehicle(self, sysid: int) -> FleetVehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise VehicleConfigError("sysids", sysid, "not a vehicle of the fleet file")

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready form (what `fleet_config_from_mapping` reads back)."""
        af = self.airframe
        return {
            "home": {
                "lat_deg": self.home.latitude_deg,
                "lon_deg": self.home.longitude_deg,
                "alt_m": self.home.altitude_m,
            },
            "airframe": {
                "mass_kg": af.mass_kg,
                "max_thrust_n": af.max_thrust_n,
                "max_tilt_rad": af.max_tilt_rad,
                "max_speed_mps": af.max_speed_mps,
                "max_accel_mps2": af.max_accel_mps2,
                "max_climb_mps": af.max_climb_mps,
            },
            "takeoff_altitude_m": self.takeoff_altitude_m,
            "period_s": self.period_s,
            "leader_sysids": list(self.leader_sysids),
            "vehicles": [
                {"sysid": v.sysid, "initial_position_enu_m": list(v.initial_position_enu_m)}
                for v in self.vehicles
            ],
        }


def _number(field: str, value: object, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise VehicleConfigError(field, value, "must be a finite number")
    if positive and value <= 0:
        raise VehicleConfigError(field, value, "must be > 0")
    return float(value)


def _sysid(field: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise VehicleConfigError(field, value, "must be a system id 1..255")
    return value


def _table(field: str, value: object) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise VehicleConfigError(field, value, "must be a table")
    return value


def fleet_config_from_mapping(data: object) -> FleetConfig:
    """Validate a parsed fleet file; raises VehicleConfigError on the first bad field."""
    top = _table("fleet", data)
    for key in sorted(set(top) - _KEYS):
        raise VehicleConfigError(key, top[key], "unknown key")
    for key in sorted(_KEYS - set(top)):
        raise VehicleConfigError(key, None, "required key missing")
    home_t = _table("home", top["home"])
    for key in sorted(set(home_t) ^ {"lat_deg", "lon_deg", "alt_m"}):
        raise VehicleConfigError(f"home.{key}", home_t.get(key), "unknown or missing key")
    lat = _number("home.lat_deg", home_t["lat_deg"])
    lon = _number("home.lon_deg", home_t["lon_deg"])
    if not -90.0 < lat < 90.0:
        raise VehicleConfigError("home.lat_deg", lat, "must be within (-90, 90)")
    if not -180.0 <= lon <= 180.0:
        raise VehicleConfigError("home.lon_deg", lon, "must be within [-180, 180]")
    home = GeodeticHome(lat, lon, _number("home.alt_m", home_t["alt_m"]))
    airframe = airframe_from_mapping(_table("airframe", top["airframe"]))
    takeoff = _number("takeoff_altitude_m", top["takeoff_altitude_m"], positive=True)
    period = _number("period_s", top["period_s"], positive=True)
    leaders_raw = top["leader_sysids"]
    if not isinstance(leaders_raw, Sequence) or isinstance(leaders_raw, str) or not leaders_raw:
        raise VehicleConfigError("leader_sysids", leaders_raw, "must be a non-empty list")
    leaders = tuple(_sysid(f"leader_sysids[{i}]", s) for i, s in enumerate(leaders_raw))
    vehicles_raw = top["vehicles"]
    if not isinstance(vehicles_raw, Sequence) or isinstance(vehicles_raw, str) or not vehicles_raw:
        raise VehicleConfigError("vehicles", vehicles_raw, "must be a non-empty list")
    vehicles: list[FleetVehicle] = []
    seen: set[int] = set()
    for i, raw in enumerate(vehicles_raw):
        v = _table(f"vehicles[{i}]", raw)
        for key in sorted(set(v) ^ {"sysid", "initial_position_enu_m"}):
            raise VehicleConfigError(f"vehicles[{i}].{key}", v.get(key), "unknown or missing key")
        sysid = _sysid(f"vehicles[{i}].sysid", v["sysid"])
        if sysid in seen:
            raise VehicleConfigError(f"vehicles[{i}].sysid", sysid, "repeated")
        seen.add(sysid)
        pos = v["initial_position_enu_m"]
        field = f"vehicles[{i}].initial_position_enu_m"
        if not isinstance(pos, Sequence) or isinstance(pos, str) or len(pos) != 3:
            raise VehicleConfigError(field, pos, "must be [x, y, z] in metres")
        xyz = tuple(_number(field, c) for c in pos)
        if xyz[2] < 0.0:
            raise VehicleConfigError(field, pos, "z must be >= 0 (on or above the ground)")
        vehicles.append(FleetVehicle(sysid, (xyz[0], xyz[1], xyz[2])))
    # the leaders are the fleet's vehicles, or (a later MAVLink network of a large fleet,
    # `fleet_wire.ids`) none of them is: their broadcasts are relayed in
    hosted_leaders = [s for s in leaders if s in seen]
    if hosted_leaders and len(hosted_leaders) != len(leaders):
        missing = next(s for s in leaders if s not in seen)
        raise VehicleConfigError("leader_sysids", list(leaders), f"{missing} is not a vehicle")
    return FleetConfig(home, airframe, takeoff, period, leaders, tuple(vehicles))


def load_fleet_config(path: str | Path) -> FleetConfig:
    """Read and validate a fleet file (JSON)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise VehicleConfigError("--config", str(p), f"cannot read: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise VehicleConfigError("--config", str(p), f"not JSON: {exc}") from exc
    return fleet_config_from_mapping(data)


def parse_sysids(text: str, fleet: FleetConfig) -> tuple[int, ...]:
    """'1-3,7' -> (1, 2, 3, 7); every id must be a vehicle of the fleet."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a = int(lo)
            b = int(hi) if hi else a
            if b < a:
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        raise VehicleConfigError("--sysids", text, "expected ids like 1-3,7") from None
    if len(set(out)) != len(out):
        raise VehicleConfigError("--sysids", text, "repeats an id")
    for s in out:
        fleet.vehicle(s)
    return tuple(out)
