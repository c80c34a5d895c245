"""The zenoh bus: key expressions, and how every process opens its session.

Topology: one zenoh **router** and every other process a **client** of it (star). The router
runs inside the simulation's world process (`python -m sim world`, started by the launcher)
and listens on `tcp/127.0.0.1:7447` by default; clients connect to it explicitly
(`--connect tcp/HOST:PORT`). Multicast and gossip scouting are off, so nothing depends on
being on one LAN segment and nothing finds a stray fleet: the same processes run on one host
or many by changing the endpoint. A star also gives the recorder one place where every
frame passes, and keeps the number of links linear in the number of processes (a peer mesh
of 20 processes would hold 190 links).

Keys (all under `cdf/`, one per vehicle and direction):

| key | payload | publisher -> subscribers |
|---|---|---|
| `cdf/mav/<sysid>/out` | frames sent by vehicle `sysid` | vehicle -> GCS, followers, recorder |
| `cdf/mav/<sysid>/in` | MAVLink 2 frames for vehicle `sysid` | ground station / bridge -> vehicle |
| `cdf/sim/clock` | `fleet_wire.clock.ClockTick` | world -> vehicle hosts, ground station |
| `cdf/sim/done/<participant>` | `fleet_wire.clock.StepDone` | vehicle host -> world |
| `cdf/sim/start` | `fleet_wire.clock.StartRequest` | ground station -> world (opens the gate) |
| `cdf/sim/pause` | `fleet_wire.clock.PauseRequest` | ground station -> world (gate after step k) |
| `cdf/sim/stop` | anything | launcher / user -> world (stop at the end of the current step) |
| `cdf/sim/world` | JSON `{"t_s", "people": [{"x_m", "y_m"}]}` | world -> anyone (walking person) |
| `cdf/sim/participant/<name>` | liveliness token | every lockstep participant |
| `cdf/sim/observer/<name>` | liveliness token | recorder, view (the world waits for them) |

MAVLink frames travel unchanged: a sample carries one or more whole or partial frames, and
receivers run a stream parser per key (frames may be split or merged across samples). Frames
addressed to a vehicle by a ground station that sees the fleet through one connection (MAVSDK
with one `raw://` link) are routed to `cdf/mav/<target_system>/in`; broadcast frames
(target 0, or messages without a target, e.g. the GCS HEARTBEAT) go to every vehicle.

**Send time.** Every sample a vehicle host publishes on `cdf/mav/<sysid>/out` carries a zenoh
attachment: the simulated time at which it was sent, int64 little-endian nanoseconds since the
run's start (`encode_sent_time_ns` / `decode_sent_time_ns`). Zenoh does not order an express
clock tick before the frames that another client published in reaction to the previous one on
every subscriber, so a receiver that stamps frames with "the last tick it saw" is off by one
step now and then; with the attachment, the recorder and the view stamp each sample exactly.
Samples without one (a ground station's, which has no simulation clock) are stamped with the
receiver's last tick.

**Delivery.** The fleet's own processes (the lockstep participants, the ground station, the
recorder, the launcher) are sent every sample: the router blocks, rather than drops, when one
of them is slow, which is the flow control of the lockstep and keeps the MCAP complete. Every
other subscriber (a viewer, a bridge, a user's script) gets best effort: when its queue on the
router is full, the samples for it are dropped, so that it cannot hold back the router and,
through it, the fleet (a client that took one sample per wall second stalled all 18 vehicles).
The router tells the two apart by zenoh id: each fleet process opens its session with the id
`fleet_zid(role)` (`session_config(role=...)`), and the router's configuration
(`delivery_config`) overwrites the congestion control of what it sends to everyone else.

**Namespace.** `--namespace NS` (every process of a run takes it; `session_config(namespace=)`)
puts the whole fleet under a bus key prefix with zenoh's session `namespace`: every key a
session declares, puts or subscribes (liveliness tokens included) goes on the wire as
`NS/cdf/...` and comes back stripped, so the code above never sees it and two fleets with
different namespaces share one zenoh network without crosstalk. What the router filters on
the wire (its interceptors: the delivery rules, the ACL of `fleet_wire.bus_access`) sees the
prefixed keys (`wire_key`), and a fleet's zenoh ids depend on its namespace (`fleet_zid`), as
zenoh refuses a second session with an id already connected. No namespace: the keys above,
exactly. How a second fleet joins the first one's router: its world, a router too, connects
to it (`sim world --router-connect EP`, `sim run --router-connect EP`; see `sim.run.launcher`).

**Encoding.** Every sample the fleet puts declares what it holds (`zenoh.Encoding`, built from
the strings below by `encoding`): MAVLink 2 frames `application/mavlink2`, the lockstep
messages of `fleet_wire.clock` `application/cdf-clock`, the world state `application/json`.
Receivers never depend on it (they know each key's payload); it is for third-party tools.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

from fleet_wire.errors import FleetWireError

if TYPE_CHECKING:
    import zenoh

PREFIX = "cdf"
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"

VEHICLE_OUT_ALL = f"{PREFIX}/mav/*/out"
"""Subscribe here for the frames of every vehicle."""
VEHICLE_IN_ALL = f"{PREFIX}/mav/*/in"
"""Subscribe here for the frames sent to every vehicle (recorder)."""
CLOCK_KEY = f"{PREFIX}/sim/clock"
DONE_ALL = f"{PREFIX}/sim/done/*"
START_KEY = f"{PREFIX}/sim/start"
PAUSE_KEY = f"{PREFIX}/sim/pause"
PACE_KEY = f"{PREFIX}/sim/pace"
"""Key of the ground station's PaceLimit (`fleet_wire.clock`): how far the world may tick."""
WORLD_KEY = f"{PREFIX}/sim/world"
STOP_KEY = f"{PREFIX}/sim/stop"
"""Key of a stop request for the world (any payload): stop at the end of the current step."""
PARTICIPANT_ALL = f"{PREFIX}/sim/participant/*"
GROUND_STATION_TOKEN_KEY = f"{PREFIX}/gcs/link"
"""Liveliness token a ground station holds while its link is open. The vehicles take its
disappearance (the process ended or was killed: zenoh drops the token with its session) for
the loss of the ground-station link at once, whatever the wall-time stall guard says."""
OBSERVER_ALL = f"{PREFIX}/sim/observer/*"
"""Liveliness tokens of the processes that record or show the bus (not lockstep participants):
after the stop tick the world, which is the router, waits for them to drop their token (they do
once they have received everything) before it exits, so that nothing still queued for them on
the router is lost."""


