"""In-process zenoh sessions for the bus access tests: a router with the fleet's access
configuration and clients that log in with a role's credentials, each counting what arrives.

- `AccessBus(credentials, folder)`: writes the usrpwd dictionary to a 0600 file in `folder`,
  opens the router (zenoh router mode, on a free loopback port) with
  `fleet_wire.bus_access.router_access_config`, and a local subscriber of `cdf/**` and a
  local liveliness subscriber of `cdf/**` on it: what they see is what the router accepted
  (its own session is behind no ACL interceptor). `client(credentials)` opens a client that
  logs in; `open_client(user, password)` any client (bounded connect timeout, raises
  `zenoh.ZError` when refused). `close()` closes every session it opened.
- `Inbox`: a callback that keeps (key, payload) or (key, kind) of what arrives, with a
  bounded `wait_for`.
- `sync_subscriber(bus, inbox, key)`: the router puts on `key` until `inbox` has the sample
  (a bounded wait for an event, no sleep): the client's subscription is then in place.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from fleet_wire import bus_access
from fleet_wire.bus import session_config
from tests.e2e.bus_runs import free_endpoint

WAIT_S = 20.0
"""Bound of every wait for something that must arrive."""
CONNECT_TIMEOUT_MS = 2000
"""A client's connect timeout (then zenoh.open raises instead of retrying for ever)."""


class Inbox:
    """Thread-safe record of (key, value) pairs a callback receives."""

    def __init__(self, value: Callable[[zenoh.Sample], Any]) -> None:
        self._value = value
        self._items: list[tuple[str, Any]] = []
        self._cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), self._value(sample))
        with self._cond:
            self._items.append(item)
            self._cond.notify_all()

    def count(self, key: str, value: Any = None) -> int:
        with self._cond:
            return sum(1 for k, v in self._items if k == key and (value is None or v == value))

    def keys(self) -> set[str]:
        with self._cond:
            return {k for k, _ in self._items}

    def wait_for(self, key: str, value: Any = None, timeout_s: float = WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(
                lambda: any(k == key and (value is None or v == value) for k, v in self._items),
                timeout=timeout_s,
            )


def samples() -> Inbox:
    """An inbox of (key, payload bytes)."""
    return Inbox(lambda s: s.payload.to_bytes())


def tokens() -> Inbox:
    """An inbox of liveliness samples: (key, True for a present token, False when gone)."""
    return Inbox(lambda s: s.kind == zenoh.SampleKind.PUT)


class AccessBus:
    """A router with the fleet's access configuration and the clients of one test."""

    def __init__(self, credentials: bus_access.FleetCredentials, folder: Path) -> None:
        self.credentials = credentials
        self.endpoint = free_endpoint()
        dictionary = folder / "usrpwd.txt"
        fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(bus_access.dictionary_file_text(credentials))
        config = session_config(mode="router", listen=(self.endpoint,))
        bus_access.insert_config(
            config, bus_access.router_access_config(credentials, str(dictionary))
        )
        self._sessions: list[zenoh.Session] = []
        self._declared: list[Any] = []
        self.router = zenoh.open(config)
        self._sessions.append(self.router)
        self.accepted = samples()
        """Every sample the router accepted (its local subscriber of cdf/**)."""
        self.accepted_tokens = tokens()
        """Every liveliness token the router accepted (its local liveliness subscriber)."""
        self.declare(self.router.declare_subscriber("cdf/**", self._callback(self.accepted)))
        self.declare(
            self.router.liveliness().declare_subscriber(
                "cdf/**", self._callback(self.accepted_tokens), history=True
            )
        )

    @staticmethod
    def _callback(inbox: Inbox) -> Any:
        return zenoh.handlers.Callback(inbox, indirect=False)

    def declare(self, entity: Any) -> Any:
        """Keep `entity` (subscriber, token, publisher) to undeclare it at close."""
        self._declared.append(entity)
        return entity

    def open_client(self, user: str | None, password: str | None) -> zenoh.Session:
        """A client session (credentials if `user` is given); zenoh.ZError if refused."""
        config = session_config(mode="client", connect=(self.endpoint,))
        config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
        config.insert_json5("connect/exit_on_failure", "true")
        if user is not None:
            config.insert_json5(
                "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
            )
        session = zenoh.open(config)
        self._sessions.append(session)
        return session

    def client(self, username: str) -> zenoh.Session:
        """A client logged in with role `username`'s credentials."""
        cred = self.credentials.by_name(username)
        return self.open_client(cred.username, cred.password)

    def subscribe(self, session: zenoh.Session, key: str, inbox: Inbox) -> None:
        self.declare(session.declare_subscriber(key, self._callback(inbox)))

    def watch_tokens(self, session: zenoh.Session, key: str, inbox: Inbox) -> None:
        self.declare(
            session.liveliness().declare_subscriber(key, self._callback(inbox), history=True)
        )

    def token(self, session: zenoh.Session, key: str) -> Any:
        return self.declare(session.liveliness().declare_token(key))

    def publisher(self, session: zenoh.Session, key: str) -> Any:
        """A declared publisher on `key` (reliable, BLOCK, express: as the fleet's)."""
        return self.declare(
            session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )
        )

    def undeclare(self, entity: Any) -> None:
        self._declared.remove(entity)
        entity.undeclare()

    def close(self) -> None:
        for entity in reversed(self._declared):
            with contextlib.suppress(zenoh.ZError):  # its session may already be gone
                entity.undeclare()
        self._declared.clear()
        for session in reversed(self._sessions):
            session.close()  # type: ignore[no-untyped-call]
        self._sessions.clear()


def sync_subscriber(bus: AccessBus, inbox: Inbox, key: str, timeout_s: float = WAIT_S) -> None:
    """The router puts a marker on `key` until `inbox` has received one (bounded)."""
    marker = b"sync"
    for _ in range(int(timeout_s / 0.05)):
        bus.router.put(key, marker)
        if inbox.wait_for(key, marker, timeout_s=0.05):
            return
    raise AssertionError(f"the subscription of {key} never got the router's samples")


def wait_matching(bus: AccessBus, publisher: Any, timeout_s: float = WAIT_S) -> None:
    """Block until the declared `publisher` knows of a matching subscriber (bounded)."""
    matched = threading.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            matched.set()

    bus.declare(publisher.declare_matching_listener(on_status))
    if publisher.matching_status.matching:
        return
    assert matched.wait(timeout_s), f"publisher {publisher.key_expr} never matched a subscriber"
