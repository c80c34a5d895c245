"""A keyed vehicle process acts only on signed, genuine, fresh frames (issue 11, vehicle side).

`vehicle.signed_input.SignedInput` between the bus and a real `VehicleHost`, wired as the
bus shell wires it (`Rig`: a sample on `cdf/mav/<k>/in` -> accept -> `receive`; on a peer's
out key -> accept -> `receive_peer`; notices -> `VehicleHost.notify`), fed real frames:

- every forgery is acted on by no vehicle (the frames handed to the host are counted:
  0 required): an unsigned force-disarm from system 77, a frame signed with another key, a
  genuine frame replayed on its key and copied to another vehicle's key, a leader setpoint
  forged in the leader's name (the followers keep the genuine one), a forged GCS HEARTBEAT
  (the link-loss clock is not refreshed), an unsigned SETUP_SIGNING;
- the far-future poisoning frame leaves the stream alone: the next genuine frame is taken;
- a signed SETUP_SIGNING rotates the key process-wide (the old key is then refused, the
  vehicles sign with the new one, the copy for another hosted vehicle is a silent repeat);
- one STATUSTEXT per source, under a flood; one log line per (source, verdict), no key;
- what the vehicles send is signed (link id OUT_LINK_ID) and verifies at the ground station;
- the bus shell (`BusLink._serve`, driven through its queue without zenoh): forged HEARTBEATs
  never refresh its wall-time link clock, and the stopped line carries the counts.
"""

from __future__ import annotations

import itertools
import json
import struct
from collections.abc import Iterable
from typing import Any

import pytest

from fleet_wire.clock import ClockTick
from fleet_wire.decoder import WireDecoder
from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import GeodeticHome, MavlinkCodec, MavlinkMessage, mav
from fleet_wire.mission_items import R_ACCEPTED
from fleet_wire.signing import (
    OK,
    OUT_LINK_ID,
    FrameSigner,
    SignatureVerifier,
    SigningKey,
    signing_timestamp,
)
from tests.contract.hosts import Formation
from vehicle.airframe import AirframeParams
from vehicle.bus_link import BusLink, BusLinkConfig
from vehicle.fleet_config import FleetConfig, FleetVehicle
from vehicle.host import VehicleHost
from vehicle.signed_input import NOTICE_TEXT, SignedInput

pytestmark = pytest.mark.contract

KEY = SigningKey(bytes(range(32)))
OTHER_KEY = SigningKey(bytes(range(100, 132)))
NEW_KEY = SigningKey(bytes(range(50, 82)))
NOW_S = 1_797_000_000.0
ALPHAS = {4: (0.5, 0.25, 0.25), 5: (0.2, 0.4, 0.4)}
FORMATION = Formation(ALPHAS, 3.0, takeoff_altitude_m=3.0)


class Clock:
    """Wall time (Unix s) that moves 1 ms per reading: every signer's stamps stay fresh."""

    def __init__(self, t_s: float = NOW_S) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        self.t_s += 0.001
        return self.t_s


def frames_of(data: bytes) -> list[bytes]:
    return WireDecoder().frame_bytes("k", data)


