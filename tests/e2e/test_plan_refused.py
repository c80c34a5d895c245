"""An unsafe plan.json is refused before anything flies, by every entry point (issue 10, point 4).

Case 1 is planned with the command line, then its plan.json is edited the four ways of
`tests.plan_edits` (a waypoint into a no-fly zone, collinear leaders, one changed alpha, a
too-fast segment). `python -m ground_station fly` and `python -m sim run --in-process --plan`
must exit 2 with one line "error: ... plan refused (<check>): <where> ..." and no traceback,
before connecting to anything or writing a run folder; `sim run --plan` on the bus,
`sim record --plan` and `ground_station verify` refuse too. The valid plans of case 1 and
case 2 pass `ground_station verify`.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.plan_edits import EDITS, edited

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sim" / "scenarios"
TIMEOUT_S = 300  # a refusal takes seconds; a plan that was not refused would block on the bus


def _python(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def _unused_endpoint() -> str:
    """tcp/127.0.0.1:PORT with nothing listening (a client would wait for its router)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """plan.json of case 1 and case 2, from `python -m ground_station plan`."""
    out: dict[str, Path] = {}
    for name in ("case1", "case2"):
        d = tmp_path_factory.mktemp(name)
        proc = _python("ground_station", "plan", SCENARIOS / f"{name}.toml", "--out", d,
                       "--no-figures")  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert "verified      8 checks" in proc.stdout, proc.stdout
        out[name] = d / "plan.json"
    return out


def _edited_plan(planned: dict[str, Path], name: str, folder: Path) -> Path:
    doc: dict[str, Any] = json.loads(planned["case1"].read_text())
    path = folder / f"{name}.json"
    path.write_text(json.dumps(edited(doc, EDITS[name][0])))
    return path


def _assert_refused(proc: subprocess.CompletedProcess[str], name: str) -> str:
    _, check, where = EDITS[name]
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("error: "), line
    assert f"plan refused ({check}): " in line, line
    assert where in line, line
    return line


@pytest.mark.parametrize("name", sorted(EDITS))
def test_fly_refuses_before_connecting(planned: dict[str, Path], tmp_path: Path, name: str) -> None:
    plan = _edited_plan(planned, name, tmp_path)
    logs = tmp_path / "gs"
    proc = _python("ground_station", "fly", plan, "--connect", _unused_endpoint(),
                   "--log-dir", logs)  # fmt: skip
    _assert_refused(proc, name)
    assert not logs.exists()


@pytest.mark.parametrize("name", sorted(EDITS))
def test_sim_run_in_process_refuses(planned: dict[str, Path], tmp_path: Path, name: str) -> None:
    plan = _edited_plan(planned, name, tmp_path)
    out = tmp_path / "run"
    proc = _python("sim", "run", SCENARIOS / "case1.toml", "--in-process", "--plan", plan,
                   "--log-dir", out, "--no-figures")  # fmt: skip
    line = _assert_refused(proc, name)
    assert str(plan) in line
    assert not out.exists()


def test_sim_run_on_the_bus_refuses(planned: dict[str, Path], tmp_path: Path) -> None:
    plan = _edited_plan(planned, "too_fast", tmp_path)
    out = tmp_path / "run"
    proc = _python("sim", "run", "--plan", plan, "--log-dir", out, "--no-figures",
                   "--rerun", "off")  # fmt: skip
    line = _assert_refused(proc, "too_fast")
    assert "peak speed 5.625 m/s (airframe.max_speed_mps = 5)" in line
    assert not out.exists()  # before the world, any vehicle or the ground station started


def test_sim_record_refuses(planned: dict[str, Path], tmp_path: Path) -> None:
    plan = _edited_plan(planned, "collinear_leaders", tmp_path)
    mcap = tmp_path / "run.mcap"
    proc = _python("sim", "record", "--connect", _unused_endpoint(), "--out", mcap,
                   "--plan", plan)  # fmt: skip
    _assert_refused(proc, "collinear_leaders")
    assert not mcap.exists()


def test_verify_command(planned: dict[str, Path], tmp_path: Path) -> None:
    for name in ("case1", "case2"):
        proc = _python("ground_station", "verify", planned[name])
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert proc.stdout.strip().splitlines()[-1].endswith("plan may fly")
        assert proc.stderr == ""
    plan = _edited_plan(planned, "changed_alpha", tmp_path)
    proc = _python("ground_station", "verify", plan)
    _assert_refused(proc, "changed_alpha")
    lines = proc.stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines[:-1]] == [
        "alphas", "triangle", "theorem1", "separation", "bounds", "nfz", "speed", "accel"
    ]  # fmt: skip
    assert lines[0].split()[1] == "FAIL" and lines[-1].endswith("plan refused")
