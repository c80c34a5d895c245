"""The UDP vehicle shell driven by the real MAVSDK 4.1 Python binding (ctypes, no server).

Three processes: pytest starts the vehicle shell (`python -m vehicle.udp_link`, 3 leaders and
1 follower) and the MAVSDK ground-station client (this file run as a script), both with
subprocess. The client runs in its own process so that a crash of MAVSDK's native library at
exit would show as its exit code instead of killing pytest; it prints one JSON object with
what it saw, and the test asserts on it.

Client sequence (one Mavsdk instance, one `udpin://` connection for the whole fleet):
wait for the 4 systems by their heartbeats; per vehicle upload the mission built with
`fleet_wire.mission_items` (mission_raw), download it and compare; arm; take off; start every
mission at one common time of the fleet clock (CMD_START_MISSION_AT through mavlink_direct,
the clock read from the vehicles' time_boot_ms); watch position, flight mode, armed and
mission progress; land; wait for the disarms. Teardown is deterministic: subscriptions,
then plugins, then systems, then the Mavsdk instance.
"""

from __future__ import annotations

import itertools
import json
import math
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # when run as the client script
    sys.path.insert(0, str(REPO))

from fleet_wire.mavlink import (  # noqa: E402
    CMD_START_MISSION_AT,
    GeodeticHome,
    encode_start_at,
    geodetic_to_enu,
)
from fleet_wire.mission_items import (  # noqa: E402
    FormationSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_follower_mission,
    encode_leader_mission,
)

pytestmark = pytest.mark.e2e

HOME = GeodeticHome(47.397742, 8.545594, 488.0)  # vehicle.host.DEFAULT_HOME
LEADERS = (1, 2, 3)
FOLLOWER = 4
ALPHAS = (0.5, 0.25, 0.25)
ALTITUDE_M = 10.0
LEADER_START_ENU_M = ((0.0, 0.0), (8.0, 0.0), (4.0, 6.0))
# Mission (s of mission time): 6 m east in 8 s, then 4 m north in 6 s; about 20 s of flight
# with take-off and landing.
SHIFTS_M = ((0.0, 0.0, 0.0), (6.0, 0.0, 8.0), (6.0, 4.0, 14.0))
SPEED = 2.0  # sim seconds per wall second in the vehicle shell
CLIENT_TIMEOUT_S = 150.0  # wall time for the whole client run
FOLLOWER_TOLERANCE_M = 0.35
# MAVSDK FlightMode values (mavsdk.plugins.telemetry.FlightMode); on the ground the vehicles
# show Hold (AUTO.LOITER with MAV_STATE_STANDBY), as PX4 does
TAKEOFF, HOLD, MISSION, LAND = 2, 3, 4, 6
FIX_3D = 3  # mavsdk.plugins.telemetry.FixType.FIX_3D


def leader_waypoints(k: int) -> list[TimedWaypointSpec]:
    x0, y0 = LEADER_START_ENU_M[k]
    return [TimedWaypointSpec(t, (x0 + dx, y0 + dy, ALTITUDE_M)) for dx, dy, t in SHIFTS_M]


def follower_start() -> tuple[float, float]:
    x = sum(a * p[0] for a, p in zip(ALPHAS, LEADER_START_ENU_M, strict=True))
    y = sum(a * p[1] for a, p in zip(ALPHAS, LEADER_START_ENU_M, strict=True))
    return (x, y)


def mission_items() -> dict[int, list[MissionItemInt]]:
    out = {s: encode_leader_mission(leader_waypoints(k)) for k, s in enumerate(LEADERS)}
    out[FOLLOWER] = encode_follower_mission(FormationSpec(LEADERS, ALPHAS))
    return out


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the MAVSDK client (run as a script) ---------------------------------------------------


class ClientError(RuntimeError):
    pass


