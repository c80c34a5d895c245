"""Who may do what on the zenoh bus: per-run credentials and the router's access-control list.

The fleet's bus is a star (`fleet_wire.bus`): one zenoh router (inside the world process) and
every other process a client of it. Two zenoh mechanisms, configured here and enforced by zenoh
itself (no home-made filter), make that star authenticated and access-controlled:

- **Authentication** (`transport/auth/usrpwd`). Every client presents a user name and a
  password when it opens its session; the router looks them up in its dictionary file (one
  `user:password` line per client) and refuses the transport otherwise: a client without
  credentials, or with a wrong password, never gets a session (it times out connecting).
  The router's own user/password are what it would present to another zenoh node it connects
  to; they are not in the dictionary, so no client can log in as the world.
- **Access control** (`access_control`). With `default_permission: deny`, the router drops every
  message a client sends it (ingress) or that it would send to a client (egress) unless a rule
  of a policy whose subject matches the client's authenticated user name allows that message
  kind on a key expression that includes the message's key. Zenoh checks the message kinds
  `put`, `delete`, `declare_subscriber`, `query`, `declare_queryable`, `reply`,
  `liveliness_token`, `declare_liveliness_subscriber`, `liveliness_query`; nothing else is
  filtered. A dropped message is silent: the client's `put` or `declare_*` call succeeds, the
  router just never forwards it.

What each kind of use needs (found empirically on zenoh 1.10, see the e2e test
`tests/e2e/test_bus_access.py`):

- publish on K: ingress `put` on K; for a declared publisher also egress
  `declare_subscriber` on `cdf/**` (below);
- subscribe S and receive the samples of K in S: ingress `declare_subscriber` on S, egress
  `put` on S (a rule's key must include S, so `cdf/mav/*/out` needs a rule on it, not on
  each `cdf/mav/<s>/out`);
- hold a liveliness token K: ingress `liveliness_token` on K;
- liveliness subscriber on S (with history): ingress `declare_liveliness_subscriber` on S,
  egress `liveliness_token` on S (no `liveliness_query`: history comes with the declaration).

A declared publisher (`session.declare_publisher`) filters on the writer's side: it asks the
router which subscribers match its key and sends nothing once the router has answered "none".
The router answers with each subscription's own key expression (`cdf/**` for the recorder,
`cdf/mav/*/out` for the ground station, ...), and the ACL lets a declaration through only if a
rule's key includes it, so a rule on the publisher's own key is not enough: every role that
publishes may receive subscriber declarations on `cdf/**` (key expressions of subscriptions,
no data; it allows no subscribing). Without it a declared publisher's first sample passes and
every later one is silently dropped in the client. `session.put` does no such filtering.

The ACL acts on the router only: a session's own subscribers still get that session's own
puts, forbidden or not (zenoh delivers them inside the process, without the router), which
reaches no other process. Nobody needs `delete`, so no role may delete.

The router's own session (the world: clock, world state, its subscribers of done / start /
pause / stop and of the tokens) is not behind any ACL interceptor: interceptors sit on the
transports to *other* nodes, so the world's rights are implicit, and "only the world on the
clock plane" holds because no client role may put there. The ACL is then a list of what each
*client* may do.

Roles (one set of credentials each, generated per run by `generate_credentials`):

- world (the router): its own session, not filtered (clock, world state; it subscribes to
  done, start, pause, pace, stop and watches the participant, observer and ground-station
  tokens);
- ground_station: puts `cdf/mav/*/in`, `cdf/sim/start`, `cdf/sim/pause`, `cdf/sim/pace`; holds
  `cdf/gcs/link`; subscribes `cdf/mav/*/out`, clock, world; watches `cdf/sim/participant/*`;
- vehicle host H with sysids S: puts `cdf/mav/<s>/out` for s in S and `cdf/sim/done/<H>`;
  holds `cdf/sim/participant/<H>`; subscribes `cdf/mav/<s>/in` for s in S, `cdf/mav/*/out`
  (followers read leaders), clock; watches `cdf/gcs/link`;
- launcher: puts `cdf/sim/stop`; holds `cdf/sim/observer/launcher`; subscribes
  `cdf/mav/*/out`, `cdf/mav/*/in`, clock (its telemetry);
- observer O (recorder, view, read-only bridge): puts nothing; holds `cdf/sim/observer/<O>`;
  subscribes `cdf/**`.

Every role that puts also receives subscriber declarations on `cdf/**` (declared publishers).

With a bus namespace (`--namespace NS`, `fleet_wire.bus`), zenoh's ACL sees the keys as they
travel, prefixed (`NS/cdf/...`; checked on zenoh 1.x: a rule on `cdf/**` lets nothing of a
namespaced client through), so every rule's key expressions are prefixed too
(`access_control_json(..., namespace=NS)`); the keys above are the ones the processes use.

The passwords are secrets: `BusCredentials` never shows one in its repr or str, and the
dictionaries this module returns (`router_access_config`, `client_auth_config`,
`dictionary_file_text`) hold them in clear: write them to 0600 files or pass them straight to
`zenoh.Config.insert_json5`, never log them.

How a run hands them out (`python -m sim run --bus-auth`, `sim.run.launcher`): the launcher
generates them (`generate_credentials`) or takes them from a 0600 file of `{user: password}`
(`read_password_file`, `given_credentials`), and writes each child its own as one JSON line on
the child's stdin (`credentials_line`, `fleet_credentials_line`; the child, started with
`--bus-auth-stdin`, reads it back with `read_credentials_line`): never on a command line,
never in the run folder. The world, the router, gets every role's and writes zenoh's
dictionary file itself into a private temporary folder (`router_dictionary`), which it removes
as soon as its session is open (zenoh reads the file once, when the session opens).

A process attached to a run by hand, on a run started with given credentials
(`--bus-credentials FILE`, where every user name beyond the run's roles is one more observer),
logs in with its own entry of such a file (`login_from_passwords`): `sim bridge
--bus-credentials FILE` as the observer `bridge` (`BRIDGE`; read-only, the bridge refuses
`--allow-commands` there), `sim fuzz --connect EP --bus-credentials FILE --role NAME` as user
NAME (an insider with that role's rights, whose puts outside them the router drops). A run with
generated credentials shows no password to anyone, so nothing attaches to it by hand.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from fleet_wire import bus
from fleet_wire.errors import FleetWireError
from fleet_wire.private_file import PrivateFileError, read_private_file

WORLD = "world"
GROUND_STATION = "ground_station"
LAUNCHER = "launcher"
VEHICLE_HOST = "vehicle_host"
OBSERVER = "observer"
KINDS = (WORLD, GROUND_STATION, LAUNCHER, VEHICLE_HOST, OBSERVER)
"""The kinds of role; the world, the ground station and the launcher are one role each."""

BRIDGE = "bridge"
"""The user name `sim bridge --bus-credentials FILE` logs in with: an observer (read-only)."""

MAX_LINE_BYTES = 1 << 20
"""Longest credentials line a child reads from its stdin (a fleet of hundreds of hosts)."""
MAX_PASSWORD_FILE_BYTES = 1 << 20
"""Largest password file `read_password_file` reads."""

PASSWORD_BYTES = 32
"""Entropy of a generated password (`secrets.token_urlsafe(32)`: 43 characters)."""

MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
"""The message kinds zenoh 1.x's ACL filters."""
FLOWS = ("ingress", "egress")
"""ingress: a message a client sends the router; egress: one the router sends a client."""

