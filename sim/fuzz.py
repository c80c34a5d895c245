"""Fuzz campaign of the bus readers' receive paths: `python -m sim fuzz [--inputs N] ...`.

Flight stacks fuzz every parser that meets bytes from outside (PX4 and ArduPilot fuzz their
MAVLink receivers); this does it for the fleet's. Each input is one bus sample (key, bytes),
drawn from a seeded generator (`SampleFuzzer`) that mixes what a faulty or hostile peer sends:

- random bytes of any length, on vehicle keys and on the clock and world keys;
- valid frames of every message id the fleet uses, with random payloads (NaN, inf and huge
  floats come out of random bytes), trimmed, cut or oversized, MAVLink 1 and 2, signed or not;
- mutated valid frames (bytes flipped, cut, extended; checksum recomputed or not), and
  frames split and merged across samples (a piece ends anywhere);
- bad clock ticks (non-finite, backward, far-future times, huge steps, truncated) and bad
  world messages (not JSON, wrong types, non-finite or huge positions, deep nesting).

Targets (pure cores, in this process, each fed every input): the validating decoder
(`fleet_wire.decoder`), the recorder core (`sim.record.recorder.FlightRecorder`, writing MCAP to
/dev/null), the launcher's telemetry (`sim.run.telemetry.FleetTelemetry`), the rerun view
pipeline (`sim.view.pipeline.RerunFleetView`, rows sent to a recording saved to /dev/null), and
the ground station's downlink path (the decoder, pymavlink's decode of the watched ids and
`TelemetryState.on_message`, as the link's feeder runs them), and the UDP bridge's core
(`sim.bridge.BridgeCore`, each sample both from the bus and as a datagram). No exception
may escape a target: the campaign counts crashes per target (0 required) and prints the
first traceback; memory is sampled (RSS) after the first and the last tenth of the inputs.

With `--connect EP` the samples are published on a running bus instead (`publish_campaign`);
on an authenticated one (`sim run --bus-auth`) with `--bus-credentials FILE --role NAME` the
fuzzer logs in as user NAME of that 0600 file, an insider with that role's rights: its puts
outside the role's ACL are dropped by the router.

One JSON line is printed at the end: inputs, seconds, inputs per second, crashes per target,
the targets' dropped-input counts, and the RSS growth. Exit 0 if no target raised, 1 if one
did, 2 on bad arguments.
"""

from __future__ import annotations

import json
import math
import os
import random
import resource
import struct
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from fleet_wire.clock import ClockTick, step_time_s
from fleet_wire.decoder import LAYOUTS, WireDecoder, build_frame
from fleet_wire.mavlink import mav
from fleet_wire.readiness import ready_line

if TYPE_CHECKING:
    from fleet_wire.bus_access import BusCredentials

SYSIDS = tuple(range(1, 19))
PROJECT_MESSAGE_IDS = (
    mav.MAVLINK_MSG_ID_HEARTBEAT,
    mav.MAVLINK_MSG_ID_SYS_STATUS,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_REACHED,
    mav.MAVLINK_MSG_ID_MISSION_COUNT,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mav.MAVLINK_MSG_ID_MISSION_ACK,
    mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    mav.MAVLINK_MSG_ID_COMMAND_LONG,
    mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_COMMAND_ACK,
    mav.MAVLINK_MSG_ID_STATUSTEXT,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mav.MAVLINK_MSG_ID_HOME_POSITION,
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mav.MAVLINK_MSG_ID_PARAM_VALUE,
    mav.MAVLINK_MSG_ID_PARAM_SET,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mav.MAVLINK_MSG_ID_PING,
    mav.MAVLINK_MSG_ID_TIMESYNC,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME,
)
"""The message ids the fleet sends or answers (vehicles, ground station, MAVSDK)."""

_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 0.0, -0.0, 1e-45, 1e6, 214e3)