class Rig:
    """A keyed vehicle process without sockets: SignedInput in front of a VehicleHost."""

    def __init__(self, host: VehicleHost, key: SigningKey = KEY) -> None:
        self.clock = Clock()
        self.host = host
        self.logs: list[str] = []
        self.signing = SignedInput(
            key, host.sysids, name="test", clock=self.clock, log=self.logs.append
        )
        host.frame_signer = self.signing.sign
        self.acted_on = 0  # frames handed to the host
        self.sent: dict[int, list[MavlinkMessage]] = {s: [] for s in host.sysids}
        self.sent_frames: list[tuple[int, bytes]] = []
        self._parsers = {s: MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID) for s in host.sysids}

    def _out(self, sysid: int, data: bytes) -> None:
        self.sent_frames += [(sysid, f) for f in frames_of(data)]
        self.sent[sysid] += self._parsers[sysid].decode(data)

    def _notices(self) -> None:
        for sysid, text in self.signing.take_notices():
            self._out(sysid, self.host.notify(sysid, mav.MAV_SEVERITY_WARNING, text))

    def on_in(self, sysid: int, data: bytes) -> None:
        """A sample on cdf/mav/<sysid>/in."""
        accepted = self.signing.accept(sysid, "in", data)
        self._notices()
        if accepted:
            self.acted_on += len(frames_of(accepted))
            self._out(sysid, self.host.receive(sysid, accepted, self.host.t_s))

    def on_peer(self, leader: int, data: bytes) -> None:
        """A sample on cdf/mav/<leader>/out (a leader hosted elsewhere)."""
        accepted = self.signing.accept(leader, "out", data)
        self._notices()
        if accepted:
            self.acted_on += len(frames_of(accepted))
            self.host.receive_peer(leader, accepted, self.host.t_s)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            for sysid, data in self.host.step(self.host.t_s + self.host.period_s).items():
                self._out(sysid, data)

    def texts(self, sysid: int) -> list[str]:
        """The signing notices this vehicle sent (its STATUSTEXTs that say 'dropped')."""
        return [
            str(m.text)
            for m in self.sent[sysid]
            if m.get_type() == "STATUSTEXT" and str(m.text).endswith(" dropped")
        ]

    def types(self, sysid: int) -> list[str]:
        return [m.get_type() for m in self.sent[sysid]]