_FORBIDDEN_NAME_CHARS = frozenset(":/*$?#@ \t\r\n")


class BusAccessError(FleetWireError):
    """Credentials or roles that cannot make a valid access configuration."""


class _JsonConfig(Protocol):
    def insert_json5(self, key: str, value: str) -> None: ...


@dataclass(frozen=True)
class BusCredentials:
    """One role's user name and password on the bus (repr and str never show the password).

    kind: one of `KINDS`; username: also the role's name (the vehicle host's participant
    name, the observer's token name); sysids: the vehicles a vehicle host hosts (empty for
    every other kind).
    """

    kind: str
    username: str
    password: str = field(repr=False)
    sysids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise BusAccessError(f"role kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        _check_name(self.username)
        if not isinstance(self.password, str) or not self.password:
            raise BusAccessError(f"{self.username}: the password must be a non-empty string")
        if any(c in self.password for c in ":\r\n"):
            # the dictionary file is `user:password` lines
            raise BusAccessError(f"{self.username}: the password may hold no ':' or line break")
        if self.password != self.password.strip():
            # zenoh trims each dictionary line's password, not the one a client presents
            raise BusAccessError(f"{self.username}: the password may not start or end with a space")
        sysids = tuple(self.sysids)
        object.__setattr__(self, "sysids", sysids)
        if self.kind == VEHICLE_HOST:
            if not sysids:
                raise BusAccessError(f"vehicle host {self.username} hosts no vehicle")
            for s in sysids:
                if isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= 255:
                    raise BusAccessError(f"{self.username}: system id must be 1..255, got {s!r}")
            if len(set(sysids)) != len(sysids):
                raise BusAccessError(f"{self.username}: repeated system id in {list(sysids)}")
        elif sysids:
            raise BusAccessError(f"{self.username}: only a vehicle host has system ids")
        if self.kind in (WORLD, GROUND_STATION, LAUNCHER) and self.username != self.kind:
            raise BusAccessError(f"the {self.kind} role's user name is {self.kind!r}")

    def __str__(self) -> str:
        return f"{self.kind} {self.username}"


@dataclass(frozen=True)
class FleetCredentials:
    """Every role's credentials for one run: the world (router), the ground station, the
    launcher, the vehicle hosts and the observers. User names are unique, and a vehicle is
    hosted by one host only."""

    world: BusCredentials
    ground_station: BusCredentials
    launcher: BusCredentials
    vehicle_hosts: tuple[BusCredentials, ...]
    observers: tuple[BusCredentials, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "vehicle_hosts", tuple(self.vehicle_hosts))
        object.__setattr__(self, "observers", tuple(self.observers))
        for cred, kind in (
            (self.world, WORLD),
            (self.ground_station, GROUND_STATION),
            (self.launcher, LAUNCHER),
        ):
            if cred.kind != kind:
                raise BusAccessError(f"{cred.username} is a {cred.kind}, not the {kind}")
        for cred in self.vehicle_hosts:
            if cred.kind != VEHICLE_HOST:
                raise BusAccessError(f"{cred.username} is a {cred.kind}, not a vehicle host")
        for cred in self.observers:
            if cred.kind != OBSERVER:
                raise BusAccessError(f"{cred.username} is a {cred.kind}, not an observer")
        names = [c.username for c in self.all()]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise BusAccessError(f"repeated user names: {', '.join(repeated)}")
        host_of: dict[int, str] = {}
        for cred in self.vehicle_hosts:
            for s in cred.sysids:
                if s in host_of:
                    raise BusAccessError(
                        f"vehicle {s} is hosted by both {host_of[s]} and {cred.username}"
                    )
                host_of[s] = cred.username

    def all(self) -> tuple[BusCredentials, ...]:
        """Every role, the world first."""
        return (
            self.world,
            self.ground_station,
            self.launcher,
            *self.vehicle_hosts,
            *self.observers,
        )

    def clients(self) -> tuple[BusCredentials, ...]:
        """Every role but the world (the router): the ones that log in."""
        return self.all()[1:]

    def by_name(self, username: str) -> BusCredentials:
        """The credentials of user `username`; BusAccessError if there is none."""
        for cred in self.all():
            if cred.username == username:
                return cred
        raise BusAccessError(f"no role named {username!r}")


def generate_credentials(
    vehicle_hosts: Mapping[str, Sequence[int]], observers: Sequence[str] = ()
) -> FleetCredentials:
    """Fresh credentials for one run (a `secrets.token_urlsafe` password per role).

    vehicle_hosts: host name (its lockstep participant name, e.g. "vehicles-1-9") -> the
    system ids it hosts; observers: the observers' names (e.g. "recorder", "view",
    "bridge"), each also the name of its observer token `cdf/sim/observer/<name>`.
    """

    def make(kind: str, name: str, sysids: Iterable[int] = ()) -> BusCredentials:
        password = secrets.token_urlsafe(PASSWORD_BYTES)
        return BusCredentials(kind, name, password, tuple(sysids))

    if isinstance(observers, str):
        raise BusAccessError("observers must be a sequence of names, not one string")
    return FleetCredentials(
        world=make(WORLD, WORLD),
        ground_station=make(GROUND_STATION, GROUND_STATION),
        launcher=make(LAUNCHER, LAUNCHER),
        vehicle_hosts=tuple(make(VEHICLE_HOST, h, s) for h, s in vehicle_hosts.items()),
        observers=tuple(make(OBSERVER, o) for o in observers),
    )


@dataclass(frozen=True)
class AclRule:
    """One zenoh ACL rule: allow `messages` in `flows` on `key_exprs` (a message matches when
    a key expression of the rule includes its key)."""

    id: str
    flows: tuple[str, ...]
    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]

    def __post_init__(self) -> None:
        bad = [f for f in self.flows if f not in FLOWS] + [
            m for m in self.messages if m not in MESSAGES
        ]
        if bad or not self.flows or not self.messages or not self.key_exprs:
            raise BusAccessError(f"rule {self.id}: bad or empty flows/messages/keys {bad}")

    def to_json(self) -> dict[str, Any]:
        """The rule as zenoh's `access_control/rules` entry."""
        return {
            "id": self.id,
            "permission": "allow",
            "flows": list(self.flows),
            "messages": list(self.messages),
            "key_exprs": list(self.key_exprs),
        }


