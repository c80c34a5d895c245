"""Shared pieces of the sim's zenoh shells (world, bridge): sessions, signals, addresses.

Every shell follows one concurrency model: zenoh callbacks (zenoh's threads) and signal
handlers only push events into a `queue.SimpleQueue` (its put is reentrant, so a signal
handler may call it), and the main thread owns all state and does all the publishing.
`BusSession` remembers what was declared and undeclares it, in reverse order, before it
closes the session (a process whose session is left open hangs at exit). zenoh itself is
imported only when a session opens, so that command-line errors and --help stay fast.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING, Any

from fleet_wire.bus import (
    DEFAULT_ROUTER_ENDPOINT,
    NAMESPACE_HELP,
    delivery_config,
    namespace_argument,
    session_config,
)
from sim.errors import SimError

if TYPE_CHECKING:
    import zenoh

_ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


class BusArgumentError(SimError, ValueError):
    """A bad endpoint or address on the command line (names the option and the value)."""


def add_bus_client_arguments(parser: Any) -> None:
    """`--connect ENDPOINT` (repeatable) and `--namespace NS`: where a bus client (the
    recorder, the live view, the bridge) finds the router and which fleet's keys it uses."""
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh router endpoint, repeatable (default {DEFAULT_ROUTER_ENDPOINT})",
    )
    parser.add_argument("--namespace", type=namespace_argument, metavar="NS", help=NAMESPACE_HELP)


def check_endpoint(option: str, endpoint: str) -> str:
    """A zenoh endpoint `proto/address` (e.g. tcp/127.0.0.1:7447); BusArgumentError otherwise."""
    proto, sep, address = endpoint.partition("/")
    if not sep or proto not in _ENDPOINT_PROTOCOLS or not address:
        raise BusArgumentError(
            f"{option}: expected a zenoh endpoint like tcp/127.0.0.1:7447, got {endpoint!r}"
        )
    if proto in ("tcp", "udp", "tls", "quic"):
        parse_host_port(option, address)
    return endpoint


def parse_host_port(option: str, text: str) -> tuple[str, int]:
    """(host, port) of `HOST:PORT` (port 0..65535); BusArgumentError naming `option`."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 0 <= port <= 65535:
        raise BusArgumentError(f"{option}: expected HOST:PORT with a port 0..65535, got {text!r}")
    return host, port


class BusSession:
    """A zenoh session and everything declared on it; `close()` undeclares all, then closes.

    access: configuration entries of the authenticated bus (`fleet_wire.bus_access`:
    `client_auth_config` for a client, `router_access_config` for the router; they hold
    passwords, never log them); None: the plain bus. role: the fleet process this session
    belongs to (`fleet_wire.bus.fleet_zid`; None: a best-effort observer). reliable_roles
    (router only): the roles the router sends every sample (`fleet_wire.bus.delivery_config`).
    namespace: the bus key prefix (`fleet_wire.bus`, `--namespace`); None: none. For the
    router, `access` must have been made for the same namespace.
    """

    def __init__(
        self,
        *,
        mode: str,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        access: Mapping[str, Any] | None = None,
        role: str | None = None,
        reliable_roles: Sequence[str] | None = None,
        namespace: str | None = None,
    ) -> None:
        import zenoh

        from fleet_wire.bus_access import insert_config

        config = session_config(
            mode=mode, connect=connect, listen=listen, role=role, namespace=namespace
        )
        if reliable_roles is not None:
            insert_config(config, delivery_config(reliable_roles, namespace))
        if access is not None:
            insert_config(config, access)
        self.session = zenoh.open(config)
        self._declared: list[Any] = []

    def subscribe(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Call `callback` in zenoh's network thread for every sample on `key`.

        The callback must be short (push into a queue). It runs in the thread that reads the
        link (`indirect=False`), so samples of every subscriber of this session arrive in the
        order the router sent them; with zenoh-python's default (one Python thread per
        subscriber) a frame on one key can be seen after a tick on another that was sent later.
        """
        import zenoh

        handler = zenoh.handlers.Callback(callback, indirect=False)
        self._declared.append(self.session.declare_subscriber(key, handler))

    def subscribe_liveliness(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Call `callback` for every liveliness token on `key` (PUT: present, DELETE: gone),
        tokens already present included; in the network thread, as `subscribe`."""
        import zenoh

        handler = zenoh.handlers.Callback(callback, indirect=False)
        self._declared.append(
            self.session.liveliness().declare_subscriber(key, handler, history=True)
        )

    def publisher(
        self, key: str, *, express: bool = False, encoding: str | None = None
    ) -> zenoh.Publisher:
        """A reliable publisher on `key` that blocks rather than drops when congested; its
        samples declare `encoding` (`fleet_wire.bus`: MAVLINK_ENCODING, ...) when given."""
        import zenoh

        pub = self.session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=express,
            encoding=None if encoding is None else zenoh.Encoding(encoding),
        )
        self._declared.append(pub)
        return pub

    def token(self, key: str) -> None:
        """Declare a liveliness token on `key` (held until close)."""
        self._declared.append(self.session.liveliness().declare_token(key))

    def close(self) -> None:
        """Undeclare everything (newest first), then close the session. Idempotent."""
        import zenoh

        while self._declared:
            entity = self._declared.pop()
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        if not self.session.is_closed():
            self.session.close()  # type: ignore[no-untyped-call]


def install_stop_signals(events: queue.SimpleQueue[Any], event: object) -> Callable[[], None]:
    """On SIGINT and SIGTERM, push `event` into `events`; returns a function restoring the
    previous handlers."""

    def handler(signum: int, frame: FrameType | None) -> None:
        events.put(event)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


@dataclass
class StopDrain:
    """An observer's end of a run (recorder, view): after the world's stop tick it keeps
    reading until nothing has arrived for `quiet_s` wall seconds (frames sent before the tick
    may arrive after it), or for at most `cap_s` after the tick, whatever still arrives.

    The loop waits `timeout_s(its own timeout)`; an empty wait once `stopped` ends it, and so
    does `expired()`.
    """

    quiet_s: float = 0.5
    cap_s: float = 10.0
    stopped_at: float | None = None  # monotonic wall time the stop tick was read

    @property
    def stopped(self) -> bool:
        return self.stopped_at is not None

    def stop(self) -> None:
        """The stop tick was read (idempotent)."""
        if self.stopped_at is None:
            self.stopped_at = time.monotonic()

    def timeout_s(self, running_s: float) -> float:
        """How long the loop's next wait may be: its own while running, quiet_s after."""
        return running_s if self.stopped_at is None else self.quiet_s

    def expired(self) -> bool:
        return self.stopped_at is not None and time.monotonic() - self.stopped_at > self.cap_s
