"""A stalled observer of the whole bus, for the fault-isolation tests (issue 10, point 3).

    python -m tests.e2e.slow_subscriber --connect EP [--period-s 1.0]

Subscribes to `cdf/**` as a zenoh client and takes one sample per `period-s` wall seconds:
its callback blocks zenoh's receive thread for that long per sample, so the router's queue
towards it fills up at once, as with a viewer on a slow link or a stuck process. It opens its
session without a fleet role, so the router drops what does not fit for it
(`fleet_wire.bus.delivery_config`). Prints
`slow subscriber ready` once subscribed and, on SIGTERM, the number of samples it took.
"""

from __future__ import annotations

import argparse
import queue
import time

from sim.bus.session import BusSession, install_stop_signals


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--period-s", type=float, default=1.0)
    args = parser.parse_args()
    events: queue.SimpleQueue[None] = queue.SimpleQueue()
    taken = [0]

    def on_sample(_sample: object) -> None:
        taken[0] += 1
        time.sleep(args.period_s)  # the stall under test, not a readiness wait

    bus = BusSession(mode="client", connect=(args.connect,))
    try:
        bus.subscribe("cdf/**", on_sample)
        restore = install_stop_signals(events, None)
        print("slow subscriber ready", flush=True)
        events.get()
        restore()
    finally:
        bus.close()
    print(f"slow subscriber stopped: {taken[0]} samples taken", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