class SampleFuzzer:
    """A seeded, endless source of hostile bus samples (see the module docstring)."""

    def __init__(
        self, seed: int, sysids: tuple[int, ...] = SYSIDS, *, invalid_only: bool = False
    ) -> None:
        self.rng = random.Random(seed)
        self.sysids = sysids
        self.invalid_only = invalid_only
        """Never a valid frame, tick or world message (every frame's checksum is broken, ticks
        are non-finite, cut or out of sequence): what a running flight must shrug off whoever
        sends it. Valid frames with random fields would be commands (a MISSION_CLEAR_ALL with
        a random target): those are the authentication issue's, not this one's."""
        self._seqs: dict[int, int] = {}
        self._clock_step = 0
        self._carry: dict[str, bytes] = {}
        self._checker = WireDecoder()  # invalid_only: what the receivers' framers will see

    def __iter__(self) -> Iterator[tuple[str, bytes]]:
        return self

    def __next__(self) -> tuple[str, bytes]:
        if not self.invalid_only:
            return self._draw()
        while True:
            # random bytes do form a valid frame now and then (a 16-bit checksum matches one
            # candidate in 65,536): such a sample is drawn again, and the checker's held
            # bytes for the key are put back as the receivers still hold them
            key, data = self._draw()
            held = self._checker._tails.get(key)
            if not self._checker.frames(key, data)[1]:
                return key, data
            self._checker._tails.pop(key, None)
            if held:
                self._checker._tails[key] = held

    def _draw(self) -> tuple[str, bytes]:
        rng = self.rng
        kind = rng.random()
        if kind < 0.08:
            return self._key(), rng.randbytes(rng.choice((0, 1, 7, 8, 10, 12, 40, 280, 600)))
        if kind < 0.16:
            return "cdf/sim/clock", self._tick()
        if kind < 0.20:
            return "cdf/sim/world", self._world()
        key = self._key(vehicle=True)
        frames = b"".join(self._frame() for _ in range(rng.choice((1, 1, 2, 3, 5))))
        if rng.random() < 0.3:  # split across samples: hold a random tail for this key
            carry = self._carry.pop(key, b"")
            frames = carry + frames
            cut = rng.randrange(len(frames) + 1)
            self._carry[key] = frames[cut:]
            frames = frames[:cut]
        return key, frames

    def _key(self, vehicle: bool = False) -> str:
        rng = self.rng
        if not vehicle and rng.random() < 0.3:
            return rng.choice(("cdf/sim/clock", "cdf/sim/world", "cdf/mav/x/out", "cdf/mav/0/in",
                               "cdf/mav/300/out", "cdf/other", "cdf/mav/1/out/extra"))  # fmt: skip
        sysid = rng.choice(self.sysids) if rng.random() < 0.9 else rng.randrange(256)
        return f"cdf/mav/{sysid}/{rng.choice(('out', 'out', 'in'))}"

    def _frame(self) -> bytes:
        rng = self.rng
        mid = rng.choice(PROJECT_MESSAGE_IDS) if rng.random() < 0.9 else rng.choice(list(LAYOUTS))
        size = LAYOUTS[mid].size
        payload = bytearray(rng.randbytes(size))
        if rng.random() < 0.5:  # plausible floats: NaN, inf, huge, zero, in random fields
            for _ in range(rng.randrange(1, 4)):
                at = rng.randrange(0, max(size - 3, 1))
                payload[at : at + 4] = struct.pack("<f", rng.choice(_FLOATS))[: size - at]
        shape = rng.random()
        if shape < 0.3:
            payload = bytearray(bytes(payload).rstrip(b"\0") or b"\0")
        elif shape < 0.4:
            del payload[rng.randrange(len(payload) + 1) :]
        elif shape < 0.45:
            payload.extend(rng.randbytes(rng.randrange(0, 256 - len(payload))))
        sysid = rng.choice(self.sysids) if rng.random() < 0.9 else rng.randrange(256)
        seq = self._seqs[sysid] = (self._seqs.get(sysid, -1) + 1) % 256
        version = 1 if mid < 256 and rng.random() < 0.1 else 2
        signature = rng.randbytes(13) if version == 2 and rng.random() < 0.05 else None
        frame = bytearray(
            build_frame(mid, bytes(payload[:255]), version=version, seq=seq, system_id=sysid,
                        component_id=rng.choice((1, 1, 190, 0)), signature=signature)
        )  # fmt: skip
        if self.invalid_only:  # the checksum broken before any mutation (none can mend it)
            frame[-1 if signature is None else -14] ^= 0x5A
        mutation = rng.random()
        if mutation < 0.15:  # flip bytes (checksum now wrong, or the header lies)
            for _ in range(rng.randrange(1, 4)):
                frame[rng.randrange(len(frame))] = rng.randrange(256)
        elif mutation < 0.2:
            del frame[rng.randrange(len(frame)) :]
        elif mutation < 0.25:
            frame.extend(rng.randbytes(rng.randrange(1, 40)))
        elif mutation < 0.28:  # a stray magic byte in front
            frame[0:0] = bytes((rng.choice((0xFD, 0xFE)), rng.randrange(256)))
        return bytes(frame)

    def _tick(self) -> bytes:
        rng = self.rng
        r = rng.random()
        self._clock_step += 1
        step, t_s = self._clock_step, step_time_s(self._clock_step)
        if r < 0.5 and not self.invalid_only:
            return ClockTick(step, round(t_s, 9)).encode()
        if r < 0.6:
            return rng.randbytes(rng.randrange(0, 24))
        bad_t = rng.choice((math.nan, math.inf, -math.inf, -1.0, 1e6, 1e300, t_s - 50.0))
        bad_step = rng.choice((10**9, 2**63, 0, step - 100) if self.invalid_only
                              else (step, 10**9, 2**63, 0, step - 100))  # fmt: skip
        flags = rng.randrange(256)
        try:
            return struct.pack("<QdB", max(bad_step, 0) % 2**64, bad_t, flags)
        except struct.error:
            return rng.randbytes(17)

    def _world(self) -> bytes:
        rng = self.rng
        r = rng.random()
        if r < 0.3:
            return rng.randbytes(rng.randrange(0, 64))
        if r < 0.4:
            return b"[" * 5000 + b"]" * 5000
        value: Any = rng.choice((math.nan, math.inf, 1e308, "x", None, [], {}))
        if not self.invalid_only and rng.random() < 0.2:
            value = 1.0
        doc: Any = {"t_s": 1.0, "people": [{"x_m": value, "y_m": 2.0}]}
        if r < 0.5:
            doc = {"people": value}
        try:
            return json.dumps(doc).encode()
        except (TypeError, ValueError):
            return b"{}"


