"""The vehicle process on the zenoh bus: a `VehicleHost` driven by the world's lockstep clock.

Thin I/O shell; one concurrency model: zenoh callbacks only put items on one queue, and the
main thread owns the host (`fleet_wire/clock.py` gives the protocol):

- frames for a hosted vehicle (`cdf/mav/<sysid>/in`) are handed to it at once, stamped with
  the current simulated time, and its answers published on `cdf/mav/<sysid>/out`: MAVSDK's
  wall-time timeouts never wait for the clock;
- frames of the leaders hosted elsewhere (`cdf/mav/<leader>/out`) reach the hosted followers;
- on `ClockTick(k)` the host steps to t_k in substeps of the fleet's guidance period,
  publishes each vehicle's frames of the step (one sample per vehicle per step), then
  `StepDone(k)`;
- while the clock is paused (the gate), every vehicle sends a HEARTBEAT about once a wall
  second so that ground stations keep the link;
- the ground-station link-loss failsafe counts wall time: as long as a GCS HEARTBEAT arrived
  in the last `link_timeout_wall_s`, every step refreshes the autopilots' link clock, so a
  run at 40x real time does not time the link out after 1/40 of the timeout. A HEARTBEAT
  counts when a hosted endpoint parsed it and took it for a ground station's (MAV_TYPE_GCS;
  `VehicleHost.gcs_heartbeats` grows across `receive`), never from sniffing the raw bytes.

The process holds a liveliness token `cdf/sim/participant/<name>` and prints one JSON line
`{"ready": ...}` on stdout once its subscriptions are declared.
"""

from __future__ import annotations

import json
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
from fleet_wire.clock import ClockMessageError, ClockTick, StepDone
from vehicle.autopilot import AutopilotConfig
from vehicle.fleet_config import FleetConfig
from vehicle.host import VehicleConfig, VehicleHost
from vehicle.mission_protocol import MissionProtocolConfig

KEEPALIVE_WALL_S = 1.0
"""While no tick arrives for this long (wall s), every vehicle sends a HEARTBEAT."""
LINK_TIMEOUT_WALL_S = 5.0
"""Ground-station link loss (wall s) that sends the vehicles to FAILSAFE."""


@dataclass(frozen=True)
class BusLinkConfig:
    """name: participant name; sysids: hosted vehicles; connect: zenoh endpoints;
    log_dir: folder of the onboard logs (`vehicle.onboard_log`; None: no onboard log)."""

    name: str
    sysids: tuple[int, ...]
    connect: tuple[str, ...] = (bus.DEFAULT_ROUTER_ENDPOINT,)
    log_dir: str | None = None