def _publish(owner: str, what: str, keys: Sequence[str]) -> AclRule:
    return AclRule(f"{owner}/put/{what}", ("ingress",), ("put",), tuple(keys))


def _see_subscribers(owner: str) -> AclRule:
    # what a declared publisher needs to know that someone subscribes (see the module's doc)
    return AclRule(f"{owner}/matching", ("egress",), ("declare_subscriber",), (f"{bus.PREFIX}/**",))


def _subscribe(owner: str, what: str, keys: Sequence[str]) -> tuple[AclRule, AclRule]:
    return (
        AclRule(f"{owner}/sub/{what}", ("ingress",), ("declare_subscriber",), tuple(keys)),
        AclRule(f"{owner}/recv/{what}", ("egress",), ("put",), tuple(keys)),
    )


def _hold_token(owner: str, key: str) -> AclRule:
    return AclRule(f"{owner}/token", ("ingress",), ("liveliness_token",), (key,))


def _watch_tokens(owner: str, what: str, keys: Sequence[str]) -> tuple[AclRule, AclRule]:
    return (
        AclRule(
            f"{owner}/watch/{what}",
            ("ingress",),
            ("declare_liveliness_subscriber",),
            tuple(keys),
        ),
        AclRule(f"{owner}/seen/{what}", ("egress",), ("liveliness_token",), tuple(keys)),
    )