# ---- targets ---------------------------------------------------------------------------------


@dataclass
class Target:
    """One receive path under fuzz: feed(key, data) must never raise."""

    name: str
    feed: Callable[[str, bytes], None]
    counts: Callable[[], dict[str, int]]
    close: Callable[[], None] = lambda: None
    crashes: int = 0
    first_error: str | None = None


def _null_stream() -> IO[bytes]:
    return open(os.devnull, "wb")


def decoder_target() -> Target:
    decoder = WireDecoder()
    wanted = frozenset(LAYOUTS)

    def feed(key: str, data: bytes) -> None:
        decoder.frames(key, data, wanted)

    return Target("decoder", feed, decoder.counts.as_dict)


def recorder_target(plan_path: str | None) -> Target:
    from sim.record.mcap_io import RecordWriter
    from sim.record.recorder import FlightRecorder, load_context

    stream = _null_stream()
    core = FlightRecorder(RecordWriter(stream), load_context(plan_path, None))
    core.write_header(0)
    wall = [0]

    def feed(key: str, data: bytes) -> None:
        wall[0] += 1_000_000
        core.on_sample(key, data, wall[0], None)

    def counts() -> dict[str, int]:
        c = core.counts
        return {"frames": c.frames, "dropped": c.dropped, "invalid_fields": c.invalid_fields,
                "invalid_ticks": c.invalid_ticks, **c.wire.as_dict()}  # fmt: skip

    def close() -> None:
        core.writer.finish()
        stream.close()

    return Target("recorder", feed, counts, close)


def telemetry_target() -> Target:
    from sim.run.telemetry import FleetTelemetry

    telemetry = FleetTelemetry(SYSIDS)

    def feed(key: str, data: bytes) -> None:
        if key.startswith("cdf/mav/"):  # the launcher subscribes cdf/mav/** only
            telemetry.feed(key, data)

    def counts() -> dict[str, int]:
        return {**telemetry.wire.as_dict(), "invalid_values": telemetry.invalid_values}

    return Target("telemetry", feed, counts)


def view_target(plan_path: str) -> Target:
    import rerun as rr

    from sim.view.pipeline import RerunFleetView, load_view_plan

    rec = rr.RecordingStream("cdf-fuzz")
    rec.save(os.devnull)
    view = RerunFleetView(load_view_plan(plan_path), rec)
    t = [0.0]

    def feed(key: str, data: bytes) -> None:
        t[0] += 0.001
        view.feed(key, data, t[0])

    def counts() -> dict[str, int]:
        return {**view.stats.wire.as_dict(), "invalid_values": view.stats.invalid_values}

    def close() -> None:
        view.close()
        rec.flush()
        rec.disconnect()

    return Target("view", feed, counts, close)


