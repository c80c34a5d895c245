"""The one fleet sampler: reports grouped by time stamp, and its eviction rule."""

from __future__ import annotations

import numpy as np
import pytest

from ground_station.fleet_sampling import FleetSampler

pytestmark = pytest.mark.unit


def _p(sysid: int, t_s: float) -> tuple[float, float, float]:
    return (float(sysid), t_s, 10.0)


def test_a_sample_holds_every_vehicle_in_sysid_order_whatever_the_arrival_order() -> None:
    sampler = FleetSampler((3, 1, 2))
    assert sampler.add(2, 0.1, _p(2, 0.1)) is None
    assert sampler.add(9, 0.1, _p(9, 0.1)) is None  # not a member: ignored
    assert sampler.add(1, 0.1, _p(1, 0.1)) is None
    sample = sampler.add(3, 0.1, _p(3, 0.1))
    assert sample is not None and sample.t_s == 0.1
    assert sample.positions_enu_m.dtype == np.float64
    assert sample.positions_enu_m[:, 0].tolist() == [3.0, 1.0, 2.0]
    assert sampler.pending_stamps == 0 and sampler.dropped_stamps == 0 and sampler.samples == 1


def test_a_repeated_report_replaces_the_earlier_one() -> None:
    sampler = FleetSampler((1, 2))
    sampler.add(1, 0.0, (0.0, 0.0, 0.0))
    sampler.add(1, 0.0, (5.0, 0.0, 0.0))
    sample = sampler.add(2, 0.0, (1.0, 0.0, 0.0))
    assert sample is not None and sample.positions_enu_m[0].tolist() == [5.0, 0.0, 0.0]


def test_rule_1_completing_a_stamp_drops_every_older_pending_one() -> None:
    sampler = FleetSampler((1, 2))
    for t in (0.1, 0.2, 0.3):  # vehicle 2's reports of 0.1 and 0.2 are lost
        sampler.add(1, t, _p(1, t))
    sampler.add(1, 0.5, _p(1, 0.5))  # a newer stamp stays pending
    assert sampler.pending_stamps == 4
    assert sampler.add(2, 0.3, _p(2, 0.3)) is not None
    assert sampler.pending_stamps == 1 and sampler.dropped_stamps == 2
    assert sampler.add(2, 0.5, _p(2, 0.5)) is not None
    assert sampler.pending_stamps == 0 and sampler.dropped_stamps == 2


def test_rule_2_at_most_max_pending_stamps_the_oldest_dropped() -> None:
    sampler = FleetSampler((1, 2), max_pending_stamps=4)
    for k in range(10):  # ever new stamps, never completed
        sampler.add(1, k / 10, _p(1, k))
        assert sampler.pending_stamps == min(k + 1, 4)
    assert sampler.dropped_stamps == 6
    # the 4 newest are still pending: they complete
    assert sampler.add(2, 0.6, _p(2, 6)) is not None
    assert sampler.add(2, 0.5, _p(2, 5)) is None  # older than a completed stamp: new group
    assert sampler.dropped_stamps == 6
    # the oldest (0.0) was dropped: vehicle 2's late report only opens a new pending stamp
    assert sampler.add(2, 0.0, _p(2, 0)) is None


def test_rule_2_a_new_stamp_older_than_every_pending_one_is_the_one_dropped() -> None:
    sampler = FleetSampler((1, 2), max_pending_stamps=2)
    sampler.add(1, 1.0, _p(1, 1))
    sampler.add(1, 2.0, _p(1, 2))
    sampler.add(2, 0.5, _p(2, 0))  # the oldest: dropped at once
    assert sampler.pending_stamps == 2 and sampler.dropped_stamps == 1
    assert sampler.add(2, 1.0, _p(2, 1)) is not None


def test_memory_stays_bounded_under_random_loss() -> None:
    rng = np.random.default_rng(3)
    sampler = FleetSampler(range(1, 7), max_pending_stamps=16)
    complete = heard = 0
    for k in range(3000):
        t = k / 10.0
        kept = [s for s in range(1, 7) if rng.random() > 0.2]
        for s in kept:
            got = sampler.add(s, t, _p(s, t))
            assert sampler.pending_stamps <= 16
            if got is not None:
                assert got.t_s == t
        complete += len(kept) == 6
        heard += bool(kept)
    assert sampler.samples == complete
    # every stamp heard of is a sample, pending or dropped (each counted once)
    assert sampler.samples + sampler.pending_stamps + sampler.dropped_stamps == heard


def test_rejects_an_empty_window() -> None:
    with pytest.raises(ValueError, match="max_pending_stamps"):
        FleetSampler((1,), max_pending_stamps=0)