def role_rules(cred: BusCredentials) -> tuple[AclRule, ...]:
    """The ACL rules of one client role (see the module's table); none for the world, whose
    session is the router's own and not filtered."""
    n = cred.username
    if cred.kind == WORLD:
        return ()
    if cred.kind == GROUND_STATION:
        return (
            _publish(n, "vehicles-in", (bus.VEHICLE_IN_ALL,)),
            _publish(n, "gate", (bus.START_KEY, bus.PAUSE_KEY, bus.PACE_KEY)),
            _see_subscribers(n),
            _hold_token(n, bus.GROUND_STATION_TOKEN_KEY),
            *_subscribe(n, "fleet", (bus.VEHICLE_OUT_ALL, bus.CLOCK_KEY, bus.WORLD_KEY)),
            *_watch_tokens(n, "participants", (bus.PARTICIPANT_ALL,)),
        )
    if cred.kind == VEHICLE_HOST:
        outs = tuple(bus.vehicle_out_key(s) for s in cred.sysids)
        ins = tuple(bus.vehicle_in_key(s) for s in cred.sysids)
        return (
            _publish(n, "own-out", (*outs, bus.done_key(n))),
            _see_subscribers(n),
            _hold_token(n, bus.participant_key(n)),
            *_subscribe(n, "fleet", (*ins, bus.VEHICLE_OUT_ALL, bus.CLOCK_KEY)),
            *_watch_tokens(n, "gcs", (bus.GROUND_STATION_TOKEN_KEY,)),
        )
    if cred.kind == LAUNCHER:
        return (
            _publish(n, "stop", (bus.STOP_KEY,)),
            _see_subscribers(n),
            _hold_token(n, bus.observer_key(n)),
            *_subscribe(n, "telemetry", (bus.VEHICLE_OUT_ALL, bus.VEHICLE_IN_ALL, bus.CLOCK_KEY)),
        )
    # observer: subscribe only, plus its observer token
    return (
        _hold_token(n, bus.observer_key(n)),
        *_subscribe(n, "all", (f"{bus.PREFIX}/**",)),
    )


