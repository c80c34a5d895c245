"""The vehicle process on the zenoh bus: a `VehicleHost` driven by the world's lockstep clock.

Thin I/O shell; one concurrency model: zenoh callbacks only put items on one queue, and the
main thread owns the host (`fleet_wire/clock.py` gives the protocol):

- frames for a hosted vehicle (`cdf/mav/<sysid>/in`) are handed to it at once, stamped with
  the current simulated time, and its answers published on `cdf/mav/<sysid>/out`: MAVSDK's
  wall-time timeouts never wait for the clock;
- frames of the leaders hosted elsewhere (`cdf/mav/<leader>/out`) reach the hosted followers;
- on `ClockTick(k)` the host steps to t_k in substeps of the fleet's guidance period,
  publishes each vehicle's frames of the step (one sample per vehicle per step), then
  `StepDone(k)`. Only the tick that follows the one it has counts (`ClockFollower`: step
  k + 1 at t = step_time_s(k + 1, period_s)); a malformed, repeated, backward or far-future
  tick (t = NaN, t = 1e6, step 10^9) is dropped and counted, and so is a stop tick or pause
  notice for another step: no input makes the host step to a time it should not;
- while the clock is paused (the gate), every vehicle sends a HEARTBEAT about once a wall
  second so that ground stations keep the link;
- the ground-station link-loss failsafe: the autopilots judge it in simulated time (their
  `gcs_link_timeout_s`, 5 s), and every step refreshes their link clock as long as a GCS
  HEARTBEAT arrived in the last `gcs_link_wall_s` wall seconds. Why wall time at all: a
  ground station's HEARTBEATs come once a wall second (MAVSDK), i.e. once per 10-30
  simulated seconds in lockstep, and it is not in the lockstep, so its silence in simulated
  time means nothing. Why that long (20 s by default): it is a stall guard only, so that a
  loaded machine (a ground station held up for seconds) never lands the fleet; the link is
  lost once the ground station has been silent for gcs_link_wall_s wall seconds and then 5
  simulated seconds more. A ground station whose process ends (killed or not) is seen at
  once: it holds the liveliness token `fleet_wire.bus.GROUND_STATION_TOKEN_KEY`, and when
  the token goes the link clock is no longer refreshed, so the failsafe starts 5 simulated
  seconds later. A HEARTBEAT counts when a
  hosted endpoint parsed it and took it for a ground station's (MAV_TYPE_GCS;
  `VehicleHost.gcs_heartbeats` grows across `receive`), never from sniffing the raw bytes.

Invalid input never ends the process: zenoh callbacks only queue bytes and cannot raise; a
frame the host cannot handle (an exception out of `receive` / `receive_peer`) is dropped and
counted; a peer sample whose send-time attachment is beyond the next step (no leader is
ever more than one step ahead) is dropped and counted instead of waiting for ever. The
counts are in the stopped line, with the first of each kind on stderr.

Signing (issue 11; `vehicle.signed_input`): with a fleet key (`BusLinkConfig.key`, from
`python -m vehicle --key-file`), every sample read on a hosted vehicle's in key or a peer's
out key is framed and judged once (`SignedInput.accept`) before the host sees it, and only
the accepted frames go on; a source whose frames are refused is reported once by a
STATUSTEXT (WARNING) from the vehicle concerned; every frame the vehicles publish is signed
(`VehicleHost.frame_signer`). The refusals are in the stopped line's `dropped`
("signing_<verdict>", "signing_setup_signing_refused", "signing_setup_signing_repeats")
and its "signing" entry (key_id, accepted, signed, key_rotations, dropped_by_source).
Without a key nothing of this runs and the process behaves as before.

The process holds a liveliness token `cdf/sim/participant/<name>` and prints one JSON line
`{"ready": ...}` on stdout once its subscriptions are declared, and one JSON line
`{"stopped": ...}` at the end (`BusLink.stats`).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

from fleet_wire import bus
from fleet_wire.bus_access import BusCredentials, client_auth_config, insert_config
from fleet_wire.clock import DEFAULT_PERIOD_S, ClockFollower, StepDone, step_time_s
from fleet_wire.mavlink import mav
from fleet_wire.readiness import ready_line
from fleet_wire.signing import SigningKey
from vehicle.autopilot import AutopilotConfig
from vehicle.disturbance import Disturbance
from vehicle.fleet_config import FleetConfig
from vehicle.host import HostError, VehicleConfig, VehicleHost
from vehicle.mission_protocol import MissionProtocolConfig
from vehicle.signed_input import SignedInput

KEEPALIVE_WALL_S = 1.0
MISSION_POLL_WALL_S = 0.25
"""How often (wall s, at least) the shell asks the hosted vehicles for mission-protocol
re-requests that are due (the spec's item timeout): without it a lost request or item was
asked again only when the next frame from the ground station arrived, about once a second."""
"""While no tick arrives for this long (wall s), every vehicle sends a HEARTBEAT."""
_LOG = logging.getLogger(__name__)

GCS_LINK_TIMEOUT_S = 5.0
"""Ground-station link loss (simulated s, the autopilots' timer) that sends the vehicles to
FAILSAFE, counted once the ground station has been silent for the wall stall guard."""
GCS_LINK_WALL_S = 20.0
"""Ground-station stall guard (wall s): the autopilots' link clock is refreshed every step
while a GCS HEARTBEAT arrived within this long (see the module docstring)."""


@dataclass(frozen=True)
class BusLinkConfig:
    """name: participant name; sysids: hosted vehicles; connect: zenoh endpoints;
    log_dir: folder of the onboard logs (`vehicle.onboard_log`; None: no onboard log);
    period_s: the world's lockstep period (simulated s per step: ticks at other times are
    dropped); gcs_link_wall_s: the ground-station stall guard (wall s, module docstring);
    disturbances: simulated pushes on hosted vehicles (`vehicle.disturbance`);
    key: the fleet's signing key (None: nothing signed or verified; module docstring);
    credentials: the host's own on an authenticated bus (`fleet_wire.bus_access`, user name
    = `name`; None: the plain bus; the repr shows no password);
    epoch_ns: the run's epoch (UTC ns of simulated time 0, as the recorder's log times), for
    the onboard logs' time reference (None: the logs carry simulated time only);
    namespace: the bus key prefix of the fleet (`fleet_wire.bus`; None: none)."""

    name: str
    sysids: tuple[int, ...]
    connect: tuple[str, ...] = (bus.DEFAULT_ROUTER_ENDPOINT,)
    log_dir: str | None = None
    period_s: float = DEFAULT_PERIOD_S
    gcs_link_wall_s: float = GCS_LINK_WALL_S
    disturbances: tuple[Disturbance, ...] = ()
    key: SigningKey | None = None  # its repr shows the key id only
    credentials: BusCredentials | None = None
    epoch_ns: int | None = None
    namespace: str | None = None

    def __post_init__(self) -> None:
        if self.epoch_ns is not None and self.epoch_ns < 0:
            raise HostError(f"--epoch-ns: must be >= 0 (ns since 1970), got {self.epoch_ns}")
        creds = self.credentials
        hosted = sorted(self.sysids)
        if creds is not None and (creds.username, sorted(creds.sysids)) != (self.name, hosted):
            raise HostError(
                f"--bus-auth-stdin: credentials of {creds.username} (vehicles "
                f"{','.join(map(str, creds.sysids))}), not of {self.name} (--sysids "
                f"{','.join(map(str, self.sysids))})"
            )
        for name in ("period_s", "gcs_link_wall_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise HostError(f"{name}: must be a positive number of seconds, got {value}")
        for d in self.disturbances:
            if d.sysid not in self.sysids:
                raise HostError(
                    f"--disturbance: vehicle {d.sysid} is not hosted here (--sysids "
                    f"{','.join(map(str, self.sysids))})"
                )


def build_host(
    fleet: FleetConfig,
    sysids: Sequence[int],
    disturbances: Sequence[Disturbance] = (),
    epoch_ns: int | None = None,
) -> VehicleHost:
    """The host of these vehicles of the fleet (link-loss failsafe left to the shell), with
    the simulated disturbances of hosted vehicles (`vehicle.disturbance`); epoch_ns: the
    run's epoch (UTC ns of simulated time 0), SYSTEM_TIME's UNIX time (None: 0, unknown)."""
    af = fleet.airframe
    autopilot = AutopilotConfig(
        takeoff_altitude_m=fleet.takeoff_altitude_m,
        max_speed_mps=af.max_speed_mps,
        max_climb_mps=af.max_climb_mps,
        max_accel_mps2=af.max_accel_mps2,
        gcs_link_timeout_s=GCS_LINK_TIMEOUT_S,
    )
    leaders = frozenset(fleet.leader_sysids)
    # The mission protocol's timeouts count the host's clock, simulated time, which runs
    # 10-30x faster than the wall clock in lockstep (and stands still at the gate): a 5 s
    # transfer timeout would cancel a ground station's upload after a fraction of a wall
    # second. Ground stations retry on their own wall-time timeouts; the vehicle side only
    # needs generous limits here.
    protocol = MissionProtocolConfig(retry_timeout_s=5.0, transfer_timeout_s=300.0)
    configs = [
        VehicleConfig(
            sysid=s,
            initial_position_enu_m=fleet.vehicle(s).initial_position_enu_m,
            home=fleet.home,
            takeoff_altitude_m=fleet.takeoff_altitude_m,
            leader_sysids=leaders,
            autopilot=autopilot,
            mission=protocol,
        )
        for s in sysids
    ]
    return VehicleHost(
        configs,
        airframe=af,
        period_s=fleet.period_s,
        disturbances=tuple(disturbances),
        epoch_ns=epoch_ns,
    )


class BusLink:
    """Runs one host on the bus until the clock says stop or a signal arrives."""

    def __init__(self, fleet: FleetConfig, config: BusLinkConfig) -> None:
        self._fleet = fleet
        self._config = config
        self._host = build_host(fleet, config.sysids, config.disturbances, config.epoch_ns)
        # SimpleQueue: its put() is reentrant, so the signal handler may call it while the
        # main thread is inside get() (a queue.Queue could deadlock on its own lock).
        self._queue: queue.SimpleQueue[tuple[str, Any, bytes]] = queue.SimpleQueue()  # kind, who
        self._stop = False
        self._clock = ClockFollower(period_s=config.period_s)
        self._t_s = 0.0
        self._last_gcs_wall_s: float | None = None
        self.gcs_token_losses = 0
        """Times the ground station's liveliness token went away (its process ended)."""
        self._early_peers: list[tuple[int, int, bytes]] = []  # (sysid, sent ns, bytes)
        self.steps_done = 0
        self.early_peer_samples = 0  # peers' samples that arrived before the step they follow
        self.dropped: dict[str, int] = {}
        """Inputs dropped by kind, besides the clock's (`input_error`: receive raised;
        `peer_far_future`: a peer's send time beyond the next step; `callback_error`)."""
        self._warned: set[str] = set()
        self._onboard_log: Any = None  # vehicle.onboard_log.OnboardLog while running
        self._signing: SignedInput | None = None
        if config.key is not None:
            self._signing = SignedInput(config.key, config.sysids, name=config.name)
            self._host.frame_signer = self._signing.sign

    @property
    def clock_rejected(self) -> dict[str, int]:
        """Ticks dropped by reason (`fleet_wire.clock.ClockFollower.rejected`)."""
        return dict(self._clock.rejected)

    def stats(self) -> dict[str, Any]:
        """The stopped line's figures: steps made, early peer samples, inputs dropped by the
        shell (`dropped`) and by the vehicles (`rejected_inputs`, `VehicleHost`), ground
        station departures seen."""
        stats: dict[str, Any] = {
            "steps": self.steps_done,
            "early_peer_samples": self.early_peer_samples,
            "clock_rejected": self.clock_rejected,
            "dropped": dict(self.dropped),
            "rejected_inputs": self._host.rejected_inputs,
            "gcs_token_losses": self.gcs_token_losses,
        }
        signing = self._signing
        if signing is not None:  # without a key the line is what it always was
            for cause, n in sorted(signing.dropped.items()):
                stats["dropped"][f"signing_{cause}"] = n
            stats["signing"] = {
                "key_id": signing.key_id,
                "accepted": signing.accepted,
                "signed": signing.signed,
                "key_rotations": signing.key_rotations,
                "dropped_by_source": {
                    str(s): n for s, n in sorted(signing.dropped_by_source.items())
                },
            }
        return stats

    def _count(self, kind: str, text: str) -> None:
        """Count one dropped input; its first occurrence of each kind goes to stderr."""
        self.dropped[kind] = self.dropped.get(kind, 0) + 1
        if kind not in self._warned:
            self._warned.add(kind)
            print(f"warning: {self._config.name}: dropped ({kind}): {text}", file=sys.stderr)

    def request_stop(self, *_: object) -> None:
        self._stop = True
        self._queue.put(("wake", None, b""))

    def run(self) -> int:
        """Serve until stopped; returns the exit status (0).

        The compiled kernels are loaded (or compiled, on a cold cache: 20-40 s on a loaded
        2-core machine) before the session opens, so that a vehicle the bus has seen never
        goes silent for that long in its first lockstep step (`warm_up_kernels`)."""
        cfg = self._config
        warm_up_kernels(self._fleet)
        # onboard log (vehicle.onboard_log): opened before the session, closed after it
        if cfg.log_dir is not None:
            from pathlib import Path

            from vehicle.onboard_log import OnboardLog, OnboardLogConfig

            epoch_us = None if cfg.epoch_ns is None else cfg.epoch_ns // 1000
            self._onboard_log = OnboardLog(
                OnboardLogConfig(Path(cfg.log_dir), run_epoch_utc_us=epoch_us), self._host
            )
        try:
            return self._run_session()
        finally:
            if self._onboard_log is not None:
                self._onboard_log.close()

    def _run_session(self) -> int:
        import zenoh

        cfg = self._config
        hosted = set(cfg.sysids)
        config = bus.session_config(
            mode="client", connect=cfg.connect, role=cfg.name, namespace=cfg.namespace
        )
        if cfg.credentials is not None:
            insert_config(config, client_auth_config(cfg.credentials))
        session = zenoh.open(config)
        declared: list[Any] = []
        try:
            q = self._queue

            # indirect=False: callbacks run in zenoh's receive thread in arrival order, so a
            # leader's frames of step k are queued before tick k + 1 (with the default, each
            # subscriber has its own thread and that order is lost).
            # Callbacks never raise: whatever a sample holds, it is queued or counted.
            def inbound(sysid: int) -> Any:
                def on_in(sample: zenoh.Sample) -> None:
                    try:
                        q.put(("in", sysid, sample.payload.to_bytes()))
                    except Exception as exc:
                        q.put(("bad", f"{type(exc).__name__}: {exc}", b""))

                return zenoh.handlers.Callback(on_in, indirect=False)

            def peer(sysid: int) -> Any:
                def on_peer(sample: zenoh.Sample) -> None:
                    try:
                        att = sample.attachment
                        sent = None if att is None else bus.decode_sent_time_ns(att.to_bytes())
                        q.put(("peer", (sysid, sent), sample.payload.to_bytes()))
                    except Exception as exc:
                        q.put(("bad", f"{type(exc).__name__}: {exc}", b""))

                return zenoh.handlers.Callback(on_peer, indirect=False)

            for s in cfg.sysids:
                declared.append(session.declare_subscriber(bus.vehicle_in_key(s), inbound(s)))
            for leader in self._fleet.leader_sysids:
                if leader not in hosted:
                    declared.append(
                        session.declare_subscriber(bus.vehicle_out_key(leader), peer(leader))
                    )

            put_kind = zenoh.SampleKind.PUT

            def on_gcs_token(sample: zenoh.Sample) -> None:
                q.put(("gcs_token", sample.kind == put_kind, b""))

            declared.append(
                session.liveliness().declare_subscriber(
                    bus.GROUND_STATION_TOKEN_KEY,
                    zenoh.handlers.Callback(on_gcs_token, indirect=False),
                    history=True,
                )
            )

            def on_tick(sample: zenoh.Sample) -> None:
                try:
                    q.put(("tick", None, sample.payload.to_bytes()))
                except Exception as exc:
                    q.put(("bad", f"{type(exc).__name__}: {exc}", b""))

            declared.append(
                session.declare_subscriber(
                    bus.CLOCK_KEY, zenoh.handlers.Callback(on_tick, indirect=False)
                )
            )

            # Reliable, never dropped (BLOCK), and express like the world's ticks: a batched
            # frame could otherwise be overtaken by an express tick on the router's way out.
            # Declared encodings (`fleet_wire.bus`): MAVLink frames, lockstep messages.
            def publisher(key: str, encoding: str) -> Any:
                return session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    express=True,
                    encoding=bus.encoding(encoding),
                )

            publishers = {
                s: publisher(bus.vehicle_out_key(s), bus.MAVLINK_ENCODING) for s in cfg.sysids
            }
            declared.extend(publishers.values())
            done_pub = publisher(bus.done_key(cfg.name), bus.CLOCK_ENCODING)
            declared.append(done_pub)
            token = session.liveliness().declare_token(bus.participant_key(cfg.name))
            declared.append(token)
            print(ready_line(cfg.name, sysids=list(cfg.sysids)), flush=True)
            self._serve(publishers, done_pub)
        finally:
            for d in reversed(declared):
                d.undeclare()
            session.close()  # type: ignore[no-untyped-call]
        return 0

    def _publish(self, publishers: dict[int, Any], out: dict[int, bytes]) -> None:
        """Each vehicle's bytes on its out key, with the send-time attachment (the host's t_s:
        a step's frames are sent at its end; `fleet_wire.bus`)."""
        sent_at = bus.encode_sent_time_ns(round(self._t_s * 1e9))
        for sysid, data in out.items():
            if data:
                publishers[sysid].put(data, attachment=sent_at)

    def _serve(self, publishers: dict[int, Any], done_pub: Any) -> None:
        host = self._host
        cfg_name = self._config.name
        signing = self._signing
        last_activity = last_poll = time.monotonic()
        while not self._stop:
            try:
                kind, who, data = self._queue.get(timeout=MISSION_POLL_WALL_S)
            except queue.Empty:
                kind, who, data = "idle", None, b""
            now = time.monotonic()
            if kind == "in":
                if signing is not None:  # only the accepted frames go on (module docstring)
                    data = signing.accept(who, "in", data)
                    self._publish_notices(publishers, signing)
                if signing is None or data:
                    heard = host.gcs_heartbeats
                    try:
                        reply = host.receive(who, data, self._t_s)
                    except Exception as exc:  # the host must outlive any one bad frame
                        self._count("input_error", f"vehicle {who}: {type(exc).__name__}: {exc}")
                        reply = b""
                    if host.gcs_heartbeats != heard:  # a ground station's HEARTBEAT, parsed
                        self._last_gcs_wall_s = now
                    if reply:
                        self._publish(publishers, {who: reply})
            elif kind == "peer":
                source, sent_ns = who
                next_ns = round(step_time_s(self._clock.step + 1, self._clock.period_s) * 1e9)
                if sent_ns is not None and sent_ns > next_ns:
                    # no leader is ever more than one step ahead of this host: a lie
                    self._count("peer_far_future", f"leader {source} sample sent at {sent_ns} ns")
                else:
                    if signing is not None:  # only the accepted frames go on
                        data = signing.accept(source, "out", data)
                        self._publish_notices(publishers, signing)
                    if signing is not None and not data:
                        pass  # nothing genuine in it: dropped and counted by `signing`
                    elif sent_ns is not None and sent_ns > round(self._t_s * 1e9):
                        # sent at a step this host has not made yet (it got there first,
                        # which the router's queues allow under load): hand it over after
                        # that step, as if it had come in its usual order, so that lockstep
                        # stays exact
                        self._early_peers.append((source, sent_ns, data))
                        self.early_peer_samples += 1
                    else:
                        self._receive_peer(source, data)
            elif kind == "tick":
                tick = self._clock.feed(data)
                if tick is None:  # not the tick that follows: dropped, counted
                    self._warn_tick()
                    continue
                if tick.stop:
                    break
                if tick.paused:
                    continue  # a notice for the step already made
                self._refresh_link(now)
                self._publish(publishers, self._advance_to(tick.t_s))
                self._deliver_early_peers()
                self.steps_done += 1
                done_pub.put(StepDone(tick.step).encode())
                last_activity = now
            elif kind == "gcs_token":
                if who is False and self._last_gcs_wall_s is not None:
                    # the ground station's process is gone: stop refreshing the link clock
                    # now; the autopilots' failsafe follows gcs_link_timeout_s later
                    self._last_gcs_wall_s = None
                    self.gcs_token_losses += 1
                    print(f"warning: {cfg_name}: the ground station left the bus "
                          f"(t = {self._t_s:.3f} s)", file=sys.stderr, flush=True)  # fmt: skip
            elif kind == "bad":
                self._count("callback_error", str(who))
            if kind != "tick" and now - last_poll >= MISSION_POLL_WALL_S:
                last_poll = now  # not at every sample: the re-requests are due in 0.25 s steps
                polled = host.poll_missions()  # an upload's lost request or item, asked again
                if polled:
                    self._publish(publishers, polled)
            if kind != "tick" and now - last_activity >= KEEPALIVE_WALL_S:
                self._publish(publishers, host.keepalive())
                last_activity = now

    def _publish_notices(self, publishers: dict[int, Any], signing: SignedInput) -> None:
        """The STATUSTEXTs `signing` has due (once per refused source), each from its
        vehicle."""
        for sysid, text in signing.take_notices():
            self._publish(
                publishers, {sysid: self._host.notify(sysid, mav.MAV_SEVERITY_WARNING, text)}
            )

    def _advance_to(self, t_end_s: float) -> dict[int, bytes]:
        """Step the host at its guidance period up to t_end_s; each vehicle's bytes joined.

        Substep times are t_prev + j * period (rounded like the clock's step times), the last
        one exactly t_end_s, so any lockstep period works, a multiple of the guidance period
        or not.
        """
        period = self._fleet.period_s
        n = max(1, math.ceil((t_end_s - self._t_s) / period - 1e-9))
        t0 = self._t_s
        out: dict[int, bytearray] = {}
        for j in range(1, n + 1):
            t = t_end_s if j == n else round(t0 + j * period, 9)
            for sysid, data in self._host.step(t).items():
                out.setdefault(sysid, bytearray()).extend(data)
            if self._onboard_log is not None:  # every control step (vehicle.onboard_log)
                self._onboard_log.after_step(t)
        self._t_s = t_end_s
        return {sysid: bytes(data) for sysid, data in out.items()}

    def _deliver_early_peers(self) -> None:
        """Hand the host the peers' samples sent at or before its new time, in arrival order."""
        if not self._early_peers:
            return
        now_ns = round(self._t_s * 1e9)
        waiting = []
        for source, sent_ns, data in self._early_peers:
            if sent_ns <= now_ns:
                self._receive_peer(source, data)
            else:
                waiting.append((source, sent_ns, data))
        self._early_peers = waiting

    def _receive_peer(self, source: int, data: bytes) -> None:
        try:
            self._host.receive_peer(source, data, self._t_s)
        except Exception as exc:  # the host must outlive any one bad frame
            self._count("input_error", f"leader {source}: {type(exc).__name__}: {exc}")

    def _warn_tick(self) -> None:
        """The first dropped tick of each reason goes to stderr (all are counted)."""
        for reason in self._clock.rejected:
            key = f"tick {reason}"
            if key not in self._warned:
                self._warned.add(key)
                print(
                    f"warning: {self._config.name}: dropped a clock tick ({reason}): "
                    f"{self._clock.last_rejection}",
                    file=sys.stderr,
                )

    def _refresh_link(self, now_wall_s: float) -> None:
        """Refresh the autopilots' link clock while the ground station was heard within the
        wall stall guard (see the module docstring)."""
        last = self._last_gcs_wall_s
        if last is not None and now_wall_s - last < self._config.gcs_link_wall_s:
            for s in self._config.sysids:
                self._host.autopilot(s).gcs_heartbeat(self._t_s)