def build_host(fleet: FleetConfig, sysids: Sequence[int]) -> VehicleHost:
    """The host of these vehicles of the fleet (link-loss failsafe left to the shell)."""
    af = fleet.airframe
    autopilot = AutopilotConfig(
        takeoff_altitude_m=fleet.takeoff_altitude_m,
        max_speed_mps=af.max_speed_mps,
        max_climb_mps=af.max_climb_mps,
        max_accel_mps2=af.max_accel_mps2,
        gcs_link_timeout_s=LINK_TIMEOUT_WALL_S,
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
    return VehicleHost(configs, airframe=af, period_s=fleet.period_s)


class BusLink:
    """Runs one host on the bus until the clock says stop or a signal arrives."""

    def __init__(self, fleet: FleetConfig, config: BusLinkConfig) -> None:
        self._fleet = fleet
        self._config = config
        self._host = build_host(fleet, config.sysids)
        # SimpleQueue: its put() is reentrant, so the signal handler may call it while the
        # main thread is inside get() (a queue.Queue could deadlock on its own lock).
        self._queue: queue.SimpleQueue[tuple[str, Any, bytes]] = queue.SimpleQueue()  # kind, who
        self._stop = False
        self._step = 0
        self._t_s = 0.0
        self._last_gcs_wall_s: float | None = None
        self._early_peers: list[tuple[int, int, bytes]] = []  # (sysid, sent ns, bytes)
        self.steps_done = 0
        self.early_peer_samples = 0  # peers' samples that arrived before the step they follow
        self._onboard_log: Any = None  # vehicle.onboard_log.OnboardLog while running

    def request_stop(self, *_: object) -> None:
        self._stop = True
        self._queue.put(("wake", None, b""))

    def run(self) -> int:
        """Serve until stopped; returns the exit status (0)."""
        cfg = self._config
        # onboard log (vehicle.onboard_log): opened before the session, closed after it
        if cfg.log_dir is not None:
            from pathlib import Path

            from vehicle.onboard_log import OnboardLog, OnboardLogConfig

            self._onboard_log = OnboardLog(OnboardLogConfig(Path(cfg.log_dir)), self._host)
        try:
            return self._run_session()
        finally:
            if self._onboard_log is not None:
                self._onboard_log.close()

    def _run_session(self) -> int:
        import zenoh

        cfg = self._config
        hosted = set(cfg.sysids)
        session = zenoh.open(bus.session_config(mode="client", connect=cfg.connect))
        declared: list[Any] = []
        try:
            q = self._queue

            # indirect=False: callbacks run in zenoh's receive thread in arrival order, so a
            # leader's frames of step k are queued before tick k + 1 (with the default, each
            # subscriber has its own thread and that order is lost).
            def inbound(sysid: int) -> Any:
                return zenoh.handlers.Callback(
                    lambda sample: q.put(("in", sysid, sample.payload.to_bytes())),
                    indirect=False,
                )

            def peer(sysid: int) -> Any:
                def on_peer(sample: zenoh.Sample) -> None:
                    att = sample.attachment
                    sent = None if att is None else bus.decode_sent_time_ns(att.to_bytes())
                    q.put(("peer", (sysid, sent), sample.payload.to_bytes()))

                return zenoh.handlers.Callback(on_peer, indirect=False)

            for s in cfg.sysids:
                declared.append(session.declare_subscriber(bus.vehicle_in_key(s), inbound(s)))
            for leader in self._fleet.leader_sysids:
                if leader not in hosted:
                    declared.append(
                        session.declare_subscriber(bus.vehicle_out_key(leader), peer(leader))
                    )

            def on_tick(sample: zenoh.Sample) -> None:
                q.put(("tick", None, sample.payload.to_bytes()))

            declared.append(
                session.declare_subscriber(
                    bus.CLOCK_KEY, zenoh.handlers.Callback(on_tick, indirect=False)
                )
            )

            # Reliable, never dropped (BLOCK), and express like the world's ticks: a batched
            # frame could otherwise be overtaken by an express tick on the router's way out.
            def publisher(key: str) -> Any:
                return session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
                )

            publishers = {s: publisher(bus.vehicle_out_key(s)) for s in cfg.sysids}
            declared.extend(publishers.values())
            done_pub = publisher(bus.done_key(cfg.name))
            declared.append(done_pub)
            token = session.liveliness().declare_token(bus.participant_key(cfg.name))
            declared.append(token)
            print(json.dumps({"ready": cfg.name, "sysids": list(cfg.sysids)}), flush=True)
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
        last_activity = time.monotonic()
        while not self._stop:
            try:
                kind, who, data = self._queue.get(timeout=KEEPALIVE_WALL_S / 2)
            except queue.Empty:
                kind, who, data = "idle", None, b""
            now = time.monotonic()
            if kind == "in":
                heard = host.gcs_heartbeats
                reply = host.receive(who, data, self._t_s)
                if host.gcs_heartbeats != heard:  # a ground station's HEARTBEAT, parsed
                    self._last_gcs_wall_s = now
                if reply:
                    self._publish(publishers, {who: reply})
            elif kind == "peer":
                source, sent_ns = who
                if sent_ns is not None and sent_ns > round(self._t_s * 1e9):
                    # sent at a step this host has not made yet (it got there first, which
                    # the router's queues allow under load): hand it over after that step,
                    # as if it had come in its usual order, so that lockstep stays exact
                    self._early_peers.append((source, sent_ns, data))
                    self.early_peer_samples += 1
                else:
                    host.receive_peer(source, data, self._t_s)
            elif kind == "tick":
                try:
                    tick = ClockTick.decode(data)
                except ClockMessageError:
                    continue
                if tick.stop:
                    break
                if tick.step <= self._step:
                    continue  # a repeated tick (already stepped)
                self._refresh_link(now)
                self._publish(publishers, self._advance_to(tick.t_s))
                self._deliver_early_peers()
                self._step = tick.step
                self.steps_done += 1
                done_pub.put(StepDone(tick.step).encode())
                last_activity = now
            if kind != "tick" and now - last_activity >= KEEPALIVE_WALL_S:
                self._publish(publishers, host.keepalive())
                last_activity = now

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
                self._host.receive_peer(source, data, self._t_s)
            else:
                waiting.append((source, sent_ns, data))
        self._early_peers = waiting

    def _refresh_link(self, now_wall_s: float) -> None:
        """Keep the autopilots' link clock in wall time (see the module docstring)."""
        last = self._last_gcs_wall_s
        if last is not None and now_wall_s - last < LINK_TIMEOUT_WALL_S:
            for s in self._config.sysids:
                self._host.autopilot(s).gcs_heartbeat(self._t_s)


def install_signal_handlers(link: BusLink) -> None:
    def handler(signum: int, frame: FrameType | None) -> None:
        link.request_stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def main_loop(fleet: FleetConfig, config: BusLinkConfig) -> int:
    link = BusLink(fleet, config)
    install_signal_handlers(link)
    status = link.run()
    print(
        json.dumps(
            {
                "stopped": config.name,
                "steps": link.steps_done,
                "early_peer_samples": link.early_peer_samples,
            }
        ),
        flush=True,
    )
    sys.stdout.flush()
    return status
