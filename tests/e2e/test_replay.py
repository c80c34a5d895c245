"""`python -m sim replay` on an MCAP written in the recorder's contract format.

The MCAP is made here: raw channels (topic = bus key, "mavlink2" for the vehicle keys,
"cdf.clock" for the clock, JSON for the world; data = the bus samples unchanged; log time =
simulated ns since the run start, publish time = wall ns) and the plan.json attachment, with
the synthetic flight of `tests.unit.test_rerun_view`. The replay's .rrd is read back through
rerun's API, the .tlog through pymavlink, and rerun's own `rerun mcap convert` is run on it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.view.pipeline import load_view_plan
from tests.unit.test_rerun_view import (
    MISSION_START_S,
    PERIOD_S,
    rrd_entity_times,
    rrd_has_blueprint,
    run_pipeline,
    synthetic_flight,
)

TIMEOUT_S = 120.0
WALL_START_NS = 1_765_000_000_000_000_000
RERUN = Path(sys.executable).with_name("rerun")


def write_contract_mcap(plan_path: Path, out: Path, *, finish: bool = True) -> int:
    """An MCAP of the synthetic flight in the recorder's format; returns the message count."""
    from mcap.writer import CompressionType, Writer

    plan = load_view_plan(plan_path)
    fh = out.open("wb")
    # small chunks, so that a file cut short (finish=False) still holds whole ones
    writer = Writer(fh, compression=CompressionType.ZSTD, chunk_size=64 * 1024)
    writer.start(profile="", library="cdflight-test")
    writer.add_attachment(  # first, as the recorder does: a cut file keeps it
        create_time=WALL_START_NS,
        log_time=0,
        name="plan.json",
        media_type="application/json",
        data=plan_path.read_bytes(),
    )
    channels: dict[str, int] = {}
    count = 0
    for k, sample in enumerate(synthetic_flight(plan)):
        if sample.key not in channels:
            encoding = (
                "cdf.clock"
                if sample.key == "cdf/sim/clock"
                else "json"
                if sample.key == "cdf/sim/world"
                else "mavlink2"
            )
            channels[sample.key] = writer.register_channel(sample.key, encoding, schema_id=0)
        writer.add_message(
            channels[sample.key],
            log_time=round(sample.t_s * 1e9),
            data=sample.data,
            publish_time=WALL_START_NS + k * 50_000,
            sequence=k,
        )
        count += 1
    if finish:
        writer.finish()  # type: ignore[no-untyped-call]
    fh.close()
    return count


def _run(*args: str | Path, timeout_s: float = TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, timeout=timeout_s, check=False
    )


@pytest.fixture(scope="module")
def run_mcap(small_plan_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    write_contract_mcap(small_plan_path, out)
    return out


def test_replay_rebuilds_the_live_recording(
    run_mcap: Path,
    small_plan_path: Path,
    tmp_path: Path,
) -> None:
    rrd = tmp_path / "replay.rrd"
    tlog = tmp_path / "run.tlog"
    proc = _run(sys.executable, "-m", "sim", "replay", run_mcap, "--save", rrd,
                "--export-tlog", tlog)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "replay:" in proc.stdout and "(file truncated)" not in proc.stdout
    plan = load_view_plan(small_plan_path)
    times = rrd_entity_times(rrd)
    end_s = round(
        round((MISSION_START_S + plan.trajectory.duration_s + 1.0) / PERIOD_S) * PERIOD_S, 9
    )
    for s in plan.sysids:
        first, last, _ = times[f"cdf/uav/{s}/pose"]
        assert first == 0.0 and last == pytest.approx(end_s)
        assert f"cdf/uav/{s}/deviation" in times
    for entity in ("cdf/fleet/safety/lambda1", "cdf/fleet/safety/min_separation",
                   "cdf/fleet/scene/triangle", "cdf/fleet/scene/person", "cdf/events",
                   "cdf/fleet/scene/no_fly_zones", "cdf/world/presence"):  # fmt: skip
        assert entity in times, entity
    assert rrd_has_blueprint(rrd)
    # the same pipeline fed in-process (as the live view does) gives the same content
    live = tmp_path / "live.rrd"
    run_pipeline(plan, live)
    assert rrd_entity_times(live) == times


def test_exported_tlog_reads_back_with_pymavlink(run_mcap: Path, tmp_path: Path) -> None:
    from pymavlink import mavutil

    tlog = tmp_path / "run.tlog"
    proc = _run(sys.executable, "-m", "sim", "replay", run_mcap, "--save", tmp_path / "x.rrd",
                "--export-tlog", tlog)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    conn = mavutil.mavlink_connection(str(tlog))
    heartbeats: dict[int, int] = {}
    positions: dict[int, list[tuple[float, float, float]]] = {}
    stamps: list[float] = []
    commands = 0
    while (msg := conn.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            continue
        stamps.append(msg._timestamp)
        sysid = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            heartbeats[sysid] = heartbeats.get(sysid, 0) + 1
        elif kind == "LOCAL_POSITION_NED":
            positions.setdefault(sysid, []).append((msg.x, msg.y, msg.z))
        elif kind == "COMMAND_LONG":
            commands += 1
    conn.close()
    assert sorted(heartbeats) == [1, 2, 3, 4, 5, 6]
    assert min(heartbeats.values()) >= 2
    assert all(len(p) > 100 for p in positions.values()) and len(positions) == 6
    assert np.allclose(positions[1][-1][2], -10.0, atol=1e-3)  # z up 10 m = NED down -10
    assert commands == 6  # the ground station's mission start, one per vehicle
    assert stamps[0] == pytest.approx(WALL_START_NS / 1e9, abs=1.0)
    assert stamps == sorted(stamps)


def test_truncated_mcap_still_replays(small_plan_path: Path, tmp_path: Path) -> None:
    """A run killed mid-recording: no summary, file cut inside a record."""
    mcap = tmp_path / "cut.mcap"
    write_contract_mcap(small_plan_path, mcap, finish=False)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) - 37])
    rrd = tmp_path / "cut.rrd"
    proc = _run(sys.executable, "-m", "sim", "replay", mcap, "--save", rrd)
    assert proc.returncode == 0, proc.stderr
    assert "(file truncated)" in proc.stdout
    assert "cdf/uav/1/pose" in rrd_entity_times(rrd)