GROUND_STATION_ROLE = "ground-station"
"""Role (zenoh id, `fleet_zid`) of the ground station that flies the fleet."""
RECORDER_ROLE = "recorder"
"""Role of the run's own recorder (`sim record --fleet-recorder`, as `sim run` starts it; one
per bus at a time, a restarted recorder takes the role over; other recorders are observers)."""
LAUNCHER_ROLE = "launcher"
"""Role of `sim run`'s own session (it follows the fleet's telemetry for the summary)."""
FLEET_SERVICE_ROLES = (GROUND_STATION_ROLE, RECORDER_ROLE, LAUNCHER_ROLE)
"""The fleet's processes other than the lockstep participants that are sent every sample."""


MAVLINK_ENCODING = "application/mavlink2"
"""Declared encoding of the samples on `cdf/mav/*/out|in`: MAVLink 2 frames (whole or partial)."""
CLOCK_ENCODING = "application/cdf-clock"
"""Declared encoding of the lockstep messages (`fleet_wire.clock`: ticks, step done, gate)."""
JSON_ENCODING = "application/json"
"""Declared encoding of the world state on `cdf/sim/world`."""


class BusKeyError(FleetWireError):
    """A key expression that is not one of the fleet's."""


def encoding(name: str) -> zenoh.Encoding:
    """The `zenoh.Encoding` of one of the encoding strings above."""
    import zenoh

    return zenoh.Encoding(name)