class Gcs:
    """The ground station: signs each vehicle's in key with link id = that sysid."""

    def __init__(self, rig: Rig, key: SigningKey = KEY, sysid: int = GCS_SYSTEM_ID) -> None:
        self.rig = rig
        self.codec = MavlinkCodec(sysid, GCS_COMPONENT_ID)
        self.signers = {s: FrameSigner(key, s, rig.clock) for s in range(1, 256)}

    def frame(self, sysid: int, message: MavlinkMessage) -> bytes:
        return self.signers[sysid].sign(self.codec.encode(message))

    def send(self, sysid: int, message: MavlinkMessage) -> list[MavlinkMessage]:
        before = len(self.rig.sent[sysid])
        self.rig.on_in(sysid, self.frame(sysid, message))
        return self.rig.sent[sysid][before:]

    def command(self, sysid: int, cmd: int, *params: float) -> int | None:
        p = [*params, *([0.0] * (7 - len(params)))]
        answers = self.send(sysid, mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        acks = [int(m.result) for m in answers if m.get_type() == "COMMAND_ACK"]
        return acks[-1] if acks else None

    def upload(self, sysid: int, items: list[Any]) -> int:
        pending = self.send(sysid, mav.MAVLink_mission_count_message(sysid, 1, len(items), 0))
        for _ in range(10 * len(items) + 10):
            acks = [int(m.type) for m in pending if m.get_type() == "MISSION_ACK"]
            if acks:
                return acks[-1]
            requests = [m for m in pending if m.get_type() == "MISSION_REQUEST_INT"]
            pending = []
            for m in requests:
                pending += self.send(sysid, items[int(m.seq)].to_message(sysid, 1))
        raise AssertionError("no MISSION_ACK")


def gcs_heartbeat() -> MavlinkMessage:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


def force_disarm(sysid: int) -> MavlinkMessage:
    return mav.MAVLink_command_long_message(
        sysid, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0
    )


def setup_signing(target: int, key: SigningKey, initial_timestamp: int = 0) -> MavlinkMessage:
    return mav.MAVLink_setup_signing_message(target, 1, list(key.secret), initial_timestamp)


def leader_setpoint(ned_m: tuple[float, float, float]) -> MavlinkMessage:
    return mav.MAVLink_position_target_local_ned_message(
        0, mav.MAV_FRAME_LOCAL_NED, 0x800, *ned_m, 0, 0, 0, 0, 0, 0, 0, 0
    )


def armed_rig(sysids: Iterable[int] = (1, 2)) -> tuple[Rig, Gcs]:
    """A keyed process of these vehicles, armed by a signed command."""
    rig = Rig(FORMATION.host(sysids))
    gcs = Gcs(rig)
    rig.step()
    items = FORMATION.missions()
    for s in rig.host.sysids:
        assert gcs.upload(s, items[s]) == R_ACCEPTED
        assert gcs.command(s, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
        assert rig.host.autopilot(s).armed
    return rig, gcs


# --- forgeries: acted on by nobody --------------------------------------------------------------


def test_an_unsigned_force_disarm_from_a_stranger_is_not_acted_on() -> None:
    rig, _ = armed_rig()
    acted = rig.acted_on
    stranger = MavlinkCodec(77, 1)
    rig.on_in(1, stranger.encode(force_disarm(1)))
    rig.on_in(1, MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID).encode(force_disarm(1)))
    assert rig.acted_on == acted  # 0 frames acted on
    assert rig.host.autopilot(1).armed
    assert "COMMAND_ACK" not in rig.types(1)[-3:]
    assert rig.signing.dropped["unsigned"] == 2
    assert rig.signing.dropped_by_source == {77: 1, GCS_SYSTEM_ID: 1}
    assert rig.texts(1)[-2:] == [
        "unsigned frames from system 77 dropped",
        f"unsigned frames from system {GCS_SYSTEM_ID} dropped",
    ]


def test_a_command_signed_with_another_key_is_not_acted_on() -> None:
    rig, _ = armed_rig()
    acted = rig.acted_on
    forger = Gcs(rig, OTHER_KEY)
    rig.on_in(1, forger.frame(1, force_disarm(1)))
    assert rig.acted_on == acted
    assert rig.host.autopilot(1).armed
    assert rig.signing.dropped["bad_signature"] == 1
    assert rig.texts(1)[-1] == f"badly signed frames from system {GCS_SYSTEM_ID} dropped"


def test_a_genuine_frame_replayed_or_copied_to_another_vehicle_is_not_acted_on() -> None:
    rig, gcs = armed_rig((1, 2))
    frame = gcs.frame(1, force_disarm(1))
    copy_for_2 = gcs.frame(1, force_disarm(2))  # genuine, signed for vehicle 1's key
    rig.on_in(2, copy_for_2)  # copied to vehicle 2's key
    assert rig.host.autopilot(2).armed
    assert rig.signing.dropped["misplaced"] == 1
    acted = rig.acted_on
    rig.on_in(1, frame)
    assert rig.acted_on == acted + 1 and not rig.host.autopilot(1).armed  # the genuine one
    assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    acted = rig.acted_on
    rig.on_in(1, frame)  # replayed on its own key
    rig.on_in(2, frame)  # and copied to another vehicle's
    assert rig.acted_on == acted
    assert rig.host.autopilot(1).armed and rig.host.autopilot(2).armed
    assert rig.signing.dropped["replayed"] == 1
    assert rig.signing.dropped["misplaced"] == 2


def test_the_far_future_poisoning_frame_does_not_block_the_genuine_stream() -> None:
    rig, gcs = armed_rig((1,))
    genuine = gcs.frame(1, force_disarm(1))
    future = FrameSigner(OTHER_KEY, 1, lambda: NOW_S + 10 * 365 * 86400.0)
    poison = bytearray(future.sign(gcs.codec.encode(force_disarm(1))))
    acted = rig.acted_on
    rig.on_in(1, bytes(poison))
    assert rig.acted_on == acted and rig.host.autopilot(1).armed
    rig.on_in(1, genuine)
    assert rig.acted_on == acted + 1
    assert not rig.host.autopilot(1).armed  # accepted: the stream was not poisoned


def test_a_leader_setpoint_forged_in_the_leaders_name_is_not_tracked() -> None:
    # followers 4 and 5 hosted here; leaders 1-3 elsewhere (their out keys read by the process)
    rig = Rig(FORMATION.host((4, 5)))
    gcs = Gcs(rig)
    rig.step()
    items = FORMATION.missions()
    for f in (4, 5):
        assert gcs.upload(f, items[f]) == R_ACCEPTED
    leader = {s: MavlinkCodec(s, 1) for s in (1, 2, 3)}
    signer = {s: FrameSigner(KEY, OUT_LINK_ID, rig.clock) for s in (1, 2, 3)}
    genuine = signer[1].sign(leader[1].encode(leader_setpoint((1.0, 2.0, -3.0))))
    rig.on_peer(1, genuine)  # judged once, heard by both followers (not a replay)
    for f in (4, 5):
        assert rig.host.endpoint(f).leader_setpoints[1].position_enu_m == (2.0, 1.0, 3.0)
    assert rig.signing.dropped.total() == 0
    acted = rig.acted_on
    forged = leader[1].encode(leader_setpoint((50.0, 50.0, -3.0)))
    rig.on_peer(1, forged)  # unsigned
    rig.on_peer(1, FrameSigner(OTHER_KEY, OUT_LINK_ID, rig.clock).sign(forged))
    rig.on_peer(1, genuine)  # a replay of the leader's own
    rig.on_peer(1, signer[2].sign(leader[2].encode(leader_setpoint((50.0, 50.0, -3.0)))))
    rig.on_peer(1, FrameSigner(KEY, 9, rig.clock).sign(forged))  # link id of an in key
    assert rig.acted_on == acted
    for f in (4, 5):
        assert rig.host.endpoint(f).leader_setpoints[1].position_enu_m == (2.0, 1.0, 3.0)
    d = rig.signing.dropped
    assert (d["unsigned"], d["bad_signature"], d["replayed"], d["misplaced"]) == (1, 1, 1, 2)
    # reported once per source, by every hosted vehicle (they all hear the leader's key)
    for f in (4, 5):
        assert rig.texts(f) == ["unsigned frames from system 1 dropped",
                                "misplaced frames from system 2 dropped"]  # fmt: skip


def test_a_forged_gcs_heartbeat_does_not_refresh_the_link_loss_clock() -> None:
    rig = Rig(FORMATION.host((1,)))
    rig.step()
    hb = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID).encode(gcs_heartbeat())
    rig.on_in(1, hb)
    rig.on_in(1, Gcs(rig, OTHER_KEY).frame(1, gcs_heartbeat()))
    assert rig.acted_on == 0
    assert rig.host.gcs_heartbeats == 0
    assert rig.host.endpoint(1).last_gcs_heartbeat_t_s is None
    Gcs(rig).send(1, gcs_heartbeat())  # the genuine one counts
    assert rig.host.gcs_heartbeats == 1
    assert rig.host.endpoint(1).last_gcs_heartbeat_t_s == rig.host.t_s


