"""The vehicle's receive paths never crash: invalid input is dropped or refused, and counted.

Findings reproduced here (issue 10), each test failing before the fix:
- a POSITION_TARGET_LOCAL_NED with NaN fields from a leader's sysid, delivered to a follower's
  host, raised "non-finite setpoint" in `flight_core.advance` and every hosted UAV was lost;
- GET_MESSAGE_INTERVAL with a message id beyond uint16 raised `struct.error` out of
  `VehicleHost.receive`; NaN yaw in a leader setpoint raised "math domain error";
- every other class of ground-station input (garbage bytes, MAVLink 1, bad CRC, unknown ids,
  trimmed payloads, NaN/inf/out-of-range fields) gets the protocol's error answer and a count.

`fuzz_vehicle_host(n_inputs, seed)` is the plain (no hypothesis) fuzz campaign over the same
inputs, deterministic from its seed; the hypothesis test drives the same generators.
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct
from collections.abc import Callable, Iterator, Mapping

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    MavlinkCodec,
    MavlinkMessage,
    encode_start_at,
    mav,
)
from fleet_wire.mission_items import R_ACCEPTED, MissionItemInt
from tests.contract.hosts import LEADER_START_ENU_M, LEADERS, Formation
from vehicle.autopilot import FlightMode
from vehicle.host import VehicleHost
from vehicle.setpoint import Setpoint

pytestmark = pytest.mark.contract

NAN = math.nan
INF = math.inf
FOLLOWERS = (4, 5)
ALPHAS = {4: (0.5, 0.25, 0.25), 5: (0.2, 0.4, 0.4)}
ALTITUDE_M = 3.0  # low, so that the take-off is short
PERIOD_S = 0.02
FORMATION = Formation(ALPHAS, ALTITUDE_M, takeoff_altitude_m=ALTITUDE_M, period_s=PERIOD_S)
missions = FORMATION.missions


# --- a formation in flight, flown by a scripted ground station on bytes ---------------------


def make_host(*, remote_leader: int | None = None) -> VehicleHost:
    """3 leaders and 2 followers on one host (or without `remote_leader`, which then lives on
    another host and is heard only through `receive_peer`)."""
    return FORMATION.host(s for s in FORMATION.sysids if s != remote_leader)


class Gcs:
    """A ground station on bytes (245/190): one parser per vehicle, what came back by type."""

    def __init__(self, host: VehicleHost) -> None:
        self.host = host
        self.codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in host.sysids}
        self.inbox: dict[int, list[MavlinkMessage]] = {s: [] for s in host.sysids}
        self.heartbeats: dict[int, list[float]] = {s: [] for s in host.sysids}
        self.on_step: Callable[[], None] | None = None

    def take(self, output: Mapping[int, bytes]) -> None:
        for sysid, data in output.items():
            for m in self.parsers[sysid].decode(data):
                self.inbox[sysid].append(m)
                if m.get_type() == "HEARTBEAT":
                    self.heartbeats[sysid].append(self.host.t_s)

    def send_bytes(self, sysid: int, data: bytes) -> list[MavlinkMessage]:
        """Raw bytes to one vehicle; returns its decoded answers."""
        self.inbox[sysid].clear()
        self.take({sysid: self.host.receive(sysid, data, self.host.t_s)})
        return list(self.inbox[sysid])

    def send(self, sysid: int, message: MavlinkMessage) -> list[MavlinkMessage]:
        return self.send_bytes(sysid, self.codec.encode(message))

    def command(self, sysid: int, cmd: int, *params: float) -> int:
        p = [*params, *([NAN] * (7 - len(params)))]
        answers = self.send(sysid, mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        acks = [m for m in answers if m.get_type() == "COMMAND_ACK"]
        assert acks, f"no COMMAND_ACK from {sysid} for command {cmd}"
        return int(acks[-1].result)

    def step(self) -> None:
        host = self.host
        self.take(host.step(host.t_s + host.period_s))
        if self.on_step is not None:
            self.on_step()
        if round(host.t_s / host.period_s) % 50 == 0:  # the ground station's 1 Hz heartbeat
            heartbeat = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
            for sysid in host.sysids:
                self.take({sysid: host.receive(sysid, self.codec.encode(heartbeat), host.t_s)})

    def upload(self, sysid: int, items: list[MissionItemInt]) -> tuple[int, list[str]]:
        """The mission protocol as MAVSDK runs it: (MISSION_ACK result, STATUSTEXTs seen)."""
        texts: list[str] = []
        pending = self.send(sysid, mav.MAVLink_mission_count_message(sysid, 1, len(items), 0))
        for _ in range(10 * len(items) + 10):
            texts += [str(m.text) for m in pending if m.get_type() == "STATUSTEXT"]
            acks = [int(m.type) for m in pending if m.get_type() == "MISSION_ACK"]
            if acks:
                return acks[-1], texts
            requests = [m for m in pending if m.get_type() == "MISSION_REQUEST_INT"]
            pending = []
            for m in requests:
                pending += self.send(sysid, items[int(m.seq)].to_message(sysid, 1))
        raise AssertionError(f"no MISSION_ACK from {sysid}")

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s / self.host.period_s)):
            self.step()

    def run_until(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        end = self.host.t_s + timeout_s
        while not predicate():
            assert self.host.t_s < end, f"timed out waiting for {what}"
            self.step()


def fly_formation(host: VehicleHost, gcs: Gcs) -> None:
    """Upload, arm, take off and start every hosted vehicle; returns 1 s into the mission."""
    gcs.step()
    items = missions()
    for sysid in host.sysids:
        assert gcs.upload(sysid, items[sysid])[0] == R_ACCEPTED
        assert gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    gcs.run_until(
        "every vehicle in HOLD",
        lambda: all(host.autopilot(s).mode is FlightMode.HOLD for s in host.sysids),
        timeout_s=10.0,
    )
    start_at_s = host.t_s + 0.5
    for sysid in host.sysids:
        result = gcs.command(sysid, CMD_START_MISSION_AT, *encode_start_at(start_at_s))
        assert result == mav.MAV_RESULT_ACCEPTED
    gcs.run_until("the mission clock", lambda: host.t_s >= start_at_s + 1.0, timeout_s=5.0)
    assert all(host.autopilot(s).mode is FlightMode.MISSION for s in host.sysids)


def position_target(
    sender: int,
    ned_m: tuple[float, float, float] = (0.0, 0.0, -ALTITUDE_M),
    v_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    a_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
) -> bytes:
    """One POSITION_TARGET_LOCAL_NED frame from `sender`, position, velocity, acceleration and
    yaw set (what a leader broadcasts)."""
    return MavlinkCodec(sender, 1).encode(
        mav.MAVLink_position_target_local_ned_message(
            0,
            mav.MAV_FRAME_LOCAL_NED,
            mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            *ned_m,
            *v_ned_mps,
            *a_ned_mps2,
            yaw_rad,
            0.0,
        )
    )


def _finite_setpoint(sp: Setpoint) -> bool:
    values = (*sp.position_enu_m, *sp.velocity_enu_m_s, *sp.accel_enu_m_s2, sp.yaw_rad)
    return all(math.isfinite(v) for v in values)


# --- finding 1: a NaN leader setpoint ---------------------------------------------------------


BAD_SETPOINTS = {
    "NaN everywhere": ((NAN, NAN, NAN), (NAN, NAN, NAN), (NAN, NAN, NAN), NAN),
    "NaN position": ((NAN, 0.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
    "inf velocity": ((0.0, 0.0, -3.0), (INF, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
    "NaN yaw": ((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), NAN),
    "1000 km away": ((1e6, 0.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
    "100 m/s": ((0.0, 0.0, -3.0), (100.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
    "climbing 20 m/s": ((0.0, 0.0, -3.0), (0.0, 0.0, -20.0), (0.0, 0.0, 0.0), 0.0),
    "50 m/s^2": ((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), (0.0, 50.0, 0.0), 0.0),
    "float32 max": ((3.4e38, 3.4e38, 3.4e38), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
}


def test_a_leader_setpoint_is_decoded_once_for_all_its_followers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Issue 15: a leader's POSITION_TARGET_LOCAL_NED is decoded once per host
    (`PeerSetpoint.of`), and every follower keeps the same setpoint, stamped when heard."""
    from vehicle import endpoint as endpoint_module

    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    calls: list[int] = []
    decode = endpoint_module.PeerSetpoint.of

    def counted(message: object, t_s: float) -> object:
        calls.append(1)
        return decode(message, t_s)

    monkeypatch.setattr(endpoint_module.PeerSetpoint, "of", staticmethod(counted))
    p, v, a = (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (0.0, 0.1, 0.0)
    host.receive_peer("another host", position_target(1, p, v, a, 0.0), host.t_s)
    assert len(calls) == 1 and len(FOLLOWERS) > 1
    heard = [host.endpoint(f).leader_setpoints[1] for f in FOLLOWERS]
    assert all(sp is heard[0] for sp in heard)
    assert heard[0].t_s == host.t_s
    assert heard[0].position_enu_m == pytest.approx((2.0, 1.0, 3.0))  # NED -> ENU
    assert heard[0].velocity_enu_m_s == pytest.approx((0.0, 0.5, 0.0))


def test_nan_leader_setpoint_is_dropped_and_the_formation_flies_on() -> None:
    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    for k, (name, (p, v, a, yaw)) in enumerate(BAD_SETPOINTS.items()):
        # the leader's sysid, as a bus would carry it (another host, or a stranger's frame)
        host.receive_peer(f"attacker {k}", position_target(1, p, v, a, yaw), host.t_s)
        for f in FOLLOWERS:
            sp = host.endpoint(f).leader_setpoints[1]
            assert _finite_setpoint(sp), name
            assert abs(sp.position_enu_m[2] - ALTITUDE_M) < 0.5, name  # the last valid one
        gcs.run(0.1)  # raised "non-finite setpoint" in flight_core.advance before the fix
    counts = host.rejected_inputs
    nan_cases = sum(1 for name in BAD_SETPOINTS if "NaN" in name or "inf" in name)
    assert counts["peer_setpoint_non_finite"] == nan_cases * len(FOLLOWERS)
    assert counts["peer_setpoint_out_of_range"] == (len(BAD_SETPOINTS) - nan_cases) * len(FOLLOWERS)
    gcs.run(1.0)
    assert all(host.autopilot(s).mode is FlightMode.MISSION for s in host.sysids)
    assert "non_finite_setpoint" not in counts


def test_only_invalid_setpoints_from_a_leader_start_the_leader_loss_failsafe() -> None:
    # Leader 3 lives on another host; all it sends from now on is NaN: the followers keep the
    # last valid setpoint, which ages, and the existing 1 s leader-loss failsafe lands them.
    host = make_host(remote_leader=3)
    gcs = Gcs(host)
    remote = MavlinkCodec(3, 1)
    leader3_nan = False

    def leader3_broadcast() -> None:
        if round(host.t_s / PERIOD_S) % 5:
            return  # 10 Hz, as a leader streams it
        x0, y0 = LEADER_START_ENU_M[2]
        z = NAN if leader3_nan else -min(ALTITUDE_M, host.t_s)
        message = mav.MAVLink_position_target_local_ned_message(
            0, mav.MAV_FRAME_LOCAL_NED, 0x800, y0, x0, z, 0, 0, 0, 0, 0, 0, 0, 0
        )
        host.receive_peer("leader 3", remote.encode(message), host.t_s)

    gcs.on_step = leader3_broadcast
    gcs.step()
    items = missions()
    for sysid in host.sysids:
        assert gcs.upload(sysid, items[sysid])[0] == R_ACCEPTED
        assert gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
        assert gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    gcs.run_until(
        "every vehicle in HOLD",
        lambda: all(host.autopilot(s).mode is FlightMode.HOLD for s in host.sysids),
        timeout_s=10.0,
    )
    for f in FOLLOWERS:
        assert gcs.command(f, mav.MAV_CMD_MISSION_START, 0.0) == mav.MAV_RESULT_ACCEPTED
    gcs.run(0.5)
    assert all(host.autopilot(f).mode is FlightMode.MISSION for f in FOLLOWERS)
    leader3_nan = True
    t_nan_s = host.t_s
    gcs.run_until(
        "the followers' leader-loss failsafe",
        lambda: all(host.autopilot(f).mode is FlightMode.FAILSAFE for f in FOLLOWERS),
        timeout_s=2.0,
    )
    assert host.t_s - t_nan_s >= 0.9  # the timeout of the last valid setpoint, not at once
    assert host.rejected_inputs["peer_setpoint_non_finite"] > 0
    gcs.run(0.5)  # and the host goes on stepping


def test_a_vehicle_whose_guidance_fails_is_put_in_failsafe_alone() -> None:
    # Defence in depth: the host never lets a non-finite setpoint reach flight_core.advance.
    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    broken, crashing = host.autopilot(4), host.autopilot(2)
    real_update, real_crash = broken.update, crashing.update

    def nan_update(*args: object, **kwargs: object) -> Setpoint | None:
        sp = real_update(*args, **kwargs)  # type: ignore[arg-type]
        if broken.mode is FlightMode.MISSION and sp is not None:
            return Setpoint(sp.t_s, (NAN, 0.0, 0.0))
        return sp

    def raising_update(*args: object, **kwargs: object) -> Setpoint | None:
        if crashing.mode is FlightMode.MISSION:
            raise ZeroDivisionError("a bug in one vehicle's guidance")
        return real_crash(*args, **kwargs)  # type: ignore[arg-type]

    broken.update = nan_update  # type: ignore[method-assign]
    crashing.update = raising_update  # type: ignore[method-assign]
    heartbeats_before = {s: len(gcs.heartbeats[s]) for s in host.sysids}
    gcs.run(2.0)
    assert broken.mode is FlightMode.FAILSAFE
    assert crashing.mode is FlightMode.FAILSAFE
    counts = host.rejected_inputs
    assert counts["non_finite_setpoint"] == 1
    assert counts["vehicle_fault"] == 1
    for s in (1, 3, 5):
        assert host.autopilot(s).mode is FlightMode.MISSION
    for s in host.sysids:  # every vehicle still talks
        assert len(gcs.heartbeats[s]) >= heartbeats_before[s] + 2
        assert all(math.isfinite(c) for c in host.position_enu_m(s))


# --- finding 2: every input from a ground station ---------------------------------------------


def _command_long(sysid: int, cmd: int, *params: float) -> MavlinkMessage:
    p = [*params, *([NAN] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p)


def _ack(answers: list[MavlinkMessage]) -> int:
    acks = [m for m in answers if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, [m.get_type() for m in answers]
    return int(acks[0].result)


DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
ACCEPTED = mav.MAV_RESULT_ACCEPTED
REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
C = mav

COMMAND_CASES: dict[str, tuple[int, tuple[float, ...], set[int]]] = {
    "arm NaN": (C.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,), {DENIED}),
    "arm inf": (C.MAV_CMD_COMPONENT_ARM_DISARM, (INF, 21196.0), {DENIED}),
    "arm 2": (C.MAV_CMD_COMPONENT_ARM_DISARM, (2.0,), {DENIED}),
    "takeoff inf altitude": (C.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (INF,), {DENIED}),
    "takeoff -inf altitude": (C.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (-INF,), {DENIED}),
    "takeoff below home": (C.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (-1e38,), {DENIED}),
    # NaN is MAVLink's "use the default" (MIS_TAKEOFF_ALT); in flight, refused for the mode
    "takeoff NaN altitude": (C.MAV_CMD_NAV_TAKEOFF, (NAN,) * 7, {REJECTED}),
    "takeoff 1e38 m AMSL": (C.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (1e38,), {REJECTED}),
    "mission start at item NaN": (C.MAV_CMD_MISSION_START, (INF,), {DENIED}),
    "start at NaN": (CMD_START_MISSION_AT, (NAN, NAN, NAN), {DENIED}),
    "start at inf": (CMD_START_MISSION_AT, (INF, 0.0, 0.0), {DENIED}),
    "start at -1": (CMD_START_MISSION_AT, (-1.0, 0.0, 0.0), {DENIED}),
    "start at fraction 2": (CMD_START_MISSION_AT, (0.0, 0.0, 2.0), {DENIED}),
    "set mode NaN": (C.MAV_CMD_DO_SET_MODE, (NAN, NAN, NAN), {DENIED}),
    "set mode not custom": (C.MAV_CMD_DO_SET_MODE, (0.0, 4.0, 4.0), {DENIED}),
    "set mode main 99": (C.MAV_CMD_DO_SET_MODE, (1.0, 99.0, 0.0), {DENIED}),
    "set mode sub 1e38": (C.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 1e38), {DENIED}),
    "set mode main -inf": (C.MAV_CMD_DO_SET_MODE, (1.0, -INF, 0.0), {DENIED}),
    "interval NaN id": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1e5), {DENIED}),
    "interval unknown id": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (12345.0, 1e5), {DENIED}),
    "interval id 1e38": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (1e38, 1e5), {DENIED}),
    "interval id 33.5": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.5, 1e5), {DENIED}),
    "interval NaN": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, NAN), {DENIED}),
    "interval -2": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, -2.0), {DENIED}),
    "interval inf": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, INF), {DENIED}),
    "interval 1e30 us": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, 1e30), {DENIED}),
    "interval 1e-30 us": (C.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, 1e-30), {DENIED}),
    "get interval id 1e38": (C.MAV_CMD_GET_MESSAGE_INTERVAL, (1e38,), {DENIED}),
    "get interval id 70000": (C.MAV_CMD_GET_MESSAGE_INTERVAL, (70000.0,), {DENIED}),
    "get interval id -5": (C.MAV_CMD_GET_MESSAGE_INTERVAL, (-5.0,), {DENIED}),
    "get interval id NaN": (C.MAV_CMD_GET_MESSAGE_INTERVAL, (NAN,), {DENIED}),
    "request message unknown": (C.MAV_CMD_REQUEST_MESSAGE, (54321.0,), {DENIED}),
    "request message NaN": (C.MAV_CMD_REQUEST_MESSAGE, (NAN,), {DENIED}),
    "request message 1e38": (C.MAV_CMD_REQUEST_MESSAGE, (1e38,), {DENIED}),
    "request message -inf": (C.MAV_CMD_REQUEST_MESSAGE, (-INF,), {DENIED}),
    "unknown command": (65000, (1.0, 2.0), {UNSUPPORTED}),
    "reboot": (C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1.0,), {UNSUPPORTED}),
    "NaN land": (C.MAV_CMD_NAV_LAND, (NAN,) * 7, {ACCEPTED}),  # NaN: land where it is
}


