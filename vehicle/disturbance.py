"""Simulated disturbances (wind gusts): an acceleration the simulation adds, unknown to autopilots.

A `Disturbance` pushes one vehicle with a constant acceleration `accel_enu_m_s2` (m/s^2, in
the paper frame: x east, y north, z up) during the simulated-time window
[start_t_s, start_t_s + duration_s) (s of the fleet's clock t_s). It acts as an external
force per unit mass on the rigid body, as a SITL simulator's wind gust does: it is applied
by the host (`vehicle.host.VehicleHost`) after each batch physics call, outside the compiled
dynamics kernel, and no autopilot, endpoint or ground station is told about it; they see only
its effect on the vehicle's state. Over the part tau (s) of a host step that overlaps the
window, the vehicle's velocity gains a tau and its position a tau^2 / 2 (the push is
piecewise constant over a step: a window edge inside a 20 ms step is honoured to the
step's resolution). A vehicle resting on the ground is not moved (friction holds it; the
contact model of `vehicle.dynamics`).

`parse_disturbance("SYSID:T_S:DURATION_S:AE,AN,AU")` reads the command-line form (the
`--disturbance` option of `python -m vehicle` and `python -m sim run`); a bad field raises
`VehicleConfigError` naming the field and the value (the command lines print it on one line
and exit 2). `format_disturbance` writes it back, `Disturbance.as_dict` is its summary.json
form.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from vehicle.errors import VehicleConfigError
from vehicle.setpoint import Vec3

MAX_ACCEL_M_S2 = 50.0
"""Largest magnitude (m/s^2) of a disturbance (about 5 g: beyond it no airframe flies on)."""

OPTION = "--disturbance"
"""The command-line option (repeatable) that configures one disturbance."""

FORMAT = "SYSID:T_S:DURATION_S:AE,AN,AU"
"""Its value: system id, start (simulated s), duration (s), acceleration east, north, up
(m/s^2)."""


@dataclass(frozen=True)
class Disturbance:
    """A push on vehicle `sysid`: acceleration `accel_enu_m_s2` (m/s^2; x east, y north, z
    up) during [start_t_s, start_t_s + duration_s) of simulated time (s)."""

    sysid: int
    start_t_s: float
    duration_s: float
    accel_enu_m_s2: Vec3

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise VehicleConfigError(f"{OPTION} sysid", self.sysid, "must be 1..255")
        if not (math.isfinite(self.start_t_s) and self.start_t_s >= 0.0):
            raise VehicleConfigError(
                f"{OPTION} start time", self.start_t_s, "must be a finite number of s >= 0"
            )
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise VehicleConfigError(
                f"{OPTION} duration", self.duration_s, "must be a finite number of s > 0"
            )
        a = self.accel_enu_m_s2
        if len(a) != 3 or not all(math.isfinite(c) for c in a):
            raise VehicleConfigError(
                f"{OPTION} acceleration", a, "must be three finite numbers (m/s^2)"
            )
        norm = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        if norm > MAX_ACCEL_M_S2:
            raise VehicleConfigError(
                f"{OPTION} acceleration", a, f"magnitude must be <= {MAX_ACCEL_M_S2:g} m/s^2"
            )

    @property
    def end_t_s(self) -> float:
        """End of the window (s, excluded)."""
        return self.start_t_s + self.duration_s

    def overlap_s(self, t0_s: float, t1_s: float) -> float:
        """Seconds of [t0_s, t1_s) inside the window (0 when they do not meet)."""
        return max(0.0, min(t1_s, self.end_t_s) - max(t0_s, self.start_t_s))

    def as_dict(self) -> dict[str, Any]:
        return {
            "sysid": self.sysid,
            "start_t_s": self.start_t_s,
            "duration_s": self.duration_s,
            "accel_enu_m_s2": list(self.accel_enu_m_s2),
        }


def parse_disturbance(text: str) -> Disturbance:
    """`SYSID:T_S:DURATION_S:AE,AN,AU` -> Disturbance; VehicleConfigError on a bad field."""
    parts = text.split(":")
    if len(parts) != 4:
        raise VehicleConfigError(OPTION, text, f"expected {FORMAT}")
    sysid_text, start_text, duration_text, accel_text = (p.strip() for p in parts)
    try:
        sysid = int(sysid_text)
    except ValueError:
        raise VehicleConfigError(f"{OPTION} sysid", sysid_text, "expected an integer") from None
    start = _number(f"{OPTION} start time", start_text)
    duration = _number(f"{OPTION} duration", duration_text)
    components = accel_text.split(",")
    if len(components) != 3:
        raise VehicleConfigError(
            f"{OPTION} acceleration", accel_text, "expected three numbers AE,AN,AU (m/s^2)"
        )
    ae, an, au = (_number(f"{OPTION} acceleration", c.strip()) for c in components)
    return Disturbance(sysid, start, duration, (ae, an, au))


def format_disturbance(d: Disturbance) -> str:
    """The command-line form of d (parse_disturbance reads it back exactly)."""
    a = d.accel_enu_m_s2
    return f"{d.sysid}:{d.start_t_s!r}:{d.duration_s!r}:{a[0]!r},{a[1]!r},{a[2]!r}"


def parse_disturbances(texts: Iterable[str] | None) -> tuple[Disturbance, ...]:
    """Every `--disturbance` value of a command line (None: none)."""
    return tuple(parse_disturbance(t) for t in (texts or ()))


def _number(field: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise VehicleConfigError(field, text, "expected a number") from None
    if not math.isfinite(value):
        raise VehicleConfigError(field, text, "expected a finite number")
    return value