# --- SETUP_SIGNING --------------------------------------------------------------------------


def test_an_unsigned_or_forged_setup_signing_is_ignored() -> None:
    rig, gcs = armed_rig((1,))
    plain = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    rig.on_in(1, plain.encode(setup_signing(1, NEW_KEY)))
    rig.on_in(1, Gcs(rig, OTHER_KEY).frame(1, setup_signing(1, NEW_KEY)))
    # genuine but from a vehicle, not the ground station: refused too
    rig.on_in(1, Gcs(rig, KEY, sysid=7).frame(1, setup_signing(1, NEW_KEY)))
    assert rig.signing.key_rotations == 0
    assert rig.signing.dropped["setup_signing_refused"] == 1
    assert rig.signing.key_id == KEY.key_id
    assert gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == mav.MAV_RESULT_ACCEPTED


def test_a_signed_setup_signing_rotates_the_key_of_the_whole_process() -> None:
    rig, gcs = armed_rig((1, 2))
    stamp = signing_timestamp(NOW_S + 3600.0)
    acted = rig.acted_on
    answers = gcs.send(1, setup_signing(1, NEW_KEY, stamp))
    assert answers == [] and rig.acted_on == acted  # consumed: never reaches the endpoint
    assert rig.signing.key_rotations == 1 and rig.signing.key_id == NEW_KEY.key_id
    # the copy for vehicle 2, signed with the key just replaced: a silent repeat
    texts = len(rig.texts(2))
    rig.on_in(2, gcs.frame(2, setup_signing(2, NEW_KEY, stamp)))
    assert rig.signing.dropped["setup_signing_repeats"] == 1
    assert rig.signing.dropped["bad_signature"] == 0 and len(rig.texts(2)) == texts
    # the old key is refused, on both vehicles
    acted = rig.acted_on
    rig.on_in(1, gcs.frame(1, force_disarm(1)))
    rig.on_in(2, gcs.frame(2, force_disarm(2)))
    assert rig.acted_on == acted
    assert rig.host.autopilot(1).armed and rig.host.autopilot(2).armed
    assert rig.signing.dropped["bad_signature"] == 2
    assert rig.texts(1)[-1] == f"badly signed frames from system {GCS_SYSTEM_ID} dropped"
    # the new key is taken, and what the vehicles send is signed with it, from the stamp on
    new_gcs = Gcs(rig, NEW_KEY)
    assert new_gcs.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == mav.MAV_RESULT_ACCEPTED
    assert not rig.host.autopilot(1).armed
    rig.sent_frames.clear()
    rig.step(50)
    verifier = SignatureVerifier(NEW_KEY, rig.clock)
    assert rig.sent_frames
    for sysid, frame in rig.sent_frames:
        assert verifier.verify_on_key(frame, sysid, "out") == OK
        assert struct.unpack("<Q", frame[-12:-6] + b"\0\0")[0] > stamp
    # nothing of either key in any log line
    for line in rig.logs:
        for key in (KEY, NEW_KEY):
            assert key.secret.hex() not in line and key.secret.hex().upper() not in line
    assert any(NEW_KEY.key_id in line for line in rig.logs)


