"""Fake vehicles on the bus for the UDP bridge's end-to-end test (pymavlink, no physics).

    python -m tests.e2e.fake_vehicles [--connect EP] [--sysids 1,2,3] [--rate-hz 5]

Each system id sends HEARTBEAT and LOCAL_POSITION_NED (x = 10 * sysid m) on
`cdf/mav/<sysid>/out` at `--rate-hz`, and answers frames on `cdf/mav/<sysid>/in`:
MISSION_REQUEST_LIST -> MISSION_COUNT(1); MISSION_REQUEST_INT / MISSION_REQUEST seq 0 ->
MISSION_ITEM_INT (x = 1000 * sysid); MISSION_ACK -> STATUSTEXT "mission ack <type>";
COMMAND_LONG -> COMMAND_ACK (same command); a ground station's HEARTBEAT -> one STATUSTEXT
"heard gcs <sysid>" (once). Prints `vehicles ready` once subscribed; SIGTERM ends it (exit 0).
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from typing import Any

from fleet_wire.bus import DEFAULT_ROUTER_ENDPOINT, parse_vehicle_key, vehicle_out_key
from fleet_wire.mavlink import mav
from sim.bus.session import BusSession, install_stop_signals


class FakeVehicle:
    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.heard_gcs = False
        self.t0 = time.monotonic()

    def telemetry(self) -> bytes:
        c = self.codec
        t_ms = int((time.monotonic() - self.t0) * 1000)
        hb = c.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 4)
        pos = c.local_position_ned_encode(t_ms, 10.0 * self.sysid, 0.0, -5.0, 0.0, 0.0, 0.0)
        return bytes(hb.pack(c) + pos.pack(c))

    def receive(self, data: bytes) -> bytes:
        out = bytearray()
        for msg in self.parser.parse_buffer(data) or ():
            out += self.answer(msg)
        return bytes(out)

    def answer(self, msg: Any) -> bytes:
        c = self.codec
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        reply: Any = None
        if kind == "HEARTBEAT" and not self.heard_gcs:
            self.heard_gcs = True
            reply = c.statustext_encode(mav.MAV_SEVERITY_INFO, f"heard gcs {self.sysid}".encode())
        elif getattr(msg, "target_system", None) not in (None, 0, self.sysid):
            return b""  # addressed to another vehicle: the bridge should not have sent it here
        elif kind == "MISSION_REQUEST_LIST":
            reply = c.mission_count_encode(src_sys, src_comp, 1, msg.mission_type)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.seq == 0:
            reply = c.mission_item_int_encode(
                src_sys, src_comp, 0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT,
                1, 1, 0.0, 0.0, 0.0, float("nan"), 1000 * self.sysid, 0, -10.0,
                msg.mission_type,
            )  # fmt: skip
        elif kind == "MISSION_ACK":
            reply = c.statustext_encode(mav.MAV_SEVERITY_INFO, f"mission ack {msg.type}".encode())
        elif kind == "COMMAND_LONG":
            reply = c.command_ack_encode(
                msg.command, mav.MAV_RESULT_ACCEPTED, 0, 0, src_sys, src_comp
            )
        return bytes(reply.pack(c)) if reply is not None else b""


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT)
    parser.add_argument("--sysids", default="1,2,3")
    parser.add_argument("--rate-hz", type=float, default=5.0)
    args = parser.parse_args()
    vehicles = {int(s): FakeVehicle(int(s)) for s in args.sysids.split(",")}
    events: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
    bus = BusSession(mode="client", connect=(args.connect,))
    try:
        pubs = {sysid: bus.publisher(vehicle_out_key(sysid)) for sysid in vehicles}
        bus.subscribe("cdf/mav/*/in", lambda s: events.put((str(s.key_expr), s.payload.to_bytes())))
        restore = install_stop_signals(events, None)
        print("vehicles ready", flush=True)
        period_s = 1.0 / args.rate_hz
        next_s = time.monotonic()
        while True:
            now_s = time.monotonic()
            if now_s >= next_s:
                next_s += period_s
                for sysid, vehicle in vehicles.items():
                    pubs[sysid].put(vehicle.telemetry())
                continue
            try:
                event = events.get(timeout=next_s - now_s)
            except queue.Empty:
                continue
            if event is None:
                break
            sysid, _ = parse_vehicle_key(event[0])
            if sysid in vehicles:
                answer = vehicles[sysid].receive(event[1])
                if answer:
                    pubs[sysid].put(answer)
        restore()
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
