"""Run a VehicleHost against the wall clock, talking MAVLink to a ground station over UDP.

A thin I/O shell around `vehicle.host.VehicleHost` (a preview of the zenoh transport): one
process, one plain loop (`selectors`, no threads, no asyncio), one UDP socket per vehicle.

Transport, chosen for MAVSDK:
- vehicle i (system id i + 1) binds 127.0.0.1:(base_port + i) (`--base-port 0`: any free
  port) and sends its frames to the ground station at `--gcs-host:--gcs-port`; a ground
  station then needs ONE MAVSDK connection for the whole fleet, `udpin://127.0.0.1:GCS_PORT`
  (as for PX4's multi-vehicle SITL, whose instances all send to 14540): MAVSDK tells the
  vehicles apart by system id and answers each from where its frames came. Without
  `--gcs-port` a vehicle answers whoever last sent it a datagram, so that the ground station
  can also connect with `udpout://127.0.0.1:BASE_PORT+i` per vehicle.
- every datagram a vehicle receives is fed to its own parser (`VehicleHost.receive`); the
  vehicles of this process hear each other inside the host (setpoints, mission state).

Clock: the fleet's t_s = speed * (wall seconds since start), `--speed` > 0 (1 = real time).
The host steps every `--period` s of t_s. The link's own timeouts (ground-station link loss,
mission-protocol retries) are wall-time properties, so the shell scales them by the speed.

On start the shell prints one JSON line on stdout, {"ready": true, "vehicles": [{"sysid",
"port"}...], ...}; it exits with 0 on SIGTERM or SIGINT, after one line on stderr with the
inputs the vehicles dropped or refused by cause (`VehicleHost.rejected_inputs`), and with 2 on
bad arguments (one line on stderr).

    python -m vehicle.udp_link --count 4 --gcs-port 14540 --speed 2 \
        --position 0,0 --position 8,0 --position 4,6 --position 4,3 --leaders 1,2,3
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import selectors
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType

from vehicle.autopilot import AutopilotConfig
from vehicle.errors import VehicleError
from vehicle.host import GUIDANCE_PERIOD_S, HostError, VehicleConfig, VehicleHost
from vehicle.mission_protocol import MissionProtocolConfig

MAX_DATAGRAM_BYTES = 65535
MAX_CATCH_UP_S = 0.5
"""When the loop falls this far behind (s of t_s), it resumes from now instead of catching up."""


class LinkArgumentError(VehicleError, ValueError):
    """A command-line value that cannot be used (reported on one line, exit code 2)."""


@dataclass(frozen=True)
class LinkConfig:
    """The shell's settings: addresses, clock speed and the hosted vehicles.

    base_port: vehicle i binds base_port + i (0: an ephemeral port each).
    gcs_address: where the vehicles send (None: to the last sender of each vehicle).
    speed: t_s advances `speed` seconds per wall second.
    period_s: the host's step (s of t_s).
    """

    vehicles: tuple[VehicleConfig, ...]
    base_port: int = 0
    bind_host: str = "127.0.0.1"
    gcs_address: tuple[str, int] | None = None
    speed: float = 1.0
    period_s: float = GUIDANCE_PERIOD_S


class UdpLink:
    """The loop: steps the host on the clock, moves datagrams between sockets and host."""

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.host = VehicleHost(config.vehicles, period_s=config.period_s)
        self._selector = selectors.DefaultSelector()
        self._sockets: dict[int, socket.socket] = {}
        self._peers: dict[int, tuple[str, int]] = {}
        self._stop = False
        for index, sysid in enumerate(self.host.sysids):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            port = config.base_port + index if config.base_port else 0
            sock.bind((config.bind_host, port))
            sock.setblocking(False)
            self._sockets[sysid] = sock
            self._selector.register(sock, selectors.EVENT_READ, sysid)
            if config.gcs_address is not None:
                self._peers[sysid] = config.gcs_address
        self._start_wall_s = time.monotonic()

    def ports(self) -> dict[int, int]:
        """The local UDP port of each vehicle, by sysid."""
        return {sysid: int(s.getsockname()[1]) for sysid, s in self._sockets.items()}

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop = True

    def now_s(self) -> float:
        """The fleet's clock t_s."""
        return (time.monotonic() - self._start_wall_s) * self.config.speed

    def _send(self, sysid: int, data: bytes) -> None:
        peer = self._peers.get(sysid)
        if peer is None or not data:
            return
        # OSError: nobody listening yet (ICMP unreachable) or a full buffer; UDP drops.
        with contextlib.suppress(OSError):
            self._sockets[sysid].sendto(data, peer)

    def run(self) -> None:
        """Step and serve until stop()."""
        period_s = self.config.period_s
        speed = self.config.speed
        next_step_s = self.host.t_s + period_s
        while not self._stop:
            now = self.now_s()
            if now >= next_step_s:
                if now - next_step_s > MAX_CATCH_UP_S:
                    next_step_s = now  # a pause (suspended, overloaded): do not burst
                for sysid, data in self.host.step(next_step_s).items():
                    self._send(sysid, data)
                next_step_s += period_s
                continue
            timeout_s = max(0.0, (next_step_s - now) / speed)
            for key, _ in self._selector.select(timeout_s):
                self._read(key.data, key.fileobj)  # type: ignore[arg-type]

    def _read(self, sysid: int, sock: socket.socket) -> None:
        while True:
            try:
                data, address = sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on a UDP socket
            if self.config.gcs_address is None:
                self._peers[sysid] = (str(address[0]), int(address[1]))
            t_s = max(self.now_s(), self.host.t_s)
            self._send(sysid, self.host.receive(sysid, data, t_s))

    def close(self) -> None:
        for sock in self._sockets.values():
            self._selector.unregister(sock)
            sock.close()
        self._selector.close()


