"""Recovering from a lossy link (issue 10, point 8), without sockets.

- The ground station asks again (`ground_station.fleet.retry`, `FleetLink._retried`): a
  TIMEOUT is retried, a refusal is not; a refused take-off or start whose effect the
  vehicle's telemetry shows is done; an upload that timed out after the vehicle stored the
  items (its MISSION_ACK lost) is done once a download shows them.
- The downlink's lossy radio keeps each frame's bytes with it when it reorders frames across
  vehicles' samples.
- The supervision's silence thresholds grow with the loss so that lost reports are not a
  silent vehicle, and a silent vehicle is still found within 1 s at 30% loss.
- The vehicle re-requests a lost item in wall time while its own clock stands still.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import pytest

from fleet_wire.decoder import WireDecoder
from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.mission_items import R_ACCEPTED
from ground_station.fleet.link import FleetLink
from ground_station.fleet.link_loss import LinkLossConfig, LossyChannel
from ground_station.fleet.missions import to_mavsdk_items
from ground_station.fleet.retry import RetryPolicy, is_timeout
from ground_station.fleet.supervision import (
    CAUSE_SILENT,
    SupervisionConfig,
    SupervisionWindow,
    Supervisor,
)
from tests.contract.test_mission_protocol import leader_items
from vehicle.mission_protocol import MissionProtocol, MissionVerdict

pytestmark = pytest.mark.contract


class _Result:
    def __init__(self, name: str) -> None:
        self.name = name


class FakeMavsdkError(Exception):
    """Like MAVSDK's errors: a `result` with a `name`."""

    def __init__(self, name: str) -> None:
        super().__init__(f"{name}; origin: test(); params: (1, 2)")
        self.result = _Result(name)


class Scripted:
    """A request that fails with the given results, then succeeds."""

    def __init__(self, *failures: str, effect: Any = None) -> None:
        self.failures = list(failures)
        self.calls = 0
        self.effect = effect

    def __call__(self) -> None:
        self.calls += 1
        if self.effect is not None:
            self.effect()
        if self.failures:
            raise FakeMavsdkError(self.failures.pop(0))


def _link(policy: RetryPolicy | None = None) -> FleetLink:
    return FleetLink((1, 2), "tcp/127.0.0.1:7447", retry=policy or RetryPolicy(effect_wait_s=0.2))


def test_policy_for_a_lossy_link_and_timeouts() -> None:
    assert RetryPolicy.for_link(None) == RetryPolicy()
    assert RetryPolicy.for_link(LinkLossConfig()).upload_timeout_s is None
    lossy = RetryPolicy.for_link(LinkLossConfig(loss=0.3))
    assert lossy.upload_timeout_s == 1.5 and lossy.attempts > RetryPolicy().attempts
    assert is_timeout(FakeMavsdkError("TIMEOUT"))
    assert not is_timeout(FakeMavsdkError("DENIED"))
    assert is_timeout(FakeMavsdkError("PARAMETER_ERROR"), frozenset({"PARAMETER_ERROR"}))
    assert is_timeout(RuntimeError("TIMEOUT; origin: arm()"))
    with pytest.raises(ValueError):
        RetryPolicy(attempts=0)


def test_a_timeout_is_asked_again_a_refusal_is_not() -> None:
    link = _link()
    arm = Scripted("TIMEOUT", "TIMEOUT")
    link._retried("arm", arm)
    assert arm.calls == 3 and link.retries == {"arm": 2}
    denied = Scripted("DENIED")
    with pytest.raises(FakeMavsdkError):
        link._retried("land", denied)
    assert denied.calls == 1
    forever = Scripted(*["TIMEOUT"] * 10)
    with pytest.raises(FakeMavsdkError):
        link._retried("hold", forever)
    assert forever.calls == RetryPolicy().attempts


def test_a_refused_takeoff_whose_effect_shows_is_done() -> None:
    link = _link()
    vehicle = link.state.vehicles[1]

    def shows() -> None:  # an earlier try was accepted, its ACK lost: the HEARTBEAT says so
        with link.changed:
            vehicle.armed, vehicle.mode = True, "TAKEOFF"
            link.changed.notify_all()

    # "already flying", and the HEARTBEAT showing it arrives a little later
    takeoff = Scripted("TEMPORARILY_REJECTED", effect=lambda: threading.Timer(0.05, shows).start())
    link._retried(
        "takeoff",
        takeoff,
        lambda: link._vehicle_shows(1, lambda v: v.armed and v.mode == "TAKEOFF"),
        done_if_refused=True,
    )
    assert takeoff.calls == 1 and link.retried_as_done == {"takeoff": 1}
    refused = Scripted("TEMPORARILY_REJECTED")  # a real refusal: nothing shows it done
    with pytest.raises(FakeMavsdkError):
        link._retried(
            "start_at",
            refused,
            lambda: link._vehicle_shows(2, lambda v: v.mode == "MISSION"),
            done_if_refused=True,
        )