def bridge_target() -> Target:
    """The UDP bridge's core, both ways: a sample on a bus key goes to UDP, and the same bytes
    as a datagram from one of a few sources go to the bus; through two cores, one letting
    the frames in unsigned, one with a key (the downlink verified, the trusted source's
    frames signed, the others refused)."""
    from fleet_wire.signing import SigningKey
    from sim.bridge import SIGN, UNSIGNED, BridgeCore

    sources = [("10.0.0.1", 14550 + k) for k in range(4)] + [("10.9.9.9", 14550)]
    core = BridgeCore(uplink=UNSIGNED)
    keyed = BridgeCore(
        uplink=SIGN, key=SigningKey(bytes(32)), trusted_hosts=frozenset({"10.0.0.1"})
    )
    k = [0]

    def feed(key: str, data: bytes) -> None:
        k[0] += 1
        source = sources[k[0] % len(sources)]
        for c in (core, keyed):
            c.from_bus(key, data)
            c.from_udp(source, data)

    def counts() -> dict[str, int]:
        st, sk = core.stats, keyed.stats
        return {"frames_to_udp": st.frames_to_udp, "frames_to_bus": st.frames_to_bus,
                "bad_frames": st.bad_frames, **{f"udp_{n}": v for n, v in
                core.udp_decoder.counts.as_dict().items()},
                "keyed_frames_signed": sk.frames_to_bus, "keyed_refused": sk.refused_frames,
                "keyed_forged": sk.forged_frames}  # fmt: skip

    return Target("bridge", feed, counts)


def vehicle_target(plan_path: str) -> Target:
    """The vehicles' receive paths: one `VehicleHost` of the plan's whole fleet (as the
    vehicle processes build it), fed each sample on an in key through `receive` and on an
    out key through `receive_peer` (a leader's frames reaching a follower's host), stepped
    every 20 inputs by one guidance period; its HEARTBEATs are counted (the host must keep
    sending them, one per vehicle per simulated second, whatever it is fed)."""
    from fleet_wire.bus import BusKeyError, parse_vehicle_key
    from ground_station.plan_io import load_plan
    from sim.run.files import fleet_file
    from vehicle.bus_link import build_host
    from vehicle.fleet_config import fleet_config_from_mapping

    scenario, _, _ = load_plan(plan_path, verify=False)
    fleet = fleet_config_from_mapping(fleet_file(scenario))
    sysids = tuple(v.sysid for v in fleet.vehicles)
    host = build_host(fleet, sysids)
    hosted = set(sysids)
    clock = {"t_s": 0.0}
    tally = {"inputs": 0, "steps": 0, "heartbeats": 0}
    period_s = fleet.period_s
    out_decoder = WireDecoder()  # what the host sends: its HEARTBEATs are counted

    def feed(key: str, data: bytes) -> None:
        try:
            sysid, direction = parse_vehicle_key(key)
        except BusKeyError:
            sysid, direction = 0, ""
        t_s = clock["t_s"]
        if direction == "in" and sysid in hosted:
            host.receive(sysid, data, t_s)
        elif direction == "out":
            host.receive_peer(sysid, data, t_s)
        tally["inputs"] += 1
        if tally["inputs"] % 20 == 0:
            clock["t_s"] = round(t_s + period_s, 9)
            tally["steps"] += 1
            for s, frames in host.step(clock["t_s"]).items():
                _, sent = out_decoder.frames(s, frames)
                tally["heartbeats"] += sum(1 for f in sent if f.message_id == 0)

    def counts() -> dict[str, int]:
        return {**host.rejected_inputs, "steps": tally["steps"],
                "heartbeats_sent": tally["heartbeats"],
                "simulated_ms": round(clock["t_s"] * 1000)}  # fmt: skip

    return Target("vehicle", feed, counts)