def check_namespace(namespace: str, option: str = "--namespace") -> str:
    """A bus namespace: a zenoh key of plain chunks (`fleetA`, `site1/fleetA`), no wildcard,
    no `$`, `?` or `#`, no empty chunk, no leading or trailing slash; BusKeyError naming
    `option` and the value otherwise."""
    chunks = namespace.split("/") if isinstance(namespace, str) else [""]
    bad = [c for c in chunks if not c or c != c.strip() or any(ch in c for ch in "*$?#")]
    if bad:
        raise BusKeyError(
            f"{option + ': ' if option else ''}expected a zenoh key of plain chunks such as "
            f"fleetA or site1/fleetA (no wildcard, no empty chunk, no leading or trailing '/'), "
            f"got {namespace!r}"
        )
    return namespace


NAMESPACE_HELP = (
    "bus key prefix of the fleet (zenoh namespace): every key goes on the wire as NS/cdf/..., "
    "so fleets with different namespaces share one router without crosstalk; every process "
    "of a run must be given the same (default: none, the plain cdf/... keys)"
)


def namespace_argument(text: str) -> str:
    """argparse type of `--namespace NS` (argparse names the option: "argument --namespace")."""
    import argparse

    try:
        return check_namespace(text, option="")
    except BusKeyError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def wire_key(key: str, namespace: str | None = None) -> str:
    """The key expression `key` as it travels on the wire (what the router's interceptors see)
    for a session with `namespace`: `namespace/key`; `key` itself without a namespace."""
    return key if namespace is None else f"{check_namespace(namespace)}/{key}"


def vehicle_out_key(sysid: int) -> str:
    """Key of the frames vehicle `sysid` sends."""
    return f"{PREFIX}/mav/{_sysid(sysid)}/out"


def vehicle_in_key(sysid: int) -> str:
    """Key of the frames sent to vehicle `sysid`."""
    return f"{PREFIX}/mav/{_sysid(sysid)}/in"


def done_key(participant: str) -> str:
    """Key on which lockstep participant `participant` reports finished steps."""
    return f"{PREFIX}/sim/done/{_name(participant)}"


def participant_key(participant: str) -> str:
    """Liveliness key of a lockstep participant."""
    return f"{PREFIX}/sim/participant/{_name(participant)}"


def parse_vehicle_key(key: str) -> tuple[int, str]:
    """(sysid, "in" | "out") of a `cdf/mav/<sysid>/<dir>` key; BusKeyError otherwise."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[1] != "mav" or parts[3] not in ("in", "out"):
        raise BusKeyError(f"not a vehicle key: {key!r}")
    try:
        sysid = int(parts[2])
    except ValueError as exc:
        raise BusKeyError(f"not a vehicle key: {key!r}") from exc
    return _sysid(sysid), parts[3]


def observer_key(observer: str) -> str:
    """Liveliness key of an observer (recorder, view)."""
    return f"{PREFIX}/sim/observer/{_name(observer)}"


def participant_of(key: str) -> str:
    """The participant name at the end of a done or liveliness key."""
    return key.rsplit("/", 1)[-1]


_SENT_TIME = struct.Struct("<q")


def encode_sent_time_ns(t_ns: int) -> bytes:
    """The send-time attachment of a vehicle sample: simulated ns since the run's start."""
    return _SENT_TIME.pack(t_ns)


def decode_sent_time_ns(attachment: bytes | None) -> int | None:
    """The simulated send time (ns) of a sample's attachment; None without a valid one."""
    if attachment is None or len(attachment) != _SENT_TIME.size:
        return None
    t_ns: int = _SENT_TIME.unpack(attachment)[0]
    return t_ns if t_ns >= 0 else None


def _sysid(sysid: int) -> int:
    if not 1 <= int(sysid) <= 255:
        raise BusKeyError(f"system id must be 1..255, got {sysid}")
    return int(sysid)


