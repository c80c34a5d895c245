"""The rerun pipeline on synthetic bus samples: entities and time ranges read back from .rrd.

`synthetic_flight(plan)` makes the samples a small fleet would put on the bus (also used by
the replay end-to-end test): every vehicle's HEARTBEAT (PX4 modes take-off -> hold ->
mission), LOCAL_POSITION_NED at 10 Hz along the plan (alpha-weights on the leaders' planned
trajectory), a STATUSTEXT, a rejected COMMAND_ACK, the ground station's
CMD_START_MISSION_AT, clock ticks and the walking person; vehicle samples are cut at odd
byte offsets and merged, as zenoh may deliver them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from fleet_wire.clock import ClockTick
from fleet_wire.frames import enu_to_ned
from fleet_wire.mavlink import (
    CMD_START_MISSION_AT,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_MODE_AUTO,
    encode_px4_custom_mode,
    encode_start_at,
    split_frames,
)
from sim.view.pipeline import (
    RerunFleetView,
    RerunSink,
    ViewInputError,
    ViewOptions,
    ViewPlan,
    close_recording,
    load_view_plan,
    open_recording,
    parse_rerun_sink,
    view_plan_from_bytes,
)

MISSION_START_S = 3.0
PERIOD_S = 0.1


@dataclass(frozen=True)
class Sample:
    """One bus sample: key, bytes, simulated time at which it crossed the bus (s)."""

    key: str
    data: bytes
    t_s: float


def synthetic_flight(plan: ViewPlan, duration_s: float | None = None) -> Iterator[Sample]:
    """The bus samples of a small fleet flying the plan (see the module docstring)."""
    sysids = plan.sysids
    z = float(plan.scenario.z_m)
    end_s = MISSION_START_S + plan.trajectory.duration_s + 1.0 if duration_s is None else duration_s
    links = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in sysids}
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    for link in (*links.values(), gcs):
        link.robust_parsing = True
    t0 = float(plan.trajectory.times_s[0])
    initial = plan.scenario.everyone_initial
    carry: dict[int, bytes] = {}
    steps = round(end_s / PERIOD_S)
    for k in range(steps + 1):
        t = round(k * PERIOD_S, 9)
        yield Sample("cdf/sim/clock", ClockTick(step=k, t_s=t).encode(), t)
        if k == 5:
            p1, p2, p3 = encode_start_at(MISSION_START_S)
            for s in sysids:
                cmd = gcs.command_long_encode(s, 1, CMD_START_MISSION_AT, 0, p1, p2, p3, 0, 0, 0, 0)
                yield Sample(f"cdf/mav/{s}/in", cmd.pack(gcs), t)
        if t < 1.0:
            mode = encode_px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_TAKEOFF)
        elif t < MISSION_START_S:
            mode = encode_px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
        else:
            mode = encode_px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_MISSION)
        pos_l, _, _ = plan.trajectory.sample(np.array([t0 + max(0.0, t - MISSION_START_S)]))
        xy = plan.alphas @ pos_l[0]
        for i, s in enumerate(sysids):
            link = links[s]
            frames = b""
            if k % 10 == 0:
                hb = link.heartbeat_encode(
                    mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                    mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    mode, mav.MAV_STATE_ACTIVE,
                )  # fmt: skip
                frames += hb.pack(link)
            zi = min(z, z * t / 1.0)
            x, y = (xy[i] if t >= MISSION_START_S else initial[i]).tolist()
            n, e, d = enu_to_ned(x, y, zi)
            frames += link.local_position_ned_encode(round(t * 1000), n, e, d, 0, 0, 0).pack(link)
            if k == 12 and s == sysids[0]:
                frames += link.statustext_encode(mav.MAV_SEVERITY_INFO, b"takeoff done").pack(link)
            if k == 14 and s == sysids[1]:
                ack = link.command_ack_encode(mav.MAV_CMD_NAV_LAND, mav.MAV_RESULT_DENIED)
                frames += ack.pack(link)
            # cut at an odd offset: the head now, the tail with the next step's frames
            data = carry.pop(s, b"") + frames
            cut = len(data) - (7 + (k + s) % 11)
            yield Sample(f"cdf/mav/{s}/out", data[:cut], t)
            carry[s] = data[cut:]
        if k % 5 == 0:
            world = {"t_s": t, "people": [{"x_m": 10.0 - 0.2 * t, "y_m": 11.0}]}
            yield Sample("cdf/sim/world", json.dumps(world).encode(), t)
    t_end = round(steps * PERIOD_S, 9)
    for s, rest in carry.items():
        yield Sample(f"cdf/mav/{s}/out", rest, t_end)
    yield Sample("cdf/sim/clock", ClockTick(step=steps, t_s=t_end, stop=True).encode(), t_end)


# ---- reading a .rrd back through rerun's API ----------------------------------------------


def rrd_entity_times(path: Path) -> dict[str, tuple[float, float, int]]:
    """{entity path: (first, last sim_time in s, rows)} of the temporal chunks of a .rrd;
    static-only entities map to (nan, nan, 0)."""
    from rerun.chunk import RrdReader

    out: dict[str, tuple[float, float, int]] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        first, last, rows = out.get(entity, (np.inf, -np.inf, 0))
        if chunk.is_static or "sim_time" not in chunk.timeline_names:
            out.setdefault(entity, (np.nan, np.nan, 0))
            continue
        col = chunk.to_record_batch().column("sim_time")
        t = np.asarray(col.cast("int64").to_numpy(zero_copy_only=False), dtype=np.float64) / 1e9
        first = t.min() if np.isnan(first) else min(first, t.min())
        last = t.max() if np.isnan(last) else max(last, t.max())
        out[entity] = (float(first), float(last), rows + len(t))
    return out


def rrd_has_blueprint(path: Path) -> bool:
    from rerun.chunk import RrdReader

    return bool(RrdReader(path).blueprints())


def run_pipeline(plan: ViewPlan, out: Path, options: ViewOptions | None = None) -> RerunFleetView:
    rec = open_recording(RerunSink("save", str(out)))
    view = RerunFleetView(plan, rec, options)
    for s in synthetic_flight(plan):
        view.feed(s.key, s.data, s.t_s)
    view.close()
    close_recording(rec)
    return view


# ---- tests ----------------------------------------------------------------------------------


def test_split_frames_keeps_partial_tail() -> None:
    link = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    frame = link.heartbeat_encode(2, 12, 0, 0, 4).pack(link)
    data = b"\x00junk" + frame + frame[:5]
    spans, rest, skipped = split_frames(data)
    assert [data[a:b] for a, b in spans] == [frame]
    assert data[rest:] == frame[:5]
    assert skipped == 5


def test_rerun_sink_parsing() -> None:
    assert parse_rerun_sink(["save", "x.rrd"]) == RerunSink("save", "x.rrd")
    assert parse_rerun_sink(["connect"]) == RerunSink("connect", None)
    assert parse_rerun_sink(["off"]) == RerunSink("off")
    for bad in ([], ["save"], ["spawn", "x"], ["record"]):
        with pytest.raises(ViewInputError, match="--rerun"):
            parse_rerun_sink(bad)


def test_plan_from_bytes_matches_file(small_plan_path: Path) -> None:
    a = load_view_plan(small_plan_path)
    b = view_plan_from_bytes(small_plan_path.read_bytes())
    assert a.sysids == b.sysids == (1, 2, 3, 4, 5, 6)
    np.testing.assert_array_equal(a.alphas, b.alphas)


@pytest.mark.slow
def test_pipeline_logs_every_entity_over_the_flight(small_plan_path: Path, tmp_path: Path) -> None:
    plan = load_view_plan(small_plan_path)
    out = tmp_path / "view.rrd"
    view = run_pipeline(plan, out)
    end_s = MISSION_START_S + plan.trajectory.duration_s + 1.0
    steps = round(end_s / PERIOD_S)
    assert view.stats.positions == 6 * (steps + 1)
    assert view.stats.fleet_samples == steps + 1
    assert view.stats.batches > end_s / 0.5 - 2  # batched by sim time, not sent per row
    times = rrd_entity_times(out)
    for s in plan.sysids:
        first, last, rows = times[f"cdf/uav/{s}/pose"]
        assert (first, rows) == (0.0, steps + 1)
        assert last == pytest.approx(steps * PERIOD_S)
        dev_first, dev_last, _ = times[f"cdf/uav/{s}/deviation"]
        assert dev_first == pytest.approx(MISSION_START_S)
        assert dev_last == pytest.approx(MISSION_START_S + plan.trajectory.duration_s)
    for name in ("lambda1", "lambda2", "lambda_min", "min_separation", "two_epsilon", "delta"):
        first, last, rows = times[f"cdf/fleet/safety/{name}"]
        assert rows == steps + 1 and first == 0.0
    for entity in ("cdf/fleet/scene/triangle", "cdf/fleet/scene/trails", "cdf/fleet/scene/person",
                   "cdf/events"):  # fmt: skip
        assert times[entity][2] > 0, entity
    for static in ("cdf/fleet/scene/no_fly_zones", "cdf/world/presence", "cdf/fleet/scene/plan"):
        assert static in times
    assert rrd_has_blueprint(out)


@pytest.mark.slow
def test_deviation_is_small_on_the_planned_path(small_plan_path: Path, tmp_path: Path) -> None:
    """Positions exactly on the plan: the monitor's deviation is ~0 and lambda_1 is in range."""
    from rerun.chunk import RrdReader

    plan = load_view_plan(small_plan_path)
    out = tmp_path / "view.rrd"
    run_pipeline(plan, out)
    values: dict[str, list[float]] = {}
    for chunk in RrdReader(out).stream():
        path = chunk.entity_path.lstrip("/")
        if chunk.is_static or path not in ("cdf/uav/4/deviation", "cdf/fleet/safety/lambda1"):
            continue
        batch = chunk.to_record_batch()
        name = next(n for n in batch.schema.names if n.endswith("scalars"))
        for row in batch.column(name).to_pylist():
            values.setdefault(path, []).extend(row)
    assert max(values["cdf/uav/4/deviation"]) < 1e-3
    assert 0.5 < min(values["cdf/fleet/safety/lambda1"]) <= 1.0 + 1e-6