def test_bad_input_is_one_line_exit_2(tmp_path: Path) -> None:
    missing = _run(sys.executable, "-m", "sim", "replay", tmp_path / "nope.mcap")
    assert missing.returncode == 2
    assert missing.stderr.startswith("error: ") and len(missing.stderr.splitlines()) == 1
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    bad = _run(sys.executable, "-m", "sim", "replay", junk, "--save", tmp_path / "j.rrd")
    assert bad.returncode == 2 and "junk.mcap" in bad.stderr
    assert len(bad.stderr.splitlines()) == 1 and "Traceback" not in bad.stderr


def _onboard_log(tmp_path: Path, sysid: int) -> Path:
    """A few steps of vehicle `sysid`'s onboard log, written in tmp_path/onboard."""
    from vehicle.host import VehicleConfig, VehicleHost
    from vehicle.onboard_log import OnboardLog, OnboardLogConfig, log_path

    host = VehicleHost([VehicleConfig(sysid=sysid)])
    log = OnboardLog(OnboardLogConfig(tmp_path / "onboard"), host)
    for k in range(1, 4):
        host.step(k * 0.02)
        log.after_step(k * 0.02)
    log.close()
    return log_path(tmp_path / "onboard", sysid)


def test_bad_onboard_logs_are_one_line_exit_2(run_mcap: Path, tmp_path: Path) -> None:
    """A missing, misnamed or foreign onboard log: exit 2 naming it, and no .rrd written."""
    not_ulog = tmp_path / "vehicle-98.ulg"
    not_ulog.write_bytes(run_mcap.read_bytes())  # an MCAP, not a ULog
    foreign = tmp_path / "vehicle-99.ulg"
    foreign.write_bytes(_onboard_log(tmp_path, 2).read_bytes())  # vehicle 2's, renamed
    for onboard, expected in (
        (tmp_path / "vehicle-3.ulg", "vehicle-3.ulg: cannot read"),
        (run_mcap, "expected a file named vehicle-<sysid>.ulg"),
        (not_ulog, "vehicle-98.ulg: not a ULog file"),
        (foreign, "the log of vehicle 2 (MAV_SYS_ID), not of vehicle 99"),
    ):
        rrd = tmp_path / "o.rrd"
        proc = _run(sys.executable, "-m", "sim", "replay", run_mcap, "--save", rrd,
                    "--onboard", onboard)  # fmt: skip
        assert proc.returncode == 2 and expected in proc.stderr, proc.stderr
        assert len(proc.stderr.splitlines()) == 1 and not rrd.exists()