@pytest.mark.parametrize("via_command_int", [False, True])
def test_invalid_commands_are_answered_and_counted(via_command_int: bool) -> None:
    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    denied = unsupported = 0
    for name, (cmd, params, expected) in COMMAND_CASES.items():
        sysid = 5 if cmd == C.MAV_CMD_NAV_LAND else 4
        if via_command_int:
            p = [*params, *([NAN] * (7 - len(params)))]
            x = int(p[4]) if math.isfinite(p[4]) and abs(p[4]) < 2**31 else 0
            y = int(p[5]) if math.isfinite(p[5]) and abs(p[5]) < 2**31 else 0
            frame = mav.MAV_FRAME_GLOBAL
            message = mav.MAVLink_command_int_message(
                sysid, 1, frame, cmd, 0, 0, p[0], p[1], p[2], p[3], x, y, p[6]
            )
            if name == "takeoff 1e38 m AMSL":
                continue  # (COMMAND_INT keeps x, y as integers; the z case is the same)
        else:
            message = _command_long(sysid, cmd, *params)
        result = _ack(gcs.send(sysid, message))
        assert result in expected, (name, result)
        denied += result == DENIED
        unsupported += result == UNSUPPORTED
        gcs.step()
    counts = host.rejected_inputs
    assert counts.get("command_denied", 0) == denied
    assert counts.get("command_unsupported", 0) == unsupported
    assert "handler_error" not in counts
    assert host.autopilot(5).mode is FlightMode.LAND  # the NaN LAND was honoured
    gcs.run(0.5)
    for s in (1, 2, 3, 4):
        assert host.autopilot(s).mode is FlightMode.MISSION


