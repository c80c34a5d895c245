"""`python -m sim run` end to end with the options of issue 12 (point 8): options after the
scenario, `--rerun MODE` as one word, `-q` (no human message on stderr, the summary still
written), a bad input exit 2 with one line; and `--version` of the three `python -m`s."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 600  # first runs compile the numba kernels


def _sim(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim", *map(str, args)],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip


def test_options_in_any_order_and_quiet(tmp_path: Path) -> None:
    toml = tmp_path / "small.toml"
    toml.write_text(small_scenario_toml())
    out = tmp_path / "run"
    # the example (exit 2 before: --rerun swallowed the scenario), -q after the command
    proc = _sim("run", "--log-dir", out, "--rerun", "off", "--in-process", "--no-figures",
                "--no-record", toml, "-q")  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr == "" and proc.stdout == "", proc.stdout + proc.stderr  # -q: no INFO
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission_complete"] is True
    assert not (out / "run.rrd").exists()  # --rerun off


def test_bad_input_before_anything_runs(tmp_path: Path) -> None:
    toml = tmp_path / "small.toml"
    toml.write_text(small_scenario_toml())
    out = tmp_path / "run"
    proc = _sim("run", toml, "--in-process", "--rerun", "spawn", "--rerun-target", "x",
                "--log-dir", out)  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --rerun-target"), lines
    assert not out.exists()


@pytest.mark.parametrize("package", ["sim", "ground_station", "vehicle"])
def test_version(package: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", package, "--version"],
        cwd=REPO, capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"python -m {package} (cdflight {version('cdflight')})"


@pytest.mark.parametrize(
    ("script", "module"),
    [("cdf-sim", "sim"), ("cdf-gs", "ground_station"), ("cdf-vehicle", "vehicle")],
)
def test_installed_console_scripts(script: str, module: str) -> None:
    """`pip install -e .` (what `make venv` runs) installs the console scripts next to the
    interpreter; each runs the same main as `python -m <module>`."""
    path = Path(sys.executable).with_name(script)
    assert path.is_file(), f"{path} missing: reinstall the project (make venv)"
    proc = subprocess.run(
        [str(path), "--version"], cwd=REPO, capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert f"(cdflight {version('cdflight')})" in proc.stdout