def namespaced_rule(rule: AclRule, namespace: str | None) -> AclRule:
    """`rule` on the wire keys of a session with bus namespace `namespace` (module docstring)."""
    if namespace is None:
        return rule
    keys = tuple(bus.wire_key(k, namespace) for k in rule.key_exprs)
    return AclRule(rule.id, rule.flows, rule.messages, keys)


def access_control_json(
    credentials: FleetCredentials, namespace: str | None = None
) -> dict[str, Any]:
    """zenoh's `access_control` object: default deny, one subject (by user name) and one
    policy per client role; with a namespace, on the prefixed wire keys."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for cred in credentials.clients():
        own = tuple(namespaced_rule(r, namespace) for r in role_rules(cred))
        rules.extend(r.to_json() for r in own)
        subjects.append({"id": cred.username, "usernames": [cred.username]})
        policies.append(
            {"id": cred.username, "rules": [r.id for r in own], "subjects": [cred.username]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_access_config(
    credentials: FleetCredentials, dictionary_file: str, namespace: str | None = None
) -> dict[str, Any]:
    """The router's configuration entries, path -> JSON value: `transport/auth/usrpwd` (the
    world's user and password, and the dictionary file with every client's, see
    `dictionary_file_text`) and `access_control` (on the wire keys of bus namespace
    `namespace`, when given). Holds a password: never log it."""
    return {
        "transport/auth/usrpwd": {
            "user": credentials.world.username,
            "password": credentials.world.password,
            "dictionary_file": str(dictionary_file),
        },
        "access_control": access_control_json(credentials, namespace),
    }


def dictionary_file_text(credentials: FleetCredentials) -> str:
    """The router's usrpwd dictionary: one `user:password` line per client role (not the
    world: nobody logs in as the router). The caller writes it to a 0600 file."""
    return "".join(f"{c.username}:{c.password}\n" for c in credentials.clients())


def client_auth_config(credentials: BusCredentials) -> dict[str, Any]:
    """A client's configuration entries, path -> JSON value: `transport/auth/usrpwd` with its
    user and password. Holds the password: never log it."""
    if credentials.kind == WORLD:
        raise BusAccessError("the world is the router: it does not log in as a client")
    return {
        "transport/auth/usrpwd": {"user": credentials.username, "password": credentials.password}
    }


def insert_config(config: _JsonConfig, entries: Mapping[str, Any]) -> None:
    """Insert `entries` (path -> JSON value, as returned above) into a `zenoh.Config`."""
    for path, value in entries.items():
        config.insert_json5(path, json.dumps(value))


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not name or any(c in _FORBIDDEN_NAME_CHARS for c in name):
        raise BusAccessError(
            f"a role name must be one non-empty key chunk without ':' or spaces, got {name!r}"
        )


# ---- handing credentials out (the launcher) and reading them back (its children) ----------


def credentials_json(cred: BusCredentials) -> dict[str, Any]:
    """One role's credentials as a JSON object (holds the password: never log it)."""
    return {
        "kind": cred.kind,
        "username": cred.username,
        "password": cred.password,
        "sysids": list(cred.sysids),
    }


