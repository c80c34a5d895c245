"""The UDP bridge (`python -m sim bridge`): any MAVLink ground station sees the whole fleet.

QGroundControl, MAVProxy, MAVSDK (`udpin://`) or pymavlink listen on a UDP port and expect
vehicles to send to it, as PX4 SITL does to 14550. The bridge is one such "vehicle" for the
whole fleet:

- **bus -> UDP.** Every frame on `cdf/mav/*/out` (what each vehicle sends) goes to the UDP
  peers: the configured `--udp HOST:PORT` and every address that sent a datagram to the
  bridge's own socket within `peer_timeout_s` (so a GCS that connects to the bridge, like
  `udpout:` to a PX4, is answered too). Samples are re-framed with one stream parser per key,
  so every datagram holds whole frames, in order. What arrives together goes out together
  (`DatagramPacker`): the samples waiting in the bridge's queue are packed into datagrams of
  at most `MAX_DATAGRAM_BYTES` (no IP fragmentation on an Ethernet path), one sample per
  datagram when they come one by one. The fleet's samples come in bursts (every vehicle
  publishes at the same simulated step): one datagram a sample filled a GCS's socket buffer
  with small datagrams faster than MAVProxy read them, which lost 6-24 % of the frames of 18
  vehicles at 4x real time, where packed datagrams lose none.
- **UDP -> bus**, only when asked (`--allow-commands`): datagrams are parsed with one stream
  parser per sending address (MAVLink 2 and 1; a frame may be split over datagrams and a
  datagram may hold several frames); each frame goes to `cdf/mav/<target_system>/in` if the
  message has a target system (MANUAL_CONTROL calls it `target`), or to every known vehicle
  if the target is 0 or the message has none (e.g. the GCS's HEARTBEAT). Known vehicles are
  the system ids seen on `cdf/mav/*/out`.
- Frames are forwarded as `fleet_wire.decoder.WireDecoder` validates them; what fails (bad
  CRC, unknown id, garbage) is dropped and counted (`BridgeStats.bad_frames`, the decoders'
  `counts`).

**Who may command through it** (`UplinkPolicy`; issue 11: an external GCS does not sign):

- `read-only` (the default): telemetry out, nothing in. Every frame a UDP peer sends is
  dropped and counted (`BridgeStats.refused_frames`): anyone who can reach the UDP port
  watches the fleet, nobody commands it. The GCS's requests (mission download, parameters)
  go unanswered too: they are commands on the wire.
- `unsigned` (`--allow-commands`, no key): the frames go in as they came, for a fleet that
  runs without a key (its vehicles obey unsigned frames anyway).
- `sign` (`--allow-commands --key-file K`): the bridge signs a *trusted local* GCS's frames
  on its behalf with the fleet key (`ground_station.fleet.link_signing.UplinkSigner`: the copy
  for `cdf/mav/<k>/in` gets link id k, wall-clock timestamps growing strictly), as the ground
  station's link layer does for MAVSDK. Trusted is the `--udp` peer's host only: datagrams
  from any other address are refused and counted. A frame that came signed is signed anew
  (the GCS is trusted, its own signature is not what the vehicles check); MAVLink 1 frames
  cannot be signed and are refused. Give the GCS its own system id (QGroundControl and
  MAVProxy use 255): a signing stream is per (system, component, link id), and two signers
  sharing one would refuse each other's frames as replays.

With a key the downlink is verified too: only frames the vehicles signed on their own keys
(`SignatureVerifier.verify_on_key(frame, s, "out")`) reach the UDP peers, as they were
signed (an unsigned GCS parses signed MAVLink 2 frames); forgeries on the bus are dropped
and counted (`BridgeStats.forged_frames`).

**On an authenticated bus** (`sim run --bus-auth`, `fleet_wire.bus_access`) the bridge logs
in as an observer: with `--bus-credentials FILE` (the run's given credentials file, or any
0600 JSON `{user: password}` holding the same `bridge` entry) as user `bridge`, with
`--bus-auth-stdin` as the observer whose credentials line it reads on stdin. An observer may
subscribe, not put on `cdf/mav/*/in`, so `--allow-commands` is refused there (exit 2): the
fleet's only commander on an authenticated bus is the ground station role. The bridge holds
no observer token (the world does not wait for it at the end of a run), and no password is on
its command line, in its output or in any file it writes (it writes none).

`BridgeCore` is the pure part (no sockets, wall time passed in); the shell runs one zenoh
client session and one UDP socket. Concurrency: zenoh callbacks, the UDP reader thread and
signal handlers push events into one queue; the main thread owns the core and sends.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import socket
import sys
import threading
import time
from collections.abc import Hashable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from fleet_wire.bus import (
    DEFAULT_ROUTER_ENDPOINT,
    MAVLINK_ENCODING,
    VEHICLE_OUT_ALL,
    BusKeyError,
    parse_vehicle_key,
    vehicle_in_key,
)
from fleet_wire.bus_access import (
    BRIDGE,
    OBSERVER,
    BusAccessError,
    BusCredentials,
    client_auth_config,
    login_from_passwords,
    read_password_file,
    read_role_credentials,
)
from fleet_wire.decoder import LAYOUTS, DecodedFrame, MessageLayout, WireDecoder
from fleet_wire.readiness import ready_line
from fleet_wire.signing import OK, SignatureVerifier, SigningError, SigningKey, read_key_file
from ground_station.fleet.link_signing import UplinkSigner
from sim.bus.session import (
    BusArgumentError,
    BusSession,
    add_bus_client_arguments,
    check_endpoint,
    install_stop_signals,
    parse_host_port,
)

if TYPE_CHECKING:
    import zenoh

Address = tuple[str, int]

DEFAULT_GCS_UDP = "127.0.0.1:14550"
"""Where a ground station listens by default (QGroundControl, MAVProxy, MAVSDK udpin)."""

MAX_DATAGRAM_BYTES = 1472
"""Largest datagram the bridge packs samples into: an Ethernet MTU (1500) less the IPv4 and
UDP headers. A single sample longer than this still goes whole, alone."""

READ_ONLY = "read-only"
UNSIGNED = "unsigned"
SIGN = "sign"
UPLINK_POLICIES = (READ_ONLY, UNSIGNED, SIGN)
"""What the bridge does with the frames a UDP peer sends (see the module doc)."""


def _target_index(layout: MessageLayout) -> int | None:
    """Position of the addressed system's field among a message's wire-order fields."""
    names = layout.field_names
    if "target_system" in names:
        return names.index("target_system")
    if layout.name == "MANUAL_CONTROL":  # the one message that calls it `target`
        return names.index("target")
    return None


_TARGET_INDEX = {mid: _target_index(layout) for mid, layout in LAYOUTS.items()}
_WITH_TARGET = frozenset(mid for mid, index in _TARGET_INDEX.items() if index is not None)


def target_system_of(frame: DecodedFrame) -> int:
    """The system a decoded frame is addressed to; 0 (everyone) when it has no target."""
    index = _TARGET_INDEX.get(frame.message_id)
    if index is None or frame.fields is None:
        return 0
    return int(frame.fields[index])


@dataclass
class BridgeStats:
    """Counters of a bridge's life (frames, not datagrams)."""

    frames_to_udp: int = 0
    frames_to_bus: int = 0
    bad_frames: int = 0
    unroutable_frames: int = 0
    """Broadcast frames from the UDP side while no vehicle was known yet."""
    refused_frames: int = 0
    """Valid frames from the UDP side not let in: read-only, an untrusted sender, or a frame
    that cannot be signed (MAVLink 1)."""
    forged_frames: int = 0
    """Frames on the vehicles' keys that failed verification with the fleet key."""


