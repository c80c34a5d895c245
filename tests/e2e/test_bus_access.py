"""The authenticated, access-controlled bus, end to end: a real zenoh router with
`fleet_wire.bus_access`'s configuration (usrpwd + ACL, default deny) on a free loopback port,
and a real client session per role, in this process.

- Clients without credentials, with a wrong password, or posing as the world, get no session.
- Every put a role may make arrives, at the router (its own subscriber of `cdf/**`) and at
  every client meant to read it (positive controls).
- Every forbidden put, made with `session.put` (no writer-side filtering: it does reach the
  router) and with a declared publisher, arrives 0 times anywhere, checked after a positive
  control from the same session has arrived (a fixed short wait after it, for good measure).
- Subscriptions a role may not make receive nothing; liveliness tokens a role may not hold
  are seen by no one.

No timed assertions: every wait is for an event, bounded; a negative check waits NEGATIVE_S
after its positive control arrived.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet_wire import bus_access as ba
from fleet_wire.bus import (
    CLOCK_KEY,
    GROUND_STATION_TOKEN_KEY,
    PACE_KEY,
    PAUSE_KEY,
    START_KEY,
    STOP_KEY,
    VEHICLE_IN_ALL,
    VEHICLE_OUT_ALL,
    WORLD_KEY,
    done_key,
    observer_key,
    participant_key,
    vehicle_in_key,
    vehicle_out_key,
)
from tests.e2e.zenoh_clients import (
    AccessBus,
    Inbox,
    samples,
    sync_subscriber,
    tokens,
    wait_matching,
)

pytestmark = pytest.mark.e2e

NEGATIVE_S = 0.5
"""Fixed wait after a positive control arrived, before counting what must not have."""

H12 = "vehicles-1-2"
H3 = "vehicles-3"
HOSTS = {H12: [1, 2], H3: [3]}
OBSERVERS = ["recorder", "view", "bridge"]


@pytest.fixture
def access_bus(tmp_path: Path) -> Iterator[AccessBus]:
    bus = AccessBus(ba.generate_credentials(HOSTS, OBSERVERS), tmp_path)
    try:
        yield bus
    finally:
        bus.close()


class Fleet:
    """One client per role, subscribed like the fleet's processes, every subscription synced."""

    def __init__(self, bus: AccessBus) -> None:
        self.bus = bus
        self.sessions = {c.username: bus.client(c.username) for c in bus.credentials.clients()}
        self.inbox: dict[str, Inbox] = {name: samples() for name in self.sessions}
        subscriptions = {
            "ground_station": [VEHICLE_OUT_ALL, CLOCK_KEY, WORLD_KEY],
            H12: [vehicle_in_key(1), vehicle_in_key(2), VEHICLE_OUT_ALL, CLOCK_KEY],
            H3: [vehicle_in_key(3), VEHICLE_OUT_ALL, CLOCK_KEY],
            "launcher": [VEHICLE_OUT_ALL, VEHICLE_IN_ALL, CLOCK_KEY],
            "recorder": ["cdf/**"],
            "view": [VEHICLE_OUT_ALL, VEHICLE_IN_ALL, CLOCK_KEY, WORLD_KEY],
            "bridge": [VEHICLE_OUT_ALL],
        }
        for name, keys in subscriptions.items():
            for key in keys:
                bus.subscribe(self.sessions[name], key, self.inbox[name])
                sync_subscriber(bus, self.inbox[name], key.replace("**", "x").replace("*", "9"))
        # subscriptions the ACL refuses (their declaration never reaches the router)
        self.refused = {
            (H12, vehicle_in_key(3)): samples(),  # another host's vehicle
            (H12, START_KEY): samples(),
            ("ground_station", VEHICLE_IN_ALL): samples(),
            ("launcher", START_KEY): samples(),
            ("bridge", "cdf/**"): samples(),  # allowed: the control of this table
        }
        for (name, key), inbox in self.refused.items():
            bus.subscribe(self.sessions[name], key, inbox)
        sync_subscriber(bus, self.refused[("bridge", "cdf/**")], "cdf/sync")

    def arrivals(self, sender: str, key: str, payload: bytes) -> dict[str, int]:
        """Where (key, payload) from `sender` arrived, and how often: at the router or at
        another client (a session's own subscribers get its puts without the router)."""
        places = {"router": self.bus.accepted, **self.inbox}
        places.update({f"{n} {k}": inbox for (n, k), inbox in self.refused.items()})
        counts = {p: inbox.count(key, payload) for p, inbox in places.items()}
        return {p: n for p, n in counts.items() if n and not p.startswith(sender)}


