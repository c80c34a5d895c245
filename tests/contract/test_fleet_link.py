"""The fleet link's routing and telemetry, and the flight procedure against scripted events.

No sockets: MAVSDK-like outgoing bytes (frames from the ground station 245/190, as MAVSDK
sends them) are fed to the router in arbitrary pieces and every frame must land, unchanged,
on the right `cdf/mav/<sysid>/in` key; vehicle frames are fed to the telemetry state; the
procedure's state machine is driven by scripted observations and command outcomes.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from typing import TypedDict, Unpack

import pytest

from fleet_wire.clock import ClockTick
from fleet_wire.mavlink import (
    FrameStream,
    encode_px4_custom_mode,
    frame_message_id,
    frame_target_system,
    mav,
)
from ground_station.fleet.link import OutgoingRouter, TelemetryState
from ground_station.fleet.procedure import (
    Command,
    Observation,
    Phase,
    Procedure,
    ProcedureConfig,
    VehicleView,
    gate_schedule,
)
from tests.fresh import phase_of

pytestmark = pytest.mark.contract

SYSIDS = (1, 2, 3, 4)


def _gcs() -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=245, srcComponent=190)


def _gcs_frames() -> list[tuple[bytes, set[int]]]:
    """(frame, system ids it must reach) for a typical MAVSDK session."""
    m = _gcs()
    all_ids = set(SYSIDS)
    return [
        (bytes(m.heartbeat_encode(6, 8, 0, 0, 4).pack(m)), all_ids),
        (bytes(m.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)), {3}),
        (bytes(m.mission_count_encode(2, 1, 5, 0).pack(m)), {2}),
        (
            bytes(
                m.mission_item_int_encode(
                    4, 1, 0, 2, 31000, 1, 1, 0.5, 0.25, 0.25, 0, 1, 2, 3, 0
                ).pack(m)
            ),
            {4},
        ),
        (bytes(m.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 10.0, 9).pack(m)), {1}),
        (bytes(m.mission_request_list_encode(0, 0, 0).pack(m)), all_ids),  # target 0
        (bytes(m.command_long_encode(0, 0, 512, 0, 33, 0, 0, 0, 0, 0, 0).pack(m)), all_ids),
        (bytes(m.mission_ack_encode(200, 1, 0, 0).pack(m)), {200}),  # any target 1..255
    ]


def _route(pieces: list[bytes]) -> list[tuple[str, bytes]]:
    router = OutgoingRouter(SYSIDS)
    out: list[tuple[str, bytes]] = []
    for p in pieces:
        out += router.feed(p)
    return out


def _expected(frames: list[tuple[bytes, set[int]]]) -> list[tuple[str, bytes]]:
    return [(f"cdf/mav/{s}/in", f) for f, ids in frames for s in sorted(ids)]


def test_target_system_is_read_from_the_payload() -> None:
    for frame, ids in _gcs_frames():
        target = frame_target_system(frame)
        if ids == set(SYSIDS):
            assert target in (None, 0)
        else:
            assert target == next(iter(ids))
    hb = _gcs_frames()[0][0]
    assert frame_message_id(hb) == mav.MAVLINK_MSG_ID_HEARTBEAT
    assert frame_target_system(hb) is None


def test_each_frame_lands_unchanged_on_its_key_one_call_per_frame() -> None:
    frames = _gcs_frames()
    assert _route([f for f, _ in frames]) == _expected(frames)


def test_a_ping_request_goes_to_one_vehicle_in_turn() -> None:
    """Issue 15's PING storm: MAVSDK sends one broadcast PING per known system; routed to every
    vehicle and answered by each, the PING traffic grew as N^2 (98.6% of the bus at 193 UAVs).
    Each request now reaches one vehicle, in turn: N requests make N frames, one per vehicle,
    at every fleet size; other broadcasts still reach every vehicle."""
    for n in (4, 18, 94, 244):
        sysids = tuple(range(1, n + 1))
        router = OutgoingRouter(sysids)
        m = _gcs()
        pings = [bytes(m.ping_encode(1_000 * k, k, 0, 0).pack(m)) for k in range(3 * n)]
        routed = router.feed(b"".join(pings))
        assert [f for _, f in routed] == pings  # each once, in order
        per_vehicle = Counter(key for key, _ in routed)
        assert set(per_vehicle) == {f"cdf/mav/{s}/in" for s in sysids}
        assert set(per_vehicle.values()) == {3}
        hb = bytes(m.heartbeat_encode(6, 8, 0, 0, 4).pack(m))
        assert len(router.feed(hb)) == n
        # a PING answer to a vehicle's own request (target set) goes to that vehicle alone
        answer = bytes(m.ping_encode(5, 9, 7, 1).pack(m))
        assert router.feed(answer) == [("cdf/mav/7/in", answer)]


@pytest.mark.parametrize("chunk", [1, 3, 7, 16, 50, 10_000])
def test_frames_split_and_merged_across_calls(chunk: int) -> None:
    frames = _gcs_frames()
    stream = b"".join(f for f, _ in frames)
    pieces = [stream[i : i + chunk] for i in range(0, len(stream), chunk)]
    assert _route(pieces) == _expected(frames)


def test_splitter_keeps_partial_frames_and_skips_garbage() -> None:
    frames = [f for f, _ in _gcs_frames()]
    stream = FrameStream()  # the framer of the link's uplink and downlink
    assert stream.feed("k", b"\x00\x01garbage" + frames[0][:5]) == []
    assert stream.pending_bytes("k") == 5
    assert stream.feed("k", frames[0][5:] + frames[1]) == frames[:2]
    assert stream.skipped_bytes == 9
    assert stream.pending_bytes("k") == 0


def test_signed_and_v1_frames_are_delimited() -> None:
    m = _gcs()
    m.signing.secret_key = bytes(32)
    m.signing.sign_outgoing = True
    m.signing.link_id = 1
    m.signing.timestamp = 1
    signed = bytes(m.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))
    assert signed[2] & 0x01
    v1 = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb1 = bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True))
    assert hb1[0] == 0xFE
    out = _route([signed + hb1])
    assert out == [("cdf/mav/2/in", signed)] + [(f"cdf/mav/{s}/in", hb1) for s in SYSIDS]


# ---- telemetry -------------------------------------------------------------------------


def _vehicle(sysid: int) -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _decode(frame: bytes) -> object:
    return mav.MAVLink(None).decode(bytearray(frame))


def test_telemetry_state_reads_mode_armed_mission_and_events() -> None:
    state = TelemetryState(SYSIDS)
    v = _vehicle(2)
    hold = encode_px4_custom_mode(4, 3)
    armed = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for msg in (
        v.heartbeat_encode(2, 12, armed, hold, mav.MAV_STATE_ACTIVE),
        v.mission_current_encode(3, 5, mav.MISSION_STATE_COMPLETE),
        v.local_position_ned_encode(12340, 1.0, 2.0, -10.0, 0, 0, 0),
        v.extended_sys_state_encode(0, mav.MAV_LANDED_STATE_IN_AIR),
        v.statustext_encode(mav.MAV_SEVERITY_INFO, b"mission complete"),
    ):
        state.on_message(2, _decode(bytes(msg.pack(v))), wall_s=1.0)
    t = state.vehicles[2]
    assert (t.mode, t.armed, t.landed, t.mission_complete) == ("HOLD", True, False, True)
    assert t.mission_seq == 3 and t.mission_total == 5
    assert t.position_enu_m == (2.0, 1.0, 10.0) and t.t_boot_s == pytest.approx(12.34)
    assert state.events[0]["text"] == "mission complete" and state.events[0]["sysid"] == 2
    failsafe = encode_px4_custom_mode(4, 6)
    msg = v.heartbeat_encode(2, 12, armed, failsafe, mav.MAV_STATE_CRITICAL)
    state.on_message(2, _decode(bytes(msg.pack(v))), wall_s=2.0)
    assert state.vehicles[2].mode == "FAILSAFE"


def test_link_age_counts_clock_time_when_a_clock_ticks() -> None:
    state = TelemetryState(SYSIDS, period_s=0.02)
    assert math.isinf(state.link_age_s(1, 0.0))
    v = _vehicle(1)
    hb = _decode(bytes(v.heartbeat_encode(2, 12, 0, 0, 3).pack(v)))
    state.on_message(1, hb, wall_s=0.0)
    assert state.link_age_s(1, 10.0) == pytest.approx(10.0)  # no clock: wall seconds
    assert state.on_tick(ClockTick(1, 0.02), wall_s=10.0)
    state.on_message(1, hb, wall_s=10.0)
    assert state.link_age_s(1, 99.0) == 0.0  # clock held: no age however long the wall
    assert state.wall_age_s(1, 99.0) == pytest.approx(89.0)  # the stall guard's measure
    for k in range(2, 201):
        assert state.on_tick(ClockTick(k, round(k * 0.02, 9)), wall_s=11.0)
    assert state.link_age_s(1, 11.0) == pytest.approx(3.98)


# ---- the procedure -----------------------------------------------------------------------


class ProcedureOverrides(TypedDict, total=False):
    """The `ProcedureConfig` times a test may set (its float fields; the rest are fixed)."""

    period_s: float
    takeoff_allowance_s: float
    start_margin_s: float
    hold_s: float
    discovery_timeout_s: float
    command_timeout_s: float
    gate_timeout_s: float
    hold_wait_s: float
    clock_detect_s: float
    link_timeout_s: float
    wall_link_timeout_s: float
    stall_guard_wall_s: float
    land_timeout_s: float
    fault_hold_s: float


def _config(**kw: Unpack[ProcedureOverrides]) -> ProcedureConfig:
    kw.setdefault("period_s", 0.02)  # the tests below count steps of 0.02 s
    return ProcedureConfig(sysids=SYSIDS, leader_sysids=(1, 2, 3), z_m=10.0, duration_s=12.0, **kw)


def _view(**kw: object) -> VehicleView:
    base: dict[str, object] = dict(
        heard=True, link_age_s=0.0, mode="STANDBY", armed=False, landed=True,
        mission_complete=False,
    )  # fmt: skip
    base.update(kw)
    return VehicleView(**base)  # type: ignore[arg-type]


class Script:
    """Drives a Procedure: observations by hand, blocking commands answered as scripted."""

    def __init__(self, proc: Procedure, refuse: Mapping[str, Mapping[int, str]] | None = None):
        self.proc = proc
        self.refuse = refuse or {}
        self.wall_s = 0.0
        self.step: int | None = None
        self.views = {s: _view() for s in SYSIDS}
        self.sent: list[Command] = []
        self.step_during: dict[str, int] = {}  # the clock moves on while a command runs

    def obs(self) -> Observation:
        t = None if self.step is None else round(self.step * 0.02, 9)
        return Observation(self.wall_s, 1.7e9 + self.wall_s, self.step, t, dict(self.views))

    def run(self, wall_dt_s: float = 0.1) -> list[Command]:
        self.wall_s += wall_dt_s
        pending = self.proc.update(self.obs())
        done: list[Command] = []
        while pending:
            cmd, pending = pending[0], pending[1:]
            done.append(cmd)
            if cmd.blocking:
                if cmd.name in self.step_during:
                    self.step = self.step_during[cmd.name]
                    self.proc.update(self.obs())
                pending = self.proc.on_result(cmd, self.refuse.get(cmd.name, {})) + pending
        self.sent += done
        return done

    def set_all(self, **kw: object) -> None:
        for s in SYSIDS:
            self.views[s] = _view(**{**self.views[s].__dict__, **kw})


def test_gate_schedule_places_start_and_landing_gate() -> None:
    g = gate_schedule(_config())
    assert (g.k1, g.t_k1_s) == (1250, 25.0)
    assert g.start_at_s == 26.0 and g.mission_end_s == 38.0
    assert (g.k2, g.t_k2_s) == (2050, 41.0)


def test_full_procedure_with_the_clock_gate() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    names = [c.name for c in s.run()]
    assert names == ["discover", "upload", "verify", "arm", "takeoff", "pause", "start"]
    assert s.sent[5].step == 1250
    assert proc.phase is Phase.CLIMB
    s.set_all(armed=True, landed=False, mode="TAKEOFF")
    s.step = 600
    assert s.run() == [] and proc.gate is True
    s.set_all(mode="HOLD")
    s.step = 1250
    cmds = s.run()
    assert [c.name for c in cmds] == ["start_at", "mission_window", "pause", "start"]
    assert cmds[0].start_at_s == 26.0 and cmds[2].step == 2050
    assert (cmds[1].start_at_s, cmds[1].end_s) == (26.0, 38.0)
    s.set_all(mode="MISSION")
    s.step = 1800
    assert s.run() == []
    s.step = 2050
    s.set_all(mode="HOLD", mission_complete=True)
    assert [c.name for c in s.run()] == ["record_final", "land", "start"]
    assert phase_of(proc) is Phase.LANDING
    s.set_all(mode="LAND")
    s.step = 2400
    assert s.run() == [] and phase_of(proc) is Phase.LANDING
    s.set_all(mode="STANDBY", armed=False, landed=True)
    s.run()
    assert phase_of(proc) is Phase.DONE and proc.mission_complete and proc.failure is None
    assert [e["phase"] for e in proc.timeline][-3:] == ["land", "landing", "done"]


def test_a_refused_command_fails_the_flight_with_its_reason() -> None:
    proc = Procedure(_config())
    s = Script(proc, refuse={"arm": {2: "COMMAND_DENIED; origin: arm()"}})
    names = [c.name for c in s.run()]
    assert names == ["discover", "upload", "verify", "arm"]
    assert proc.phase is Phase.FAILED
    assert proc.failure == "arm refused: vehicle 2: COMMAND_DENIED; origin: arm()"
    assert s.run() == []


def test_a_refused_start_at_fails_after_take_off() -> None:
    proc = Procedure(_config())
    s = Script(proc, refuse={"start_at": {4: "start-at command refused (MAV_RESULT 2)"}})
    s.run()
    s.step = 1250
    s.set_all(mode="HOLD", armed=True, landed=False)
    s.run()
    assert proc.phase is Phase.FAILED and proc.flying is False
    assert proc.failure is not None and proc.failure.startswith("start-at command refused")


def test_a_lost_vehicle_fails_the_flight() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.step = 1250
    s.set_all(mode="HOLD", armed=True, landed=False)
    s.run()
    assert proc.phase is Phase.MISSION
    s.step = 1500
    s.views[4] = _view(**{**s.views[4].__dict__, "link_age_s": 3.5})
    s.run()
    assert phase_of(proc) is Phase.FAILED
    assert proc.failure == "vehicle 4 lost: no frame for 3.5 s"


def test_a_vehicle_never_heard_fails_discovery() -> None:
    proc = Procedure(_config(discovery_timeout_s=5.0))
    s = Script(proc)
    s.views[3] = _view(heard=False, link_age_s=math.inf)
    for _ in range(60):
        s.run()
    assert proc.phase is Phase.FAILED
    assert proc.failure == "vehicles 3 not heard within 5 s"


def test_leaders_not_complete_at_the_landing_gate_fail() -> None:
    proc = Procedure(_config(hold_wait_s=1.0))
    s = Script(proc)
    s.run()
    s.step = 1250
    s.set_all(mode="HOLD", armed=True, landed=False)
    s.run()
    s.step = 2050
    s.views[1] = _view(**{**s.views[1].__dict__, "mission_complete": True})
    for _ in range(15):
        s.run()
    assert proc.phase is Phase.FAILED
    assert proc.failure == "leaders 2,3 did not complete the mission by t = 41 s"


def test_without_a_clock_the_same_order_runs_on_wall_time() -> None:
    proc = Procedure(_config(clock_detect_s=1.0, hold_s=2.0))
    s = Script(proc)
    s.run()
    s.set_all(mode="TAKEOFF", armed=True, landed=False)
    for _ in range(11):
        s.run()
    assert proc.gate is False and proc.phase is Phase.CLIMB
    s.set_all(mode="HOLD")
    cmds = s.run()
    assert [c.name for c in cmds] == ["start_at", "mission_window"]
    assert cmds[0].start_at_s == pytest.approx(1.7e9 + s.wall_s + 1.0, abs=1e-3)
    s.set_all(mission_complete=True)
    assert s.run() == []  # the hold, in wall time
    for _ in range(25):
        if s.run():
            break
    assert [c.name for c in s.sent[-2:]] == ["record_final", "land"]
    s.set_all(mode="STANDBY", armed=False, landed=True)
    s.run()
    assert phase_of(proc) is Phase.DONE


def test_a_world_that_ignores_the_pause_still_starts_later() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.step = 1300  # past k1: the pause was not honoured
    s.set_all(mode="HOLD", armed=True, landed=False)
    cmds = s.run()
    assert proc.gate_honoured is False
    assert cmds[0].start_at_s == pytest.approx(36.0)  # t = 26 s + 10 start margins
    assert cmds[2].name == "pause" and cmds[2].step >= 2050


def test_a_clock_that_moves_during_the_start_command_is_reported() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.step = 1250
    s.set_all(mode="HOLD", armed=True, landed=False)
    s.step_during["start_at"] = 1258
    s.run()
    assert proc.phase is Phase.MISSION and proc.gate_honoured is False


def test_a_stopped_simulation_or_a_silent_process_fails_the_flight() -> None:
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.step = 600
    s.set_all(mode="TAKEOFF", armed=True, landed=False)
    s.run()
    s.views[2] = _view(**{**s.views[2].__dict__, "wall_age_s": 12.0})
    s.run()
    assert proc.failure is None  # in a simulation 12 s of wall time is CPU load, not loss
    s.views[2] = _view(**{**s.views[2].__dict__, "wall_age_s": 121.0})
    s.run()
    assert proc.failure == "vehicle 2 lost: no frame for 121.0 s of wall time"
    proc = Procedure(_config())
    s = Script(proc)
    s.run()
    s.step = 700
    proc.update(Observation(s.wall_s + 0.1, 0.0, 700, 14.0, dict(s.views), clock_stopped=True))
    assert proc.phase is Phase.FAILED
    assert proc.failure == "the simulation stopped at t = 14 s"


def test_participants_on_the_bus_mean_a_simulation_even_before_a_tick() -> None:
    proc = Procedure(_config(clock_detect_s=1.0))
    s = Script(proc)
    s.run()
    for _ in range(30):
        s.wall_s += 0.1
        proc.update(Observation(s.wall_s, 0.0, None, None, dict(s.views), simulated=True))
    assert proc.gate is True and proc.phase is Phase.CLIMB