@pytest.mark.skipif(not RERUN.exists(), reason="rerun CLI not installed in the venv")
def test_rerun_mcap_convert_reads_the_file(run_mcap: Path, tmp_path: Path) -> None:
    """rerun's own MCAP import works on the file: the raw channels become raw entities."""
    out = tmp_path / "native.rrd"
    proc = _run(RERUN, "mcap", "convert", run_mcap, "-o", out)
    assert proc.returncode == 0, proc.stderr
    entities = set(rrd_entity_times(out))
    assert any("cdf/mav/1/out" in e for e in entities), sorted(entities)[:20]


# ---- the live view process --------------------------------------------------------------


def _free_endpoint() -> str:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _start_view(endpoint: str, plan: Path, rrd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sim", "view", "--connect", endpoint, "--plan", str(plan),
         "--rerun", "save", "--rerun-target", str(rrd), "--flush-s", "0.2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip


def _ready_line(proc: subprocess.Popen[str]) -> str:
    import queue
    import threading

    lines: queue.SimpleQueue[str] = queue.SimpleQueue()
    assert proc.stdout is not None
    out = proc.stdout
    threading.Thread(target=lambda: lines.put(out.readline()), daemon=True).start()
    try:
        return lines.get(timeout=TIMEOUT_S)
    except queue.Empty:
        proc.kill()
        pytest.fail("view: no ready line")


def test_live_view_streams_the_bus_and_stops_at_the_stop_tick(
    small_plan_path: Path,
    tmp_path: Path,
) -> None:
    """A router session stands in for the world: the view subscribes (readiness: its ready
    line, then the router's publisher on the last key it subscribes matching), the samples
    of the synthetic flight are published, and the view ends at the stop tick."""
    import queue

    import zenoh

    from fleet_wire.bus import session_config

    endpoint = _free_endpoint()
    rrd = tmp_path / "live.rrd"
    session = zenoh.open(session_config(mode="router", connect=(), listen=(endpoint,)))
    declared: list[object] = []
    proc = _start_view(endpoint, small_plan_path, rrd)
    try:
        assert _ready_line(proc).startswith("view ready: bus " + endpoint)
        plan = load_view_plan(small_plan_path)
        pubs: dict[str, zenoh.Publisher] = {}
        matched: queue.SimpleQueue[bool] = queue.SimpleQueue()
        world = session.declare_publisher(
            "cdf/sim/world", congestion_control=zenoh.CongestionControl.BLOCK
        )
        pubs["cdf/sim/world"] = world
        declared.append(world)
        declared.append(
            world.declare_matching_listener(lambda status: matched.put(status.matching))
        )
        if not world.matching_status.matching:  # type: ignore[attr-defined]
            assert matched.get(timeout=TIMEOUT_S)
        for sample in synthetic_flight(plan):
            pub = pubs.get(sample.key)
            if pub is None:
                pub = pubs[sample.key] = session.declare_publisher(
                    sample.key, congestion_control=zenoh.CongestionControl.BLOCK
                )
                declared.append(pub)
            pub.put(sample.data)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for entity in reversed(declared):
            entity.undeclare()  # type: ignore[attr-defined]
        session.close()  # type: ignore[no-untyped-call]
    assert proc.returncode == 0, err
    assert "view stopped:" in out
    times = rrd_entity_times(rrd)
    first, last, rows = times["cdf/uav/6/pose"]
    assert first == 0.0 and rows > 100
    assert last == pytest.approx(MISSION_START_S + plan.trajectory.duration_s + 1.0, abs=0.11)
    assert times["cdf/uav/6/deviation"][0] == pytest.approx(MISSION_START_S)
    assert rrd_has_blueprint(rrd)


def test_live_view_stops_cleanly_on_sigterm(small_plan_path: Path, tmp_path: Path) -> None:
    import signal

    import zenoh

    from fleet_wire.bus import session_config

    endpoint = _free_endpoint()
    rrd = tmp_path / "term.rrd"
    session = zenoh.open(session_config(mode="router", connect=(), listen=(endpoint,)))
    proc = _start_view(endpoint, small_plan_path, rrd)
    try:
        assert _ready_line(proc).startswith("view ready:")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        session.close()  # type: ignore[no-untyped-call]
    assert proc.returncode == 0, err
    assert "view stopped: 0 samples" in out
    times = rrd_entity_times(rrd)  # a complete file: the static scene is there
    assert "cdf/world/presence" in times and "cdf/fleet/scene/no_fly_zones" in times


def test_view_bad_input_is_one_line_exit_2(small_plan_path: Path, tmp_path: Path) -> None:
    for args in (
        ["--plan", str(small_plan_path), "--rerun", "save"],
        ["--plan", str(small_plan_path), "--connect", "nowhere"],
        ["--plan", str(tmp_path / "missing.json"), "--rerun", "off"],
    ):
        proc = _run(sys.executable, "-m", "sim", "view", *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stderr.startswith("error: ") and len(proc.stderr.splitlines()) == 1


# ---- viewers only when asked (issue 13, point 6) -----------------------------------------


def _headless_env(*, venv_on_path: bool = False) -> dict[str, str]:
    """This environment without a display, and (unless venv_on_path) without the venv's bin
    on PATH: an unactivated venv, as `.venv/bin/python -m sim ...` runs it."""
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if not venv_on_path:
        venv_bin = str(Path(sys.executable).parent)
        env["PATH"] = (
            os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p and p != venv_bin)
            or "/usr/bin:/bin"
        )
    env.pop("VIRTUAL_ENV", None)
    return env


def _run_env(env: dict[str, str], *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
        env=env,
    )  # fmt: skip


def _spy_on_spawns(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, object]]:
    """Every way rerun could spawn a viewer, recorded instead (no process is started)."""
    import rerun as rr

    calls: list[dict[str, object]] = []
    monkeypatch.setattr(rr, "spawn", lambda **kw: calls.append(kw))
    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, **kw: calls.append(kw))
    return calls