# --- notices, logs, outgoing signatures, framing ----------------------------------------------


def test_one_statustext_per_source_under_a_flood() -> None:
    rig, _ = armed_rig((1, 2))
    stranger = MavlinkCodec(77, 1)
    flood = b"".join(stranger.encode(force_disarm(1)) for _ in range(200))
    for _ in range(5):
        rig.on_in(1, flood)
        rig.on_in(2, flood)
        rig.on_in(1, Gcs(rig, OTHER_KEY, sysid=77).frame(1, force_disarm(1)))
    rig.on_in(2, MavlinkCodec(78, 1).encode(force_disarm(2)))
    assert rig.signing.dropped["unsigned"] == 2001
    assert rig.signing.dropped_by_source == {77: 2005, 78: 1}
    assert rig.texts(1) == ["unsigned frames from system 77 dropped"]
    assert rig.texts(2) == ["unsigned frames from system 78 dropped"]
    statustexts = [m for m in rig.sent[1] if m.get_type() == "STATUSTEXT"]
    assert statustexts[-1].severity == mav.MAV_SEVERITY_WARNING
    # one log line per (source, verdict), naming no key
    assert len(rig.logs) == 3
    assert all(KEY.secret.hex() not in line for line in rig.logs)
    assert rig.host.autopilot(1).armed and rig.host.autopilot(2).armed
    assert all(len(t) <= 50 for t in (v.format(255) for v in NOTICE_TEXT.values()))


def test_what_the_vehicles_send_is_signed_for_their_out_keys() -> None:
    rig, _ = armed_rig((1, 2))
    rig.sent_frames.clear()
    rig.step(5)
    rig.on_in(1, MavlinkCodec(77, 1).encode(force_disarm(1)))  # a STATUSTEXT too
    at_gcs = SignatureVerifier(KEY, rig.clock)
    assert {s for s, _ in rig.sent_frames} == {1, 2}
    for sysid, frame in rig.sent_frames:
        assert frame[2] & 1 and frame[-13] == OUT_LINK_ID
        assert at_gcs.verify_on_key(frame, sysid, "out") == OK
    assert rig.signing.signed >= len(rig.sent_frames)


