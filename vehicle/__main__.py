"""`python -m vehicle`: simulated vehicles on the zenoh bus, stepped by the world's clock.

    python -m vehicle --config FLEET.json --sysids 1-18 [--name NAME]
                      [--connect tcp/127.0.0.1:7447 ...] [--log-dir DIR]
                      [--period-s S] [--gcs-link-wall-s S]
                      [--disturbance SYSID:T_S:DURATION_S:AE,AN,AU ...]
                      [--key-file PATH] [--bus-auth-stdin] [--namespace NS]

hosts the vehicles with these system ids of the fleet file (`vehicle.fleet_config`), each its
own MAVLink system, in one process (`vehicle.bus_link`); with --log-dir each vehicle writes
its onboard log DIR/vehicle-<sysid>.ulg (`vehicle.onboard_log`). Each --disturbance
(repeatable) pushes hosted vehicle SYSID with the acceleration (AE east, AN north, AU up,
m/s^2) during [T_S, T_S + DURATION_S) of simulated time, a gust its autopilot does not know
of (`vehicle.disturbance`). With --key-file (the fleet's MAVLink signing key, 64 hex digits
in a 0600 file: `python -m ground_station keygen`) the vehicles act only on signed frames and
sign what they send (`vehicle.signed_input`); the key is read from the file, so it never
shows in the process's argv, and never in its output (only its key id). With
--bus-auth-stdin the process reads its bus credentials (`fleet_wire.bus_access`, user name =
--name, its vehicles = --sysids) as one JSON line on stdin, as `sim run --bus-auth` writes
it, and logs in with them: the router's ACL lets it publish only its own vehicles' frames.
Installed as the `cdf-vehicle` command too. Exit status: 0 after
a clock stop or SIGTERM/SIGINT; 2 bad input (one line "error: <message>" on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from fleet_wire.version import version_text
from vehicle.errors import VehicleError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {' '.join(message.split())}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m vehicle", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=version_text("python -m vehicle"))
    parser.add_argument("--config", required=True, help="fleet file (JSON, see fleet_config)")
    parser.add_argument("--sysids", required=True, help="hosted system ids, e.g. 1-3,7")
    parser.add_argument("--name", help="lockstep participant name (default: vehicles-<ids>)")
    parser.add_argument("--connect", action="append", default=None,
                        help="zenoh router endpoint (default tcp/127.0.0.1:7447)")  # fmt: skip
    parser.add_argument("--log-dir", help="write the onboard logs DIR/vehicle-<sysid>.ulg")
    parser.add_argument("--epoch-ns", type=int, default=None, metavar="NS",
                        help="the run's epoch (UTC ns of simulated time 0; `sim run` passes "
                        "its own): SYSTEM_TIME's UNIX time and the onboard logs' time "
                        "reference")  # fmt: skip
    parser.add_argument("--period-s", type=float, default=None,
                        help="lockstep period (simulated s per step; default 0.1)")  # fmt: skip
    parser.add_argument("--gcs-link-wall-s", type=float, default=None,
                        help="ground-station stall guard (wall s; default 20)")  # fmt: skip
    parser.add_argument("--disturbance", action="append", default=None, metavar="SPEC",
                        help="simulated push SYSID:T_S:DURATION_S:AE,AN,AU (m/s^2, "
                        "x east, y north, z up; repeatable)")  # fmt: skip
    parser.add_argument("--key-file", default=None, metavar="PATH",
                        help="fleet signing key file (0600, 64 hex digits): act only on "
                        "signed frames, sign what is sent")  # fmt: skip
    parser.add_argument("--bus-auth-stdin", action="store_true",
                        help="read this host's bus credentials as one JSON line on stdin "
                        "(as `sim run --bus-auth` writes it) and log in with them")  # fmt: skip
    from fleet_wire.bus import NAMESPACE_HELP, namespace_argument

    parser.add_argument("--namespace", type=namespace_argument, metavar="NS", help=NAMESPACE_HELP)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    from fleet_wire.bus import DEFAULT_ROUTER_ENDPOINT, participant_key
    from fleet_wire.clock import DEFAULT_PERIOD_S
    from fleet_wire.errors import FleetWireError
    from vehicle.bus_link import GCS_LINK_WALL_S, BusLinkConfig, main_loop
    from vehicle.disturbance import parse_disturbances
    from vehicle.fleet_config import load_fleet_config, parse_sysids

    try:
        key = None
        if args.key_file is not None:
            from pathlib import Path

            from fleet_wire.signing import SigningError, read_key_file

            try:
                key = read_key_file(Path(args.key_file))
            except SigningError as exc:
                raise SigningError(f"--key-file: {exc}") from None
        disturbances = parse_disturbances(args.disturbance)
        fleet = load_fleet_config(args.config)
        sysids = parse_sysids(args.sysids, fleet)
        name = args.name or f"vehicles-{args.sysids.replace(',', '_')}"
        participant_key(name)  # validates the name
        credentials = None
        if args.bus_auth_stdin:
            from fleet_wire.bus_access import VEHICLE_HOST, read_role_credentials

            credentials = read_role_credentials(sys.stdin, VEHICLE_HOST)
        config = BusLinkConfig(
            name=name,
            sysids=sysids,
            connect=tuple(args.connect or [DEFAULT_ROUTER_ENDPOINT]),
            log_dir=args.log_dir,
            period_s=DEFAULT_PERIOD_S if args.period_s is None else args.period_s,
            gcs_link_wall_s=GCS_LINK_WALL_S
            if args.gcs_link_wall_s is None
            else args.gcs_link_wall_s,
            disturbances=disturbances,
            key=key,
            credentials=credentials,
            epoch_ns=args.epoch_ns,
            namespace=args.namespace,
        )
    except (VehicleError, FleetWireError) as exc:
        # bad input: VehicleConfigError, BusLinkConfig's checks (HostError) of --period-s /
        # --gcs-link-wall-s / --disturbance (a vehicle not hosted here); --key-file
        # (SigningError), --name (BusKeyError), --bus-auth-stdin (BusAccessError)
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    # human messages (kernel loading, ...) on stderr: the launcher keeps it as the process's log
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    return main_loop(fleet, config)


if __name__ == "__main__":
    sys.exit(main())
