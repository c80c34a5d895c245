"""The router's delivery rule (fleet_wire.bus, "Delivery"), on real zenoh sessions on loopback.

A fleet process (its session opened with `role=`) is sent every sample, in order, even when it
is slower than the publisher: the router blocks (the lockstep's flow control). Any other
subscriber gets best effort: one that has stopped reading entirely cannot hold the router back.
On the configuration before this rule (no `reliable_roles`), the router blocked on the stalled
subscriber's full queue for zenoh's `wait_before_close` (5 s), then closed its session: its
liveliness token went, and on a loaded machine the router's blocked threads starved every
other session (issue 10: the clock stood still, or the ground station's token went while it
was alive).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from fleet_wire.bus import FLEET_SERVICE_ROLES, delivery_config, fleet_zid
from sim.bus.session import BusSession
from tests.e2e.bus_runs import free_endpoint

FLEET_ROLE = "vehicles-1-9"
SAMPLES = 20_000
PAYLOAD_BYTES = 1_000  # 20 MB in all: far more than the socket buffers and zenoh's queues


def test_fleet_ids_are_stable_valid_and_distinct() -> None:
    roles = (FLEET_ROLE, "vehicles-10-18", *FLEET_SERVICE_ROLES)
    zids = [fleet_zid(role) for role in roles]
    assert zids == [fleet_zid(role) for role in roles]
    assert len(set(zids)) == len(zids)
    for zid in zids:
        assert zid.startswith("cdf") and len(zid) == 31
        int(zid, 16)  # zenoh ids are hexadecimal
    rules = delivery_config(roles)["qos/network"]
    assert [rule["overwrite"]["congestion_control"] for rule in rules] == ["drop", "block"]
    assert sorted(rules[1]["zids"]) == sorted(zids)


def test_a_stalled_outsider_cannot_hold_the_router_and_the_fleet_gets_every_sample() -> None:
    endpoint = free_endpoint()
    router = BusSession(mode="router", listen=(endpoint,), reliable_roles=(FLEET_ROLE,))
    fleet = outsider = None
    release = threading.Event()
    try:
        fleet = BusSession(mode="client", connect=(endpoint,), role=FLEET_ROLE)
        outsider = BusSession(mode="client", connect=(endpoint,))
        got: list[int] = []
        fleet_done = threading.Event()
        outsider_taken = [0]
        outsider_stalled = threading.Event()
        token_events: list[str] = []

        def on_fleet(sample: Any) -> None:
            seq = int.from_bytes(sample.payload.to_bytes()[:4], "little")
            if seq != 0xFFFFFFFF:  # not a readiness probe
                got.append(seq)
                time.sleep(0.0002)  # slower than the publisher: its queue fills, so it blocks
            if len(got) == SAMPLES:
                fleet_done.set()

        def on_outsider(_sample: Any) -> None:
            outsider_taken[0] += 1
            outsider_stalled.set()
            release.wait()  # stops reading altogether, as a stuck process

        def on_token(sample: Any) -> None:
            token_events.append(str(sample.kind))

        fleet.subscribe("cdf/test/**", on_fleet)
        outsider.subscribe("cdf/test/**", on_outsider)
        outsider.token("cdf/tok/outsider")
        router.subscribe_liveliness("cdf/tok/*", on_token)
        pub = router.publisher("cdf/test/data")
        probe = (0xFFFFFFFF).to_bytes(4, "little")
        deadline = time.monotonic() + 30.0
        while not outsider_stalled.is_set():  # readiness: both subscriptions reached
            assert time.monotonic() < deadline, "the outsider's subscription never arrived"
            pub.put(probe)
            outsider_stalled.wait(0.05)
        filler = bytes(PAYLOAD_BYTES - 4)
        for seq in range(SAMPLES):
            pub.put(seq.to_bytes(4, "little") + filler)
        assert fleet_done.wait(120.0), f"the fleet got {len(got)} of {SAMPLES} samples"
        assert got == list(range(SAMPLES))  # every sample, in order
        assert outsider_taken[0] == 1  # it really stalled: the rest was dropped for it
        # The router never closed the outsider's session: it did not block on it.
        assert token_events == ["SampleKind.PUT"], token_events
    finally:
        release.set()
        for session in (outsider, fleet, router):
            if session is not None:
                session.close()


@pytest.mark.parametrize("role", [None, FLEET_ROLE])
def test_a_session_opens_with_its_roles_id(role: str | None) -> None:
    endpoint = free_endpoint()
    router = BusSession(mode="router", listen=(endpoint,), reliable_roles=(FLEET_ROLE,))
    client = None
    try:
        client = BusSession(mode="client", connect=(endpoint,), role=role)
        zid = str(client.session.info.zid())
        assert (zid == fleet_zid(FLEET_ROLE)) == (role is not None)
    finally:
        for session in (client, router):
            if session is not None:
                session.close()