def test_invalid_mission_and_parameter_messages_are_refused_and_counted() -> None:
    host = make_host()
    gcs = Gcs(host)
    gcs.step()
    # MISSION_COUNT far beyond the limit: MAV_MISSION_NO_SPACE
    answers = gcs.send(1, mav.MAVLink_mission_count_message(1, 1, 65535, 0))
    assert [int(m.type) for m in answers if m.get_type() == "MISSION_ACK"] == [
        mav.MAV_MISSION_NO_SPACE
    ]
    # absurd coordinates: refused with the field's MAV_MISSION_RESULT, previous mission kept
    good = missions()[1]
    assert gcs.upload(1, good)[0] == R_ACCEPTED
    bad_items = [
        (0, {"x": 2**31 - 1}, mav.MAV_MISSION_INVALID_PARAM5_X),
        (1, {"y": -(2**31)}, mav.MAV_MISSION_INVALID_PARAM6_Y),
        (2, {"z": -3e38}, mav.MAV_MISSION_INVALID_PARAM7),
        (1, {"z": NAN}, mav.MAV_MISSION_INVALID_PARAM7),
        (1, {"param1": NAN}, mav.MAV_MISSION_INVALID_PARAM1),
        (2, {"param1": INF}, mav.MAV_MISSION_INVALID_PARAM1),
        (0, {"param2": NAN}, mav.MAV_MISSION_INVALID_PARAM2),
        (0, {"frame": 200}, mav.MAV_MISSION_UNSUPPORTED_FRAME),
        (0, {"command": 65535}, mav.MAV_MISSION_UNSUPPORTED),
    ]
    for seq, change, expected in bad_items:
        items = list(good)
        items[seq] = dataclasses.replace(items[seq], **change)  # type: ignore[arg-type]
        result, texts = gcs.upload(1, items)
        assert result == expected, (change, result, texts)
        assert any("rejected" in t for t in texts), texts
        assert host.endpoint(1).mission_items == tuple(good)  # the previous mission kept
    # an item of another mission type mid-upload, a seq beyond the count
    gcs.send(1, mav.MAVLink_mission_count_message(1, 1, 3, 0))
    answers = gcs.send(1, good[0].to_message(1, 1))
    answers = gcs.send(1, mav.MAVLink_mission_item_int_message(1, 1, 7, 1, 16, 0, 1, *[0] * 7, 0))
    assert [int(m.type) for m in answers if m.get_type() == "MISSION_ACK"] == [
        mav.MAV_MISSION_INVALID_SEQUENCE
    ]
    # PARAM_SET NaN / inf / negative / unknown: the value is unchanged
    for value in (NAN, INF, -INF, -5.0, 0.0):
        message = mav.MAVLink_param_set_message(
            1, 1, b"MIS_TAKEOFF_ALT", value, mav.MAV_PARAM_TYPE_REAL32
        )
        values = [m for m in gcs.send(1, message) if m.get_type() == "PARAM_VALUE"]
        assert [float(m.param_value) for m in values] == [ALTITUDE_M]
    gcs.send(1, mav.MAVLink_param_set_message(1, 1, b"\xff\xfeNOPE", 1.0, 9))
    gcs.send(1, mav.MAVLink_param_request_read_message(1, 1, b"NOPE", -1))
    gcs.send(1, mav.MAVLink_param_request_read_message(1, 1, b"", 32767))
    counts = host.rejected_inputs
    assert counts["mission_rejected"] == 1 + len(bad_items) + 1
    assert counts["param_invalid"] == 5
    assert counts["param_unknown"] == 3
    assert "handler_error" not in counts