@dataclass
class BridgeCore:
    """Routing and framing of the bridge, without sockets (see the module doc).

    fixed_peers: UDP addresses always sent to (the configured ground station);
    peer_timeout_s: how long an address that sent to the bridge stays a peer (wall s);
    uplink: one of `UPLINK_POLICIES`; key: the fleet key (required to sign; with it the
    downlink is verified); trusted_hosts: the hosts whose frames are signed (others are
    refused).
    """

    fixed_peers: tuple[Address, ...] = ()
    peer_timeout_s: float = 30.0
    uplink: str = READ_ONLY
    key: SigningKey | None = field(default=None, repr=False)
    trusted_hosts: frozenset[str] = frozenset()
    stats: BridgeStats = field(default_factory=BridgeStats)
    _vehicles: set[int] = field(default_factory=set)
    bus_decoder: WireDecoder = field(default_factory=WireDecoder)
    """Validated frames per bus key; `counts` are what the vehicles' keys carried invalid."""
    udp_decoder: WireDecoder = field(default_factory=WireDecoder)
    """Validated frames per UDP source address."""
    _learned_peers: dict[Address, float] = field(default_factory=dict)
    _signer: UplinkSigner | None = None
    _verifier: SignatureVerifier | None = None

    def __post_init__(self) -> None:
        if self.uplink not in UPLINK_POLICIES:
            raise ValueError(f"uplink: must be one of {UPLINK_POLICIES}, got {self.uplink!r}")
        if self.uplink == SIGN and self.key is None:
            raise ValueError("uplink: signing a GCS's frames needs the fleet key")
        if self.key is not None:
            self._verifier = SignatureVerifier(self.key)
            if self.uplink == SIGN:
                self._signer = UplinkSigner(self.key)

    @property
    def vehicles(self) -> tuple[int, ...]:
        """System ids seen on the vehicles' out keys (sorted)."""
        return tuple(sorted(self._vehicles))

    def from_bus(self, key: str, data: bytes) -> bytes:
        """A sample from `cdf/<...>/mav/<sysid>/out`: the whole frames to send to the peers."""
        try:
            sysid, direction = parse_vehicle_key(key)
        except BusKeyError:
            return b""
        if direction != "out":
            return b""
        decoder = self.bus_decoder
        before = decoder.counts.invalid
        buf, frames = decoder.frames(key, data)
        self.stats.bad_frames += decoder.counts.invalid - before
        verifier = self._verifier
        if verifier is not None:
            verify = verifier.verify_on_key
            kept = [f for f in frames if verify(buf[f.start : f.end], sysid, "out") == OK]
            self.stats.forged_frames += len(frames) - len(kept)
            frames = kept
        if frames:
            self._vehicles.add(sysid)  # a key that carried nothing genuine names no vehicle
        self.stats.frames_to_udp += len(frames)
        return b"".join(buf[f.start : f.end] for f in frames)

    def _trusted(self, source: Hashable) -> bool:
        return isinstance(source, tuple) and bool(source) and source[0] in self.trusted_hosts

    def from_udp(self, source: Hashable, data: bytes) -> list[tuple[str, bytes]]:
        """A datagram from `source` (an `Address`): (key, bytes) to publish, frames merged
        per key in order; nothing in read-only mode, nor from an untrusted sender when
        signing."""
        decoder = self.udp_decoder
        before = decoder.counts.invalid
        buf, frames = decoder.frames(source, data, _WITH_TARGET)
        self.stats.bad_frames += decoder.counts.invalid - before
        signer = self._signer
        if self.uplink == READ_ONLY or (signer is not None and not self._trusted(source)):
            self.stats.refused_frames += len(frames)
            return []
        routed: dict[str, bytearray] = {}
        for f in frames:
            target = target_system_of(f)
            targets: Iterable[int] = (target,) if target != 0 else self.vehicles
            frame = buf[f.start : f.end]
            if signer is not None and f.version == 1:  # no signature block in MAVLink 1
                self.stats.refused_frames += 1
                continue
            sent = False
            for sysid in targets:
                key = vehicle_in_key(sysid)
                copy = frame if signer is None else signer.sign(key, frame)
                if copy is not None:
                    routed.setdefault(key, bytearray()).extend(copy)
                    sent = True
            if sent:
                self.stats.frames_to_bus += 1
            else:
                self.stats.unroutable_frames += 1
        return [(key, bytes(frames)) for key, frames in routed.items()]

    def heard_from(self, address: Address, wall_s: float) -> None:
        """`address` sent a datagram at wall time `wall_s`: it becomes (or stays) a peer."""
        self._learned_peers[address] = wall_s

    def peers(self, wall_s: float) -> list[Address]:
        """The addresses to send to now: the fixed peers, then the recent senders."""
        horizon_s = wall_s - self.peer_timeout_s
        for address in [a for a, t in self._learned_peers.items() if t < horizon_s]:
            del self._learned_peers[address]
        out = list(self.fixed_peers)
        out += [a for a in self._learned_peers if a not in self.fixed_peers]
        return out


