"""`fleet_wire.ids`: a fleet beyond 244 UAVs as several MAVLink networks (issue 15, point 4)."""

from __future__ import annotations

import pytest

from fleet_wire.ids import (
    FOLLOWERS_PER_NETWORK,
    LEADER_COUNT,
    MAX_VEHICLES,
    network_count,
    network_indices,
    one_network_refusal,
    vehicle_address,
    vehicle_sysid,
)

pytestmark = pytest.mark.unit


def test_up_to_244_is_one_network_as_before() -> None:
    for n in (3, 18, 243, MAX_VEHICLES):
        assert network_count(n) == 1 and one_network_refusal(n, "x") is None
        assert list(network_indices(n, 0)) == list(range(n))
        assert all(vehicle_address(i) == (0, vehicle_sysid(i)) for i in range(n))


@pytest.mark.parametrize("n", [245, 485, 486, 993, 1000, 2411])
def test_the_networks_partition_the_fleet(n: int) -> None:
    count = network_count(n)
    assert count == 1 + -(-(n - MAX_VEHICLES) // FOLLOWERS_PER_NETWORK)
    order: list[int] = []
    for k in range(count):
        indices = list(network_indices(n, k))
        assert 0 < len(indices) <= MAX_VEHICLES
        sysids = [vehicle_address(i).sysid for i in indices]
        assert all(vehicle_address(i).network == k for i in indices)
        assert sysids == sorted(set(sysids)) and sysids[0] >= 1 and sysids[-1] <= MAX_VEHICLES
        # the leaders are network 0's systems 1..3; every later network starts at 4
        assert sysids[0] == (1 if k == 0 else LEADER_COUNT + 1)
        order += indices
    assert order == list(range(n))  # every vehicle once, in the scenario's order
    refusal = one_network_refusal(n, "the bus run")
    assert refusal is not None and f"{n} UAVs need {count} MAVLink networks" in refusal
    with pytest.raises(ValueError, match="network must be"):
        network_indices(n, count)