def ground_station_target() -> Target:
    """The ground station's downlink as its feeder thread runs it, without MAVSDK."""
    from fleet_wire.bus import BusKeyError, parse_vehicle_key
    from ground_station.fleet.link import WATCHED_IDS, TelemetryState

    state = TelemetryState(SYSIDS, None)
    decoder = WireDecoder()
    parser = mav.MAVLink(None)
    decode_errors = [0]

    def feed(key: str, data: bytes) -> None:
        if key == "cdf/sim/clock":
            try:
                tick = ClockTick.decode(data)
            except ValueError:
                return
            state.on_tick(tick, time.monotonic())
            return
        try:
            parse_vehicle_key(key)
        except BusKeyError:
            return
        buf, frames = decoder.frames(key, data)
        for f in frames:
            if f.message_id in WATCHED_IDS:
                try:
                    msg = parser.decode(bytearray(buf[f.start : f.end]))
                except Exception:  # pymavlink's own errors (MAVError) on a valid frame
                    decode_errors[0] += 1
                    continue
                state.on_message(f.system_id, msg, time.monotonic())

    def counts() -> dict[str, int]:
        return {**decoder.counts.as_dict(), "pymavlink_errors": decode_errors[0]}

    return Target("ground_station", feed, counts)


# ---- the campaign ----------------------------------------------------------------------------


def _rss_mib() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass
class CampaignResult:
    inputs: int
    seconds: float
    crashes: dict[str, int]
    counts: dict[str, dict[str, int]]
    rss_first_mib: float
    rss_last_mib: float
    first_errors: dict[str, str] = field(default_factory=dict)

    @property
    def total_crashes(self) -> int:
        return sum(self.crashes.values())

    def to_dict(self) -> dict[str, Any]:
        return {
            "inputs": self.inputs,
            "seconds": round(self.seconds, 2),
            "inputs_per_s": round(self.inputs / max(self.seconds, 1e-9)),
            "crashes": self.crashes,
            "total_crashes": self.total_crashes,
            "rss_mib_after_first_tenth": round(self.rss_first_mib, 1),
            "rss_mib_at_end": round(self.rss_last_mib, 1),
            "counts": self.counts,
        }


def run_campaign(inputs: int, seed: int, targets: list[Target]) -> CampaignResult:
    """Feed `inputs` samples from SampleFuzzer(seed) to every target; count what raises."""
    fuzzer = SampleFuzzer(seed)
    t0 = time.perf_counter()
    rss_first = math.nan
    for k in range(inputs):
        key, data = next(fuzzer)
        for target in targets:
            try:
                target.feed(key, data)
            except Exception:
                target.crashes += 1
                if target.first_error is None:
                    target.first_error = traceback.format_exc()
        if k == inputs // 10:
            rss_first = _rss_mib()
    for target in targets:
        target.close()
    seconds = time.perf_counter() - t0
    return CampaignResult(
        inputs=inputs,
        seconds=seconds,
        crashes={t.name: t.crashes for t in targets},
        counts={t.name: t.counts() for t in targets},
        rss_first_mib=rss_first if math.isfinite(rss_first) else _rss_mib(),
        rss_last_mib=_rss_mib(),
        first_errors={t.name: t.first_error for t in targets if t.first_error is not None},
    )


TARGET_NAMES = (
    "decoder",
    "recorder",
    "telemetry",
    "view",
    "ground_station",
    "bridge",
    "vehicle",
)
"""Every target (`python -m sim fuzz --targets` takes these names)."""


def build_targets(names: tuple[str, ...], plan_path: str | None) -> list[Target]:
    """The named targets; the recorder is given the plan (its safety channels) if any, the
    view and the vehicles need one (they are skipped without)."""
    out: list[Target] = []
    for name in names:
        if name == "decoder":
            out.append(decoder_target())
        elif name == "recorder":
            out.append(recorder_target(plan_path))
        elif name == "telemetry":
            out.append(telemetry_target())
        elif name == "view" and plan_path is not None:
            out.append(view_target(plan_path))
        elif name == "ground_station":
            out.append(ground_station_target())
        elif name == "bridge":
            out.append(bridge_target())
        elif name == "vehicle" and plan_path is not None:
            out.append(vehicle_target(plan_path))
    return out


def cmd_fuzz(inputs: int, seed: int, names: tuple[str, ...], plan_path: str | None) -> int:
    """The `sim fuzz` command (see the module docstring)."""
    if plan_path is not None and not Path(plan_path).is_file():
        print(f"error: --plan: no such file: {plan_path}", file=sys.stderr)
        return 2
    result = run_campaign(inputs, seed, build_targets(names, plan_path))
    for name, error in result.first_errors.items():
        print(f"fuzz: {name} raised; first traceback:\n{error}", file=sys.stderr)
    print(json.dumps({"benchmark": "fuzz", "seed": seed, **result.to_dict()}), flush=True)
    return 0 if result.total_crashes == 0 else 1