class DatagramPacker:
    """Whole-frame byte strings packed, in order, into datagrams of at most `max_bytes`.

    `add` returns the datagrams that are full (usually none); `flush` the one being filled
    (None: nothing pending). A string longer than `max_bytes` becomes a datagram of its own.
    """

    def __init__(self, max_bytes: int = MAX_DATAGRAM_BYTES) -> None:
        if max_bytes < 1:
            raise ValueError(f"max_bytes: must be >= 1, got {max_bytes}")
        self.max_bytes = max_bytes
        self._pending = bytearray()

    def add(self, frames: bytes) -> list[bytes]:
        """Queue `frames` (whole frames); the datagrams completed by it."""
        out: list[bytes] = []
        if self._pending and len(self._pending) + len(frames) > self.max_bytes:
            out.append(bytes(self._pending))
            self._pending.clear()
        if len(frames) >= self.max_bytes:
            out.append(frames)
        else:
            self._pending += frames
        return out

    def flush(self) -> bytes | None:
        """The datagram being filled, if any (the packer is then empty)."""
        if not self._pending:
            return None
        datagram = bytes(self._pending)
        self._pending.clear()
        return datagram


# ---- the shell ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BridgeConfig:
    """udp_peer: the ground station's address; bind: the bridge's own UDP address;
    connect: the zenoh router endpoints; uplink: one of `UPLINK_POLICIES`; key: the fleet
    key (None: none given); credentials: the bridge's observer login on an authenticated bus
    (None: the plain bus); namespace: the bus key prefix of the fleet (None: none)."""

    udp_peer: Address
    bind: Address
    connect: tuple[str, ...]
    uplink: str = READ_ONLY
    key: SigningKey | None = field(default=None, repr=False)
    credentials: BusCredentials | None = field(default=None, repr=False)
    namespace: str | None = None

    def __post_init__(self) -> None:
        if self.credentials is not None and self.uplink != READ_ONLY:
            raise ValueError("an observer on an authenticated bus may not command: read-only")


