"""A trivial lockstep participant for the world's end-to-end tests and the tick-rate benchmark.

    python -m tests.e2e.fake_participant --name NAME [--connect EP] [--log FILE]

Connects to the router as a client, subscribes to the clock, declares its liveliness token
`cdf/sim/participant/<name>` (after the subscriber, so it cannot miss tick 1) and prints
`participant NAME ready`. For every tick it publishes one frame `NAME:<step>` on
`cdf/test/frame/<name>`, then `StepDone(step)`: it answers at once. On the stop tick (or
SIGTERM) it writes its log (JSON lines: step, t_s, stop, recv_ns, done_ns with
time.monotonic_ns(), which every process on the host shares) and exits 0.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

from fleet_wire.bus import CLOCK_KEY, DEFAULT_ROUTER_ENDPOINT, done_key, participant_key
from fleet_wire.clock import ClockTick, StepDone
from sim.bus.session import BusSession, install_stop_signals

FRAME_PREFIX = "cdf/test/frame"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--name", required=True)
    parser.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT)
    parser.add_argument("--log")
    args = parser.parse_args()
    events: queue.SimpleQueue[tuple[int, bytes] | None] = queue.SimpleQueue()
    records: list[dict[str, object]] = []
    bus = BusSession(mode="client", connect=(args.connect,), role=args.name)  # a participant
    try:
        bus.subscribe(CLOCK_KEY, lambda s: events.put((time.monotonic_ns(), s.payload.to_bytes())))
        frames = bus.publisher(f"{FRAME_PREFIX}/{args.name}", express=True)
        done = bus.publisher(done_key(args.name), express=True)
        bus.token(participant_key(args.name))
        restore = install_stop_signals(events, None)
        print(f"participant {args.name} ready", flush=True)
        while True:
            event = events.get()
            if event is None:
                break
            recv_ns, payload = event
            tick = ClockTick.decode(payload)
            record: dict[str, object] = {
                "step": tick.step,
                "t_s": tick.t_s,
                "stop": tick.stop,
                "recv_ns": recv_ns,
            }
            records.append(record)
            if tick.stop:
                break
            frames.put(f"{args.name}:{tick.step}".encode())
            record["done_ns"] = time.monotonic_ns()
            done.put(StepDone(tick.step).encode())
        restore()
    finally:
        bus.close()
    if args.log:
        with open(args.log, "w", encoding="utf-8") as f:
            f.writelines(json.dumps(r) + "\n" for r in records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