def credentials_from_json(doc: Any) -> BusCredentials:
    """The inverse of `credentials_json`; BusAccessError for anything else."""
    if not isinstance(doc, dict) or set(doc) != {"kind", "username", "password", "sysids"}:
        raise BusAccessError("credentials: expected an object kind, username, password, sysids")
    if not isinstance(doc["sysids"], list):
        raise BusAccessError("credentials: sysids must be a list")
    return BusCredentials(doc["kind"], doc["username"], doc["password"], tuple(doc["sysids"]))


def credentials_line(cred: BusCredentials) -> str:
    """The line a child role reads on its stdin (`read_credentials_line`)."""
    return json.dumps(credentials_json(cred)) + "\n"


def fleet_credentials_line(fleet: FleetCredentials) -> str:
    """The line the world (the router) reads on its stdin: every role's credentials."""
    doc = {
        "world": credentials_json(fleet.world),
        "ground_station": credentials_json(fleet.ground_station),
        "launcher": credentials_json(fleet.launcher),
        "vehicle_hosts": [credentials_json(c) for c in fleet.vehicle_hosts],
        "observers": [credentials_json(c) for c in fleet.observers],
    }
    return json.dumps(doc) + "\n"


def fleet_credentials_from_json(doc: Any) -> FleetCredentials:
    """The inverse of `fleet_credentials_line`'s JSON; BusAccessError for anything else."""
    keys = {"world", "ground_station", "launcher", "vehicle_hosts", "observers"}
    if not isinstance(doc, dict) or set(doc) != keys:
        raise BusAccessError(f"fleet credentials: expected an object {', '.join(sorted(keys))}")
    for key in ("vehicle_hosts", "observers"):
        if not isinstance(doc[key], list):
            raise BusAccessError(f"fleet credentials: {key} must be a list")
    return FleetCredentials(
        world=credentials_from_json(doc["world"]),
        ground_station=credentials_from_json(doc["ground_station"]),
        launcher=credentials_from_json(doc["launcher"]),
        vehicle_hosts=tuple(credentials_from_json(c) for c in doc["vehicle_hosts"]),
        observers=tuple(credentials_from_json(c) for c in doc["observers"]),
    )


def read_credentials_line(stream: IO[str]) -> Any:
    """The JSON document of the one line a child reads on its stdin (`--bus-auth-stdin`);
    BusAccessError (naming no secret) when there is none or it is not JSON."""
    line = stream.readline(MAX_LINE_BYTES)
    if not line.strip():
        raise BusAccessError("--bus-auth-stdin: no credentials line on stdin")
    try:
        return json.loads(line)
    except json.JSONDecodeError:
        raise BusAccessError("--bus-auth-stdin: the credentials line is not JSON") from None


def read_password_file(path: Path) -> dict[str, str]:
    """Given credentials: a JSON object `{"<user name>": "<password>", ...}` in a regular file
    readable and writable by its owner only (mode 0600, as ssh wants its keys). BusAccessError
    (one line naming the file, never a password) when it is missing, open to others, or not
    such an object."""
    try:
        raw = read_private_file(path, MAX_PASSWORD_FILE_BYTES + 1)
    except PrivateFileError as exc:
        raise BusAccessError(str(exc)) from None
    if len(raw) > MAX_PASSWORD_FILE_BYTES:
        raise BusAccessError(f"{str(path)!r} is larger than {MAX_PASSWORD_FILE_BYTES} bytes")
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise BusAccessError(f"{str(path)!r} is not a JSON object of user: password") from None
    if not isinstance(doc, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in doc.items()
    ):
        raise BusAccessError(f"{str(path)!r} must be a JSON object of user: password strings")
    return dict(doc)


