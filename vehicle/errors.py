"""Errors of the vehicle flight software: one base class, structured subclasses.

Errors a user can cause (a bad airframe file, a bad command-line value) carry a one-line
message naming the field and the value; the command line prints it and exits with status 2.
Errors caused by a ground station (a bad mission, a refused command) never raise out of the
MAVLink endpoint: they become MISSION_ACK / COMMAND_ACK results and a STATUSTEXT.
"""

from __future__ import annotations


class VehicleError(Exception):
    """Base class of every error raised by the vehicle package."""


class VehicleConfigError(VehicleError):
    """A bad configuration value (airframe, gains, command line): names the field and value."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}: {reason} (got {value!r})")


class MissionError(VehicleError):
    """A mission that the vehicle refuses; `reason` is the text sent in STATUSTEXT."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)
