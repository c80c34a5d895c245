"""ENU <-> NED frame conversions of fleet_wire."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_wire.frames import enu_to_ned, ned_to_enu

pytestmark = pytest.mark.unit

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=finite, y=finite, z=finite)
def test_round_trips(x: float, y: float, z: float) -> None:
    assert ned_to_enu(*enu_to_ned(x, y, z)) == (x, y, z)
    assert enu_to_ned(*ned_to_enu(x, y, z)) == (x, y, z)


def test_axis_mapping() -> None:
    assert enu_to_ned(1.0, 0.0, 0.0) == (0.0, 1.0, -0.0)  # east -> E component
    assert enu_to_ned(0.0, 1.0, 0.0) == (1.0, 0.0, -0.0)  # north -> N component
    assert enu_to_ned(0.0, 0.0, 1.0) == (0.0, 0.0, -1.0)  # up -> negative down
    assert ned_to_enu(2.0, 3.0, 4.0) == (3.0, 2.0, -4.0)