def install_signal_handlers(link: BusLink) -> None:
    def handler(signum: int, frame: FrameType | None) -> None:
        link.request_stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def warm_up_kernels(fleet: FleetConfig) -> float:
    """Load or compile the vehicle's numba kernels now; returns the wall seconds it took.

    A scratch host of one vehicle of the fleet (same airframe, same autopilot settings, so
    the same kernel signatures as the flight's) takes one guidance step; numba compiles on
    the first call (or loads its on-disk cache, `vehicle._jit`). Done before a process
    announces itself on the bus (session, liveliness token, ready line): a vehicle that
    compiled during its first lockstep step used to be silent for tens of wall seconds
    right after the ground station had seen it (issue 13, point 1)."""
    t0 = time.perf_counter()
    first = fleet.vehicles[0].sysid
    _LOG.info("vehicle kernels: loading (compiling on a cold cache, up to a minute)")
    scratch = build_host(fleet, (first,))
    scratch.step(fleet.period_s)
    wall_s = time.perf_counter() - t0
    _LOG.info("vehicle kernels: ready in %.1f s", wall_s)
    return wall_s


def main_loop(fleet: FleetConfig, config: BusLinkConfig) -> int:
    link = BusLink(fleet, config)
    install_signal_handlers(link)
    status = link.run()
    print(json.dumps({"stopped": config.name, **link.stats()}), flush=True)
    sys.stdout.flush()
    return status