ALLOWED_PUTS: list[tuple[str, str, list[str]]] = [
    # (role, key, clients that must receive it besides the router)
    ("ground_station", vehicle_in_key(1), [H12, "launcher", "recorder", "view"]),
    ("ground_station", vehicle_in_key(2), [H12, "launcher", "recorder", "view"]),
    ("ground_station", vehicle_in_key(3), [H3, "launcher", "recorder", "view"]),
    ("ground_station", START_KEY, ["recorder"]),
    ("ground_station", PAUSE_KEY, ["recorder"]),
    ("ground_station", PACE_KEY, ["recorder"]),
    (H12, vehicle_out_key(1), ["ground_station", H3, "launcher", "recorder", "view", "bridge"]),
    (H12, vehicle_out_key(2), ["ground_station", H3, "launcher", "recorder", "view", "bridge"]),
    (H12, done_key(H12), ["recorder"]),
    (H3, vehicle_out_key(3), ["ground_station", H12, "launcher", "recorder", "view", "bridge"]),
    (H3, done_key(H3), ["recorder"]),
    ("launcher", STOP_KEY, ["recorder"]),
]

WORLD_PUTS: list[tuple[str, list[str]]] = [
    (CLOCK_KEY, ["ground_station", H12, H3, "launcher", "recorder", "view"]),
    (WORLD_KEY, ["ground_station", "recorder", "view"]),
]

_OBSERVER_FORBIDDEN = [
    vehicle_in_key(1),
    vehicle_out_key(1),
    CLOCK_KEY,
    WORLD_KEY,
    START_KEY,
    PAUSE_KEY,
    PACE_KEY,
    STOP_KEY,
    done_key(H12),
    "cdf/sim/anything",
]
FORBIDDEN_PUTS: dict[str, list[str]] = {
    H12: [
        vehicle_in_key(1),  # its own vehicle's input
        vehicle_in_key(3),
        vehicle_out_key(3),  # another host's vehicle
        vehicle_out_key(7),  # nobody's vehicle
        CLOCK_KEY,
        WORLD_KEY,
        START_KEY,
        PAUSE_KEY,
        PACE_KEY,
        STOP_KEY,
        done_key(H3),
        GROUND_STATION_TOKEN_KEY,
    ],
    "ground_station": [
        vehicle_out_key(1),
        CLOCK_KEY,
        WORLD_KEY,
        STOP_KEY,
        done_key(H12),
    ],
    "launcher": [vehicle_in_key(1), vehicle_out_key(1), CLOCK_KEY, START_KEY],
    **{name: _OBSERVER_FORBIDDEN for name in OBSERVERS},
}
CONTROL_PUT = {H12: vehicle_out_key(1), "ground_station": START_KEY, "launcher": STOP_KEY}
"""The allowed put each non-observer role makes after its forbidden ones (the control)."""


def test_refused_without_valid_credentials(access_bus: AccessBus) -> None:
    creds = access_bus.credentials
    refused: list[tuple[str | None, str | None]] = [
        (None, None),  # no credentials
        ("ground_station", "wrong"),  # wrong password
        ("ground_station", creds.by_name(H12).password),  # another role's password
        ("nobody", creds.ground_station.password),  # unknown user
        ("world", creds.world.password),  # nobody logs in as the router
    ]
    for user, password in refused:
        with pytest.raises(zenoh.ZError):
            access_bus.open_client(user, password)
    # control: the right password opens a session that puts
    gcs = access_bus.client("ground_station")
    gcs.put(START_KEY, b"control")
    assert access_bus.accepted.wait_for(START_KEY, b"control")


def test_allowed_puts_arrive(access_bus: AccessBus) -> None:
    fleet = Fleet(access_bus)
    for role, key, readers in ALLOWED_PUTS:
        payload = f"{role}:{key}".encode()
        pub = access_bus.publisher(fleet.sessions[role], key)
        wait_matching(access_bus, pub)  # the declared publisher sees its subscribers
        pub.put(payload)
        fleet.sessions[role].put(key, payload + b":session")
        for reader, inbox in (
            ("world", access_bus.accepted),
            *((r, fleet.inbox[r]) for r in readers),
        ):
            assert inbox.wait_for(key, payload), f"{role} -> {key} never reached {reader}"
            assert inbox.wait_for(key, payload + b":session"), f"{role} -> {key}: {reader}"
    for key, readers in WORLD_PUTS:
        access_bus.router.put(key, b"world")
        for reader in readers:
            assert fleet.inbox[reader].wait_for(key, b"world"), f"world -> {key}: {reader}"


