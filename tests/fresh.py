"""State the code under test changes between two asserts, read with its declared type.

mypy narrows `ap.mode` after `assert ap.mode is FlightMode.HOLD` and keeps that narrowing
across the method calls that change the mode, so a later `assert ap.mode is
FlightMode.MISSION` looks always false to it (comparison-overlap) and the code after it
unreachable. A function call is not narrowed: `mode_of(ap) is FlightMode.MISSION` is the
same check, typed as `FlightMode`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # annotations only: importing this module imports nothing under test
    from ground_station.fleet.procedure import Phase, Procedure
    from vehicle.autopilot import FlightMode


class HasMode(Protocol):
    """An autopilot, real or fake: anything with a flight mode."""

    @property
    def mode(self) -> FlightMode: ...


def mode_of(ap: HasMode) -> FlightMode:
    """`ap.mode`, as a `FlightMode` (not the narrowed literal of an earlier assert)."""
    return ap.mode


def phase_of(proc: Procedure) -> Phase:
    """`proc.phase`, as a `Phase` (not the narrowed literal of an earlier assert)."""
    return proc.phase