def _name(name: str) -> str:
    if not name or any(c in name for c in "/*$?#") or name.strip() != name:
        raise BusKeyError(f"participant name must be one non-empty key chunk, got {name!r}")
    return name


def fleet_zid(role: str, namespace: str | None = None) -> str:
    """The zenoh id of the fleet's process `role` (a participant name or a
    `FLEET_SERVICE_ROLES` entry): `cdf` and 28 hex digits of the name's BLAKE2b digest
    (with a namespace, of `namespace` NUL `role`: two fleets on one router never share an id).

    Stable across runs and restarts, so that the router, configured before any client
    connects, knows which sessions are the fleet's (`delivery_config`). Zenoh refuses a
    second session with an id already connected; a restarted process reconnects once the
    router has seen the old one go (at once for a process that ended or was killed).
    """
    name = _name(role) if namespace is None else f"{check_namespace(namespace)}\0{_name(role)}"
    return PREFIX + hashlib.blake2b(name.encode(), digest_size=14).hexdigest()


def delivery_config(reliable_roles: Iterable[str], namespace: str | None = None) -> dict[str, Any]:
    """The router's configuration entries (path -> JSON value) for the delivery rule above.

    Two QoS overwrite rules on what the router sends (egress) on `cdf/**`, applied in order:
    everything is made droppable (congestion control DROP), then what goes to the sessions of
    `reliable_roles` (by `fleet_zid`) is made blocking again (BLOCK, as published). A dropped
    sample waits at most `wait_before_drop` (zenoh's default, 1 ms) for room in the queue.
    With a namespace the rules cover the fleet's own wire keys (`NS/cdf/**`, `wire_key`: the
    router's interceptors see the prefixed keys) and the ids of its own roles only: another
    fleet's samples crossing this router keep the congestion control they were sent with.

    The router's links also get 16 batches of queue for the data priority (zenoh's default,
    2, made a best-effort subscriber lose whole samples whenever the router's send task
    waited over 1 ms for the CPU: a subscriber that reads must not lose anything on loopback).
    """
    zids = sorted({fleet_zid(role, namespace) for role in reliable_roles})
    keys = [wire_key(f"{PREFIX}/**", namespace)]
    base = {"messages": ["put", "delete"], "flows": ["egress"], "key_exprs": keys}
    rules: list[dict[str, Any]] = [
        {"id": "best-effort-for-others", **base, "overwrite": {"congestion_control": "drop"}}
    ]
    if zids:
        rules.append(
            {"id": "every-sample-for-the-fleet", "zids": zids, **base,
             "overwrite": {"congestion_control": "block"}}
        )  # fmt: skip
    return {"qos/network": rules, "transport/link/tx/queue/size/data": 16}


def session_config(
    *,
    mode: str = "client",
    connect: Sequence[str] = (DEFAULT_ROUTER_ENDPOINT,),
    listen: Sequence[str] = (),
    role: str | None = None,
    namespace: str | None = None,
) -> zenoh.Config:
    """A zenoh configuration with explicit endpoints and no scouting.

    mode: "client" (every process but the router) or "router" (the world process);
    connect / listen: zenoh endpoints such as `tcp/127.0.0.1:7447`; role: the fleet process
    this session belongs to (its zenoh id is then `fleet_zid(role)`, and the router sends it
    every sample); None: a random id and best-effort delivery. namespace: the bus key prefix
    of the session (zenoh's `namespace`, module docstring; `check_namespace`); None: none.
    """
    import zenoh

    if mode not in ("client", "router", "peer"):
        raise BusKeyError(f"zenoh mode must be client, router or peer, got {mode!r}")
    if namespace is not None:
        check_namespace(namespace)
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    if namespace is not None:
        config.insert_json5("namespace", json.dumps(namespace))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if role is not None:
        config.insert_json5("id", json.dumps(fleet_zid(role, namespace)))
    if mode == "client":
        # Keep retrying the router instead of failing at open: processes start in any order.
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("connect/exit_on_failure", "false")
    return config