@dataclass(frozen=True)
class _BusSample:
    key: str
    data: bytes


@dataclass(frozen=True)
class _Datagram:
    address: Address
    data: bytes


@dataclass(frozen=True)
class _Stop:
    pass


_Event = _BusSample | _Datagram | _Stop


def _udp_reader(
    sock: socket.socket, events: queue.SimpleQueue[_Event], stop: threading.Event
) -> None:
    while not stop.is_set():
        try:
            data, address = sock.recvfrom(65535)
        except TimeoutError:
            continue
        except OSError:
            if stop.is_set():
                return
            continue  # e.g. ECONNREFUSED reported for an earlier send: keep listening
        events.put(_Datagram((str(address[0]), int(address[1])), data))


def run_bridge(config: BridgeConfig, out: TextIO = sys.stdout) -> int:
    """Run the bridge until SIGINT/SIGTERM; returns 0."""
    core = BridgeCore(
        fixed_peers=(config.udp_peer,),
        uplink=config.uplink,
        key=config.key,
        trusted_hosts=frozenset({config.udp_peer[0]}),
    )
    events: queue.SimpleQueue[_Event] = queue.SimpleQueue()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = threading.Event()
    reader: threading.Thread | None = None
    bus: BusSession | None = None
    try:
        sock.bind(config.bind)
        sock.settimeout(0.2)
        creds = config.credentials
        access = None if creds is None else client_auth_config(creds)
        bus = BusSession(
            mode="client", connect=config.connect, access=access, namespace=config.namespace
        )
        publishers: dict[str, zenoh.Publisher] = {}

        def on_sample(sample: zenoh.Sample) -> None:
            events.put(_BusSample(str(sample.key_expr), sample.payload.to_bytes()))

        bus.subscribe(VEHICLE_OUT_ALL, on_sample)
        reader = threading.Thread(target=_udp_reader, args=(sock, events, stop), daemon=True)
        reader.start()
        restore = install_stop_signals(events, _Stop())
        host, port = sock.getsockname()
        keyed = "" if config.key is None else f", key {config.key.key_id}"
        login = "" if creds is None else f", logged in as {creds}"  # kind and name, no secret
        print(
            ready_line(
                "bridge",
                f"udp {host}:{port} <-> {config.udp_peer[0]}:{config.udp_peer[1]}, "
                f"bus {', '.join(config.connect)}{login}, uplink {config.uplink}{keyed}",
            ),
            file=out,
            flush=True,
        )
        packer = DatagramPacker()

        def send(datagram: bytes) -> None:
            for peer in core.peers(time.monotonic()):
                # A peer that is gone: UDP has no delivery promise.
                with contextlib.suppress(OSError):
                    sock.sendto(datagram, peer)

        try:
            stopping = False
            while not stopping:
                event: _Event | None = events.get()
                while event is not None:  # this event, then every one already waiting
                    if isinstance(event, _Stop):
                        stopping = True
                        break
                    if isinstance(event, _BusSample):
                        frames = core.from_bus(event.key, event.data)
                        if frames:
                            for datagram in packer.add(frames):
                                send(datagram)
                    else:
                        core.heard_from(event.address, time.monotonic())
                        for key, data in core.from_udp(event.address, event.data):
                            pub = publishers.get(key)
                            if pub is None:
                                pub = publishers[key] = bus.publisher(
                                    key, encoding=MAVLINK_ENCODING
                                )
                            pub.put(data)
                    try:
                        event = events.get_nowait()
                    except queue.Empty:
                        event = None
                last = packer.flush()  # the queue is empty: what is packed goes now
                if last is not None:
                    send(last)
        finally:
            restore()
    finally:
        stop.set()
        if reader is not None:
            reader.join(timeout=2.0)
        sock.close()
        if bus is not None:
            bus.close()
    s = core.stats
    print(
        f"bridge stopped: {s.frames_to_udp} frames to udp, {s.frames_to_bus} frames to the bus, "
        f"{s.bad_frames} bad, {s.unroutable_frames} unroutable, {s.refused_frames} refused "
        f"(uplink {core.uplink}), {s.forged_frames} forged; vehicles seen: "
        f"{', '.join(map(str, core.vehicles)) or 'none'}",
        file=out,
        flush=True,
    )
    return 0