def _frame_v2(msgid: int, payload: bytes, *, crc_ok: bool = True, seq: int = 0) -> bytes:
    """A MAVLink 2 frame from the ground station with any payload (CRC over the real one)."""
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq,
        GCS_SYSTEM_ID,
        GCS_COMPONENT_ID,
        msgid & 0xFFFF,
        msgid >> 16,
    )
    crc = x25crc(header[1:] + payload)
    extra = _crc_extra(msgid)
    if extra is not None:
        crc.accumulate(bytes([extra]))
    value = crc.crc if crc_ok else crc.crc ^ 0x5A5A
    return header + payload + struct.pack("<H", value)


def _frame_v1(msgid: int, payload: bytes) -> bytes:
    """A MAVLink 1 frame (msgid < 256) with a correct CRC."""
    header = struct.pack("<BBBBBB", 0xFE, len(payload), 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID, msgid)
    crc = x25crc(header[1:] + payload)
    extra = _crc_extra(msgid)
    if extra is not None:
        crc.accumulate(bytes([extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _crc_extra(msgid: int) -> int | None:
    cls = mav.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def test_garbage_bytes_and_malformed_frames_are_dropped_and_counted() -> None:
    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    rng = random.Random(7)
    heartbeat = GCS_HEARTBEAT.pack(mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID))
    payload = heartbeat[10:-2]
    inputs = [
        bytes(rng.randrange(256) for _ in range(500)),
        b"\xfe\x00\x00\x00\x00\x00\x00\x00",  # the 8-byte MAVLink 1 frame of the issue
        b"\xfd" * 300,
        _frame_v2(0, payload, crc_ok=False),  # bad CRC
        _frame_v2(60000, b"\x01\x02\x03"),  # unknown message id
        _frame_v2(mav.MAVLINK_MSG_ID_COMMAND_LONG, b"\x00"),  # trimmed payload (zeros)
        _frame_v2(mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, b"\xff" * 80),  # over-long payload
        _frame_v1(0, payload[:9]),  # a MAVLink 1 heartbeat
        _frame_v1(mav.MAVLINK_MSG_ID_COMMAND_LONG, b"\x00" * 5),  # MAVLink 1, short
        heartbeat[:7],  # split: the rest comes next
        heartbeat[7:] + heartbeat + heartbeat[:3],  # merged
    ]
    for data in inputs:
        for sysid in host.sysids:
            host.receive(sysid, data, host.t_s)
        gcs.step()
    counts = host.rejected_inputs
    assert counts["bad_frame"] >= 3 * len(host.sysids)
    assert "handler_error" not in counts
    gcs.run(1.0)
    assert all(host.autopilot(s).mode is FlightMode.MISSION for s in host.sysids)


GCS_HEARTBEAT = mav.MAVLink_heartbeat_message(
    mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
)


def test_a_non_finite_receive_time_is_dropped() -> None:
    host = make_host()
    codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    assert host.receive(1, codec.encode(GCS_HEARTBEAT), NAN) == b""
    host.receive_peer("x", position_target(1), INF)
    assert host.rejected_inputs == {"bad_time": 2}
    assert host.gcs_heartbeats == 0


# --- fuzzing ---------------------------------------------------------------------------------

VEHICLE_MESSAGES = (
    "HEARTBEAT",
    "POSITION_TARGET_LOCAL_NED",
    "MISSION_CURRENT",
    "COMMAND_LONG",
    "COMMAND_INT",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_REQUEST_LIST",
    "MISSION_ACK",
    "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
    "PING",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
)
"""Every message type the vehicle handles (`VehicleEndpoint.handle`)."""

_FLOATS = (NAN, INF, -INF, 0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 3.4e38, -3.4e38, 1e-45, 1e5, 1e6)
_COMMANDS = (
    C.MAV_CMD_COMPONENT_ARM_DISARM,
    C.MAV_CMD_NAV_TAKEOFF,
    C.MAV_CMD_NAV_LAND,
    C.MAV_CMD_MISSION_START,
    CMD_START_MISSION_AT,
    C.MAV_CMD_DO_SET_MODE,
    C.MAV_CMD_SET_MESSAGE_INTERVAL,
    C.MAV_CMD_GET_MESSAGE_INTERVAL,
    C.MAV_CMD_REQUEST_MESSAGE,
    C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    C.MAV_CMD_NAV_WAYPOINT,
    0,
    65535,
)
_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _field_value(rng: random.Random, name: str, kind: str, sysid: int) -> float | int:
    """A value for one field: mostly meaningful for the vehicle, often extreme."""
    if name == "target_system" and rng.random() < 0.85:
        return rng.choice((0, sysid))
    if name == "target_component" and rng.random() < 0.85:
        return rng.choice((0, 1))
    if name == "command" and rng.random() < 0.85:
        return rng.choice(_COMMANDS)
    if name == "mission_type" and rng.random() < 0.8:
        return 0
    if name == "type_mask" and rng.random() < 0.7:  # a setpoint a follower would use
        return int(rng.choice((0, mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE, 0xC00)))
    if name in ("coordinate_frame", "frame") and rng.random() < 0.7:
        return int(rng.choice((mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_MISSION)))
    if name == "type" and rng.random() < 0.5:
        return int(mav.MAV_TYPE_GCS)
    if name in ("seq", "count", "param_index") and rng.random() < 0.7:
        return rng.randrange(0, 4)
    if kind in ("float", "double"):
        return rng.choice(_FLOATS) if rng.random() < 0.6 else rng.uniform(-1e4, 1e4)
    lo, hi = _INT_RANGES[kind]
    r = rng.random()
    if r < 0.3:
        return rng.choice((lo, hi, 0, 1))
    if r < 0.7:
        return min(hi, max(lo, rng.randrange(-2, 40)))
    return rng.randint(lo, hi)


def random_message(rng: random.Random, sysid: int) -> MavlinkMessage:
    """A message of a type the vehicle handles, every field drawn by `_field_value`."""
    name = rng.choice(VEHICLE_MESSAGES)
    cls = mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[object] = []
    for f in cls.fieldnames:
        kind, length = types[f], lengths.get(f, 0)
        if kind == "char":
            if f == "param_id" and rng.random() < 0.5:
                args.append(b"MIS_TAKEOFF_ALT")
            else:
                args.append(bytes(rng.randrange(256) for _ in range(rng.randrange(length + 1))))
        elif length:
            args.append([_field_value(rng, f, kind, sysid) for _ in range(length)])
        else:
            args.append(_field_value(rng, f, kind, sysid))
    return cls(*args)


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    """One mutation of a valid frame: flipped bytes, trimmed, extended, CRC recomputed or not,
    re-framed as MAVLink 1, or unchanged."""
    data = bytearray(frame)
    choice = rng.randrange(8)
    if choice == 0:  # flip bytes
        for _ in range(rng.randrange(1, 4)):
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
    elif choice == 1:  # truncate
        data = data[: rng.randrange(len(data))]
    elif choice == 2:  # extend
        data += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30)))
    elif choice in (3, 4) and len(data) > 12:  # change the payload, re-stamp length and CRC
        payload = bytearray(data[10:-2])
        if choice == 3 and payload:
            payload = payload[: rng.randrange(len(payload) + 1)]  # a trimmed payload
        else:
            for _ in range(rng.randrange(1, 6)):
                if payload:
                    payload[rng.randrange(len(payload))] = rng.randrange(256)
            payload += bytes(rng.randrange(256) for _ in range(rng.randrange(3)))
        msgid = data[7] | data[8] << 8 | data[9] << 16
        return _frame_v2(msgid, bytes(payload[:255]), seq=data[4])
    elif choice == 5 and len(data) > 12:  # as MAVLink 1
        msgid = data[7] | data[8] << 8 | data[9] << 16
        return _frame_v1(msgid & 0xFF, bytes(data[10:-2]))
    elif choice == 6:  # a valid frame of an unknown id or with a bad CRC
        return _frame_v2(rng.randrange(2**24), bytes(data[10:-2]), crc_ok=rng.random() < 0.5)
    return bytes(data)