def test_export_and_replay_never_spawn_a_viewer_unless_asked(
    run_mcap: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`sim replay RUN.mcap --export-tlog F` writes the tlog and nothing else; a bare replay
    and `--save` spawn nothing either (a display is there: only the request is missing)."""
    from sim.cli import main

    monkeypatch.setenv("DISPLAY", ":0")
    calls = _spy_on_spawns(monkeypatch)
    tlog = tmp_path / "run.tlog"
    assert main(["replay", str(run_mcap), "--export-tlog", str(tlog)]) == 0
    assert tlog.stat().st_size > 0
    assert main(["replay", str(run_mcap)]) == 0
    assert main(["replay", str(run_mcap), "--rerun", "off"]) == 0
    assert main(["replay", str(run_mcap), "--save", str(tmp_path / "a.rrd")]) == 0
    assert main(["replay", str(run_mcap), "--rerun", "save", "--rerun-target",
                 str(tmp_path / "b.rrd")]) == 0  # fmt: skip
    assert calls == []
    assert rrd_entity_times(tmp_path / "a.rrd") == rrd_entity_times(tmp_path / "b.rrd")


def test_rerun_spawn_starts_the_viewer_beside_the_interpreter(
    run_mcap: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    from sim.cli import main

    if not RERUN.exists():
        pytest.skip("rerun CLI not installed in the venv")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setenv("PATH", "/usr/bin:/bin")  # an unactivated venv
    calls = _spy_on_spawns(monkeypatch)
    assert main(["replay", str(run_mcap), "--rerun", "spawn"]) == 0
    assert [c.get("executable_path") for c in calls] == [str(RERUN)]
    assert "-> viewer" in capfd.readouterr().out


def test_rerun_executable_is_found_without_an_activated_venv() -> None:
    if not RERUN.exists():
        pytest.skip("rerun CLI not installed in the venv")
    code = "from sim.view.pipeline import rerun_executable; print(rerun_executable())"
    proc = _run_env(_headless_env(), sys.executable, "-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(RERUN)


@pytest.mark.parametrize(
    "args",
    [
        ["replay", "RUN", "--rerun", "spawn"],
        ["replay", "RUN", "--rerun", "spawn", "--export-tlog", "OUT"],
        ["run", "--in-process", "--log-dir", "OUT", "--rerun", "spawn", "SCENARIO"],
        ["view", "--plan", "PLAN", "--rerun", "spawn", "--connect", "tcp/127.0.0.1:1"],
    ],
)
def test_spawn_on_a_headless_host_is_one_line_exit_2(
    args: list[str], run_mcap: Path, small_plan_path: Path, tmp_path: Path
) -> None:
    """No DISPLAY nor WAYLAND_DISPLAY (and the venv not activated): one line naming the
    cause and the web viewer's recipe, exit 2, before anything is written; no traceback,
    no hang (the subprocess timeout)."""
    from tests.scenarios_small import small_scenario_toml

    scenario = tmp_path / "small.toml"
    scenario.write_text(small_scenario_toml())
    out = tmp_path / "out"
    names = {"RUN": run_mcap, "OUT": out, "SCENARIO": scenario, "PLAN": small_plan_path}
    argv = [str(names.get(a, a)) for a in args]
    proc = _run_env(_headless_env(), sys.executable, "-m", "sim", *argv)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --rerun spawn: no display"), lines
    assert "DISPLAY" in lines[0] and "rerun --web-viewer" in lines[0]
    assert "--rerun connect" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()