def test_forbidden_puts_arrive_nowhere(access_bus: AccessBus) -> None:
    fleet = Fleet(access_bus)
    sent: list[tuple[str, str, bytes]] = []
    for role, keys in FORBIDDEN_PUTS.items():
        session = fleet.sessions[role]
        for key in keys:
            payload = f"forbidden {role}:{key}".encode()
            session.put(key, payload)
            access_bus.publisher(session, key).put(payload + b":publisher")
            sent += [(role, key, payload), (role, key, payload + b":publisher")]
        if role in CONTROL_PUT:  # ... then an allowed put on the same session
            session.delete(CONTROL_PUT[role])  # no role may delete
            sent.append((role, CONTROL_PUT[role], b""))
            session.put(CONTROL_PUT[role], f"control {role}".encode())
            assert access_bus.accepted.wait_for(CONTROL_PUT[role], f"control {role}".encode())
        else:  # an observer may put nothing: its allowed token is the control
            access_bus.token(session, observer_key(role))
            assert access_bus.accepted_tokens.wait_for(observer_key(role), True)
    time.sleep(NEGATIVE_S)  # after the controls arrived (see the module's doc)
    arrived = {item: fleet.arrivals(*item) for item in sent}
    assert {item: where for item, where in arrived.items() if where} == {}

    # refused subscriptions: the router and the ground station put on their keys, and it
    # arrived at an allowed reader (a session's own puts reach its own subscribers locally)
    access_bus.router.put(vehicle_in_key(3), b"r")
    access_bus.router.put(START_KEY, b"r")
    bridge_all = fleet.refused[("bridge", "cdf/**")]
    assert fleet.inbox[H3].wait_for(vehicle_in_key(3), b"r")
    assert bridge_all.wait_for(START_KEY, b"r")  # the router's own put reaches an observer
    fleet.sessions["ground_station"].put(vehicle_in_key(3), b"g")
    assert fleet.inbox[H3].wait_for(vehicle_in_key(3), b"g")
    assert bridge_all.wait_for(vehicle_in_key(3), b"g")
    time.sleep(NEGATIVE_S)
    refused = {
        (*place, key): inbox.count(key, b"r")
        + inbox.count(key, b"g") * (place[0] != "ground_station")
        for place, inbox in fleet.refused.items()
        if inbox is not bridge_all
        for key in (vehicle_in_key(3), START_KEY)
    }
    assert {place: n for place, n in refused.items() if n} == {}


def test_forged_liveliness_tokens_are_seen_by_no_one(access_bus: AccessBus) -> None:
    bus = access_bus
    gcs, h12, h3 = bus.client("ground_station"), bus.client(H12), bus.client(H3)
    view, launcher = bus.client("view"), bus.client("launcher")
    gcs_seen, h3_seen = tokens(), tokens()
    bus.watch_tokens(gcs, "cdf/sim/participant/*", gcs_seen)
    bus.watch_tokens(h3, GROUND_STATION_TOKEN_KEY, h3_seen)
    forged: list[tuple[Any, str]] = [
        (h12, participant_key(H3)),  # another host's participant token
        (h12, GROUND_STATION_TOKEN_KEY),  # the ground station's
        (h12, observer_key("recorder")),
        (view, participant_key("view")),
        (view, GROUND_STATION_TOKEN_KEY),
        (launcher, participant_key("launcher")),
    ]
    for session, key in forged:
        bus.token(session, key)
    # controls: each forger's own token, seen by the router (and the host's by the GCS)
    own = bus.token(h12, participant_key(H12))
    bus.token(view, observer_key("view"))
    bus.token(launcher, observer_key("launcher"))
    for key in (participant_key(H12), observer_key("view"), observer_key("launcher")):
        assert bus.accepted_tokens.wait_for(key, True), key
    assert gcs_seen.wait_for(participant_key(H12), True)
    time.sleep(NEGATIVE_S)
    for _session, key in forged:
        assert bus.accepted_tokens.count(key) == 0, key
        assert gcs_seen.count(key) == 0, key
        assert h3_seen.count(key) == 0, key

    # and the real ones, from the roles that may hold them
    bus.token(gcs, GROUND_STATION_TOKEN_KEY)
    assert h3_seen.wait_for(GROUND_STATION_TOKEN_KEY, True)
    bus.token(h3, participant_key(H3))
    assert gcs_seen.wait_for(participant_key(H3), True)
    bus.undeclare(own)  # a token that goes is seen going
    assert gcs_seen.wait_for(participant_key(H12), False)