def publish_campaign(
    connect: str,
    inputs: int,
    seed: int,
    rate_hz: float,
    invalid_only: bool,
    credentials: BusCredentials | None = None,
    *,
    namespace: str | None = None,
) -> dict[str, Any]:
    """Publish `inputs` fuzzed samples on a running bus (a zenoh client of `connect`), at most
    `rate_hz` a wall second, or until SIGTERM/SIGINT; returns what was sent (`stopped_by`:
    why it stopped early). The session is closed before returning.

    credentials: on an authenticated bus (`sim fuzz --connect EP --bus-credentials FILE --role
    NAME`, `fleet_wire.bus_access.login_from_passwords`), the login of the insider the
    fuzzer plays: its puts outside that role's ACL are dropped by the router (silently: zenoh's
    put succeeds, so `inputs` counts what was sent, not what passed); None: the plain bus.
    namespace: the bus key prefix of the fleet attacked (`--namespace`; None: none)."""
    import signal

    import zenoh

    from fleet_wire.bus_access import client_auth_config
    from sim.bus.session import BusSession

    fuzzer = SampleFuzzer(seed, invalid_only=invalid_only)
    access = None if credentials is None else client_auth_config(credentials)
    bus = BusSession(mode="client", connect=(connect,), access=access, namespace=namespace)
    stop: list[int] = []  # SIGTERM / SIGINT: stop publishing, report what was sent
    previous = {  # after the session is open (zenoh's start-up may install its own)
        sig: signal.signal(sig, lambda signum, _frame: stop.append(signum))
        for sig in (signal.SIGTERM, signal.SIGINT)
    }
    login = "" if credentials is None else f" as {credentials}"  # kind and user, no secret
    print(ready_line("fuzz", f"publishing on {connect}{login}"), flush=True)
    sent_bytes = 0
    sent = 0
    stopped_by = None
    t0 = time.monotonic()
    try:
        put = bus.session.put
        for k in range(inputs):
            if stop:
                stopped_by = f"signal {stop[0]}"
                break
            key, data = next(fuzzer)
            try:
                put(key, data)
            except zenoh.ZError as exc:  # the run ended and its router with it
                stopped_by = f"{type(exc).__name__}: {exc}"
                break
            sent += 1
            sent_bytes += len(data)
            ahead_s = (k + 1) / rate_hz - (time.monotonic() - t0)
            if ahead_s > 0:
                time.sleep(ahead_s)  # pacing the fuzzer's own output, not waiting for readiness
    finally:
        bus.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    seconds = time.monotonic() - t0
    return {
        "benchmark": "fuzz-bus",
        "connect": connect,
        "seed": seed,
        "inputs": sent,
        "requested": inputs,
        "stopped_by": stopped_by,
        "bytes": sent_bytes,
        "seconds": round(seconds, 2),
        "invalid_only": invalid_only,
        "user": None if credentials is None else credentials.username,
    }


def fuzz_credentials(
    connect: str | None, credentials_file: str | None, role: str | None
) -> BusCredentials | None:
    """The login of `sim fuzz --connect EP --bus-credentials FILE --role NAME` (None without
    both); BusAccessError naming the option and the value (never a password) for a bad or
    missing file, a bad or missing role, or the options given without their companions."""
    from fleet_wire.bus_access import BusAccessError, login_from_passwords, read_password_file

    if credentials_file is None and role is None:
        return None
    if connect is None:
        option = "--bus-credentials" if credentials_file is not None else "--role"
        raise BusAccessError(f"{option}: only with --connect (the in-process campaign has no bus)")
    if credentials_file is None:
        raise BusAccessError(f"--role: {role!r} needs --bus-credentials FILE (its password)")
    if role is None:
        raise BusAccessError("--bus-credentials: needs --role NAME (the user to log in as)")
    try:
        passwords = read_password_file(Path(credentials_file))
    except BusAccessError as exc:
        raise BusAccessError(f"--bus-credentials: {exc}") from None
    try:
        return login_from_passwords(passwords, role, credentials_file)
    except BusAccessError as exc:
        raise BusAccessError(f"--role: {exc}") from None
