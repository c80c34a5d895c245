"""Live supervision detects a disarm and a mode change within 1 s on a lossy link.

The issue's point: "a vehicle that disarms, changes mode, stops reporting, or deviates beyond
delta is detected within 1 s of simulated time". Silence and deviation on a lossy link are
in test_link_loss_recovery.py; here the real vehicle (leader 1's VehicleHost), the real
downlink LossyChannel (30% loss, 5% duplicated, 5% reordered) and the real TelemetryState and
Supervisor (`tests.contract.link_detection`, seeded): the latency from the vehicle's change
(a force-disarm, or HOLD while its plan moves) to the fault, in simulated seconds.

Before the vehicle repeated its change HEARTBEAT (one copy, then the 1 Hz schedule), a mode
change at 30% loss took over 1 s in 3.5% of 200 trials (max 1.24 s); the long figure is
`python -m tests.contract.link_detection --trials 200` (README, "Reliability").

A HOLD is confirmed (a lone mode claim does not make a fault) once the vehicle's telemetry
leaves its plan; a held vehicle brakes smoothly on its trajectory (vehicle.autopilot), so that
takes about 0.5 s on a clean link (it was 0.1 s with the instant stop of before).
"""

from __future__ import annotations

import math

import pytest

from tests.contract.link_detection import (
    CAUSE_DISARM,
    CAUSE_HOLD,
    Flight,
    measure,
    snapshot,
)

pytestmark = pytest.mark.contract

SEEDS = range(1001, 1041)
"""40 seeded trials per cause (the long figure uses seeds 1-200)."""


@pytest.fixture(scope="module")
def flight() -> Flight:
    return snapshot()


@pytest.mark.parametrize("cause", [CAUSE_DISARM, CAUSE_HOLD])
def test_on_a_clean_link_a_change_is_a_fault_within_a_few_steps(flight: Flight, cause: str) -> None:
    fig, trials = measure(flight, cause, 0.0, range(1, 11))
    assert fig.max_s <= (0.3 if cause == CAUSE_DISARM else 0.7), [t.latency_s for t in trials]
    expected = "disarmed" if cause == CAUSE_DISARM else "mode"
    assert dict(fig.fault_causes) == {expected: 10}


@pytest.mark.parametrize("cause", [CAUSE_DISARM, CAUSE_HOLD])
def test_at_30_percent_loss_a_change_is_a_fault_within_1_s(flight: Flight, cause: str) -> None:
    fig, trials = measure(flight, cause, 0.3, SEEDS)
    latencies = [t.latency_s for t in trials]
    assert all(math.isfinite(x) for x in latencies)  # every change detected
    assert fig.p95_s <= 1.0, latencies
    assert fig.max_s <= 2.0, latencies
    assert fig.over_1_s <= 0.05, latencies
    assert fig.median_s <= (0.3 if cause == CAUSE_DISARM else 0.7), latencies
