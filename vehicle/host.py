"""A vehicle host: k simulated vehicles in one process, each its own MAVLink system (pure core).

`VehicleHost` owns, for every hosted vehicle, an `Autopilot`, a `VehicleEndpoint` and a
`MavlinkCodec` (its own system id and sequence numbers), and the 14-entry states of all of
them in one (k, 14) array that `vehicle.flight_core.advance` moves forward in ONE batch call
per step. There are no sockets and no clock: the I/O shell calls

- `receive(sysid, data, t_s)` with bytes from the ground side for one vehicle (any split of
  the frames: each vehicle keeps its own parser); it returns that vehicle's immediate answer
  (command acks, mission-protocol replies) as bytes to send back. `gcs_heartbeats` counts
  the ground stations' HEARTBEATs the endpoints have handled (a shell that keeps a wall-time
  link clock compares it before and after);
- `receive_peer(source, data, t_s)` with bytes broadcast by vehicles of other hosts (a bus);
  `source` names the sender's stream (one parser per source), e.g. its system id;
- `step(t_s)` once per guidance period: the physics advances from the previous step's time to
  t_s under the previous setpoints (one batch call), then every autopilot updates at t_s with
  its vehicle's state and the leader setpoints its endpoint has heard, and every endpoint's
  `tick` produces the telemetry due at t_s. It returns the encoded outgoing bytes by sysid.

What one vehicle sends is what every other vehicle would hear on a shared bus: inside the host
the messages another vehicle acts on (POSITION_TARGET_LOCAL_NED for formation follow,
MISSION_CURRENT for the leaders' mission completion; `PEER_MESSAGE_TYPES`) are handed to the
other hosted endpoints directly, without a decode; the shell forwards the bytes returned by
`step`/`receive` to the ground station and to vehicles on other hosts, which feed them to their
host's `receive_peer`. Inside a host these messages go only to the vehicles whose mission
follows the sender (a follower's three leaders): the endpoint ignores every other message from
a vehicle and the autopilot reads only its leaders' setpoints, so this is what a bus would do,
without parsing 17 setpoints per broadcast in an 18-vehicle host. (A follower starts hearing
its leaders when its mission is accepted; they broadcast at 10 Hz, well within the leader
timeout, so the setpoints are fresh when the mission starts.)

Invalid input never raises out of `receive`, `receive_peer` or `step`: it is dropped and
counted by cause, and `rejected_inputs` is the host's summary (its own counts and those of every
hosted endpoint, `VehicleEndpoint.rejected_inputs`). Frames pymavlink cannot decode (garbage,
bad CRC, unknown ids) are "bad_frame"; a leader setpoint that is non-finite or out of range is
dropped by the follower's endpoint, which keeps the last valid one. Defence in depth for what
the vehicles themselves compute: a vehicle whose autopilot yields a non-finite setpoint, or
raises, is put in FAILSAFE (lands in place) and counted, the others fly on; `advance` never
sees a non-finite setpoint. Only misuse by the shell raises HostError (an unknown sysid, a step
back in time or to a non-finite time).

Batteries (`vehicle.battery`): one pack per vehicle, drained once per step by the thrust of
the state the physics reached (one vectorised update for the host); the endpoints report it
(SYS_STATUS, BATTERY_STATUS, VFR_HUD throttle) and each change of a pack's charge state is
told to its autopilot (`Autopilot.battery_state`: LOW warns, CRITICAL lands in place, or
only warns with COM_LOW_BAT_ACT = 0). Each vehicle's charge-state thresholds are its own
(its endpoint's BAT_*_THR parameters, `vehicle.parameters`, set that row only).

Simulated disturbances (`vehicle.disturbance`, wind gusts): pushes given to the constructor
are added to the pushed vehicles' states after each batch physics call, outside the compiled
kernel; the autopilots do not know of them. With none configured a step does no extra work.

Times are the fleet's shared clock t_s (s): sim time in lockstep, or a wall-derived clock in
the real-time shell (`vehicle.udp_link`). Positions are in the paper frame (x east, y north,
z up, m from the fleet's home); every vehicle of a fleet shares one home, so that leader
setpoints (LOCAL_NED from home) combine directly into follower setpoints.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fleet_wire.ids import MAX_VEHICLES, VEHICLE_COMPONENT_ID, is_vehicle_sysid
from fleet_wire.mavlink import GeodeticHome, MavlinkCodec, MavlinkMessage
from vehicle.airframe import GRAVITY_MPS2, AirframeParams, ControlGains
from vehicle.autopilot import Autopilot, AutopilotConfig, AutopilotEvent
from vehicle.battery import BatteryBank, BatteryParams, BatteryView
from vehicle.disturbance import Disturbance
from vehicle.endpoint import EndpointConfig, PeerSetpoint, StreamRates, VehicleEndpoint
from vehicle.errors import VehicleError
from vehicle.flight_core import (
    I_F,
    I_PHI,
    I_PSI,
    I_THETA,
    I_VX,
    I_VY,
    I_VZ,
    I_X,
    I_Y,
    I_Z,
    IX_POS,
    ON_GROUND_HEIGHT_M,
    STATE_SIZE,
    advance,
    hover_state,
    kinematic_state,
)
from vehicle.guidance import MotionLimits
from vehicle.mission import FollowerMission
from vehicle.mission_protocol import MissionProtocolConfig
from vehicle.setpoint import ZERO3, KinematicState, Setpoint, Vec3

DEFAULT_HOME = GeodeticHome(47.397742, 8.545594, 488.0)
"""Home of the fleet when none is configured (PX4 SITL's default home, Zurich)."""

PEER_MESSAGE_TYPES = frozenset({"POSITION_TARGET_LOCAL_NED", "MISSION_CURRENT"})
"""Message types one vehicle's endpoint acts on when they come from another vehicle."""

GUIDANCE_PERIOD_S = 0.02
"""Guidance period (s): autopilots update and the physics batch advances at 50 Hz (PX4's
position controller rate). The one source of the value: the fleet file's default
(`sim.run.files`), the in-process run and the UDP vehicle take it from here."""

_LOG = logging.getLogger(__name__)


class HostError(VehicleError, ValueError):
    """A host configuration or call that cannot be honoured (duplicate or unknown sysid...)."""


@dataclass(frozen=True)
class VehicleConfig:
    """One hosted vehicle: identity, start pose, home, take-off altitude, link settings.

    sysid: MAVLink system id (1..255; the fleet uses vehicle index + 1).
    initial_position_enu_m: start position (m, x east, y north, z up, from home); z = 0 is on
        the ground (motors off), z > 0 starts hovering.
    initial_yaw_rad: start yaw (rad, from east towards north).
    home: the fleet's home (origin of the paper frame, LOCAL_NED and GLOBAL_POSITION_INT).
    takeoff_altitude_m: MIS_TAKEOFF_ALT, take-off height above home (m).
    rates: default stream rates (Hz, of the clock t_s).
    leader_sysids: the system ids a follower may follow (None: any other vehicle).
    autopilot: autopilot parameters (None: defaults).
    mission: mission-protocol limits and timeouts (s of t_s).
    """

    sysid: int
    initial_position_enu_m: Vec3 = (0.0, 0.0, 0.0)
    initial_yaw_rad: float = 0.0
    home: GeodeticHome = DEFAULT_HOME
    takeoff_altitude_m: float = 10.0
    rates: StreamRates = field(default_factory=StreamRates)
    leader_sysids: frozenset[int] | None = None
    autopilot: AutopilotConfig | None = None
    mission: MissionProtocolConfig = field(default_factory=MissionProtocolConfig)

    def __post_init__(self) -> None:
        if not is_vehicle_sysid(self.sysid):  # 245..255 are the ground stations' (fleet_wire.ids)
            raise HostError(f"sysid must be 1..{MAX_VEHICLES}, got {self.sysid}")
        if not all(math.isfinite(c) for c in self.initial_position_enu_m):
            raise HostError(f"vehicle {self.sysid}: initial position must be finite")
        if self.initial_position_enu_m[2] < 0.0:
            raise HostError(f"vehicle {self.sysid}: initial position is below the ground")


class _LoggedAutopilot(Autopilot):
    """An Autopilot whose drained events are also kept for the onboard log, once `tap` is a
    list (the endpoint drains the queue to send STATUSTEXT; the log gets the same events)."""

    tap: list[AutopilotEvent] | None = None

    def drain_events(self) -> list[AutopilotEvent]:
        events = super().drain_events()
        if self.tap is not None:
            self.tap.extend(events)
        return events


class _Hosted:
    """One hosted vehicle's parts (the row of the batch state array is its index)."""

    __slots__ = ("autopilot", "codec", "config", "endpoint", "index", "parser", "setpoint")

    def __init__(
        self, index: int, config: VehicleConfig, autopilot: Autopilot, endpoint: VehicleEndpoint
    ) -> None:
        self.index = index
        self.config = config
        self.autopilot = autopilot
        self.endpoint = endpoint
        self.codec = MavlinkCodec(config.sysid, VEHICLE_COMPONENT_ID)
        self.parser = MavlinkCodec(config.sysid, VEHICLE_COMPONENT_ID)  # ground -> vehicle
        self.setpoint: Setpoint | None = None


class VehicleHost:
    """k simulated vehicles, one batch physics call per step (see the module docstring).

    configs: one VehicleConfig per vehicle (distinct sysids).
    airframe, gains: shared by every hosted vehicle.
    period_s: nominal guidance period (s); `run` steps by it. `step` accepts any later t_s.
    t0_s: the clock reading (s) at which the vehicles are in their initial state.
    disturbances: simulated pushes on hosted vehicles (`vehicle.disturbance`), applied to
        the states after each batch physics call; unknown to the autopilots. Each one's sysid
        must be hosted here. None configured (the default): nothing is added to a step.
    battery: every hosted vehicle's pack (`vehicle.battery.BatteryParams`; None: defaults).
    epoch_ns: the run's epoch, UTC ns at simulated time 0 (`sim run` passes the one of its
        record's log times): SYSTEM_TIME then tells epoch + simulated time, the timebase of
        the run's MCAP, tlog and ULog; None: time_unix_usec 0 ("unknown").
    """

    def __init__(
        self,
        configs: Sequence[VehicleConfig],
        airframe: AirframeParams | None = None,
        gains: ControlGains | None = None,
        period_s: float = GUIDANCE_PERIOD_S,
        t0_s: float = 0.0,
        disturbances: Sequence[Disturbance] = (),
        battery: BatteryParams | None = None,
        epoch_ns: int | None = None,
    ) -> None:
        if not configs:
            raise HostError("a host needs at least one vehicle")
        sysids = [c.sysid for c in configs]
        if len(set(sysids)) != len(sysids):
            raise HostError(f"duplicate system ids in {sysids}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise HostError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.airframe = airframe if airframe is not None else AirframeParams()
        self.gains = gains if gains is not None else ControlGains()
        self.period_s = float(period_s)
        self._t_s = float(t0_s)
        n = len(configs)
        self._states: NDArray[np.float64] = np.empty((n, STATE_SIZE), dtype=np.float64)
        self._pos_d = np.zeros((n, 3), dtype=np.float64)
        self._vel_d = np.zeros((n, 3), dtype=np.float64)
        self._acc_d = np.zeros((n, 3), dtype=np.float64)
        self._yaw_d = np.zeros(n, dtype=np.float64)
        self._armed = np.zeros(n, dtype=np.bool_)
        self._vehicles: list[_Hosted] = []
        self._by_sysid: dict[int, _Hosted] = {}
        self._peer_parsers: dict[Hashable, MavlinkCodec] = {}
        self._peer_index: dict[int, tuple[_Hosted, ...]] | None = None
        """Leader sysid -> the hosted followers of its messages, in row order (None: to be
        built; any accepted mission change makes it stale)."""
        self._gcs_heartbeats = 0
        self._rejected: Counter[str] = Counter()
        limits = MotionLimits.from_airframe(self.airframe)
        self._mass_kg = self.airframe.mass_kg
        self.batteries = BatteryBank(
            n,
            battery if battery is not None else BatteryParams(),
            hover_thrust_n=self._mass_kg * GRAVITY_MPS2,
            max_thrust_n=self.airframe.max_thrust_n,
        )
        """The hosted vehicles' packs (row = the vehicle's index)."""
        for index, cfg in enumerate(configs):
            self._states[index] = hover_state(cfg.initial_position_enu_m, cfg.initial_yaw_rad)
            autopilot = _LoggedAutopilot(cfg.sysid, cfg.takeoff_altitude_m, cfg.autopilot)
            endpoint = VehicleEndpoint(
                EndpointConfig(
                    system_id=cfg.sysid,
                    home=cfg.home,
                    rates=cfg.rates,
                    leader_sysids=cfg.leader_sysids,
                    takeoff_altitude_m=cfg.takeoff_altitude_m,
                    mission=cfg.mission,
                    uid=cfg.sysid,
                    limits=limits,
                    unix_epoch_us=None if epoch_ns is None else epoch_ns // 1000,
                ),
                autopilot,
                kinematic_state(self._states[index], self._t_s),
                on_gcs_heartbeat=self._gcs_heartbeat_hook(autopilot),
                on_leader_mission_complete=autopilot.leader_mission_complete,
                battery=BatteryView(self.batteries, index),
            )
            hosted = _Hosted(index, cfg, autopilot, endpoint)
            self._vehicles.append(hosted)
            self._by_sysid[cfg.sysid] = hosted
            autopilot.on_mission_change = self._peer_index_stale
        for d in disturbances:
            if d.sysid not in self._by_sysid:
                raise HostError(f"disturbance of vehicle {d.sysid}: not hosted here ({sysids})")
        self._disturbances: list[tuple[int, Disturbance]] = [
            (self._by_sysid[d.sysid].index, d) for d in disturbances
        ]
        """(row, disturbance) of the pushes still to come or acting (expired ones dropped)."""
        self.on_peer_bytes: Callable[[int, bytes], None] | None = None
        """Optional hook: called with (sysid, bytes) for everything a hosted vehicle sends, so
        that a transport can broadcast it to vehicles of other hosts (the same bytes that
        `step` and `receive` return)."""
        self.frame_signer: Callable[[int, bytes], bytes] | None = None
        """Optional: signs each frame a hosted vehicle sends, called with (sysid, frame)
        (`vehicle.signed_input.SignedInput.sign`); None (the default): frames go unsigned."""

    # --- read-only views ---------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """The clock reading (s) of the current states (the last step's t_s)."""
        return self._t_s

    @property
    def sysids(self) -> tuple[int, ...]:
        """System ids of the hosted vehicles, in row order."""
        return tuple(v.config.sysid for v in self._vehicles)

    @property
    def gcs_heartbeats(self) -> int:
        """HEARTBEATs from a ground station (MAV_TYPE_GCS) handled so far, every hosted vehicle
        together: each one its endpoint took as a ground station's (which also refreshed that
        vehicle's link-loss clock, `Autopilot.gcs_heartbeat`); `receive_peer` never adds."""
        return self._gcs_heartbeats

    @property
    def rejected_inputs(self) -> dict[str, int]:
        """Inputs dropped or refused so far, by cause, every hosted vehicle together: a new
        dict (a snapshot, sorted by cause; causes that never happened are absent).

        The host's own causes: "bad_frame" (bytes pymavlink could not decode: garbage, bad
        CRC, unknown message ids, impossible lengths), "bad_time" (a receive at a non-finite
        t_s), "non_finite_setpoint" (a vehicle's autopilot produced one: that vehicle was put
        in FAILSAFE), "vehicle_fault" (a vehicle's autopilot or endpoint raised: logged, the
        vehicle put in FAILSAFE), "encode_error" (an outgoing message that could not be
        packed: logged and not sent). The endpoints' causes are listed in
        `VehicleEndpoint.rejected_inputs` (peer setpoints, commands, missions, parameters).
        """
        total: Counter[str] = Counter(self._rejected)
        for v in self._vehicles:
            total.update(v.endpoint.rejected_inputs)
        return {cause: total[cause] for cause in sorted(total)}

    def autopilot(self, sysid: int) -> Autopilot:
        """The autopilot of a hosted vehicle."""
        return self._get(sysid).autopilot

    def endpoint(self, sysid: int) -> VehicleEndpoint:
        """The MAVLink endpoint of a hosted vehicle."""
        return self._get(sysid).endpoint

    def state(self, sysid: int) -> KinematicState:
        """The kinematic state of a hosted vehicle at `t_s`."""
        return kinematic_state(self._states[self._get(sysid).index], self._t_s)

    def position_enu_m(self, sysid: int) -> Vec3:
        """Position (m, x east, y north, z up, from home) of a hosted vehicle at `t_s`."""
        row = self._states[self._get(sysid).index, IX_POS]
        return (float(row[0]), float(row[1]), float(row[2]))

    def states(self) -> NDArray[np.float64]:
        """A copy of the (k, 14) state array (row order of `sysids`)."""
        return self._states.copy()

    # --- for the onboard log (vehicle.onboard_log) --------------------------------------------

    def control_arrays(
        self,
    ) -> tuple[
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.bool_],
    ]:
        """(states (k, 14), pos_d, vel_d, acc_d (k, 3), yaw_d (k,), armed (k,)): the live
        arrays (not copies; do not modify) after the last step: the states at t_s and the
        setpoints the physics tracks over the next period (row order of `sysids`)."""
        return self._states, self._pos_d, self._vel_d, self._acc_d, self._yaw_d, self._armed

    def enable_event_log(self) -> None:
        """From now on keep every autopilot event for `drain_logged_events`."""
        for v in self._vehicles:
            if isinstance(v.autopilot, _LoggedAutopilot) and v.autopilot.tap is None:
                v.autopilot.tap = []

    def drain_logged_events(self) -> list[tuple[int, AutopilotEvent]]:
        """(sysid, event) of every autopilot event since the last call (after
        `enable_event_log`), vehicle by vehicle, oldest first."""
        out: list[tuple[int, AutopilotEvent]] = []
        for v in self._vehicles:
            tap = v.autopilot.tap if isinstance(v.autopilot, _LoggedAutopilot) else None
            if tap:
                out += [(v.config.sysid, e) for e in tap]
                tap.clear()
        return out

    def _get(self, sysid: int) -> _Hosted:
        hosted = self._by_sysid.get(sysid)
        if hosted is None:
            raise HostError(f"vehicle {sysid} is not hosted here (hosted: {list(self._by_sysid)})")
        return hosted

    def _gcs_heartbeat_hook(self, autopilot: Autopilot) -> Callable[[float], None]:
        """The endpoint's on_gcs_heartbeat: count it, then refresh the autopilot's link clock."""

        def on_gcs_heartbeat(t_s: float) -> None:
            self._gcs_heartbeats += 1
            autopilot.gcs_heartbeat(t_s)

        return on_gcs_heartbeat

    # --- input -------------------------------------------------------------------------------

    def receive(self, sysid: int, data: bytes, t_s: float) -> bytes:
        """Feed bytes from the ground side to vehicle `sysid`; returns its immediate answers.

        Frames may be split across calls. Messages addressed to another system are ignored by
        the endpoint. t_s should not be earlier than the last step's t_s.
        """
        hosted = self._get(sysid)
        if not math.isfinite(t_s):
            self._rejected["bad_time"] += 1
            return b""
        out: list[MavlinkMessage] = []
        endpoint = hosted.endpoint
        for message in self._decode(hosted.parser, data):
            out += endpoint.handle(message, t_s)  # never raises
        return self._send(hosted, out, t_s)

    def receive_peer(self, source: Hashable, data: bytes, t_s: float) -> None:
        """Feed bytes broadcast by vehicles of another host (one parser per `source`).

        The hosted followers of the sender hear its messages of `PEER_MESSAGE_TYPES`.
        """
        if not math.isfinite(t_s):
            self._rejected["bad_time"] += 1
            return
        parser = self._peer_parsers.get(source)
        if parser is None:
            parser = self._peer_parsers[source] = MavlinkCodec(0, 0)
        for message in self._decode(parser, data):
            if message.get_type() in PEER_MESSAGE_TYPES:
                self._deliver_to_peers(int(message.get_srcSystem()), message, t_s)

    def _decode(self, parser: MavlinkCodec, data: bytes) -> list[MavlinkMessage]:
        """The messages of `data` (and earlier partial frames); undecodable frames counted."""
        bad_before = parser.bad_frames
        try:
            messages = parser.decode(data)
        except Exception:  # pymavlink is robust_parsing; this is defence in depth
            _LOG.exception("a MAVLink parser failed on %d bytes; they are dropped", len(data))
            self._rejected["bad_frame"] += 1
            return []
        bad = parser.bad_frames - bad_before
        if bad > 0:
            self._rejected["bad_frame"] += bad
        return messages

    def _deliver_to_peers(self, sender: int, message: MavlinkMessage, t_s: float) -> None:
        """A leader's message to the hosted followers whose mission names it (indexed: issue
        15 measured the scan of every hosted vehicle at 7% of the loop at 18 UAVs, 20% at
        234)."""
        index = self._peer_index
        if index is None:
            index = self._peer_index = self._build_peer_index()
        followers = index.get(sender, ())
        if not followers:
            return
        if message.get_type() == "POSITION_TARGET_LOCAL_NED":  # decoded once for all
            try:
                peer = PeerSetpoint.of(message, t_s)
            except Exception:  # defence in depth, as VehicleEndpoint.handle
                self._rejected["bad_frame"] += 1
                _LOG.exception("vehicle %d: undecodable setpoint dropped", sender)
                return
            if peer is not None:
                for other in followers:
                    other.endpoint.hear_leader_setpoint(peer)
            return
        for other in followers:
            other.endpoint.handle(message, t_s)

    def _build_peer_index(self) -> dict[int, tuple[_Hosted, ...]]:
        followers: dict[int, list[_Hosted]] = {}
        for other in self._vehicles:
            mission = other.autopilot.mission
            if isinstance(mission, FollowerMission):
                for leader in dict.fromkeys(mission.leader_sysids):
                    followers.setdefault(leader, []).append(other)
        return {leader: tuple(hosted) for leader, hosted in followers.items()}

    def _peer_index_stale(self) -> None:
        self._peer_index = None

    # --- the periodic step -------------------------------------------------------------------

    def step(self, t_s: float) -> dict[int, bytes]:
        """Advance every vehicle to t_s and return the bytes each one sends (by sysid).

        Physics: one batch `advance` from the previous t_s to t_s under the setpoints of the
        previous step (a vehicle without a setpoint has its motors off). Then, per vehicle, in
        row order: autopilot.update(t_s, state, leader setpoints heard so far), endpoint.tick.
        A t_s equal to the current one only updates (no physics); an earlier or a non-finite
        one raises HostError. Nothing a vehicle computes makes it raise: a vehicle whose
        autopilot fails (a non-finite setpoint, an exception) is put in FAILSAFE and counted
        (`rejected_inputs`), and the others fly on.
        """
        if not math.isfinite(t_s):
            raise HostError(f"step to a non-finite time t = {t_s!r} s")
        dt_s = t_s - self._t_s
        if dt_s < -1e-9:
            raise HostError(f"step to t = {t_s} s is before the host's t = {self._t_s} s")
        battery_changed: set[int] = set()
        if dt_s > 1e-9:
            self._advance(dt_s)
            if self._disturbances:  # only when some are configured: none costs nothing
                self._disturb(self._t_s, t_s)
            changed = self.batteries.update(dt_s, self._states[:, I_F] * self._mass_kg)
            if changed.size:
                battery_changed = set(changed.tolist())
        self._t_s = t_s
        out: dict[int, bytes] = {}
        rows = self._states.tolist()  # one conversion for all vehicles (hot path)
        pos_d: list[Vec3] = []
        vel_d: list[Vec3] = []
        acc_d: list[Vec3] = []
        yaw_d: list[float] = []
        for hosted, r in zip(self._vehicles, rows, strict=True):
            state = KinematicState(
                t_s,
                (r[I_X], r[I_Y], r[I_Z]),
                (r[I_VX], r[I_VY], r[I_VZ]),
                r[I_PHI],
                r[I_THETA],
                r[I_PSI],
                r[I_Z] <= ON_GROUND_HEIGHT_M,
            )
            if battery_changed and hosted.index in battery_changed:
                self._battery_changed(hosted, t_s, state)
            sp = self._update_vehicle(hosted, t_s, state)
            hosted.setpoint = sp
            if sp is None:  # motors off; the setpoint rows are not used
                self._armed[hosted.index] = False
                pos_d.append(state.position_enu_m)
                vel_d.append(ZERO3)
                acc_d.append(ZERO3)
                yaw_d.append(r[I_PSI])
            else:
                self._armed[hosted.index] = True
                pos_d.append(sp.position_enu_m)
                vel_d.append(sp.velocity_enu_m_s)
                acc_d.append(sp.accel_enu_m_s2)
                yaw_d.append(sp.yaw_rad)
            data = self._send(hosted, self._tick_vehicle(hosted, t_s, state, sp), t_s)
            if data:
                out[hosted.config.sysid] = data
        self._pos_d[:] = pos_d
        self._vel_d[:] = vel_d
        self._acc_d[:] = acc_d
        self._yaw_d[:] = yaw_d
        return out

    def _battery_changed(self, hosted: _Hosted, t_s: float, state: KinematicState) -> None:
        """Tell the autopilot its pack's new charge state (an error is logged and counted)."""
        bank, row = self.batteries, hosted.index
        try:
            hosted.autopilot.battery_state(t_s, state, bank.charge_state(row), bank.remaining(row))
        except Exception:
            self._rejected["vehicle_fault"] += 1
            _LOG.exception("vehicle %d: battery failsafe failed", hosted.config.sysid)

    def _advance(self, dt_s: float) -> None:
        """The batch physics over dt_s (s). The setpoint rows are finite by construction
        (`_update_vehicle`); should one not be, its vehicle holds its measured position for
        this period instead (counted), rather than the whole host stopping."""
        args = (self._pos_d, self._vel_d, self._acc_d, self._yaw_d, self._armed, dt_s)
        try:
            advance(self._states, *args, self.airframe, self.gains, out=self._states)
        except ValueError:
            bad = ~(
                np.isfinite(self._pos_d).all(axis=1)
                & np.isfinite(self._vel_d).all(axis=1)
                & np.isfinite(self._acc_d).all(axis=1)
                & np.isfinite(self._yaw_d)
            )
            if not bad.any():
                raise  # not a setpoint problem: a bug of the host, not of an input
            self._rejected["non_finite_setpoint"] += int(bad.sum())
            sysids = [self._vehicles[i].config.sysid for i in np.flatnonzero(bad)]
            _LOG.error("vehicles %s: non-finite setpoints replaced by a hold", sysids)
            self._pos_d[bad] = self._states[bad][:, IX_POS]
            self._vel_d[bad] = 0.0
            self._acc_d[bad] = 0.0
            self._yaw_d[bad] = self._states[bad, I_PSI]
            advance(self._states, *args, self.airframe, self.gains, out=self._states)

    def _disturb(self, t0_s: float, t1_s: float) -> None:
        """The disturbances' effect over the step [t0_s, t1_s) (`vehicle.disturbance`): for
        the overlap tau (s) with a window, velocity += a tau and position += a tau^2 / 2 (the
        push taken as acting at the end of the step); a vehicle on the ground is not moved,
        and none is pushed below it. Disturbances whose window has passed are dropped."""
        states = self._states
        for row, d in self._disturbances:
            tau = d.overlap_s(t0_s, t1_s)
            if tau <= 0.0 or states[row, I_Z] <= ON_GROUND_HEIGHT_M:
                continue
            ax, ay, az = d.accel_enu_m_s2
            half = 0.5 * tau * tau
            states[row, I_VX] += ax * tau
            states[row, I_VY] += ay * tau
            states[row, I_VZ] += az * tau
            states[row, I_X] += ax * half
            states[row, I_Y] += ay * half
            states[row, I_Z] += az * half
            if states[row, I_Z] < 0.0:
                states[row, I_Z] = 0.0
                states[row, I_VZ] = max(0.0, states[row, I_VZ])
        self._disturbances = [(row, d) for row, d in self._disturbances if d.end_t_s > t1_s]

    def _update_vehicle(
        self, hosted: _Hosted, t_s: float, state: KinematicState
    ) -> Setpoint | None:
        """The vehicle's autopilot update, never raising and never non-finite.

        A non-finite setpoint, or an exception, puts that vehicle in FAILSAFE (counted
        "non_finite_setpoint" or "vehicle_fault"); if even the failsafe's landing setpoint is
        unusable (a non-finite state), the vehicle holds its measured position, or has its
        motors off when that is not finite either.
        """
        autopilot = hosted.autopilot
        leaders = hosted.endpoint.leader_setpoints
        try:
            sp = autopilot.update(t_s, state, leaders)
            if sp is None or _finite_setpoint(sp):
                return sp
            cause, why = "non_finite_setpoint", "non-finite setpoint"
        except Exception:
            _LOG.exception("vehicle %d: autopilot update failed", hosted.config.sysid)
            cause, why = "vehicle_fault", "autopilot error"
        self._rejected[cause] += 1
        _LOG.warning("vehicle %d: %s at t = %.3f s: failsafe", hosted.config.sysid, why, t_s)
        try:
            autopilot.fail_safe(t_s, state, why)
            sp = autopilot.update(t_s, state, leaders)
            if sp is None or _finite_setpoint(sp):
                return sp
        except Exception:
            _LOG.exception("vehicle %d: failsafe update failed", hosted.config.sysid)
        if all(math.isfinite(c) for c in state.position_enu_m) and math.isfinite(state.yaw_rad):
            return Setpoint(t_s, state.position_enu_m, ZERO3, ZERO3, state.yaw_rad)
        return None

    def _tick_vehicle(
        self, hosted: _Hosted, t_s: float, state: KinematicState, sp: Setpoint | None
    ) -> list[MavlinkMessage]:
        """The endpoint's telemetry at t_s; an error there is logged and counted, and the
        vehicle sends nothing this step (it keeps flying)."""
        try:
            return hosted.endpoint.tick(t_s, state, sp)
        except Exception:
            self._rejected["vehicle_fault"] += 1
            _LOG.exception("vehicle %d: telemetry failed at t = %.3f s", hosted.config.sysid, t_s)
            return []

    def run(
        self,
        duration_s: float,
        on_output: Callable[[float, Mapping[int, bytes]], None] | None = None,
    ) -> None:
        """Step by period_s for duration_s (s of t_s), passing each step's output on."""
        steps = max(0, round(duration_s / self.period_s))
        t0 = self._t_s
        for k in range(1, steps + 1):
            t = t0 + k * self.period_s
            output = self.step(t)
            if on_output is not None:
                on_output(t, output)

    def keepalive(self) -> dict[int, bytes]:
        """One HEARTBEAT per hosted vehicle at the current t_s, without stepping (bytes by sysid).

        While the lockstep clock is paused, simulated time stands still but ground stations
        time links out in wall time; the shell calls this about once a wall second.
        """
        return {
            h.config.sysid: self._send(h, [h.endpoint.heartbeat()], self._t_s)
            for h in self._vehicles
        }

    def poll_missions(self) -> dict[int, bytes]:
        """Mission-protocol re-requests due in wall time (`MissionProtocol.poll`: an upload
        whose request or item was lost while the clock stood still, as it does at the gate),
        bytes by sysid, only for the vehicles that have one. The shell calls this at least
        every MISSION_POLL_WALL_S wall seconds."""
        out: dict[int, bytes] = {}
        for h in self._vehicles:
            messages = h.endpoint.missions.poll()
            if messages:
                out[h.config.sysid] = self._send(h, messages, self._t_s)
        return out

    def notify(self, sysid: int, severity: int, text: str) -> bytes:
        """A STATUSTEXT from hosted vehicle `sysid` now (a notice of the shell's), encoded
        (and signed, with a `frame_signer`) like everything the vehicle sends."""
        hosted = self._get(sysid)
        return self._send(hosted, hosted.endpoint.statustext(severity, text), self._t_s)

    def _send(self, hosted: _Hosted, messages: list[MavlinkMessage], t_s: float) -> bytes:
        if not messages:
            return b""
        encode = hosted.codec.encode
        try:
            frames = [encode(m) for m in messages]  # sets each message's source header
        except Exception:  # a field out of its wire range: send the others
            frames = []
            sent: list[MavlinkMessage] = []
            for m in messages:
                try:
                    frames.append(encode(m))
                    sent.append(m)
                except Exception:
                    self._rejected["encode_error"] += 1
                    _LOG.exception("vehicle %d: cannot pack %s", hosted.config.sysid, m)
            messages = sent
        sender = hosted.config.sysid
        sign = self.frame_signer
        if sign is not None:
            frames = [sign(sender, f) for f in frames]
        if len(self._vehicles) > 1:
            for m in messages:
                if m.get_type() in PEER_MESSAGE_TYPES:
                    self._deliver_to_peers(sender, m, t_s)
        data = b"".join(frames)
        if self.on_peer_bytes is not None:
            self.on_peer_bytes(sender, data)
        return data


def _finite_setpoint(sp: Setpoint) -> bool:
    """Every value of the setpoint is finite (one test: a finite sum means finite terms; a sum
    that overflows is refused too, which only values far beyond any motion can do)."""
    p, v, a = sp.position_enu_m, sp.velocity_enu_m_s, sp.accel_enu_m_s2
    return math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + a[0] + a[1] + a[2] + sp.yaw_rad)