class Watch:
    """Telemetry collected from MAVSDK's callbacks (its threads), read by the main thread."""

    def __init__(self) -> None:
        self.lock = threading.Condition()
        self.modes: dict[int, list[int]] = {}
        self.armed: dict[int, list[bool]] = {}
        self.positions: dict[int, list[tuple[float, float, float, float]]] = {}
        self.progress: dict[int, list[tuple[int, int]]] = {}
        self.clock_s: dict[int, float] = {}

    def add(self, table: dict[int, list[Any]], sysid: int, value: Any, dedup: bool) -> None:
        with self.lock:
            series = table.setdefault(sysid, [])
            if not dedup or not series or series[-1] != value:
                series.append(value)
            self.lock.notify_all()

    def wait(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        with self.lock:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0:
                    raise ClientError(f"timed out after {timeout_s:g} s waiting for {what}")
                self.lock.wait(left)

    def last(self, table: dict[int, list[Any]], sysid: int) -> Any:
        series = table.get(sysid)
        return series[-1] if series else None


def run_client(port: int) -> dict[str, Any]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
    from mavsdk.plugins.telemetry import Telemetry

    report: dict[str, Any] = {"ok": False}
    sysids = (*LEADERS, FOLLOWER)
    watch = Watch()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    systems: dict[int, Any] = {}
    plugins: list[Any] = []
    subscriptions: list[tuple[Any, Callable[[Any], None], Any]] = []
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        found = threading.Event()
        new_system = mavsdk.subscribe_on_new_system(lambda _ud: found.set())
        t_wait = time.monotonic()
        while True:
            raw = mavsdk.get_systems()
            by_id = {}
            for system in raw:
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
            found.wait(0.5)  # woken by a new system (its first heartbeat)
            found.clear()
        mavsdk.unsubscribe_on_new_system(new_system)
        report["discovery_s"] = time.monotonic() - t_wait

        tel: dict[int, Any] = {}
        act: dict[int, Any] = {}
        mis: dict[int, Any] = {}
        direct: dict[int, Any] = {}
        for sid, system in systems.items():
            tel[sid] = Telemetry(system)
            act[sid] = Action(system)
            mis[sid] = MissionRaw(system)
            direct[sid] = MavlinkDirect(system)
            plugins += [tel[sid], act[sid], mis[sid], direct[sid]]

            def on_mode(mode: Any, sid: int = sid) -> None:
                watch.add(watch.modes, sid, int(mode), True)

            def on_armed(armed: Any, sid: int = sid) -> None:
                watch.add(watch.armed, sid, bool(armed), True)

            def on_position(p: Any, sid: int = sid) -> None:
                enu = geodetic_to_enu(HOME, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
                watch.add(watch.positions, sid, (time.monotonic(), *enu), False)

            def on_progress(p: Any, sid: int = sid) -> None:
                watch.add(watch.progress, sid, (int(p.current), int(p.total)), True)

            def on_clock(m: Any, sid: int = sid) -> None:
                with watch.lock:
                    watch.clock_s[sid] = json.loads(m.fields_json)["time_boot_ms"] / 1000.0

            for plugin, subscribe, unsubscribe, callback in (
                (
                    tel[sid],
                    tel[sid].subscribe_flight_mode,
                    tel[sid].unsubscribe_flight_mode,
                    on_mode,
                ),
                (tel[sid], tel[sid].subscribe_armed, tel[sid].unsubscribe_armed, on_armed),
                (tel[sid], tel[sid].subscribe_position, tel[sid].unsubscribe_position, on_position),
                (
                    mis[sid],
                    mis[sid].subscribe_mission_progress,
                    mis[sid].unsubscribe_mission_progress,
                    on_progress,
                ),
            ):
                handle = subscribe(lambda data, _ud, cb=callback: cb(data))
                subscriptions.append((plugin, unsubscribe, handle))
            handle = direct[sid].subscribe_message("ATTITUDE", lambda m, _ud, cb=on_clock: cb(m))
            subscriptions.append((direct[sid], direct[sid].unsubscribe_message, handle))

        # Missions: upload, download, compare.
        items = mission_items()
        t0 = time.monotonic()
        for sid in sysids:
            mis[sid].upload_mission(
                [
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
                    for it in items[sid]
                ]
            )
        report["upload_all_s"] = time.monotonic() - t0
        downloaded: dict[str, bool] = {}
        for sid in sysids:
            got = [
                MissionItemInt(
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
                for m in mis[sid].download_mission()
            ]
            downloaded[str(sid)] = got == items[sid]
            if got != items[sid]:
                report.setdefault("download_diff", {})[str(sid)] = [str(g) for g in got]
        report["download_equal"] = downloaded

        watch.wait(  # both callbacks heard (they may come in either order), before arming
            "flight mode Hold and disarmed from every vehicle",
            lambda: all(
                watch.last(watch.modes, s) == HOLD and watch.last(watch.armed, s) is False
                for s in sysids
            ),
            10.0,
        )
        # What MAVSDK's health and pre-take-off checks read: GPS_RAW_INT, BATTERY_STATUS and
        # SYS_STATUS (streamed at 1 Hz and 0.5 Hz: wait for a first one)
        preflight: dict[str, Any] = {}
        deadline = time.monotonic() + 10.0
        for sid in sysids:
            while True:
                gps, battery, health = tel[sid].gps_info(), tel[sid].battery(), tel[sid].health()
                if (int(gps.fix_type) == FIX_3D and battery.remaining_percent > 0) or (
                    time.monotonic() > deadline
                ):
                    break
                time.sleep(0.1)
            preflight[str(sid)] = {
                "fix_type": int(gps.fix_type),
                "satellites": int(gps.num_satellites),
                "battery_percent": float(battery.remaining_percent),
                "battery_v": float(battery.voltage_v),
                "global_position_ok": bool(health.is_global_position_ok),
                "home_position_ok": bool(health.is_home_position_ok),
                "armable": bool(health.is_armable),
            }
        report["preflight"] = preflight
        for sid in sysids:
            act[sid].arm()
        watch.wait("armed", lambda: all(watch.last(watch.armed, s) for s in sysids), 10.0)
        for sid in sysids:
            act[sid].takeoff()
        watch.wait(  # (Hold again: the vehicles showed Hold on the ground too)
            "Hold after take-off",
            lambda: all(
                TAKEOFF in watch.modes[s] and watch.last(watch.modes, s) == HOLD for s in sysids
            ),
            40.0,
        )
        report["altitude_after_takeoff_m"] = {
            str(s): watch.last(watch.positions, s)[3] for s in sysids
        }

        # Common start on the fleet clock, read from the vehicles' ATTITUDE.time_boot_ms.
        watch.wait("the fleet clock", lambda: len(watch.clock_s) == len(sysids), 10.0)
        with watch.lock:
            now_s = max(watch.clock_s.values())
        start_at_s = now_s + 2.0 * SPEED
        p1, p2, p3 = encode_start_at(start_at_s)
        acks: dict[str, int] = {}
        for sid in sysids:
            fields = {
                "target_system": sid,
                "target_component": 1,
                "command": CMD_START_MISSION_AT,
                "confirmation": 0,
                "param1": p1,
                "param2": p2,
                "param3": p3,
                "param4": 0.0,
                "param5": 0.0,
                "param6": 0.0,
                "param7": 0.0,
            }
            ack = direct[sid].send_command(
                MavlinkMessage("COMMAND_LONG", 0, 0, sid, 1, json.dumps(fields))
            )
            acks[str(sid)] = int(json.loads(ack.fields_json)["result"])
        report["start_at_acks"] = acks
        report["start_at_s"] = start_at_s
        watch.wait(
            "Mission mode",
            lambda: all(MISSION in watch.modes.get(s, []) for s in sysids),
            10.0,
        )
        mission_wall_s = (start_at_s - now_s + SHIFTS_M[-1][2]) / SPEED
        watch.wait(
            "Hold after the mission",
            lambda: all(watch.modes[s][-1] == HOLD and MISSION in watch.modes[s] for s in sysids),
            mission_wall_s + 20.0,
        )
        report["final_positions_enu_m"] = {
            str(s): watch.last(watch.positions, s)[1:] for s in sysids
        }
        report["mission_progress"] = {str(s): watch.progress.get(s, []) for s in sysids}
        for sid in sysids:
            act[sid].land()
        # armed and flight mode come from one HEARTBEAT but through two MAVSDK callbacks,
        # which may run in either order: wait for both
        watch.wait(
            "disarmed and Hold after landing",
            lambda: all(
                watch.armed[s][-1] is False
                and LAND in watch.modes[s]
                and watch.last(watch.modes, s) == HOLD
                for s in sysids
            ),
            40.0,
        )
        with watch.lock:
            report["modes"] = {str(s): watch.modes[s] for s in sysids}
            report["armed"] = {str(s): watch.armed[s] for s in sysids}
            report["positions"] = {str(s): watch.positions[s] for s in sysids}
        report["ok"] = True
    except Exception as exc:  # reported to the test, which fails with it
        report["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        # Deterministic teardown: subscriptions, plugins, systems, then the instance.
        t_down = time.monotonic()
        for _plugin, unsubscribe, handle in reversed(subscriptions):
            unsubscribe(handle)
        for plugin in reversed(plugins):
            plugin.destroy()
        for system in systems.values():
            system.destroy()
        mavsdk.destroy()
        config.destroy()
        report["teardown_s"] = time.monotonic() - t_down
    return report


def client_main(argv: list[str]) -> int:
    port = int(argv[0])
    report = run_client(port)
    sys.stdout.write(json.dumps(report) + "\n")
    sys.stdout.flush()
    return 0 if report.get("ok") else 1


# --- the test ------------------------------------------------------------------------------


def _start_vehicles(gcs_port: int) -> subprocess.Popen[str]:
    fx, fy = follower_start()
    positions = [f"{x},{y}" for x, y in LEADER_START_ENU_M] + [f"{fx},{fy}"]
    args = [sys.executable, "-m", "vehicle.udp_link", "--count", "4", "--gcs-port", str(gcs_port)]
    args += ["--speed", str(SPEED), "--leaders", ",".join(map(str, LEADERS))]
    for p in positions:
        args += ["--position", p]
    return subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _interpolate(series: list[list[float]], t: float) -> list[float] | None:
    for a, b in itertools.pairwise(series):
        if a[0] <= t <= b[0]:
            w = 0.0 if b[0] == a[0] else (t - a[0]) / (b[0] - a[0])
            return [a[j] + w * (b[j] - a[j]) for j in range(1, 4)]
    return None


def test_mavsdk_flies_three_leaders_and_a_follower() -> None:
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
            shell_rc = vehicles.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            vehicles.kill()
            shell_rc = vehicles.wait()
    lines = [ln for ln in client.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"client rc {client.returncode}, no report; stderr:\n{client.stderr[-3000:]}"
    report = json.loads(lines[-1])
    print(f"MAVSDK upload of 4 missions: {report.get('upload_all_s', math.nan):.3f} s wall")
    print(
        f"discovery {report.get('discovery_s', math.nan):.2f} s, teardown "
        f"{report.get('teardown_s', math.nan):.3f} s, client rc {client.returncode}"
    )
    assert report["ok"], f"client failed: {report.get('error')}\n{client.stderr[-3000:]}"
    assert client.returncode == 0, f"client exited {client.returncode}: {client.stderr[-3000:]}"
    assert shell_rc == 0
    sysids = (*LEADERS, FOLLOWER)
    print(f"MAVSDK before arming (vehicle 1): {report['preflight']['1']}")
    assert all(report["download_equal"].values()), report.get("download_diff")
    assert set(report["start_at_acks"].values()) == {0}  # MAV_RESULT_ACCEPTED
    for s in sysids:
        assert report["armed"][str(s)] == [False, True, False]
        assert report["modes"][str(s)] == [HOLD, TAKEOFF, HOLD, MISSION, HOLD, LAND, HOLD]
        pre = report["preflight"][str(s)]
        assert (pre["fix_type"], pre["satellites"]) == (FIX_3D, 12), pre
        assert pre["battery_percent"] > 90.0 and 15.0 < pre["battery_v"] < 17.0, pre
        assert pre["global_position_ok"] and pre["home_position_ok"], pre
        assert abs(report["altitude_after_takeoff_m"][str(s)] - ALTITUDE_M) < 0.6
    for k, s in enumerate(LEADERS):
        final = leader_waypoints(k)[-1].position_enu_m
        assert math.dist(report["final_positions_enu_m"][str(s)], final) < 0.5
    # The follower is the alpha combination of the leaders (positions interpolated in time).
    pos = report["positions"]
    worst_m, samples = 0.0, 0
    for sample in pos[str(FOLLOWER)]:
        if sample[3] < ALTITUDE_M - 0.5:
            continue  # take-off and landing are each vehicle's own
        interpolated = [_interpolate(pos[str(s)], sample[0]) for s in LEADERS]
        leaders = [p for p in interpolated if p is not None]
        if len(leaders) != len(interpolated):
            continue
        combo = [sum(a * p[j] for a, p in zip(ALPHAS, leaders, strict=True)) for j in range(3)]
        worst_m = max(worst_m, math.dist(combo, sample[1:]))
        samples += 1
    print(f"follower vs alpha combination: worst {worst_m:.3f} m over {samples} samples")
    assert samples > 50
    assert worst_m < FOLLOWER_TOLERANCE_M


if __name__ == "__main__":
    sys.exit(client_main(sys.argv[1:]))