class LostAckMissionRaw:
    """MissionRaw whose upload stores the items but times out (the MISSION_ACK was lost)."""

    def __init__(self) -> None:
        self.stored: list[Any] = []
        self.uploads = 0

    def upload_mission(self, items: list[Any]) -> None:
        self.uploads += 1
        self.stored = list(items)
        raise FakeMavsdkError("TIMEOUT")

    def download_mission(self) -> list[Any]:
        return self.stored


def test_an_upload_whose_ack_was_lost_is_done_when_the_vehicle_holds_the_items() -> None:
    link = _link()
    fakes = {1: LostAckMissionRaw(), 2: LostAckMissionRaw()}
    link.mission = dict(fakes)
    items = tuple(leader_items(4))
    outcomes = link.upload_missions({1: items, 2: items})
    assert all(o.ok for o in outcomes), outcomes
    assert all(f.uploads == 1 for f in fakes.values())
    assert link.retried_as_done == {"upload_mission": 2}
    assert len(to_mavsdk_items(items)) == 4


class DuplicatingMissionRaw:
    """MissionRaw whose first downloads come back with an item twice (a duplicated
    MISSION_ITEM_INT taken for the next one: seen with MAVSDK 4.1 at 30% loss, 5%
    duplication), then right; or always with a real difference (`corrupt`)."""

    def __init__(self, items: list[Any], bad_downloads: int, corrupt: bool = False) -> None:
        self.items, self.bad, self.corrupt, self.downloads = items, bad_downloads, corrupt, 0

    def download_mission(self) -> list[Any]:
        self.downloads += 1
        if self.corrupt:
            changed = list(self.items)
            changed[1] = changed[0].__class__(**{**changed[1].__dict__, "z": 99.0})
            return changed
        if self.downloads <= self.bad:
            return [self.items[0], *self.items]  # 13 for 12: item 0 twice
        return list(self.items)


def test_a_download_out_of_sequence_is_asked_again_a_real_difference_is_not() -> None:
    link = _link()
    items = tuple(leader_items(4))
    sent = to_mavsdk_items(items)
    fakes = {1: DuplicatingMissionRaw(sent, bad_downloads=2), 2: DuplicatingMissionRaw(sent, 0)}
    link.mission = dict(fakes)
    outcomes = link.verify_missions({1: items, 2: items})
    assert all(o.ok for o in outcomes), outcomes
    assert fakes[1].downloads == 3 and fakes[2].downloads == 1
    assert link.retries == {"download_mission": 2}
    wrong = DuplicatingMissionRaw(sent, 0, corrupt=True)  # in sequence, but not what was sent
    link.mission = {1: wrong, 2: DuplicatingMissionRaw(sent, 0)}
    outcomes = link.verify_missions({1: items, 2: items})
    assert not outcomes[0].ok and "differs" in outcomes[0].reason and wrong.downloads == 1


def _frames(sysid: int, n: int) -> bytes:
    codec = MavlinkCodec(sysid, 1)
    return b"".join(
        codec.encode(mav.MAVLink_local_position_ned_message(100 * k, sysid, k, 0, 0, 0, 0))
        for k in range(n)
    )


def test_frames_reordered_across_vehicles_keep_their_own_bytes() -> None:
    link = FleetLink((1, 2), "tcp/127.0.0.1:7447", link_loss=LinkLossConfig(reorder=0.5, seed=3))
    wire = WireDecoder()
    parser = mav.MAVLink(None)
    seen: list[tuple[int, int]] = []
    for _ in range(20):
        for sysid in (1, 2):
            buf, frames = wire.frames(f"cdf/mav/{sysid}/out", _frames(sysid, 3))
            data, passed, sources = link._lossy_downlink(buf, frames, sysid)
            assert len(sources) == len(passed)
            for f, source in zip(passed, sources, strict=True):
                msg = parser.decode(bytearray(data[f.start : f.end]))
                assert int(msg.x) == f.system_id  # the bytes are the frame's own
                assert source == f.system_id  # and so is the key it was read on
                seen.append((f.system_id, int(msg.x)))
    counts = link.downlink_loss.counts
    assert counts.reordered > 0 and len(seen) == counts.delivered >= 110


