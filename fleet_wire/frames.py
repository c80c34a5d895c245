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


MAX_REPORTED_POSITION_M = 1.0e6
"""The farthest a reported position may lie from home on any axis (m): a reader of the bus
drops a position beyond it (or a non-finite one) as not a position, and counts it."""
MAX_REPORTED_TIME_S = 1.0e9
"""The latest simulated time (s, about 31 years) a clock tick may carry to stamp a record or
a timeline (MCAP log times and rerun's are integer ns)."""


def plausible_position_m(a_m: float, b_m: float, c_m: float) -> bool:
    """Whether a reported position (any frame, m from home) is finite and within
    MAX_REPORTED_POSITION_M on every axis (NaN compares false, so it is not)."""
    limit = MAX_REPORTED_POSITION_M
    return abs(a_m) <= limit and abs(b_m) <= limit and abs(c_m) <= limit


def plausible_time_s(t_s: float) -> bool:
    """Whether a simulated time is finite and in 0..MAX_REPORTED_TIME_S."""
    return 0.0 <= t_s <= MAX_REPORTED_TIME_S
