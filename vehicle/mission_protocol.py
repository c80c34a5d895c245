"""The vehicle side of the MAVLink mission protocol (https://mavlink.io/en/services/mission.html).

A pure state machine: `handle(message, t_s)` takes a decoded mission-protocol message addressed
to this vehicle and returns the messages to send; `tick(t_s)` re-requests lost items and gives
up stalled transfers. There is no wall clock: every time is the caller's t_s.

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) <-> MISSION_ITEM_INT -> MISSION_ACK.
  An item with an unexpected seq is not stored; the expected one is re-requested (a duplicate
  of the item just received is ignored, since its successor is already requested: re-requesting
  on duplicates would duplicate every later item too). Without the expected item for
  `retry_timeout_s` the request is sent again; without any progress for `transfer_timeout_s`
  the upload is cancelled (MISSION_ACK OPERATION_CANCELLED and a STATUSTEXT). A completed
  list is decided by the `decide` callback (decoding, validation and the autopilot's
  consent); only when it is accepted does it replace the current mission. Otherwise the
  MISSION_ACK carries the error and a STATUSTEXT says why; the previous mission stays.
  MISSION_COUNT 0 clears the mission (as PX4 does). A MISSION_COUNT repeated before any item
  came asks again for item 0; after items came it starts the upload over (the ground station
  gave up its transfer and begins a new one). A repeated final item after the ACK (the
  ACK was lost) gets the same ACK again.
- Item timeout in wall time too (`retry_wall_s`, the spec's 250 ms for mission items): the
  caller's clock may stand still during an upload (the lockstep gate holds simulated time at
  t = 0 while the ground station uploads), and a lost MISSION_REQUEST_INT or MISSION_ITEM_INT
  is recovered only by the vehicle's re-request (MAVSDK re-sends an item only when it is
  requested again). `poll()` re-requests the expected item once `retry_wall_s` wall seconds
  have passed since the last request; the endpoint calls it after every message it handles.
  This is the one wall-clock element (`wall_clock`, time.monotonic by default); it changes
  only when a request is repeated, never what is stored.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_REQUEST(seq)
  -> MISSION_ITEM_INT(seq) ... -> MISSION_ACK from the ground station. Items come back exactly
  as they were accepted.
- MISSION_CLEAR_ALL (mission or all types) clears the mission.
- Mission types: MAV_MISSION_TYPE_MISSION, and MAV_MISSION_TYPE_FENCE when the vehicle gives
  `decide_fence` / `clear_fence` callbacks: the same upload, download and clear (every
  message carrying mission_type 1, as PX4 and MAVSDK's MissionRaw.upload_geofence do), the
  fence items stored apart from the mission's (`fence_items`); MISSION_CLEAR_ALL with
  mission_type FENCE clears the fence, with ALL the mission and then the fence. Rally
  uploads (and fence uploads without the callbacks) are refused with
  MAV_MISSION_UNSUPPORTED; their downloads return an empty list (MISSION_COUNT 0, which is
  what PX4 answers when it has no fence/rally points); clearing them is accepted.
- One transfer at a time: a second ground station gets MAV_MISSION_ERROR ("busy") while one
  transfer is running, as in PX4.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fleet_wire.mavlink import GeodeticHome, MavlinkMessage, StatustextSource, mav
from fleet_wire.mission_items import (
    GLOBAL_LATLON_SCALE,
    LOCAL_XY_SCALE,
    R_ACCEPTED,
    R_ERROR,
    R_INVALID,
    R_INVALID_PARAM1,
    R_INVALID_PARAM5_X,
    R_INVALID_PARAM6_Y,
    R_INVALID_PARAM7,
    R_INVALID_SEQUENCE,
    R_NO_SPACE,
    R_OPERATION_CANCELLED,
    R_UNSUPPORTED,
    FormationSpec,
    MissionItemError,
    MissionItemInt,
    TimedWaypointSpec,
    decode_mission,
    encode_mission,
)
from vehicle.errors import MissionError
from vehicle.guidance import MotionLimits, min_jerk_peaks
from vehicle.mission import FollowerMission, LeaderMission, Mission, TimedWaypoint

MISSION_TYPE_MISSION: int = mav.MAV_MISSION_TYPE_MISSION
MISSION_TYPE_FENCE: int = mav.MAV_MISSION_TYPE_FENCE
MISSION_TYPE_RALLY: int = mav.MAV_MISSION_TYPE_RALLY
MISSION_TYPE_ALL: int = mav.MAV_MISSION_TYPE_ALL

_SEVERITY_WARNING: int = mav.MAV_SEVERITY_WARNING
_SEVERITY_INFO: int = mav.MAV_SEVERITY_INFO


@dataclass(frozen=True)
class MissionProtocolConfig:
    """Limits and timeouts of the mission protocol (seconds of the caller's clock t_s)."""

    max_items: int = 1000
    retry_timeout_s: float = 0.25
    """Re-request the expected item after this long without it."""
    transfer_timeout_s: float = 5.0
    """Give up a transfer after this long without progress (PX4's protocol timeout)."""
    retry_wall_s: float = 0.25
    """Re-request the expected item after this many wall seconds without it (`poll`; the
    MAVLink mission protocol's item timeout), whatever the caller's clock does."""


@dataclass(frozen=True)
class MissionVerdict:
    """The decision on a complete item list: MAV_MISSION_RESULT and, if refused, why."""

    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == R_ACCEPTED


DecideItems = Callable[[tuple[MissionItemInt, ...], float], MissionVerdict]
"""Decode, validate and hand a complete item list to the autopilot: called once per upload."""
ClearMission = Callable[[float], MissionVerdict]
"""Clear the mission in the autopilot (MISSION_CLEAR_ALL or MISSION_COUNT 0)."""
Notify = Callable[[int, str], list[MavlinkMessage]]
"""Build STATUSTEXT messages for (severity, text)."""
CountRejection = Callable[[str], None]
"""Count one refused input by cause (the endpoint's `rejected_inputs` counter)."""

REJECTED_MISSION = "mission_rejected"
"""Cause counted for every MISSION_ACK this vehicle sends with an error result (an upload
refused, cancelled or out of sequence, a download aborted)."""


class _State(enum.Enum):
    IDLE = "idle"
    RECEIVING = "receiving"  # upload from the ground station
    SENDING = "sending"  # download to the ground station


@dataclass
class _Transfer:
    partner: tuple[int, int]
    mission_type: int
    count: int
    expected_seq: int = 0
    last_progress_t_s: float = 0.0
    last_request_t_s: float = 0.0
    last_request_wall_s: float = -math.inf
    """Wall time (s, `wall_clock`) of the last MISSION_REQUEST_INT sent."""


@dataclass(frozen=True)
class _LastUpload:
    partner: tuple[int, int]
    final_item: MissionItemInt
    verdict: MissionVerdict


class MissionProtocol:
    """Mission (and fence) upload/download for one vehicle (system id, component id).

    decide / clear: the mission's callbacks; decide_fence / clear_fence: the fence's (None:
    fence transfers are refused as unsupported).
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        decide: DecideItems,
        clear: ClearMission,
        config: MissionProtocolConfig | None = None,
        notify: Notify | None = None,
        count: CountRejection | None = None,
        decide_fence: DecideItems | None = None,
        clear_fence: ClearMission | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.config = config or MissionProtocolConfig()
        self._decide = decide
        self._clear = clear
        self._notify: Notify = notify or StatustextSource()
        self._count = count
        self._decide_fence = decide_fence
        self._clear_fence = clear_fence
        self._wall_clock = wall_clock
        self._items: tuple[MissionItemInt, ...] = ()
        self._fence_items: tuple[MissionItemInt, ...] = ()
        self._state = _State.IDLE
        self._transfer: _Transfer | None = None
        self._received: list[MissionItemInt] = []
        self._sending: tuple[MissionItemInt, ...] = ()
        self._last_upload: _LastUpload | None = None

    # --- what the endpoint reads -------------------------------------------------------------

    @property
    def items(self) -> tuple[MissionItemInt, ...]:
        """The accepted mission's items, exactly as received (empty when there is none)."""
        return self._items

    @property
    def fence_items(self) -> tuple[MissionItemInt, ...]:
        """The accepted fence's items, exactly as received (empty when there is none)."""
        return self._fence_items

    @property
    def fences_supported(self) -> bool:
        """Whether fence transfers are accepted (the vehicle gave the fence callbacks)."""
        return self._decide_fence is not None and self._clear_fence is not None

    @property
    def busy(self) -> bool:
        """True while an upload or a download is in progress."""
        return self._state is not _State.IDLE

    def set_items(self, items: Sequence[MissionItemInt]) -> None:
        """Replace the stored items without a transfer (e.g. a mission loaded at start-up)."""
        self._items = tuple(items)

    # --- messages ----------------------------------------------------------------------------

    def handle(self, message: MavlinkMessage, t_s: float) -> list[MavlinkMessage]:
        """Messages to send in answer to one decoded mission-protocol message."""
        kind = message.get_type()
        partner = (int(message.get_srcSystem()), int(message.get_srcComponent()))
        if kind == "MISSION_COUNT":
            return self._on_count(partner, int(message.count), int(message.mission_type), t_s)
        if kind == "MISSION_ITEM_INT":
            return self._on_item(partner, MissionItemInt.from_message(message), t_s)
        if kind == "MISSION_ITEM":
            return self._on_item(partner, _item_from_float_message(message), t_s)
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(partner, int(message.seq), int(message.mission_type), t_s)
        if kind == "MISSION_REQUEST_LIST":
            return self._on_request_list(partner, int(message.mission_type), t_s)
        if kind == "MISSION_ACK":
            return self._on_ack(partner, int(message.type), int(message.mission_type))
        if kind == "MISSION_CLEAR_ALL":
            return self._on_clear_all(partner, int(message.mission_type), t_s)
        return []

    def tick(self, t_s: float) -> list[MavlinkMessage]:
        """Re-request a lost item, or give up a stalled transfer."""
        transfer = self._transfer
        if transfer is None:
            return []
        if t_s - transfer.last_progress_t_s > self.config.transfer_timeout_s:
            was_receiving = self._state is _State.RECEIVING
            self._to_idle()
            if not was_receiving:
                return []
            out = self._ack(transfer.partner, R_OPERATION_CANCELLED, transfer.mission_type)
            what = _what(transfer.mission_type)
            return out + self._notify(
                _SEVERITY_WARNING,
                f"{what.capitalize()} upload timed out at item {transfer.expected_seq} of "
                f"{transfer.count}; previous {what} kept",
            )
        if (
            self._state is _State.RECEIVING
            and t_s - transfer.last_request_t_s >= self.config.retry_timeout_s
        ):
            transfer.last_request_t_s = t_s
            return [self._request(transfer)]
        return []

    def poll(self) -> list[MavlinkMessage]:
        """Re-request the expected item of an upload when `retry_wall_s` wall seconds have
        passed since the last request (the request or the item was lost while the caller's
        clock stood still); [] otherwise."""
        transfer = self._transfer
        if self._state is not _State.RECEIVING or transfer is None:
            return []
        if self._wall_clock() - transfer.last_request_wall_s < self.config.retry_wall_s:
            return []
        return [self._request(transfer)]

    # --- upload ------------------------------------------------------------------------------

    def _on_count(
        self, partner: tuple[int, int], count: int, mission_type: int, t_s: float
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if transfer is not None and transfer.partner != partner:
            return self._ack(partner, R_ERROR, mission_type) + self._notify(
                _SEVERITY_WARNING, "Mission upload refused: another transfer is in progress"
            )
        if (
            self._state is _State.RECEIVING
            and transfer is not None
            and transfer.count == count
            and transfer.mission_type == mission_type
            and transfer.expected_seq == 0
        ):
            # A repeated MISSION_COUNT before any item came (our request was lost, or the
            # frame was duplicated): keep the transfer, ask again for what we expect. Once
            # items have come, a MISSION_COUNT starts the upload over: the ground station
            # gave up its transfer (MAVSDK, which re-sends the count only until the first
            # request reaches it, would ignore a request for a later item); a stale copy
            # of the first count costs one item sent again.
            transfer.last_request_t_s = t_s
            return [self._request(transfer)]
        self._to_idle()
        fence = mission_type == MISSION_TYPE_FENCE and self.fences_supported
        if mission_type != MISSION_TYPE_MISSION and not fence:
            return self._ack(partner, R_UNSUPPORTED, mission_type) + self._notify(
                _SEVERITY_WARNING,
                f"Mission upload refused: mission type {mission_type} is not supported",
            )
        what = _what(mission_type).capitalize()
        if count > self.config.max_items:
            return self._ack(partner, R_NO_SPACE, mission_type) + self._notify(
                _SEVERITY_WARNING,
                f"{what} rejected: {count} items, at most {self.config.max_items}",
            )
        if count == 0:
            return self._clear_type(partner, mission_type, t_s)
        self._transfer = _Transfer(
            partner=partner,
            mission_type=mission_type,
            count=count,
            last_progress_t_s=t_s,
            last_request_t_s=t_s,
        )
        self._state = _State.RECEIVING
        self._received = []
        self._last_upload = None
        return [self._request(self._transfer)]

    def _on_item(
        self, partner: tuple[int, int], item: MissionItemInt, t_s: float
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if self._state is not _State.RECEIVING or transfer is None:
            last = self._last_upload
            if last is not None and last.partner == partner and last.final_item == item:
                # The ground station did not get our MISSION_ACK and sent the last item again.
                return self._ack(partner, last.verdict.result, item.mission_type)
            return []
        if partner != transfer.partner:
            return self._ack(partner, R_ERROR, item.mission_type)
        what = _what(transfer.mission_type)
        if item.mission_type != transfer.mission_type:
            self._to_idle()
            return self._ack(partner, R_ERROR, transfer.mission_type) + self._notify(
                _SEVERITY_WARNING,
                f"{what.capitalize()} rejected: item {item.seq} has mission type "
                f"{item.mission_type}, expected {transfer.mission_type}; previous {what} kept",
            )
        if item.seq >= transfer.count:
            self._to_idle()
            return self._ack(partner, R_INVALID_SEQUENCE, transfer.mission_type) + self._notify(
                _SEVERITY_WARNING,
                f"{what.capitalize()} rejected: item seq {item.seq} beyond count "
                f"{transfer.count}; previous {what} kept",
            )
        if item.seq != transfer.expected_seq:
            if item.seq == transfer.expected_seq - 1:
                return []  # a duplicate of the item just stored; its successor is requested
            transfer.last_request_t_s = t_s
            return [self._request(transfer)]
        self._received.append(item)
        transfer.expected_seq += 1
        transfer.last_progress_t_s = t_s
        if transfer.expected_seq < transfer.count:
            transfer.last_request_t_s = t_s
            return [self._request(transfer)]
        items = tuple(self._received)
        self._to_idle()
        if transfer.mission_type == MISSION_TYPE_FENCE and self._decide_fence is not None:
            verdict = self._decide_fence(items, t_s)
            if verdict.accepted:
                self._fence_items = items
        else:
            verdict = self._decide(items, t_s)
            if verdict.accepted:
                self._items = items
        self._last_upload = _LastUpload(partner=partner, final_item=item, verdict=verdict)
        return self._verdict_messages(
            partner, verdict, transfer.mission_type, _what(transfer.mission_type).capitalize()
        )

    # --- download ----------------------------------------------------------------------------

    def _on_request_list(
        self, partner: tuple[int, int], mission_type: int, t_s: float
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if transfer is not None and transfer.partner != partner:
            return self._notify(
                _SEVERITY_INFO, "Mission download request ignored, transfer in progress"
            )
        self._to_idle()
        if mission_type == MISSION_TYPE_MISSION:
            items = self._items
        elif mission_type == MISSION_TYPE_FENCE:
            items = self._fence_items
        else:
            items = ()
        if items:
            self._transfer = _Transfer(
                partner=partner,
                mission_type=mission_type,
                count=len(items),
                last_progress_t_s=t_s,
                last_request_t_s=t_s,
            )
            self._state = _State.SENDING
            self._sending = items
        return [mav.MAVLink_mission_count_message(partner[0], partner[1], len(items), mission_type)]

    def _on_request(
        self, partner: tuple[int, int], seq: int, mission_type: int, t_s: float
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if self._state is not _State.SENDING or transfer is None:
            return []  # no download in progress: ignored, as PX4 does
        if partner != transfer.partner or mission_type != transfer.mission_type:
            return []
        if not 0 <= seq < transfer.count:
            self._to_idle()
            return self._ack(partner, R_ERROR, mission_type) + self._notify(
                _SEVERITY_WARNING,
                f"Mission download aborted: item {seq} requested, mission has {transfer.count}",
            )
        transfer.last_progress_t_s = t_s
        return [self._sending[seq].to_message(partner[0], partner[1])]

    def _on_ack(
        self, partner: tuple[int, int], result: int, mission_type: int
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if transfer is None or partner != transfer.partner:
            return []
        if self._state is _State.SENDING:
            self._to_idle()  # download finished (or cancelled) by the ground station
        elif self._state is _State.RECEIVING and result == R_OPERATION_CANCELLED:
            self._to_idle()  # the ground station cancelled its upload; nothing changes
        return []

    # --- clear -------------------------------------------------------------------------------

    def _on_clear_all(
        self, partner: tuple[int, int], mission_type: int, t_s: float
    ) -> list[MavlinkMessage]:
        transfer = self._transfer
        if transfer is not None and transfer.partner != partner:
            return self._ack(partner, R_ERROR, mission_type) + self._notify(
                _SEVERITY_WARNING, "Mission clear refused: another transfer is in progress"
            )
        self._to_idle()
        if mission_type == MISSION_TYPE_FENCE and self.fences_supported:
            return self._clear_type(partner, mission_type, t_s)
        if mission_type not in (MISSION_TYPE_MISSION, MISSION_TYPE_ALL):
            return self._ack(partner, R_ACCEPTED, mission_type)  # no rally point is stored
        verdict = self._clear(t_s)
        if verdict.accepted:
            self._items = ()
            if (
                mission_type == MISSION_TYPE_ALL
                and self._clear_fence is not None
                and self._clear_fence(t_s).accepted
            ):
                self._fence_items = ()
        return self._verdict_messages(partner, verdict, mission_type, "Mission clear")

    def _clear_type(
        self, partner: tuple[int, int], mission_type: int, t_s: float
    ) -> list[MavlinkMessage]:
        """Clear the mission or the fence (MISSION_COUNT 0 or MISSION_CLEAR_ALL)."""
        if mission_type == MISSION_TYPE_FENCE and self._clear_fence is not None:
            verdict = self._clear_fence(t_s)
            if verdict.accepted:
                self._fence_items = ()
            return self._verdict_messages(partner, verdict, mission_type, "Fence clear")
        verdict = self._clear(t_s)
        if verdict.accepted:
            self._items = ()
        return self._verdict_messages(partner, verdict, mission_type, "Mission clear")

    # --- helpers -----------------------------------------------------------------------------

    def _to_idle(self) -> None:
        self._state = _State.IDLE
        self._transfer = None
        self._received = []
        self._sending = ()

    def _request(self, transfer: _Transfer) -> MavlinkMessage:
        transfer.last_request_wall_s = self._wall_clock()
        return mav.MAVLink_mission_request_int_message(
            transfer.partner[0], transfer.partner[1], transfer.expected_seq, transfer.mission_type
        )

    def _ack(
        self, partner: tuple[int, int], result: int, mission_type: int
    ) -> list[MavlinkMessage]:
        if result != R_ACCEPTED and self._count is not None:
            self._count(REJECTED_MISSION)
        return [mav.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)]

    def _verdict_messages(
        self, partner: tuple[int, int], verdict: MissionVerdict, mission_type: int, what: str
    ) -> list[MavlinkMessage]:
        out = self._ack(partner, verdict.result, mission_type)
        if verdict.accepted:
            return out
        return out + self._notify(
            _SEVERITY_WARNING,
            f"{what} rejected: {verdict.reason}; previous {_what(mission_type)} kept",
        )


def _what(mission_type: int) -> str:
    """'fence' for a fence transfer, else 'mission' (for STATUSTEXT)."""
    return "fence" if mission_type == MISSION_TYPE_FENCE else "mission"


def _float_to_int32(value: float, scale: float) -> int:
    limit = 2**31 - 1
    if not math.isfinite(value):
        return -limit - 1
    return int(max(-limit - 1, min(limit, round(value * scale))))


_FLOAT_TO_INT_FRAME: dict[int, int] = {
    mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
"""The global frames of MISSION_ITEM (float degrees) and their MISSION_ITEM_INT frames."""


def _item_from_float_message(message: MavlinkMessage) -> MissionItemInt:
    """MISSION_ITEM (float x/y, deprecated) as MISSION_ITEM_INT fields: local frames m -> m*1e4,
    global frames deg -> deg*1e7 in their _INT frame (GLOBAL 0 -> GLOBAL_INT 5,
    GLOBAL_RELATIVE_ALT 3 -> GLOBAL_RELATIVE_ALT_INT 6), as PX4 stores them. (A float32
    latitude is only good to about 4e-6 deg, 0.4 m: the reason MISSION_ITEM is deprecated.)"""
    frame = int(message.frame)
    if frame in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_ENU, mav.MAV_FRAME_LOCAL_OFFSET_NED):
        scale = LOCAL_XY_SCALE
    elif frame == mav.MAV_FRAME_MISSION:
        scale = 1.0
    else:
        scale = GLOBAL_LATLON_SCALE
        frame = _FLOAT_TO_INT_FRAME.get(frame, frame)
    return MissionItemInt(
        seq=int(message.seq),
        frame=frame,
        command=int(message.command),
        current=int(message.current),
        autocontinue=int(message.autocontinue),
        param1=float(message.param1),
        param2=float(message.param2),
        param3=float(message.param3),
        param4=float(message.param4),
        x=_float_to_int32(float(message.x), scale),
        y=_float_to_int32(float(message.y), scale),
        z=float(message.z),
        mission_type=int(message.mission_type),
    )


# --- items <-> the autopilot's mission --------------------------------------------------------


MISSION_LIMIT_TOLERANCE = 1e-3
"""Relative slack of the airframe-limit check of timed waypoints. Not a margin of the airframe:
the wire carries times as float32 (7 significant digits) and positions to 0.1 mm, which moves
the peaks of a segment planned exactly at a limit by about 1e-6 of their value."""


def check_waypoint_motion(
    waypoints: Sequence[TimedWaypointSpec],
    limits: MotionLimits,
    tolerance: float = MISSION_LIMIT_TOLERANCE,
) -> None:
    """Raise MissionItemError unless every timed waypoint is flyable by this airframe.

    Each position must be within limits.max_position_m of home on every axis (north:
    MAV_MISSION_INVALID_PARAM5_X, east: PARAM6_Y, up: PARAM7). Between waypoints k - 1 and k
    the vehicle flies the minimum-jerk law of `vehicle.guidance.LeaderGuidance`, whose peak
    horizontal speed, vertical speed and acceleration (`min_jerk_peaks`) must not exceed
    limits.max_speed_mps, max_climb_mps and max_accel_mps2 by more than the relative
    `tolerance`; otherwise item k is refused with MAV_MISSION_INVALID_PARAM1 (its arrival
    time is too early for the distance), the reason naming the peak, the limit and the
    earliest time that would fit.
    """
    bound_m = limits.max_position_m
    axes = ((1, "north", R_INVALID_PARAM5_X), (0, "east", R_INVALID_PARAM6_Y))
    for k, wp in enumerate(waypoints):
        for axis, name, result in (*axes, (2, "altitude", R_INVALID_PARAM7)):
            value_m = wp.position_enu_m[axis]
            if not abs(value_m) <= bound_m:
                raise MissionItemError(
                    result,
                    k,
                    f"{name} {value_m:.6g} m is beyond {bound_m:g} m from home",
                )
    slack = 1.0 + tolerance
    for k in range(1, len(waypoints)):
        a, b = waypoints[k - 1], waypoints[k]
        duration_s = b.t_s - a.t_s
        speed, climb, accel = min_jerk_peaks(a.position_enu_m, b.position_enu_m, duration_s)
        checks = (
            ("horizontal speed", speed, limits.max_speed_mps, "m/s", 1.0),
            ("vertical speed", climb, limits.max_climb_mps, "m/s", 1.0),
            ("acceleration", accel, limits.max_accel_mps2, "m/s^2", 2.0),
        )
        for what, peak, limit, unit, power in checks:
            if peak > limit * slack:
                # peak scales as duration^-power: the shortest duration that fits the limit
                needed_s = duration_s * (peak / limit) ** (1.0 / power)
                raise MissionItemError(
                    R_INVALID_PARAM1,
                    k,
                    f"{math.dist(a.position_enu_m, b.position_enu_m):.6g} m from waypoint "
                    f"{k - 1} in {duration_s:.6g} s needs a peak {what} of {peak:.4g} {unit}, "
                    f"above the vehicle's limit {limit:g} {unit} (needs >= {needed_s:.4g} s)",
                )


def mission_from_items(
    items: Sequence[MissionItemInt],
    own_sysid: int,
    leader_sysids: frozenset[int] | None = None,
    limits: MotionLimits | None = None,
    home: GeodeticHome | None = None,
) -> Mission:
    """The validated mission carried by a complete item list; raises MissionItemError.

    `leader_sysids` are the system ids a follower may follow (None: any id but its own).
    Field checks are `fleet_wire.mission_items.decode_mission`'s; the mission-level checks of
    `vehicle.mission` are applied on top (a failure there is MAV_MISSION_INVALID). With
    `limits`, a leader's waypoints must also be flyable (`check_waypoint_motion`). `home` is
    the vehicle's home: with it, leader waypoints may be in a global frame (lat/lon, converted
    to the paper frame before any of these checks); without it they must be local.
    """
    spec = decode_mission(items, home)
    if limits is not None and not isinstance(spec, FormationSpec):
        check_waypoint_motion(spec, limits)
    try:
        if isinstance(spec, FormationSpec):
            id_results = (R_INVALID_PARAM5_X, R_INVALID_PARAM6_Y, R_INVALID_PARAM7)
            for k, (sysid, result) in enumerate(zip(spec.leader_sysids, id_results, strict=True)):
                if sysid == own_sysid:
                    raise MissionItemError(
                        result, 0, f"leader {k + 1} system id {sysid} is this vehicle"
                    )
                if leader_sysids is not None and sysid not in leader_sysids:
                    raise MissionItemError(
                        result, 0, f"leader {k + 1} system id {sysid} is not a fleet leader"
                    )
            return FollowerMission(leader_sysids=spec.leader_sysids, alphas=spec.alphas)
        return LeaderMission(
            waypoints=tuple(TimedWaypoint(wp.t_s, wp.position_enu_m) for wp in spec)
        )
    except MissionError as exc:
        raise MissionItemError(R_INVALID, -1, exc.reason) from exc


def items_from_mission(mission: Mission, home: GeodeticHome | None = None) -> list[MissionItemInt]:
    """MISSION_ITEM_INT fields of a mission (what the ground station's builder sends; with a
    home, leader waypoints in GLOBAL_RELATIVE_ALT_INT)."""
    if isinstance(mission, FollowerMission):
        return encode_mission(FormationSpec(mission.leader_sysids, mission.alphas))
    return encode_mission(
        tuple(TimedWaypointSpec(wp.t_s, wp.position_enu_m) for wp in mission.waypoints), home
    )