def test_silence_thresholds_grow_with_the_loss() -> None:
    assert SupervisionConfig.for_link_loss(0.0) == SupervisionConfig()
    lossy = SupervisionConfig.for_link_loss(0.3)
    # silence: every frame (>= 3 per 10 Hz instant) of n instants lost
    assert lossy.silence_s == 0.5  # 0.3**15 <= 1e-7: within 1 s even at 30% loss
    n = round(lossy.setpoint_silence_s / 0.1)  # one stream alone
    assert 0.3**n <= 1e-7 < 0.3 ** (n - 1)
    assert SupervisionConfig.for_link_loss(0.01).silence_s == 0.5
    assert math.isclose(SupervisionConfig.for_link_loss(0.5).silence_s, 0.8)  # 0.5**24
    assert math.isclose(SupervisionConfig.for_link_loss(0.5).setpoint_silence_s, 2.4)


@pytest.mark.slow
def test_at_30_percent_loss_no_vehicle_looks_silent_and_a_silent_one_is_found_within_1_s() -> None:
    """The downlink's real LossyChannel (30% loss, duplication, reordering) between a
    vehicle's telemetry (ATTITUDE, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED at 10 Hz,
    HEARTBEAT at 1 Hz) and the supervision, over 6 x 10^4 report instants: no false
    silence; once the vehicle stops, the fault comes within 1 s of clock time."""
    config = SupervisionConfig.for_link_loss(0.3)
    sup = Supervisor([1], delta_m=0.5, config=config)
    sup.start(SupervisionWindow(start_at_s=0.0, mission_end_s=1e9), 0.0)
    channel: LossyChannel[tuple[int, str]] = LossyChannel(
        LinkLossConfig(loss=0.3, duplicate=0.05, reorder=0.05, seed=7)
    )
    tick_s, instants = 0.02, 60_000
    for k in range(1, instants * 5 + 1):
        t_s = k * tick_s
        if k % 5 == 0:  # a 10 Hz report instant
            frames = [(1, "ATTITUDE"), (1, "LOCAL_POSITION_NED"), (1, "POSITION_TARGET")]
            if k % 50 == 0:
                frames.append((1, "HEARTBEAT"))
            for sysid, _kind in channel.pass_frames(frames):
                sup.on_heard(sysid, t_s)
        assert sup.on_clock(t_s) == [], f"false silence at t = {t_s:.2f} s"
    stopped_s = instants * 5 * tick_s
    fault = None
    k = instants * 5
    while fault is None:
        k += 1
        faults = sup.on_clock(k * tick_s)
        fault = faults[0] if faults else None
    assert fault.cause == CAUSE_SILENT and fault.sysid == 1
    assert fault.detected_t_s - stopped_s <= 1.0


def test_the_vehicle_re_requests_a_lost_item_in_wall_time() -> None:
    wall = [0.0]
    stored: list[Any] = []

    def decide(items: Any, _t: float) -> MissionVerdict:
        stored.append(items)
        return MissionVerdict(R_ACCEPTED)

    gcs, wire = MavlinkCodec(255, 190), MavlinkCodec(0, 0)

    def from_gcs(message: Any) -> Any:
        (decoded,) = wire.decode(gcs.encode(message))
        return decoded

    protocol = MissionProtocol(
        1, 1, decide=decide, clear=lambda _t: MissionVerdict(R_ACCEPTED), wall_clock=lambda: wall[0]
    )
    items = leader_items(3)
    (request,) = protocol.handle(from_gcs(mav.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    assert request.seq == 0
    assert protocol.poll() == []  # the clock t_s stands still; wall time too
    wall[0] = 0.3  # the item was lost: 0.3 wall s later (t_s still 0) ask again
    (again,) = protocol.poll()
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0
    assert protocol.poll() == []  # not before another 0.25 s
    for item in items:
        protocol.handle(from_gcs(item.to_message(1, 1)), 0.0)
    assert len(stored) == 1 and not protocol.busy
    wall[0] = 10.0
    assert protocol.poll() == []  # nothing to ask for once the upload is done