def given_credentials(
    vehicle_hosts: Mapping[str, Sequence[int]],
    observers: Sequence[str],
    passwords: Mapping[str, str],
) -> FleetCredentials:
    """A run's credentials from given passwords (`read_password_file`): the world, the ground
    station, the launcher, every vehicle host and every observer in `observers` must have
    one; every other user name in `passwords` is one more observer (read-only: a live view or
    a monitor attached to the run by hand). BusAccessError naming what is missing."""
    fixed = (WORLD, GROUND_STATION, LAUNCHER)
    needed = [*fixed, *vehicle_hosts, *observers]
    missing = [n for n in needed if n not in passwords]
    if missing:
        raise BusAccessError(f"no password for {', '.join(missing)}")
    extra = [n for n in passwords if n not in needed]

    def make(kind: str, name: str, sysids: Iterable[int] = ()) -> BusCredentials:
        return BusCredentials(kind, name, passwords[name], tuple(sysids))

    return FleetCredentials(
        world=make(WORLD, WORLD),
        ground_station=make(GROUND_STATION, GROUND_STATION),
        launcher=make(LAUNCHER, LAUNCHER),
        vehicle_hosts=tuple(make(VEHICLE_HOST, h, s) for h, s in vehicle_hosts.items()),
        observers=tuple(make(OBSERVER, o) for o in (*observers, *extra)),
    )


_VEHICLE_HOST_NAME = re.compile(r"vehicles-([0-9]{1,3})-([0-9]{1,3})")


def kind_of_user(username: str) -> tuple[str, tuple[int, ...]]:
    """The role kind (and system ids) a run started with given credentials gives user
    `username` (`given_credentials`): the world, the ground station and the launcher by their
    names, a vehicle host `vehicles-A-B` (the launcher's names: it hosts A..B), and any other
    name an observer."""
    if username in (WORLD, GROUND_STATION, LAUNCHER):
        return username, ()
    m = _VEHICLE_HOST_NAME.fullmatch(username)
    if m is not None:
        first, last = int(m.group(1)), int(m.group(2))
        if 1 <= first <= last <= 255:
            return VEHICLE_HOST, tuple(range(first, last + 1))
    return OBSERVER, ()


def login_from_passwords(
    passwords: Mapping[str, str], username: str, source: str
) -> BusCredentials:
    """The client credentials of user `username` from given passwords (`read_password_file`
    of file `source`), its kind as `kind_of_user` says; BusAccessError (one line naming the
    user and the file, never a password) for a bad name, the world (the router does not log
    in) or a missing entry."""
    _check_name(username)
    if username == WORLD:
        raise BusAccessError(f"{username!r} is the router: it does not log in as a client")
    if username not in passwords:
        raise BusAccessError(f"no entry {username!r} in {source!r}")
    kind, sysids = kind_of_user(username)
    return BusCredentials(kind, username, passwords[username], sysids)


@contextlib.contextmanager
def router_dictionary(credentials: FleetCredentials) -> Iterator[Path]:
    """zenoh's usrpwd dictionary file (`dictionary_file_text`), mode 0600, in a private
    temporary folder (mode 0700, outside any run folder); the folder is removed when the
    block ends, however it ends. zenoh reads the file once, when the router's session opens:
    keep the block around the open only."""
    folder = Path(tempfile.mkdtemp(prefix="cdf-bus-auth-"))
    try:
        path = folder / "usrpwd"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(dictionary_file_text(credentials))
        yield path
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def read_role_credentials(stream: IO[str], kind: str) -> BusCredentials:
    """A client's own credentials, the one JSON line on its stdin (`--bus-auth-stdin`), of
    role kind `kind`; BusAccessError (naming no secret) otherwise."""
    cred = credentials_from_json(read_credentials_line(stream))
    if cred.kind != kind:
        raise BusAccessError(f"--bus-auth-stdin: credentials of role kind {cred.kind}, not {kind}")
    return cred