def random_input(rng: random.Random, codec: MavlinkCodec, sysid: int) -> bytes:
    """One input for a vehicle: random bytes, or a valid or mutated frame (or several)."""
    r = rng.random()
    if r < 0.1:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    frames = [codec.encode(random_message(rng, sysid)) for _ in range(rng.randrange(1, 4))]
    if r < 0.55:
        frames = [_mutate(rng, f) for f in frames]
    return b"".join(frames)


def _chunks(rng: random.Random, data: bytes) -> Iterator[bytes]:
    """`data` split at random points (frames split and merged across calls)."""
    i = 0
    while i < len(data):
        n = rng.randrange(1, len(data) - i + 1) if rng.random() < 0.5 else len(data) - i
        yield data[i : i + n]
        i += n


def fuzz_vehicle_host(n_inputs: int, seed: int) -> dict[str, int]:
    """Feed n_inputs fuzzed inputs to a flying formation host; deterministic from `seed`.

    The host (3 leaders, 2 followers, in MISSION) gets, per input, either ground-station
    bytes for one vehicle (`VehicleHost.receive`) or peer bytes from a random sender
    (`receive_peer`): random bytes, valid and mutated frames of every message type the
    vehicle handles (`VEHICLE_MESSAGES`, fields often NaN, inf or extreme), MAVLink 1 frames,
    split and merged at random points; it steps one guidance period every 5 inputs.
    Raises AssertionError if the host stops heartbeating (each vehicle at least once per
    1.5 s of t_s) or an exception escapes (it propagates). Returns the host's
    `rejected_inputs`, plus "inputs", "steps" and "heartbeats".
    """
    rng = random.Random(seed)
    host = make_host()
    gcs = Gcs(host)
    fly_formation(host, gcs)
    codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    peers = {s: MavlinkCodec(s, 1) for s in (*LEADERS, 9)}
    last_heartbeat = {s: host.t_s for s in host.sysids}
    steps = heartbeats = 0
    for k in range(n_inputs):
        if rng.random() < 0.7:
            sysid = rng.choice(host.sysids)
            for chunk in _chunks(rng, random_input(rng, codec, sysid)):
                host.receive(sysid, chunk, host.t_s)
        else:
            sender = rng.choice(tuple(peers))
            data = random_input(rng, peers[sender], rng.choice(host.sysids))
            for chunk in _chunks(rng, data):
                host.receive_peer(("peer", sender), chunk, host.t_s)
        if k % 5 == 4:
            output = host.step(host.t_s + host.period_s)
            steps += 1
            for sysid, data in output.items():
                for m in gcs.parsers[sysid].decode(data):
                    if m.get_type() == "HEARTBEAT":
                        heartbeats += 1
                        last_heartbeat[sysid] = host.t_s
            for sysid, t_s in last_heartbeat.items():
                assert host.t_s - t_s <= 1.5, f"vehicle {sysid} silent since t = {t_s:.2f} s"
    counts = host.rejected_inputs
    return {**counts, "inputs": n_inputs, "steps": steps, "heartbeats": heartbeats}


