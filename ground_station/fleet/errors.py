"""Errors of the flight procedure (`python -m ground_station fly`).

Two kinds, told apart by the exit status of the command line:

- `FleetInputError` (exit 2): the user's mistake, e.g. a malformed `--connect` endpoint; the
  message names the option and the value.
- `FlightFailedError` (exit 1): the flight was attempted and did not succeed (a vehicle did
  not appear or was lost, a command or a mission upload was refused, a phase timed out);
  `reason` is one line saying what happened.
"""

from __future__ import annotations

from ground_station.errors import GroundStationError


class FleetError(GroundStationError):
    """Base class of the errors of the fleet link and the flight procedure."""


class FleetInputError(FleetError):
    """A bad command-line value or plan for a flight (exit status 2)."""


class FlightFailedError(FleetError):
    """The flight did not succeed; `reason` is a one-line explanation (exit status 1)."""

    def __init__(self, reason: str) -> None:
        self.reason = " ".join(reason.split())
        super().__init__(self.reason)


class LinkError(FlightFailedError):
    """The bus or MAVSDK could not be set up or failed while flying."""
