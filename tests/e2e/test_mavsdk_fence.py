"""Fences through the real MAVSDK 4.1 binding: MissionRaw.upload_geofence / download_geofence.

The ground station uploads the no-fly zones and the motion space with MAVSDK's geofence
calls (mission_type FENCE), right after the missions; this checks that the vehicles speak
that protocol as MAVSDK does (MISSION_COUNT / REQUEST_INT / ITEM_INT / ACK with mission_type
1): every vehicle of the UDP shell (3 leaders, 1 follower) accepts the fence and gives it
back unchanged, the mission stays what it was, a leader mission that crosses the fence is
refused through MAVSDK (the old one kept), and so is a fence that the stored mission crosses.
Same process layout as test_mavsdk_vehicle.py (the vehicle shell and the MAVSDK client each
their own process; the client prints one JSON report).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # when run as the client script
    sys.path.insert(0, str(REPO))

from fleet_wire.mission_items import (  # noqa: E402
    FencePolygon,
    FenceSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_fence,
    encode_leader_mission,
)
from tests.e2e.test_mavsdk_vehicle import (  # noqa: E402
    ALTITUDE_M,
    FOLLOWER,
    LEADERS,
    ClientError,
    _start_vehicles,
    free_udp_port,
    mission_items,
)

pytestmark = pytest.mark.e2e

CLIENT_TIMEOUT_S = 90.0
# A no-fly zone beside the flight (x 20..24 m) and the motion space around it.
FENCE = FenceSpec(
    (
        FencePolygon(((20.0, -2.0), (24.0, -2.0), (24.0, 6.0), (20.0, 6.0)), inclusion=False),
        FencePolygon(((-5.0, -5.0), (40.0, -5.0), (40.0, 20.0), (-5.0, 20.0)), inclusion=True),
    )
)
# Leader 1 through the zone (refused), and a fence across leader 1's stored path (refused).
CROSSING_MISSION = encode_leader_mission(
    [
        TimedWaypointSpec(0.0, (0.0, 0.0, ALTITUDE_M)),
        TimedWaypointSpec(20.0, (30.0, 0.0, ALTITUDE_M)),
    ]
)
CROSSING_FENCE = FenceSpec(
    (FencePolygon(((2.0, -1.0), (3.0, -1.0), (3.0, 1.0), (2.0, 1.0)), inclusion=False),)
)


def _to_int_item(m: Any) -> MissionItemInt:
    return MissionItemInt(
        m.seq,
        m.frame,
        m.command,
        m.current,
        m.autocontinue,
        m.param1,
        m.param2,
        m.param3,
        m.param4,
        m.x,
        m.y,
        m.z,
        m.mission_type,
    )


def run_client(port: int) -> dict[str, Any]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw

    def raw(items: list[MissionItemInt]) -> list[Any]:
        return [
            MissionItem(
                it.seq,
                it.frame,
                it.command,
                it.current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                it.mission_type,
            )
            for it in items
        ]

    def refused(call: Any) -> str:
        try:
            call()
        except Exception as exc:  # MAVSDK raises on a MISSION_ACK error
            return f"{type(exc).__name__}: {exc}"
        return ""

    report: dict[str, Any] = {"ok": False}
    sysids = (*LEADERS, FOLLOWER)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    systems: dict[int, Any] = {}
    plugins: list[Any] = []
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        found = threading.Event()
        new_system = mavsdk.subscribe_on_new_system(lambda _ud: found.set())
        t_wait = time.monotonic()
        while True:
            by_id = {}
            for system in mavsdk.get_systems():
                sid = system.get_system_id()
                if sid in sysids and sid not in by_id and system.has_autopilot():
                    by_id[sid] = system
                else:
                    system.destroy()
            if len(by_id) == len(sysids):
                systems = by_id
                break
            for system in by_id.values():
                system.destroy()
            if time.monotonic() - t_wait > 30.0:
                raise ClientError(f"only systems {sorted(by_id)} appeared within 30 s")
            found.wait(0.5)
            found.clear()
        mavsdk.unsubscribe_on_new_system(new_system)
        mis = {sid: MissionRaw(system) for sid, system in systems.items()}
        plugins += list(mis.values())
        missions = mission_items()
        fence = encode_fence(FENCE)
        t0 = time.monotonic()
        for sid in sysids:
            mis[sid].upload_mission(raw(missions[sid]))
            mis[sid].upload_geofence(raw(fence))
        report["upload_all_s"] = time.monotonic() - t0
        report["fence_equal"] = {
            str(sid): [_to_int_item(m) for m in mis[sid].download_geofence()] == fence
            for sid in sysids
        }
        report["mission_equal"] = {
            str(sid): [_to_int_item(m) for m in mis[sid].download_mission()] == missions[sid]
            for sid in sysids
        }
        report["crossing_mission_error"] = refused(
            lambda: mis[1].upload_mission(raw(CROSSING_MISSION))
        )
        report["crossing_fence_error"] = refused(
            lambda: mis[1].upload_geofence(raw(encode_fence(CROSSING_FENCE)))
        )
        report["leader1_kept"] = [_to_int_item(m) for m in mis[1].download_mission()] == missions[
            1
        ] and [_to_int_item(m) for m in mis[1].download_geofence()] == fence
        report["ok"] = True
    except Exception as exc:
        report["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        for plugin in reversed(plugins):
            plugin.destroy()
        for system in systems.values():
            system.destroy()
        mavsdk.destroy()
        config.destroy()
    return report


def client_main(argv: list[str]) -> int:
    report = run_client(int(argv[0]))
    sys.stdout.write(json.dumps(report) + "\n")
    sys.stdout.flush()
    return 0 if report.get("ok") else 1


def test_mavsdk_uploads_and_downloads_fences_and_crossings_are_refused() -> None:
    gcs_port = free_udp_port()
    vehicles = _start_vehicles(gcs_port)
    try:
        assert vehicles.stdout is not None
        ready = json.loads(vehicles.stdout.readline() or "{}")
        assert ready.get("ready"), f"vehicle shell did not start: {vehicles.stderr}"
        client = subprocess.run(
            [sys.executable, __file__, str(gcs_port)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=CLIENT_TIMEOUT_S,
        )
    finally:
        vehicles.terminate()
        try:
            vehicles.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            vehicles.kill()
            vehicles.wait()
    lines = [ln for ln in client.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"client rc {client.returncode}, no report; stderr:\n{client.stderr[-3000:]}"
    report = json.loads(lines[-1])
    print(f"MAVSDK upload of 4 missions and 4 fences: {report.get('upload_all_s')} s wall")
    print(
        f"refusals seen by MAVSDK: {report.get('crossing_mission_error')!r}, "
        f"{report.get('crossing_fence_error')!r}"
    )
    assert report["ok"], f"client failed: {report.get('error')}\n{client.stderr[-3000:]}"
    assert all(report["fence_equal"].values()), report
    assert all(report["mission_equal"].values()), report
    assert report["crossing_mission_error"], "a mission through the fence was accepted"
    assert report["crossing_fence_error"], "a fence across the stored mission was accepted"
    assert report["leader1_kept"]


if __name__ == "__main__":
    sys.exit(client_main(sys.argv[1:]))