def test_fuzz_campaign_function_is_deterministic_and_survives() -> None:
    first = fuzz_vehicle_host(400, seed=3)
    assert first == fuzz_vehicle_host(400, seed=3)
    assert first["bad_frame"] > 0
    assert first["heartbeats"] >= 5 * (first["steps"] * PERIOD_S - 1.0)
    assert "handler_error" not in first  # every input class is handled, not caught


class _FuzzRig:
    """One flying host shared by the hypothesis examples (its state carries over, as a
    long-running vehicle's would), with the heartbeat watch of `fuzz_vehicle_host`."""

    def __init__(self) -> None:
        self.host = make_host()
        self.gcs = Gcs(self.host)
        fly_formation(self.host, self.gcs)
        self.codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.last_heartbeat = {s: self.host.t_s for s in self.host.sysids}
        self.examples = 0

    def step(self) -> None:
        host = self.host
        for sysid, data in host.step(host.t_s + host.period_s).items():
            if any(m.get_type() == "HEARTBEAT" for m in self.gcs.parsers[sysid].decode(data)):
                self.last_heartbeat[sysid] = host.t_s
        for sysid, t_s in self.last_heartbeat.items():
            assert host.t_s - t_s <= 1.5, f"vehicle {sysid} silent since t = {t_s:.2f} s"


