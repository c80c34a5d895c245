"""Benchmarks: `python -m sim bench planner [--runs N] [SCENARIO ...]`, `... bench decoder`,
`... bench signing` (MAVLink signing cost per frame, `bench_signing`, and the ground
station's signing link layer, `bench_signing_ground_station`), `... bench host` (18 flying
vehicles in one `VehicleHost`: wall ms per simulated second, `bench_host`).

Planner:

For each scenario file (default: sim/scenarios/case1.toml, case2.toml and the suite in
sim/scenarios/bench/) one warm-up plan compiles/loads the numba kernels, then N timed plans
run. Planning time is the search's own wall time (SearchResult.planning_time_s, compilation
excluded); plan_wall_s adds building the problem (the proofs of infeasibility, the heuristic
tables). One JSON object per scenario is printed on stdout:
    scenario, cost_model, n_uavs, dp_m, mode (planner.mode: the file's, or --mode), outcome
    ("optimal"; "bounded": an anytime plan not proven optimal within its budget; or the
    refusal's reason with plan_wall_s and detail, timed once), runs, plan_wall_s_median,
    planning_time_s_median, planning_time_s_all, first_plan_s_median (until the first valid
    plan), expansions, expansions_per_s, search_memory_mb (estimated node table and open list
    at the end), heuristic_start, lower_bound (proven), bound (cost / lower_bound, 1: optimal),
    successors_validated, successors_validated_per_s (median over runs), successors_generated,
    successors_generated_per_s (every generated move decided: off-grid, closed, pruned by the
    f-bound, or validated in full), batch_validated_per_s (the validity test alone: all 729
    moves of every configuration of the optimal path validated in full as one batch per
    configuration, repeated for BATCH_MIN_S seconds, median over runs), cost.
With --baseline: baseline_outcome, baseline_wall_s (or baseline_wall_at_least_s when the
uniform-cost search hit a limit), baseline_expansions, baseline_cost, speedup_vs_baseline.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIOS = (
    SCENARIO_DIR / "case1.toml",
    SCENARIO_DIR / "case2.toml",
    *sorted((SCENARIO_DIR / "bench").glob("*.toml")),
)
# Shortest wall time of one batch-validation measurement (s).
BATCH_MIN_S = 0.2


def bench_planner(
    scenario_path: str | Path, runs: int, mode: str | None = None, baseline: bool = False
) -> dict[str, Any]:
    """Warm up once, then time `runs` plans of one scenario; returns the JSON record.

    mode: planner.mode for the plans (None: the file's). A scenario the planner refuses
    (proved infeasible, or a limit hit) is timed once and reported with its outcome (the
    NoValidDeformationError reason) instead of a cost. baseline: also time one plain
    uniform-cost search (`uniform_cost_baseline`).
    """
    from ground_station.errors import NoValidDeformationError
    from ground_station.planner.astar import build_problem, grid_indices
    from ground_station.planner.planning import plan_deformation
    from ground_station.scenario import load_scenario

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    scenario = load_scenario(scenario_path)
    if mode is not None:
        scenario = replace(scenario, planner=replace(scenario.planner, mode=mode))
    record: dict[str, Any] = {
        "scenario": str(scenario_path),
        "cost_model": scenario.cost_model,
        "n_uavs": scenario.n_uavs,
        "dp_m": scenario.dp_m,
        "mode": scenario.planner.mode,
    }
    if baseline:
        record.update(uniform_cost_baseline(scenario))
    t0 = time.perf_counter()
    try:
        plan_deformation(scenario, progress=False)  # warm-up: compilation / cache load
    except NoValidDeformationError as exc:
        record.update(
            outcome=exc.reason, plan_wall_s=time.perf_counter() - t0, detail=exc.detail[:300]
        )
        return record
    results, walls = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        results.append(plan_deformation(scenario, progress=False))
        walls.append(time.perf_counter() - t0)
    times = [r.planning_time_s for r in results]
    rates = [r.successors_validated / max(r.planning_time_s, 1e-12) for r in results]
    gen_rates = [r.successors_generated / max(r.planning_time_s, 1e-12) for r in results]
    exp_rates = [r.expansions / max(r.planning_time_s, 1e-12) for r in results]
    last = results[-1]
    problem = build_problem(scenario)
    states = grid_indices(problem, last.configurations_xy_m)
    batch_rates = [_batch_validation_rate(problem, states) for _ in range(runs)]
    record.update(
        outcome="optimal" if last.optimal else "bounded",
        runs=runs,
        plan_wall_s_median=statistics.median(walls),
        planning_time_s_median=statistics.median(times),
        planning_time_s_all=times,
        first_plan_s_median=statistics.median(
            r.planning_time_s if r.first_plan_s is None else r.first_plan_s for r in results
        ),
        expansions=last.expansions,
        expansions_per_s=statistics.median(exp_rates),
        successors_validated=last.successors_validated,
        successors_validated_per_s=statistics.median(rates),
        successors_generated=last.successors_generated,
        successors_generated_per_s=statistics.median(gen_rates),
        batch_validated_per_s=statistics.median(batch_rates),
        search_memory_mb=last.search_memory_bytes / 2**20,
        cost=last.cost,
        heuristic_start=last.heuristic_start,
        lower_bound=last.proven_lower_bound,
        bound=last.suboptimality_bound,  # cost / proven lower bound: 1 when optimal
    )
    if baseline and "baseline_wall_s" in record:
        record["speedup_vs_baseline"] = record["baseline_wall_s"] / record["plan_wall_s_median"]
    return record


def uniform_cost_baseline(scenario: Any) -> dict[str, Any]:
    """One plain uniform-cost search (Dijkstra: the same search with h = 0, same moves, checks
    and limits as the scenario's planner table): the straightforward baseline's outcome,
    wall time, expansions and cost."""
    import numpy as np

    from ground_station.errors import NoValidDeformationError
    from ground_station.planner.astar import build_problem, search

    limits = scenario.planner
    t0 = time.perf_counter()
    try:
        problem = build_problem(scenario)  # refused before any search: so is the baseline
        blind = replace(problem, h_tables=np.zeros_like(problem.h_tables))
        result = search(
            blind,
            max_expansions=limits.max_expansions,
            time_limit_s=limits.time_limit_s,
            max_memory_mb=limits.max_memory_mb,
            progress=False,
            cost_model_name=scenario.cost_model,
        )
    except NoValidDeformationError as exc:
        return {
            "baseline_outcome": exc.reason,
            "baseline_wall_at_least_s": time.perf_counter() - t0,
        }
    return {
        "baseline_outcome": "optimal",
        "baseline_wall_s": time.perf_counter() - t0,
        "baseline_expansions": result.expansions,
        "baseline_cost": result.cost,
    }


def _batch_validation_rate(problem: Any, states: Any) -> float:
    """Moves validated in full per second by the batch validity test (see module doc)."""
    from ground_station.planner.astar import validate_all_successors

    validate_all_successors(problem, states[:1])  # warm-up
    n_done = 0
    t0 = time.perf_counter()
    while True:
        n_done += validate_all_successors(problem, states).size
        elapsed = time.perf_counter() - t0
        if elapsed >= BATCH_MIN_S:
            return n_done / elapsed


def run_bench_planner(
    scenarios: Sequence[str | Path], runs: int, mode: str | None = None, baseline: bool = False
) -> int:
    """Benchmark every scenario, one JSON line each on stdout; returns exit status 0."""
    for path in scenarios or DEFAULT_SCENARIOS:
        print(json.dumps(bench_planner(path, runs, mode, baseline)), flush=True)
    return 0


# ---- the bus decoder -------------------------------------------------------------------------

DECODER_FRAMES_PER_SAMPLE = 4
"""Frames per bus sample in the decoder benchmark (a vehicle's step publishes a few)."""


def decoder_samples(n_frames: int) -> list[tuple[str, bytes]]:
    """(key, data) bus samples of 18 vehicles' telemetry as the fleet's encoders send it:
    HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED, GLOBAL_POSITION_INT
    and an occasional STATUSTEXT, MAVLink 2 trimmed, a few frames per sample."""
    from fleet_wire.mavlink import mav

    links = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, 19)}
    samples: list[tuple[str, bytes]] = []
    pending: dict[int, list[bytes]] = {s: [] for s in links}
    for k in range(n_frames):
        sysid = 1 + k % 18
        t_ms = 100 * (k // 18)
        kind = (k // 18) % 6
        x = 0.01 * k
        if kind == 0:
            msg = mav.MAVLink_heartbeat_message(2, 12, 157, 4 << 16 | 4 << 24, 4, 3)
        elif kind == 1:
            msg = mav.MAVLink_local_position_ned_message(t_ms, x, -x, -10.0, 1.0, 0.5, 0.0)
        elif kind == 2:
            msg = mav.MAVLink_attitude_message(t_ms, 0.01, -0.02, 1.2, 0.0, 0.0, 0.1)
        elif kind == 3:
            msg = mav.MAVLink_position_target_local_ned_message(
                t_ms, 1, 0, x, -x, -10.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 1.2, 0.0
            )
        elif kind == 4:
            msg = mav.MAVLink_global_position_int_message(
                t_ms, 473977418, 85455939, 498000, 10000, 0, 0, 0, 0
            )
        else:
            msg = mav.MAVLink_statustext_message(6, b"Reached waypoint 3", 0, 0)
        pending[sysid].append(msg.pack(links[sysid]))
        if len(pending[sysid]) == DECODER_FRAMES_PER_SAMPLE:
            samples.append((f"cdf/mav/{sysid}/out", b"".join(pending[sysid])))
            pending[sysid] = []
    samples.extend((f"cdf/mav/{s}/out", b"".join(f)) for s, f in pending.items() if f)
    return samples


def bench_decoder(runs: int, n_frames: int = 20_000) -> dict[str, Any]:
    """Frames per second of `fleet_wire.decoder.WireDecoder` (validating: CRC, flags, ids;
    the recorder's four decoded messages unpacked), against pymavlink's own parser
    (`parse_buffer`, every frame decoded into a message object) and the framing-only path
    (`split_frames`, no checksum), all on the same samples in the same run; medians of `runs`.
    """
    from fleet_wire.decoder import WireDecoder
    from fleet_wire.mavlink import mav, split_frames

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    samples = decoder_samples(n_frames)
    wanted = frozenset({30, 32, 85, 253})

    def ours() -> int:
        decoder = WireDecoder()
        n = 0
        for key, data in samples:
            n += len(decoder.frames(key, data, wanted)[1])
        return n

    def pymavlink() -> int:
        parsers: dict[str, Any] = {}
        n = 0
        for key, data in samples:
            parser = parsers.get(key)
            if parser is None:
                parser = parsers[key] = mav.MAVLink(None)
                parser.robust_parsing = True
            n += len(parser.parse_buffer(data) or [])
        return n

    def framing_only() -> int:
        return sum(len(split_frames(data)[0]) for _, data in samples)

    layouts = {mid: mav.mavlink_map[mid].unpacker for mid in wanted}

    def unvalidated() -> int:
        """The readers' path before the decoder: framing, then the wanted payloads unpacked
        by their struct, no checksum (what the recorder did)."""
        n = 0
        for _, data in samples:
            spans = split_frames(data)[0]
            for a, _ in spans:
                n += 1
                msgid = data[a + 7] | data[a + 8] << 8 | data[a + 9] << 16
                unpacker = layouts.get(msgid)
                if unpacker is not None:
                    plen = data[a + 1]
                    if plen >= unpacker.size:
                        unpacker.unpack_from(data, a + 10)
                    else:
                        unpacker.unpack(data[a + 10 : a + 10 + plen].ljust(unpacker.size, b"\0"))
        return n

    def rate(fn: Callable[[], int]) -> float:
        t0 = time.perf_counter()
        n = fn()
        if n != n_frames:
            raise AssertionError(f"{fn.__name__} decoded {n} of {n_frames} frames")
        return n / (time.perf_counter() - t0)

    ours_rates, pymav_rates, split_rates, unvalidated_rates = [], [], [], []
    for _ in range(runs):
        ours_rates.append(rate(ours))
        pymav_rates.append(rate(pymavlink))
        split_rates.append(rate(framing_only))
        unvalidated_rates.append(rate(unvalidated))
    ours_fps = statistics.median(ours_rates)
    pymav_fps = statistics.median(pymav_rates)
    return {
        "benchmark": "decoder",
        "runs": runs,
        "frames": n_frames,
        "wire_decoder_frames_per_s": round(ours_fps),
        "pymavlink_parse_buffer_frames_per_s": round(pymav_fps),
        "split_frames_only_frames_per_s": round(statistics.median(split_rates)),
        "unvalidated_unpack_frames_per_s": round(statistics.median(unvalidated_rates)),
        "speedup_over_pymavlink": round(ours_fps / pymav_fps, 2),
    }


def run_bench_decoder(runs: int) -> int:
    print(json.dumps(bench_decoder(runs)), flush=True)
    return 0


def bench_signing(runs: int, n_frames: int = 20_000) -> dict[str, Any]:
    """MAVLink 2 signing cost per frame, in frames per CPU second (`time.process_time`),
    medians of `runs`, on 18 vehicles' telemetry (`decoder_samples`):

    - sign: `FrameSigner.sign` (one signer per vehicle, as a vehicle process signs);
    - verify: `SignatureVerifier.verify_on_key` of whole signed frames (one verifier, the
      frames of every vehicle's out key, as a ground station or a follower judges them);
    - vehicle_input: `vehicle.signed_input.SignedInput.accept` on the signed samples, the
      vehicle process's whole input path (framing with the WireDecoder, then verify).
    Every run uses fresh signers and verifiers (a replay would be refused and not counted).
    """
    from fleet_wire.decoder import WireDecoder
    from fleet_wire.signing import SigningKey

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    key = SigningKey.generate()
    wire = WireDecoder()
    frames = [
        (int(f[5]), f) for key_name, data in decoder_samples(n_frames)
        for f in wire.frame_bytes(key_name, data)
    ]  # fmt: skip
    if len(frames) != n_frames:
        raise AssertionError(f"framed {len(frames)} of {n_frames} frames")
    sysids = sorted({s for s, _ in frames})

    sign_rates, verify_rates, input_rates = [], [], []
    for _ in range(runs):
        sign, verify, vehicle_input = _signing_rates(key, frames, sysids)
        sign_rates.append(sign)
        verify_rates.append(verify)
        input_rates.append(vehicle_input)
    sign_fps = statistics.median(sign_rates)
    verify_fps = statistics.median(verify_rates)
    return {
        "benchmark": "signing",
        "runs": runs,
        "frames": n_frames,
        "sign_frames_per_cpu_s": round(sign_fps),
        "verify_frames_per_cpu_s": round(verify_fps),
        "vehicle_input_frames_per_cpu_s": round(statistics.median(input_rates)),
        "sign_us_per_frame": round(1e6 / sign_fps, 2),
        "verify_us_per_frame": round(1e6 / verify_fps, 2),
    }


def _signing_rates(
    key: Any, frames: list[tuple[int, bytes]], sysids: list[int]
) -> tuple[float, float, float]:
    """One run of `bench_signing`: (sign, verify, vehicle input) frames per CPU second."""
    from fleet_wire.signing import OK, OUT_LINK_ID, FrameSigner, SignatureVerifier
    from vehicle.signed_input import SignedInput

    n = len(frames)
    signers = {s: FrameSigner(key, OUT_LINK_ID) for s in sysids}
    t0 = time.process_time()
    signed = [(s, signers[s].sign(f)) for s, f in frames]
    sign_s = time.process_time() - t0
    check = SignatureVerifier(key).verify_on_key
    t0 = time.process_time()
    ok = sum(1 for s, f in signed if check(f, s, "out") == OK)
    verify_s = time.process_time() - t0
    by_sysid: dict[int, list[bytes]] = {}
    for s, f in signed:
        by_sysid.setdefault(s, []).append(f)
    samples = [  # a few frames per sample, as a vehicle publishes them
        (s, b"".join(fs[i : i + 6])) for s, fs in by_sysid.items() for i in range(0, len(fs), 6)
    ]
    gate = SignedInput(key, [0], log=lambda line: None)
    accept = gate.accept
    t0 = time.process_time()
    for s, data in samples:
        accept(s, "out", data)
    input_s = time.process_time() - t0
    if ok != n or gate.accepted != n:
        raise AssertionError(f"verified {ok} and accepted {gate.accepted} of {n} frames")
    return n / max(sign_s, 1e-9), n / max(verify_s, 1e-9), n / max(input_s, 1e-9)


# ---- the ground station's signing link layer ---------------------------------------------


def bench_signing_ground_station(runs: int, n_frames: int = 20_000) -> dict[str, Any]:
    """Frames per CPU second of the ground station's signing link layer
    (`ground_station.fleet.link_signing`) on the decoder benchmark's 18-vehicle telemetry
    samples (`decoder_samples`), medians of `runs`:

    - downlink: `DownlinkVerifier.filter` on every sample's frames, each signed by its
      vehicle (link id 0) and framed by `WireDecoder` beforehand (timed: verify_on_key,
      strip_signature, the new buffer), beside `WireDecoder.frames` on the same signed
      samples (what the feeder paid per frame before signing);
    - uplink: `UplinkSigner.sign` of the same frames, each routed to its vehicle's in key;
    - the whole feeder loop (`FleetLink._feed_loop`: framing, judging, MAVSDK's
      `pass_received_raw_bytes` replaced by a no-op, the watched messages decoded into the
      telemetry state), without a key on the unsigned samples and with one on the signed.
    CPU time is the process's (`time.process_time`), so other load on the machine counts
    less than in wall time."""
    from fleet_wire.decoder import WireDecoder
    from fleet_wire.signing import OUT_LINK_ID, FrameSigner, SigningKey
    from ground_station.fleet.link_signing import DownlinkVerifier, UplinkSigner

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    key = SigningKey.generate()
    plain = decoder_samples(n_frames)
    signers: dict[str, FrameSigner] = {}
    signed_samples: list[tuple[str, bytes, int]] = []
    routed: list[tuple[str, bytes]] = []
    for bus_key, data in plain:
        sysid = int(bus_key.split("/")[2])
        signer = signers.setdefault(bus_key, FrameSigner(key, OUT_LINK_ID))
        buf, frames = WireDecoder().frames(bus_key, data)
        one = [buf[f.start : f.end] for f in frames]
        signed_samples.append((bus_key, b"".join(signer.sign(f) for f in one), sysid))
        routed.extend((f"cdf/mav/{sysid}/in", f) for f in one)

    def cpu_rate(fn: Callable[[], int]) -> float:
        t0 = time.process_time()
        n = fn()
        if n != n_frames:
            raise AssertionError(f"{fn.__name__} handled {n} of {n_frames} frames")
        return n / max(time.process_time() - t0, 1e-9)

    def framing() -> int:
        decoder = WireDecoder()
        return sum(len(decoder.frames(k, data)[1]) for k, data, _ in signed_samples)

    framed = [(WireDecoder().frames(k, data), s) for k, data, s in signed_samples]

    def verify_strip() -> int:
        verifier = DownlinkVerifier(key, log=lambda _line: None)
        n = 0
        for (buf, frames), sysid in framed:
            n += len(verifier.filter(buf, frames, sysid)[1])
        return n

    def sign() -> int:
        signer = UplinkSigner(key)
        return len(signer.sign_routed(routed))

    def feeder(signed: bool) -> int:
        from ground_station.fleet.link import _STOP, FleetLink

        class NoMavsdk:
            def pass_received_raw_bytes(self, _raw: bytes) -> None:
                pass

        sysids = tuple(range(1, 19))
        link = FleetLink(sysids, "tcp/127.0.0.1:7447", key=key if signed else None)
        link._mavsdk = NoMavsdk()
        if link.downlink_verifier is not None:
            link.downlink_verifier._log = lambda _line: None
        for k, data, _ in signed_samples if signed else [(k, d, 0) for k, d in plain]:
            link._queue.put((k, data))
        link._queue.put(_STOP)
        link._feed_loop()
        if link.feeder_error is not None:
            raise AssertionError(link.feeder_error)
        return link.state.frames_in

    def feeder_plain() -> int:
        return feeder(False)

    def feeder_signed() -> int:
        return feeder(True)

    down, frame_rates, up, feed_plain, feed_signed = [], [], [], [], []
    for _ in range(runs):
        down.append(cpu_rate(verify_strip))
        frame_rates.append(cpu_rate(framing))
        up.append(cpu_rate(sign))
        feed_plain.append(cpu_rate(feeder_plain))
        feed_signed.append(cpu_rate(feeder_signed))
    down_fps = statistics.median(down)
    case1_fps = 18 * 40 * 15
    return {
        "benchmark": "signing_ground_station",
        "runs": runs,
        "frames": n_frames,
        "downlink_verify_strip_frames_per_cpu_s": round(down_fps),
        "wire_decoder_signed_frames_per_cpu_s": round(statistics.median(frame_rates)),
        "uplink_sign_frames_per_cpu_s": round(statistics.median(up)),
        "feeder_no_key_frames_per_cpu_s": round(statistics.median(feed_plain)),
        "feeder_with_key_frames_per_cpu_s": round(statistics.median(feed_signed)),
        "case1_downlink_frames_per_s_at_15x": case1_fps,
        "case1_downlink_core_share_at_15x": round(case1_fps / down_fps, 3),
    }


def run_bench_signing(runs: int) -> int:
    """Both signing benchmarks, one JSON line each: the frame-level cost and the vehicle
    process's input path (`bench_signing`), the ground station's link layer
    (`bench_signing_ground_station`)."""
    print(json.dumps(bench_signing(runs)), flush=True)
    print(json.dumps(bench_signing_ground_station(runs)), flush=True)
    return 0


def bench_host(runs: int, n_vehicles: int = 18, sim_s: float = 5.0) -> dict[str, Any]:
    """One `vehicle.host.VehicleHost` of `n_vehicles` at the default rates (armed, climbed,
    holding: the flying closed loop and every endpoint's telemetry), after a 0.2 s warm-up
    that compiles the kernels; median over `runs` of:
    - wall ms per simulated second, and the real-time factor;
    - CPU ms per vehicle per simulated second (the host's thread, `time.thread_time`);
    - the compiled floor in the same run: CPU ms per vehicle-second of the batch physics and
      control alone (`vehicle.flight_core.advance` on the host's states and setpoints, at the
      host's period), and the ratio of the two (issue 15's yardstick: flat in N, near 1)."""
    import numpy as np

    from fleet_wire.ids import MAX_VEHICLES
    from vehicle.autopilot import AutopilotConfig
    from vehicle.flight_core import advance
    from vehicle.host import VehicleConfig, VehicleHost

    if runs < 1:
        raise ValueError(f"runs must be >= 1 (got {runs})")
    if not 1 <= n_vehicles <= MAX_VEHICLES:  # one MAVLink network's vehicle ids
        raise ValueError(f"vehicles must be 1..{MAX_VEHICLES}, got {n_vehicles}")
    per_sim_s: list[float] = []
    cpu_per_vehicle_s: list[float] = []
    floor_per_vehicle_s: list[float] = []
    for _ in range(runs):
        free = AutopilotConfig(require_mission_to_arm=False)
        host = VehicleHost(
            [
                VehicleConfig(s, (2.0 * (s % 20), 2.0 * (s // 20), 0.0), autopilot=free)
                for s in range(1, n_vehicles + 1)
            ]
        )
        for sysid in host.sysids:
            host.autopilot(sysid).arm(0.0, host.state(sysid))
            host.autopilot(sysid).takeoff(0.0, host.state(sysid), 10.0)
        host.run(0.2)
        t0, c0 = time.perf_counter(), time.thread_time()
        host.run(sim_s)
        per_sim_s.append((time.perf_counter() - t0) / sim_s)
        cpu_per_vehicle_s.append((time.thread_time() - c0) / (sim_s * n_vehicles))
        # the floor: the same batch physics and control, nothing else, for as long
        states = host.states()
        pos_d = states[:, :3].copy()
        zeros = np.zeros((n_vehicles, 3))
        yaw_d = np.zeros(n_vehicles)
        armed = np.ones(n_vehicles, dtype=np.bool_)
        steps = round(sim_s / host.period_s)
        airframe, gains = host.airframe, host.gains
        c0 = time.thread_time()
        for _ in range(steps):
            advance(states, pos_d, zeros, zeros, yaw_d, armed, host.period_s, airframe, gains,
                    out=states)  # fmt: skip
        floor_per_vehicle_s.append((time.thread_time() - c0) / (sim_s * n_vehicles))
    median = statistics.median(per_sim_s)
    cpu = statistics.median(cpu_per_vehicle_s)
    floor = statistics.median(floor_per_vehicle_s)
    return {
        "vehicles": n_vehicles,
        "runs": runs,
        "wall_ms_per_sim_s_median": round(1e3 * median, 2),
        "wall_ms_per_sim_s_all": [round(1e3 * x, 2) for x in per_sim_s],
        "real_time_factor_median": round(1.0 / median, 1),
        "cpu_ms_per_vehicle_s_median": round(1e3 * cpu, 4),
        "floor_cpu_ms_per_vehicle_s_median": round(1e3 * floor, 4),
        "ratio_to_floor": round(cpu / floor, 2) if floor > 0 else None,
    }


def run_bench_host(runs: int, vehicles: Sequence[int] = (18,)) -> int:
    """One JSON line per fleet size."""
    for n in vehicles:
        print(json.dumps(bench_host(runs, n)), flush=True)
    return 0
