"""Errors of the wire layer: one root, `FleetWireError`, for every error class of `fleet_wire`.

Each one is a bad input (a bus key, a credentials or key file, a clock message, a mission
item, a ready line) with a one-line message naming the field and the value; a command line
prints `error: <message>` and exits with status 2. The root is a `ValueError`, as every one
of them was before it existed.
"""

from __future__ import annotations


class FleetWireError(ValueError):
    """Root of every error raised by the `fleet_wire` package."""
