"""`python -m sim view --connect EP --plan plan.json --rerun MODE [--rerun-target X]`.

A bus subscriber that streams the flying fleet into rerun: it subscribes to every vehicle's
frames (`cdf/mav/*/out`, `cdf/mav/*/in`), the clock and the world, and feeds each sample to
`sim.view.pipeline.RerunFleetView` with t_s = the vehicle's attached send time, or for samples
without one the simulated time of the last clock tick (what the recorder writes as log time,
so that `python -m sim replay` rebuilds the same recording). The view is an observer, not one
of the fleet's processes: the world's router gives it best effort (`fleet_wire.bus`,
"Delivery"), so a view that falls behind loses samples instead of slowing the fleet; the
complete record is the recorder's.

One concurrency model (`sim.bus.session`): zenoh's receive thread only pushes samples into a queue
(callbacks with `indirect=False`: arrival order across keys is kept), signal handlers push a
stop marker, and the main thread decodes and logs. Prints `view ready: ...` once subscribed;
Batches go to rerun every `--flush-s` wall seconds (default 1 s: the viewer's latency, and
what bounds the cost of logging whatever the simulation speed). SIGINT / SIGTERM (or the
world's stop tick, once nothing more arrives) end it cleanly: the last batch is sent, the
recording flushed and its sink detached (a saved .rrd is then complete), the session closed.

With the fleet key (`--key-file`) the view shows the fleet's own frames only: each vehicle-key
sample is judged on the signing bus rule (`sim.bus.verdicts.SampleVerifier`) and only its
accepted frames are fed to the view (as the recorder's live view does); the refused ones are
counted in the stopped line.
"""

from __future__ import annotations

import argparse
import math
import os
import queue
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from fleet_wire.bus import (
    CLOCK_KEY,
    DEFAULT_ROUTER_ENDPOINT,
    VEHICLE_IN_ALL,
    VEHICLE_OUT_ALL,
    WORLD_KEY,
    decode_sent_time_ns,
    observer_key,
)
from fleet_wire.bus_access import (
    OBSERVER,
    BusAccessError,
    BusCredentials,
    client_auth_config,
    read_role_credentials,
)
from fleet_wire.clock import ClockMessageError, ClockTick
from fleet_wire.readiness import ready_line
from fleet_wire.signing import SigningError, SigningKey, read_key_file
from sim.bus.session import (
    BusArgumentError,
    BusSession,
    StopDrain,
    add_bus_client_arguments,
    check_endpoint,
    install_stop_signals,
)


class _Stop:
    """Marker: a signal asked the view to stop."""


@dataclass(frozen=True)
class ViewConfig:
    connect: tuple[str, ...]
    plan_path: str
    rerun: list[str]
    exit_on_stop: bool = True
    flush_wall_s: float = 1.0
    key: SigningKey | None = field(default=None, repr=False)
    """The fleet's signing key: only verified frames are shown (None: every frame)."""
    credentials: BusCredentials | None = None  # an observer's, on an authenticated bus
    namespace: str | None = None  # the bus key prefix of the fleet shown (fleet_wire.bus)


