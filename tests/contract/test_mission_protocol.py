"""The vehicle's mission protocol against a scripted ground station, bytes in memory.

The ground-station side (`GcsMissionClient`) follows MAVSDK's mission transfer client
(src/mavsdk/core/mavlink_mission_transfer_client.cpp): upload sends MISSION_COUNT (again on a
timeout while no request came) and answers each MISSION_REQUEST_INT with the item; download
sends MISSION_REQUEST_LIST, requests each item and acknowledges. Frames can be lost, duplicated
and reordered by `Rig`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import GeodeticHome, MavlinkCodec, MavlinkMessage, mav
from fleet_wire.mission_items import (
    R_ACCEPTED,
    R_DENIED,
    R_ERROR,
    R_INVALID_PARAM1,
    R_INVALID_PARAM2,
    R_INVALID_PARAM5_X,
    R_INVALID_SEQUENCE,
    R_NO_SPACE,
    R_OPERATION_CANCELLED,
    R_UNSUPPORTED,
    FormationSpec,
    MissionItemInt,
    TimedWaypointSpec,
    encode_follower_mission,
    encode_leader_mission,
)
from vehicle.autopilot import AutopilotEvent, CommandResult, FlightMode
from vehicle.endpoint import EndpointConfig, VehicleEndpoint
from vehicle.mission import FollowerMission, LeaderMission, Mission
from vehicle.mission_protocol import MissionProtocolConfig
from vehicle.setpoint import KinematicState

pytestmark = pytest.mark.contract

HOME = GeodeticHome(47.397742, 8.545594, 488.0)


# --- a fake autopilot with the interface of vehicle.autopilot.Autopilot ------------------------


class FakeAutopilot:
    """Accepts what a simple autopilot would; records calls; emits events like the real one."""

    def __init__(self) -> None:
        self._mode = FlightMode.STANDBY
        self._armed = False
        self._mission: Mission | None = None
        self.mission_current = 0
        self.events: list[AutopilotEvent] = []
        self.refuse_missions = ""
        self.calls: list[tuple[str, object]] = []

    @property
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def mission(self) -> Mission | None:
        return self._mission

    def _set_mode(self, t_s: float, mode: FlightMode) -> CommandResult:
        if mode is not self._mode:
            self._mode = mode
            self.events.append(AutopilotEvent(t_s, "mode", f"Mode {mode.value}"))
        return CommandResult(True)

    def _refuse(self, t_s: float, reason: str) -> CommandResult:
        self.events.append(AutopilotEvent(t_s, "rejected", reason))
        return CommandResult(False, reason)

    def set_mission(self, mission: Mission | None, t_s: float) -> CommandResult:
        self.calls.append(("set_mission", mission))
        if self.refuse_missions:
            return self._refuse(t_s, self.refuse_missions)
        self._mission = mission
        return CommandResult(True)

    def arm(self, t_s: float, state: KinematicState) -> CommandResult:
        self.calls.append(("arm", None))
        self._armed = True
        return CommandResult(True)

    def disarm(self, t_s: float, state: KinematicState, force: bool = False) -> CommandResult:
        self.calls.append(("disarm", force))
        if not force and not state.on_ground:
            return self._refuse(t_s, "Disarm refused: in the air")
        self._armed = False
        return CommandResult(True)

    def takeoff(self, t_s: float, state: KinematicState, altitude_m: float | None) -> CommandResult:
        self.calls.append(("takeoff", altitude_m))
        if not self._armed:
            return self._refuse(t_s, "Takeoff refused: not armed")
        return self._set_mode(t_s, FlightMode.TAKEOFF)

    def start_mission(
        self, t_s: float, state: KinematicState, start_at_s: float | None = None
    ) -> CommandResult:
        self.calls.append(("start_mission", start_at_s))
        if self._mission is None:
            return self._refuse(t_s, "Mission start refused: no mission")
        return self._set_mode(t_s, FlightMode.MISSION)

    def hold(self, t_s: float, state: KinematicState) -> CommandResult:
        self.calls.append(("hold", None))
        return self._set_mode(t_s, FlightMode.HOLD)

    def land(self, t_s: float, state: KinematicState) -> CommandResult:
        self.calls.append(("land", None))
        return self._set_mode(t_s, FlightMode.LAND)

    def drain_events(self) -> list[AutopilotEvent]:
        out, self.events = self.events, []
        return out


def ground_state(t_s: float = 0.0) -> KinematicState:
    return KinematicState(t_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def make_endpoint(
    sysid: int = 1,
    leader_sysids: frozenset[int] | None = None,
    autopilot: FakeAutopilot | None = None,
    **config: object,
) -> tuple[VehicleEndpoint, FakeAutopilot]:
    ap = autopilot or FakeAutopilot()
    cfg = EndpointConfig(system_id=sysid, home=HOME, leader_sysids=leader_sysids)
    cfg = dataclasses.replace(cfg, **config)  # type: ignore[arg-type]
    return VehicleEndpoint(cfg, ap, ground_state()), ap


# --- the link: two codecs and two lossy queues of frames ---------------------------------------


@dataclass
class Rig:
    """A ground station and one vehicle endpoint exchanging MAVLink 2 frames in memory."""

    endpoint: VehicleEndpoint
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0
    gcs: MavlinkCodec = field(default_factory=lambda: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID))
    to_vehicle: list[bytes] = field(default_factory=list)
    to_gcs: list[bytes] = field(default_factory=list)
    received: list[MavlinkMessage] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        cfg = self.endpoint.config
        self.vehicle = MavlinkCodec(cfg.system_id, cfg.component_id)

    def _put(self, queue: list[bytes], frame: bytes) -> None:
        if self.rng.random() < self.drop:
            return
        copies = 2 if self.rng.random() < self.duplicate else 1
        for _ in range(copies):
            if queue and self.rng.random() < self.reorder:
                queue.insert(self.rng.randrange(len(queue)), frame)
            else:
                queue.append(frame)

    def send(self, message: MavlinkMessage) -> None:
        self._put(self.to_vehicle, self.gcs.encode(message))

    def step(self, t_s: float, tick: bool = True) -> list[MavlinkMessage]:
        """Deliver queued frames both ways (vehicle handles them at t_s, then ticks)."""
        frames, self.to_vehicle = self.to_vehicle, []
        for frame in frames:
            for message in self.vehicle.decode(frame):
                for out in self.endpoint.handle(message, t_s):
                    self._put(self.to_gcs, self.vehicle.encode(out))
        if tick:
            for out in self.endpoint.tick(t_s, ground_state(t_s), None):
                self._put(self.to_gcs, self.vehicle.encode(out))
        frames, self.to_gcs = self.to_gcs, []
        got = [m for f in frames for m in self.gcs.decode(f)]
        self.received += got
        return got


class GcsMissionClient:
    """MAVSDK-like mission upload/download client (timeout 0.5 s, retries as MAVSDK)."""

    def __init__(self, rig: Rig, target: int, timeout_s: float = 0.5) -> None:
        self.rig, self.target, self.timeout_s = rig, target, timeout_s
        self.done = False
        self.result: int | None = None
        self.items: list[MissionItemInt] = []
        self._upload: list[MissionItemInt] | None = None
        self._download_count: int | None = None
        self._last_rx_t_s = 0.0
        self._got_request = False
        self._last_sent = -1
        self.mission_type = mav.MAV_MISSION_TYPE_MISSION

    def upload(self, items: list[MissionItemInt], t_s: float) -> None:
        self._upload, self.done, self.result = items, False, None
        self._got_request, self._last_rx_t_s = False, t_s
        self._send_count()

    def _send_count(self) -> None:
        assert self._upload is not None
        self.rig.send(
            mav.MAVLink_mission_count_message(self.target, 1, len(self._upload), self.mission_type)
        )

    def download(self, t_s: float) -> None:
        self._upload, self.done, self.result, self.items = None, False, None, []
        self._download_count, self._last_rx_t_s = None, t_s
        self.rig.send(mav.MAVLink_mission_request_list_message(self.target, 1, self.mission_type))

    def _request_next(self) -> None:
        self.rig.send(
            mav.MAVLink_mission_request_int_message(
                self.target, 1, len(self.items), self.mission_type
            )
        )

    def on_messages(self, messages: list[MavlinkMessage], t_s: float) -> None:
        for m in messages:
            kind = m.get_type()
            if self.done:
                continue
            if self._upload is not None:
                if kind == "MISSION_REQUEST_INT":
                    self._got_request, self._last_rx_t_s = True, t_s
                    if m.seq < len(self._upload):
                        self._last_sent = int(m.seq)
                        self.rig.send(self._upload[m.seq].to_message(self.target, 1))
                elif kind == "MISSION_ACK":
                    self.done, self.result = True, int(m.type)
            else:
                if kind == "MISSION_COUNT" and self._download_count is None:
                    self._download_count, self._last_rx_t_s = int(m.count), t_s
                    if m.count == 0:
                        self._finish_download()
                    else:
                        self._request_next()
                elif kind == "MISSION_ITEM_INT" and m.seq == len(self.items):
                    self._last_rx_t_s = t_s
                    self.items.append(MissionItemInt.from_message(m))
                    if len(self.items) == self._download_count:
                        self._finish_download()
                    else:
                        self._request_next()

    def _finish_download(self) -> None:
        self.rig.send(mav.MAVLink_mission_ack_message(self.target, 1, 0, self.mission_type))
        self.done, self.result = True, R_ACCEPTED

    def on_tick(self, t_s: float) -> None:
        if self.done or t_s - self._last_rx_t_s < self.timeout_s:
            return
        self._last_rx_t_s = t_s
        if self._upload is not None:
            if not self._got_request:
                self._send_count()
            elif self._last_sent == len(self._upload) - 1:
                # no MISSION_ACK after the last item: send it again (the spec's recovery)
                self.rig.send(self._upload[self._last_sent].to_message(self.target, 1))
        elif self._download_count is None:
            self.rig.send(
                mav.MAVLink_mission_request_list_message(self.target, 1, self.mission_type)
            )
        else:
            self._request_next()


def run(
    rig: Rig, client: GcsMissionClient, t0_s: float = 0.0, dt_s: float = 0.02, t_max_s: float = 30.0
) -> float:
    """Step until the client is done; returns the time it finished."""
    t = t0_s
    while not client.done:
        t = round(t + dt_s, 6)
        assert t - t0_s < t_max_s, "transfer did not finish"
        client.on_messages(rig.step(t), t)
        client.on_tick(t)
    # let the last frames (the download's final ACK) arrive
    rig.step(round(t + dt_s, 6))
    return t


def leader_items(n: int = 30, dt_s: float = 4.0) -> list[MissionItemInt]:
    return encode_leader_mission(
        [TimedWaypointSpec(k * dt_s, (1.5 * k, -0.5 * k, 10.0 + 0.1 * k)) for k in range(n)]
    )


def follower_items(
    ids: tuple[int, int, int] = (1, 2, 3), alphas: tuple[float, float, float] = (0.5, 0.3, 0.2)
) -> list[MissionItemInt]:
    return encode_follower_mission(FormationSpec(ids, alphas))


def statustexts(messages: list[MavlinkMessage]) -> list[str]:
    """STATUSTEXT texts, chunks (same non-zero id) joined as a receiver reassembles them."""
    texts: list[str] = []
    chunked: dict[int, int] = {}
    for m in messages:
        if m.get_type() != "STATUSTEXT":
            continue
        text = m.text if isinstance(m.text, str) else m.text.decode()
        if m.id == 0:
            texts.append(text)
        elif m.id in chunked and m.chunk_seq > 0:
            texts[chunked[m.id]] += text
        else:
            chunked[m.id] = len(texts)
            texts.append(text)
    return texts


def acks(messages: list[MavlinkMessage]) -> list[int]:
    return [int(m.type) for m in messages if m.get_type() == "MISSION_ACK"]


# --- tests -------------------------------------------------------------------------------------


def test_upload_then_download_returns_identical_items() -> None:
    endpoint, ap = make_endpoint()
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 1)
    items = leader_items()
    client.upload(items, 0.0)
    t = run(rig, client)
    assert client.result == R_ACCEPTED
    assert isinstance(ap.mission, LeaderMission) and len(ap.mission.waypoints) == 30
    assert ap.mission.waypoints[3].position_enu_m == pytest.approx((4.5, -1.5, 10.3), abs=1e-4)
    assert endpoint.mission_items == tuple(items)
    client.download(t)
    t = run(rig, client, t)
    assert client.items == items
    assert not endpoint.missions.busy  # the download's ACK closed the transfer


@pytest.mark.parametrize("seed", range(6))
def test_lossy_duplicating_reordering_link(seed: int) -> None:
    endpoint, _ap = make_endpoint()
    rig = Rig(endpoint, drop=0.15, duplicate=0.15, reorder=0.15, seed=seed)
    client = GcsMissionClient(rig, 1)
    items = leader_items(25)
    client.upload(items, 0.0)
    t = run(rig, client, t_max_s=60.0)
    # A lost final MISSION_ACK makes a MAVSDK-like client wait; this one retries the last
    # item, which the vehicle answers with the same ACK.
    assert client.result == R_ACCEPTED
    assert endpoint.mission_items == tuple(items)
    client.download(t)
    run(rig, client, t, t_max_s=60.0)
    assert client.items == items


def test_follower_mission_and_leader_checks() -> None:
    endpoint, ap = make_endpoint(sysid=7, leader_sysids=frozenset({1, 2, 3}))
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 7)
    client.upload(follower_items(), 0.0)
    t = run(rig, client)
    assert client.result == R_ACCEPTED
    assert ap.mission == FollowerMission((1, 2, 3), (0.5, 0.3, 0.2)) or (
        isinstance(ap.mission, FollowerMission)
        and ap.mission.alphas == pytest.approx((0.5, 0.3, 0.2))
    )
    client.upload(follower_items(ids=(4, 2, 3)), t)
    t = run(rig, client, t)
    assert client.result == R_INVALID_PARAM5_X
    assert any("not a fleet leader" in s for s in statustexts(rig.received))
    client.upload(follower_items(ids=(1, 2, 7)), t)
    run(rig, client, t)
    assert any("is this vehicle" in s for s in statustexts(rig.received))
    assert isinstance(ap.mission, FollowerMission) and ap.mission.leader_sysids == (1, 2, 3)


@pytest.mark.parametrize(
    ("items", "result", "text"),
    [
        (follower_items(alphas=(0.5, -0.1, 0.6)), R_INVALID_PARAM2, "negative"),
        (follower_items(alphas=(0.5, 0.3, 0.3)), R_INVALID_PARAM1, "sum to"),
        (follower_items(alphas=(math.nan, 0.5, 0.5)), R_INVALID_PARAM1, "not finite"),
        (
            [*leader_items(3)[:2], dataclasses.replace(leader_items(3)[2], param1=2.0)],
            R_INVALID_PARAM1,
            "does not increase",
        ),
        (
            [dataclasses.replace(leader_items(1)[0], command=mav.MAV_CMD_DO_JUMP)],
            R_UNSUPPORTED,
            "not supported",
        ),
        (
            [dataclasses.replace(leader_items(1)[0], frame=mav.MAV_FRAME_BODY_FRD)],
            mav.MAV_MISSION_UNSUPPORTED_FRAME,
            "frame",
        ),
    ],
)
def test_rejections_keep_previous_mission(
    items: list[MissionItemInt], result: int, text: str
) -> None:
    endpoint, ap = make_endpoint(sysid=9)
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 9)
    good = leader_items(5)
    client.upload(good, 0.0)
    t = run(rig, client)
    before = ap.mission
    client.upload(items, t)
    t = run(rig, client, t)
    assert client.result == result
    texts = statustexts(rig.received)
    assert any(text in s for s in texts), texts
    assert any("previous mission kept" in s for s in texts)
    assert ap.mission is before
    assert endpoint.mission_items == tuple(good)
    client.download(t)
    run(rig, client, t)
    assert client.items == good


def test_autopilot_refusal_is_denied() -> None:
    endpoint, ap = make_endpoint()
    ap.refuse_missions = "Mission refused: flying a mission"
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 1)
    client.upload(leader_items(3), 0.0)
    run(rig, client)
    assert client.result == R_DENIED
    assert any("flying a mission" in s for s in statustexts(rig.received))
    assert endpoint.mission_items == ()


def test_too_many_items_and_other_mission_types() -> None:
    endpoint, _ = make_endpoint(mission=MissionProtocolConfig(max_items=10))
    rig = Rig(endpoint)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 11, 0))
    assert acks(rig.step(0.1)) == [R_NO_SPACE]
    rig.send(mav.MAVLink_mission_count_message(1, 1, 3, mav.MAV_MISSION_TYPE_FENCE))
    assert acks(rig.step(0.2)) == [R_UNSUPPORTED]
    rig.send(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_RALLY))
    (count,) = [m for m in rig.step(0.3) if m.get_type() == "MISSION_COUNT"]
    assert (count.count, count.mission_type) == (0, mav.MAV_MISSION_TYPE_RALLY)
    rig.send(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_FENCE))
    assert acks(rig.step(0.4)) == [R_ACCEPTED]


def test_clear_all_and_count_zero_clear() -> None:
    endpoint, ap = make_endpoint()
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 1)
    client.upload(leader_items(4), 0.0)
    t = run(rig, client)
    rig.send(mav.MAVLink_mission_clear_all_message(1, 1, 0))
    assert acks(rig.step(t + 0.1)) == [R_ACCEPTED]
    assert ap.mission is None and endpoint.mission_items == ()
    client.upload(leader_items(4), t + 0.1)
    t = run(rig, client, t + 0.1)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 0, 0))
    assert acks(rig.step(t + 0.1)) == [R_ACCEPTED]
    assert ap.mission is None
    client.download(t + 0.2)
    run(rig, client, t + 0.2)
    assert client.items == []


def test_rerequest_and_timeout_are_driven_by_t_s() -> None:
    endpoint, _ap = make_endpoint()
    rig = Rig(endpoint)
    good = leader_items(3)
    client = GcsMissionClient(rig, 1)
    client.upload(good, 0.0)
    t = run(rig, client)
    # Start a new upload and then go silent after item 0: re-requests every 0.25 s of t_s.
    rig.send(mav.MAVLink_mission_count_message(1, 1, 4, 0))
    rig.step(t)
    rig.send(leader_items(4)[0].to_message(1, 1))
    requests: list[tuple[float, int]] = []
    out: list[MavlinkMessage] = []
    step = 0.05
    for k in range(1, 140):
        now = round(t + k * step, 6)
        got = rig.step(now)
        out += got
        requests += [(now, int(m.seq)) for m in got if m.get_type() == "MISSION_REQUEST_INT"]
    assert requests[0][1] == 1 and {seq for _, seq in requests} == {1}
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(requests)]
    assert all(g == pytest.approx(0.25, abs=step + 1e-9) for g in gaps)
    assert acks(out) == [R_OPERATION_CANCELLED]
    assert any("timed out" in s for s in statustexts(out))
    assert endpoint.mission_items == tuple(good) and not endpoint.missions.busy


def test_out_of_order_duplicate_and_out_of_range_items() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    items = leader_items(4)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 4, 0))
    rig.step(0.0)
    rig.send(items[0].to_message(1, 1))
    assert [m.seq for m in rig.step(0.01) if m.get_type() == "MISSION_REQUEST_INT"] == [1]
    rig.send(items[0].to_message(1, 1))  # duplicate of the item just stored: ignored
    assert rig.step(0.02) == []
    rig.send(items[2].to_message(1, 1))  # ahead: re-request the expected one
    assert [m.seq for m in rig.step(0.03) if m.get_type() == "MISSION_REQUEST_INT"] == [1]
    # a count again once items came: the ground station starts over (its transfer gave up)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 4, 0))
    assert [m.seq for m in rig.step(0.04) if m.get_type() == "MISSION_REQUEST_INT"] == [0]
    rig.send(mav.MAVLink_mission_count_message(1, 1, 4, 0))  # before any item: same request
    assert [m.seq for m in rig.step(0.045) if m.get_type() == "MISSION_REQUEST_INT"] == [0]
    rig.send(items[0].to_message(1, 1))
    assert [m.seq for m in rig.step(0.046) if m.get_type() == "MISSION_REQUEST_INT"] == [1]
    rig.send(dataclasses.replace(items[1], seq=9).to_message(1, 1))
    out = rig.step(0.05)
    assert acks(out) == [R_INVALID_SEQUENCE]
    assert endpoint.mission_items == ()


def test_partial_upload_never_replaces_the_mission() -> None:
    endpoint, ap = make_endpoint()
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 1)
    first = leader_items(5)
    client.upload(first, 0.0)
    t = run(rig, client)
    mission_before = ap.mission
    second = leader_items(6, dt_s=2.0)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 6, 0))
    for k in range(5):  # 5 of 6 items
        rig.step(t + 0.01 * k)
        rig.send(second[k].to_message(1, 1))
    rig.step(t + 0.06)
    assert ap.mission is mission_before and endpoint.mission_items == tuple(first)
    rig.send(mav.MAVLink_mission_ack_message(1, 1, R_OPERATION_CANCELLED, 0))  # GCS cancels
    rig.step(t + 0.07)
    assert not endpoint.missions.busy
    client.download(t + 0.1)
    run(rig, client, t + 0.1)
    assert client.items == first


def test_second_ground_station_is_told_busy() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    rig.step(0.0)
    other = MavlinkCodec(255, 190)
    frame = other.encode(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    (message,) = rig.vehicle.decode(frame)
    out = endpoint.handle(message, 0.01)
    assert [int(m.type) for m in out if m.get_type() == "MISSION_ACK"] == [R_ERROR]
    assert out[0].target_system == 255


def test_lost_final_ack_is_repeated() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    items = leader_items(2)
    rig.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    rig.step(0.0)
    rig.send(items[0].to_message(1, 1))
    rig.step(0.01)
    rig.send(items[1].to_message(1, 1))
    assert acks(rig.step(0.02)) == [R_ACCEPTED]
    rig.send(items[1].to_message(1, 1))
    assert acks(rig.step(0.03)) == [R_ACCEPTED]


def test_upload_two_alpha_param_errors_named_by_field() -> None:
    endpoint, _ = make_endpoint(sysid=5)
    rig = Rig(endpoint)
    client = GcsMissionClient(rig, 5)
    client.upload(follower_items(ids=(1, 2, 3), alphas=(0.2, 0.2, -0.4 + 1.0)), 0.0)
    run(rig, client)
    assert client.result == R_ACCEPTED  # 0.2 + 0.2 + 0.6
    client.upload(follower_items(alphas=(0.2, 0.9, -0.1)), 1.0)
    run(rig, client, 1.0)
    assert client.result == mav.MAV_MISSION_INVALID_PARAM3


Check = Callable[[list[MavlinkMessage]], bool]