def test_frames_split_or_merged_across_samples_are_judged_whole_once() -> None:
    rig = Rig(FORMATION.host((1,)))
    gcs = Gcs(rig)
    data = b"".join(gcs.frame(1, gcs_heartbeat()) for _ in range(3))
    cuts = (5, 30, 31, 70)
    for a, b in itertools.pairwise((0, *cuts, len(data))):
        rig.on_in(1, data[a:b])
    assert rig.acted_on == 3 and rig.host.gcs_heartbeats == 3
    assert rig.signing.dropped.total() == 0
    rig.on_in(1, b"\x00garbage\xfd\x01" + gcs.frame(1, gcs_heartbeat()))
    assert rig.acted_on == 4
    assert set(rig.signing.dropped) <= {"not_a_frame"}


# --- the bus shell, without zenoh ---------------------------------------------------------------


class _Publisher:
    def __init__(self) -> None:
        self.samples: list[bytes] = []

    def put(self, data: bytes, attachment: bytes | None = None) -> None:
        self.samples.append(bytes(data))


def _fleet() -> FleetConfig:
    return FleetConfig(
        home=GeodeticHome(47.4, 8.5, 488.0),
        airframe=AirframeParams(),
        takeoff_altitude_m=3.0,
        period_s=0.02,
        leader_sysids=(1, 2),
        vehicles=tuple(FleetVehicle(s, (float(s), 0.0, 0.0)) for s in (1, 2, 3)),
    )


def _serve(link: BusLink, items: list[tuple[str, Any, bytes]]) -> dict[int, _Publisher]:
    publishers = {s: _Publisher() for s in (2, 3)}
    for item in items:
        link._queue.put(item)
    link._queue.put(("tick", None, ClockTick(0, 0.0, stop=True).encode()))
    link._serve(publishers, _Publisher())
    return publishers


@pytest.mark.parametrize("keyed", [False, True])
def test_the_bus_shell_refreshes_its_link_clock_from_genuine_heartbeats_only(keyed: bool) -> None:
    config = BusLinkConfig(name="t", sysids=(2, 3), key=KEY if keyed else None)
    link = BusLink(_fleet(), config)
    plain = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    forged = plain.encode(gcs_heartbeat())
    leader = MavlinkCodec(1, 1).encode(leader_setpoint((0.0, 0.0, -3.0)))
    publishers = _serve(link, [("in", 2, forged), ("peer", (1, None), leader)])
    stats = json.loads(json.dumps(link.stats()))
    if not keyed:  # today's behaviour: taken, and the line as it always was
        assert link._last_gcs_wall_s is not None
        assert "signing" not in stats and stats["dropped"] == {}
        return
    assert link._last_gcs_wall_s is None  # the forged HEARTBEAT refreshed nothing
    assert stats["dropped"] == {"signing_unsigned": 2}
    assert stats["signing"] == {
        "key_id": KEY.key_id,
        "accepted": 0,
        "signed": 3,
        "key_rotations": 0,
        "dropped_by_source": {"1": 1, str(GCS_SYSTEM_ID): 1},
    }
    # the notices went out signed: vehicle 2 names 245 and 1, vehicle 3 names 1
    at_gcs = SignatureVerifier(KEY)
    texts: dict[int, list[str]] = {}
    for sysid, pub in publishers.items():
        for sample in pub.samples:
            for frame in frames_of(sample):
                assert at_gcs.verify_on_key(frame, sysid, "out") == OK
            for m in MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID).decode(sample):
                texts.setdefault(sysid, []).append(str(m.text))
    assert texts == {
        2: [f"unsigned frames from system {GCS_SYSTEM_ID} dropped",
            "unsigned frames from system 1 dropped"],
        3: ["unsigned frames from system 1 dropped"],
    }  # fmt: skip
    # and a genuine HEARTBEAT does refresh it
    link2 = BusLink(_fleet(), config)
    _serve(link2, [("in", 2, FrameSigner(KEY, 2).sign(forged))])
    assert link2._last_gcs_wall_s is not None