# ---- command line ------------------------------------------------------------------------


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `python -m sim bridge`."""
    parser.add_argument(
        "--udp",
        default=DEFAULT_GCS_UDP,
        metavar="HOST:PORT",
        help=f"the ground station's UDP address (default {DEFAULT_GCS_UDP})",
    )
    parser.add_argument(
        "--bind",
        default="0.0.0.0:0",
        metavar="HOST:PORT",
        help="the bridge's own UDP address (default 0.0.0.0:0, any port)",
    )
    add_bus_client_arguments(parser)
    parser.add_argument(
        "--allow-commands",
        action="store_true",
        help="let the GCS's frames in (default: read-only, they are dropped and counted); "
        "with --key-file they are signed on the GCS's behalf, from the --udp host only",
    )
    parser.add_argument(
        "--key-file",
        type=Path,
        metavar="PATH",
        help="the fleet signing key (0600): only frames the vehicles signed go out, and "
        "with --allow-commands the GCS's frames are signed with it",
    )
    parser.add_argument(
        "--bus-credentials",
        type=Path,
        metavar="FILE",
        help=f"authenticated bus (sim run --bus-credentials): log in as the observer "
        f"{BRIDGE!r} with its password in FILE (0600 JSON {{user: password}}); read-only",
    )
    parser.add_argument(
        "--bus-auth-stdin",
        action="store_true",
        help="authenticated bus: read the bridge's credentials (an observer's) as one JSON "
        "line on stdin, as `sim run --bus-auth` writes its children's; read-only",
    )


def _resolve(option: str, text: str) -> Address:
    host, port = parse_host_port(option, text)
    try:
        return socket.gethostbyname(host), port
    except OSError as exc:
        raise BusArgumentError(f"{option}: cannot resolve host {host!r} (got {text!r})") from exc


def _bridge_credentials(args: argparse.Namespace) -> BusCredentials | None:
    """The bridge's observer login on an authenticated bus (module doc), None on the plain
    bus; BusArgumentError (one line naming the option, never a password) otherwise."""
    given = args.bus_credentials is not None
    if not (given or args.bus_auth_stdin):
        return None
    option = "--bus-credentials" if given else "--bus-auth-stdin"
    if given and args.bus_auth_stdin:
        raise BusArgumentError("--bus-credentials, --bus-auth-stdin: give one of them, not both")
    if args.allow_commands:
        raise BusArgumentError(
            f"--allow-commands: refused with {option}: on an authenticated bus the bridge is "
            "an observer, which may not put on cdf/mav/*/in (only the ground station commands)"
        )
    try:
        if not given:
            return read_role_credentials(sys.stdin, OBSERVER)
        passwords = read_password_file(args.bus_credentials)
        return login_from_passwords(passwords, BRIDGE, str(args.bus_credentials))
    except BusAccessError as exc:
        message = str(exc)
        if not message.startswith(option):
            message = f"{option}: {message}"
        raise BusArgumentError(message) from None


def cmd_bridge(args: argparse.Namespace) -> int:
    """`python -m sim bridge`: 0 after SIGINT/SIGTERM, 2 for bad input."""
    try:
        connect = tuple(args.connect or (DEFAULT_ROUTER_ENDPOINT,))
        for endpoint in connect:
            check_endpoint("--connect", endpoint)
        credentials = _bridge_credentials(args)
        key = None if args.key_file is None else read_key_file(args.key_file)
        uplink = READ_ONLY if not args.allow_commands else UNSIGNED if key is None else SIGN
        config = BridgeConfig(
            udp_peer=_resolve("--udp", args.udp),
            bind=_resolve("--bind", args.bind),
            connect=connect,
            uplink=uplink,
            key=key,
            credentials=credentials,
            namespace=args.namespace,
        )
        if config.udp_peer[1] == 0:
            raise BusArgumentError(f"--udp: the port must be 1..65535, got {args.udp!r}")
    except (BusArgumentError, SigningError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    try:
        return run_bridge(config)
    except OSError as exc:
        print(f"error: --bind {args.bind}: {exc.strerror or exc}", file=sys.stderr)
        return 2
