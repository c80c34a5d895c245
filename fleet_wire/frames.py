"""Frame conversions between the paper's ground frame and MAVLink's local NED frame.

The paper's ground frame is ENU-like: x east, y north, z up (metres). MAVLink's
LOCAL_POSITION_NED is north, east, down. The conversion swaps the horizontal axes and negates
the vertical one; it is its own inverse.
"""

from __future__ import annotations


def enu_to_ned(x_east_m: float, y_north_m: float, z_up_m: float) -> tuple[float, float, float]:
    """Paper frame (x east, y north, z up) to NED (north, east, down), metres."""
    return y_north_m, x_east_m, -z_up_m


def ned_to_enu(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """NED (north, east, down) to the paper frame (x east, y north, z up), metres."""
    return east_m, north_m, -down_m
