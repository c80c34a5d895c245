"""The real MAVSDK 4.1's PING requests through the ground station's router (issue 15's storm).

A MAVSDK instance (ground-station configuration, one `raw://` connection, as FleetLink's) is
fed the HEARTBEATs of N vehicles; every byte it sends goes through `OutgoingRouter`. MAVSDK
sends about one broadcast PING per known system every 6 s, so its PING requests grow as N;
the router used to copy each to all N vehicles (N^2 / 6 frames a second, each answered). Now
each reaches one vehicle: the PING frames delivered equal the requests, at N = 6 and 36.

MAVSDK runs in a subprocess (this file as a script) that prints one JSON line: its native
library may abort at exit, which must not take pytest down, and the teardown is the
deterministic one of FleetLink (raw subscription, then the instance, then the configuration).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # when run as the client script
    sys.path.insert(0, str(REPO))

from fleet_wire.mavlink import (  # noqa: E402
    FrameStream,
    MavlinkCodec,
    frame_message_id,
    frame_target_system,
    mav,
)
from ground_station.fleet.link import PING_ID, OutgoingRouter  # noqa: E402

pytestmark = pytest.mark.contract

DURATION_S = 9.0
"""Wall time the client feeds heartbeats; PINGs are counted over its last two thirds."""


def client(n: int) -> dict[str, float]:
    """MAVSDK fed N vehicles' heartbeats at 4 Hz for DURATION_S; what it sent, routed."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.logging import log_subscribe, log_unsubscribe

    log_subscribe(lambda *_: True)  # MAVSDK's own log lines dropped
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    sent: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def on_bytes(data: bytes) -> None:
        with lock:
            sent.append((time.monotonic(), bytes(data)))

    handle = mavsdk.subscribe_raw_bytes_to_be_sent(on_bytes)
    mavsdk.add_any_connection("raw://")
    codecs = [MavlinkCodec(s, 1) for s in range(1, n + 1)]
    t0 = time.monotonic()
    while time.monotonic() - t0 < DURATION_S:
        for codec in codecs:
            mavsdk.pass_received_raw_bytes(
                codec.encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
            )
        time.sleep(0.25)
    mavsdk.unsubscribe_raw_bytes_to_be_sent(handle)
    systems = len(mavsdk.get_systems())
    mavsdk.destroy()
    config.destroy()
    log_unsubscribe()
    router = OutgoingRouter(range(1, n + 1))
    stream = FrameStream()
    requests = delivered = 0
    counted_from = t0 + DURATION_S / 3  # after discovery
    with lock:
        for t, data in sent:
            buf, spans = stream.split("mavsdk", data)
            pings = sum(
                frame_message_id(buf, a) == PING_ID and frame_target_system(buf, a) == 0
                for a, _ in spans
            )
            routed = router.feed(data)
            if t >= counted_from:
                requests += pings
                delivered += sum(frame_message_id(f) == PING_ID for _, f in routed)
    window_s = DURATION_S - DURATION_S / 3
    return {
        "systems": systems,
        "requests_per_s": requests / window_s,
        "delivered_per_s": delivered / window_s,
    }


def _run_client(n: int) -> dict[str, float]:
    proc = subprocess.run(
        [sys.executable, __file__, str(n)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"client printed nothing (exit {proc.returncode}): {proc.stderr[-2000:]}"
    assert proc.returncode == 0, f"client exit {proc.returncode}: {proc.stderr[-2000:]}"
    out: dict[str, float] = json.loads(lines[-1])
    return out


@pytest.mark.slow
def test_mavsdk_ping_requests_reach_one_vehicle_each() -> None:
    small, large = _run_client(6), _run_client(36)
    assert small["systems"] == 6 and large["systems"] == 36
    for seen, n in ((small, 6), (large, 36)):
        # MAVSDK's own rate: about one request per system every 6 s (N / 6 a second)
        assert n / 6 <= seen["requests_per_s"] <= n, seen
        # routed: one frame per request, not one per vehicle per request
        assert seen["delivered_per_s"] == pytest.approx(seen["requests_per_s"]), seen
    # linear in N: 6x the fleet, about 6x the PING frames (was 36x)
    ratio = large["delivered_per_s"] / small["delivered_per_s"]
    assert 3.0 <= ratio <= 12.0, (small, large)


if __name__ == "__main__":
    print(json.dumps(client(int(sys.argv[1]))), flush=True)