def run_view(config: ViewConfig, out: TextIO = sys.stdout) -> int:
    """Stream the bus into rerun until a signal (or the stop tick); returns 0."""
    from sim.bus.verdicts import SampleVerifier
    from sim.view.pipeline import (
        RerunFleetView,
        ViewOptions,
        close_recording,
        load_view_plan,
        open_recording,
        parse_rerun_sink,
    )

    verifier = None if config.key is None else SampleVerifier(config.key)
    sink = parse_rerun_sink(config.rerun)
    plan = load_view_plan(config.plan_path)
    events: queue.SimpleQueue[tuple[str, bytes, int | None] | _Stop] = queue.SimpleQueue()
    restore = install_stop_signals(events, _Stop())
    bus: BusSession | None = None
    rec = None
    view: RerunFleetView | None = None
    cpu0 = time.process_time()
    cpu_ready, wall_ready = cpu0, time.perf_counter()
    try:
        rec = open_recording(sink)
        # batches are cut by wall time here (what a viewer's latency is about), not sim time
        view = RerunFleetView(plan, rec, ViewOptions(batch_sim_s=math.inf))
        creds = config.credentials
        access = None if creds is None else client_auth_config(creds)
        bus = BusSession(
            mode="client", connect=config.connect, access=access, namespace=config.namespace
        )

        def on_sample(sample: Any) -> None:
            att = sample.attachment
            sent = None if att is None else decode_sent_time_ns(att.to_bytes())
            events.put((str(sample.key_expr), sample.payload.to_bytes(), sent))

        for key in (VEHICLE_OUT_ALL, VEHICLE_IN_ALL, CLOCK_KEY, WORLD_KEY):
            bus.subscribe(key, on_sample)
        if config.exit_on_stop:  # the world waits for this token (not for --keep-running)
            bus.token(observer_key(f"view-{os.getpid()}" if creds is None else creds.username))
        target = f" {sink.target}" if sink.target else ""
        print(
            ready_line(
                "view",
                f"bus {', '.join(config.connect)}, rerun {sink.mode}{target}, "
                f"{len(plan.sysids)} vehicles (pid {os.getpid()})",
            ),
            file=out,
            flush=True,
        )
        cpu_ready, wall_ready = time.process_time(), time.perf_counter()
        t_s = 0.0
        next_send = time.monotonic() + config.flush_wall_s
        drain = StopDrain()  # after the world's stop tick: read until the bus is quiet
        while True:
            timeout = max(0.0, next_send - time.monotonic())
            try:
                event = events.get(timeout=drain.timeout_s(timeout))
            except queue.Empty:
                event = None
                if drain.stopped:
                    break
            if time.monotonic() >= next_send:
                view.send()
                next_send = time.monotonic() + config.flush_wall_s
            if event is None:
                continue
            if isinstance(event, _Stop):
                break
            key, data, sent_t_ns = event
            stop = False
            if key == CLOCK_KEY:
                try:
                    tick = ClockTick.decode(data)
                except ClockMessageError:
                    tick = None
                if tick is not None:
                    t_s = max(t_s, tick.t_s)
                    stop = tick.stop and config.exit_on_stop
            elif verifier is not None:
                verdict = verifier.judge(key, data)
                if verdict is not None:
                    data = verdict.genuine
            view.feed(key, data, t_s if sent_t_ns is None else sent_t_ns / 1e9)
            if stop:
                drain.stop()
            if drain.expired():
                break
    finally:
        if bus is not None:
            bus.close()
        if view is not None:
            view.close()
        if rec is not None:
            close_recording(rec)
        restore()  # only now: a SIGTERM while flushing must not kill the view mid-write
    st = view.stats
    refused = "" if verifier is None else f", {verifier.counts.rejected} frames refused by signing"
    cpu_s = time.process_time() - cpu_ready
    wall_s = time.perf_counter() - wall_ready
    print(
        f"view stopped: {st.samples} samples, {st.positions} positions, {st.fleet_samples} fleet "
        f"samples, {st.events} events, {st.batches} batches, sim_time "
        f"{st.first_t_s:.2f}..{st.last_t_s:.2f} s{refused}; cpu {cpu_s:.2f} s over "
        f"{wall_s:.1f} s wall since ready ({100.0 * cpu_s / max(wall_s, 1e-9):.1f}% of a core; "
        f"start-up {cpu_ready - cpu0:.2f} s cpu)",
        file=out,
        flush=True,
    )
    return 0


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `python -m sim view`."""
    add_bus_client_arguments(parser)
    parser.add_argument("--plan", required=True, help="the plan.json being flown")
    from sim.view.pipeline import add_rerun_arguments

    add_rerun_arguments(parser, "spawn", "where the view goes (default spawn)")
    parser.add_argument("--flush-s", type=float, default=1.0, metavar="S",
                        help="wall seconds between batches sent to rerun (default 1)")  # fmt: skip
    parser.add_argument("--keep-running", dest="exit_on_stop", action="store_false",
                        help="do not exit at the world's stop tick (only on a signal)")  # fmt: skip
    parser.add_argument("--key-file", type=Path, metavar="PATH",
                        help="the fleet signing key (0600): show verified frames only")  # fmt: skip
    parser.add_argument("--bus-auth-stdin", action="store_true",
                        help="read the view's bus credentials (an observer's) as one JSON "
                        "line on stdin, as `sim run --bus-auth` writes it")  # fmt: skip


def cmd_view(args: argparse.Namespace) -> int:
    """`python -m sim view`: 0 after a stop, 2 for bad input."""
    from ground_station.errors import PlanFileError
    from sim.view.pipeline import ViewInputError, parse_rerun_sink, rerun_words

    try:
        connect = tuple(args.connect or (DEFAULT_ROUTER_ENDPOINT,))
        for endpoint in connect:
            check_endpoint("--connect", endpoint)
        words = rerun_words(args.rerun, args.rerun_target)
        assert words is not None  # `view` has a default mode
        parse_rerun_sink(words)
        if not 0.0 < args.flush_s < math.inf:
            raise ViewInputError(f"--flush-s: must be a number > 0 (got {args.flush_s!r})")
        key = None if args.key_file is None else read_key_file(args.key_file)
        creds = read_role_credentials(sys.stdin, OBSERVER) if args.bus_auth_stdin else None
        config = ViewConfig(
            connect, args.plan, words, args.exit_on_stop, args.flush_s, key, creds, args.namespace
        )
        return run_view(config)
    except (BusArgumentError, BusAccessError, ViewInputError, PlanFileError, SigningError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