def test_events_log_modes_statustext_and_rejections(small_plan_path: Path) -> None:
    import rerun as rr

    plan = load_view_plan(small_plan_path)
    rec = rr.RecordingStream("test", default_enabled=False)
    view = RerunFleetView(plan, rec)
    texts: list[str] = []
    original = view._event

    def spy(t_s: float, text: str, level: str) -> None:
        texts.append(text)
        original(t_s, text, level)

    view._event = spy  # type: ignore[method-assign]
    for s in synthetic_flight(plan, duration_s=4.0):
        view.feed(s.key, s.data, s.t_s)
    view.close()
    assert "uav 1: takeoff done" in texts
    assert any(t.startswith("uav 2: MAV_CMD_NAV_LAND rejected (MAV_RESULT_DENIED)") for t in texts)
    assert "uav 3: mode TAKEOFF -> HOLD" in texts
    assert "uav 3: mode HOLD -> MISSION" in texts
    assert "ground station: common mission start at 3.00 s" in texts
    assert any(t.startswith("simulation stopped") for t in texts)


def test_presence_mesh_matches_the_compiled_field(small_plan_path: Path) -> None:
    from sim.view.pipeline import presence_at_t0

    field = load_view_plan(small_plan_path).scenario.presence
    xs, ys = np.meshgrid(np.linspace(-5, 25, 61), np.linspace(-5, 20, 51))
    np.testing.assert_allclose(
        presence_at_t0(field, xs.ravel(), ys.ravel()), field.evaluate(xs.ravel(), ys.ravel(), 0.0),
        atol=1e-12,
    )  # fmt: skip