def _position(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise LinkArgumentError(f"--position {text!r}: expected X,Y or X,Y,Z in metres") from None
    if len(values) == 2:
        values.append(0.0)
    if len(values) != 3 or not all(math.isfinite(v) for v in values) or values[2] < 0.0:
        raise LinkArgumentError(f"--position {text!r}: expected finite X,Y[,Z>=0] in metres")
    return (values[0], values[1], values[2])


def _sysids(text: str) -> frozenset[int]:
    try:
        ids = frozenset(int(p) for p in text.split(",") if p)
    except ValueError:
        raise LinkArgumentError(f"--leaders {text!r}: expected system ids like 1,2,3") from None
    if not ids or not all(1 <= s <= 255 for s in ids):
        raise LinkArgumentError(f"--leaders {text!r}: system ids must be 1..255")
    return ids


def parse_args(argv: Sequence[str] | None = None) -> LinkConfig:
    """The LinkConfig of a command line (raises LinkArgumentError)."""
    parser = argparse.ArgumentParser(
        prog="python -m vehicle.udp_link", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--count", type=int, required=True, help="vehicles (sysids 1..N)")
    parser.add_argument("--base-port", type=int, default=0, help="vehicle i binds BASE+i")
    parser.add_argument("--bind", default="127.0.0.1", help="local address to bind")
    parser.add_argument("--gcs-host", default="127.0.0.1")
    parser.add_argument("--gcs-port", type=int, default=0, help="0: answer the last sender")
    parser.add_argument("--speed", type=float, default=1.0, help="sim seconds per wall second")
    parser.add_argument("--period", type=float, default=GUIDANCE_PERIOD_S, help="step (s)")
    parser.add_argument(
        "--position",
        action="append",
        default=[],
        help="X,Y[,Z] start of the next vehicle (m east, north, up from home); "
        "default: 3 m apart along x",
    )
    parser.add_argument("--leaders", default="", help="sysids followers may follow (1,2,3)")
    parser.add_argument("--takeoff-alt", type=float, default=10.0, help="MIS_TAKEOFF_ALT (m)")
    args = parser.parse_args(argv)
    if not 1 <= args.count <= 244:
        raise LinkArgumentError(f"--count {args.count}: must be 1..244")
    if not 0 <= args.base_port <= 65535 - args.count:
        raise LinkArgumentError(f"--base-port {args.base_port}: out of range")
    if not 0 <= args.gcs_port <= 65535:
        raise LinkArgumentError(f"--gcs-port {args.gcs_port}: out of range")
    if not (math.isfinite(args.speed) and 0.0 < args.speed <= 100.0):
        raise LinkArgumentError(f"--speed {args.speed}: must be in (0, 100]")
    if not (math.isfinite(args.period) and 0.001 <= args.period <= 0.1):
        raise LinkArgumentError(f"--period {args.period}: must be 0.001..0.1 s")
    if len(args.position) > args.count:
        raise LinkArgumentError(f"{len(args.position)} --position for {args.count} vehicles")
    positions = [_position(p) for p in args.position]
    positions += [(3.0 * k, 0.0, 0.0) for k in range(len(positions), args.count)]
    leaders = _sysids(args.leaders) if args.leaders else None
    speed = float(args.speed)
    # Link timeouts are about the wall-clock link: keep them in wall seconds.
    autopilot = AutopilotConfig(takeoff_altitude_m=args.takeoff_alt, gcs_link_timeout_s=5.0 * speed)
    mission = MissionProtocolConfig(retry_timeout_s=0.25 * speed, transfer_timeout_s=5.0 * speed)
    vehicles = tuple(
        VehicleConfig(
            sysid=k + 1,
            initial_position_enu_m=positions[k],
            takeoff_altitude_m=args.takeoff_alt,
            leader_sysids=None if leaders is None or (k + 1) in leaders else leaders,
            autopilot=autopilot,
            mission=mission,
        )
        for k in range(args.count)
    )
    return LinkConfig(
        vehicles=vehicles,
        base_port=args.base_port,
        bind_host=args.bind,
        gcs_address=(args.gcs_host, args.gcs_port) if args.gcs_port else None,
        speed=speed,
        period_s=float(args.period),
    )


def main(argv: Sequence[str] | None = None) -> int:
    try:
        config = parse_args(argv)
        link = UdpLink(config)
    except (LinkArgumentError, HostError, ValueError) as exc:
        print(f"udp_link: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"udp_link: cannot open the UDP sockets: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, frame: FrameType | None) -> None:
        link.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    ready = {
        "ready": True,
        "vehicles": [{"sysid": s, "port": p} for s, p in link.ports().items()],
        "gcs": list(config.gcs_address) if config.gcs_address else None,
        "speed": config.speed,
    }
    print(json.dumps(ready), flush=True)
    try:
        link.run()
    finally:
        link.close()
    # one line on stderr, as the errors: what the vehicles dropped or refused, by cause
    rejected = json.dumps(link.host.rejected_inputs, sort_keys=True)
    print(
        f"udp_link: stopped at t = {link.host.t_s:.2f} s; rejected inputs {rejected}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