@pytest.fixture(scope="module")
def fuzz_rig() -> _FuzzRig:
    return _FuzzRig()


_finite_or_not = st.one_of(
    st.floats(width=32),
    st.sampled_from((NAN, INF, -INF, 3.4e38, -3.4e38)),
)


@pytest.mark.slow
@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)
@given(
    seed=st.integers(0, 2**32 - 1),
    raw=st.binary(max_size=120),
    cut=st.integers(0, 400),
    floats=st.lists(_finite_or_not, min_size=10, max_size=10),
    sysid=st.sampled_from((1, 2, 3, 4, 5)),
    peer=st.booleans(),
)
def test_hypothesis_fuzz_of_the_receive_paths(
    fuzz_rig: _FuzzRig,
    seed: int,
    raw: bytes,
    cut: int,
    floats: list[float],
    sysid: int,
    peer: bool,
) -> None:
    rig, host = fuzz_rig, fuzz_rig.host
    rng = random.Random(seed)
    before = sum(host.rejected_inputs.values())
    p, v, a = ((floats[i], floats[i + 1], floats[i + 2]) for i in (0, 3, 6))
    setpoint = position_target(rng.choice(LEADERS), p, v, a, floats[9])
    frames = random_input(rng, rig.codec, sysid) + raw + setpoint
    cut = min(cut, len(frames))
    if peer:
        host.receive_peer(("peer", sysid), frames[:cut], host.t_s)
        host.receive_peer(("peer", sysid), frames[cut:], host.t_s)
    else:
        host.receive(sysid, frames[:cut], host.t_s)
        host.receive(sysid, frames[cut:], host.t_s)
    rig.step()
    after = host.rejected_inputs
    assert sum(after.values()) >= before
    assert "handler_error" not in after
    assert "vehicle_fault" not in after
    rig.examples += 1
    if rig.examples % 50 == 0:  # counters grow over the run
        assert sum(after.values()) > 0
