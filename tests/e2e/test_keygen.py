"""`python -m ground_station keygen`: a new 0600 key file, the key never printed (issue 11,
point 1), and the one-line exit-2 refusals (run as a subprocess)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_wire.signing import read_key_file

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]


def _keygen(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ground_station", "keygen", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=env,
    )


def test_keygen_writes_an_owner_only_key_and_prints_only_its_id(tmp_path: Path) -> None:
    path = tmp_path / "keys" / "fleet.key"
    proc = _keygen("--key-file", str(path))
    assert proc.returncode == 0, proc.stderr
    key = read_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    assert key.key_id in proc.stdout and str(path) in proc.stdout
    assert key.secret.hex() not in proc.stdout + proc.stderr
    # never overwritten: one line, exit 2, the key kept
    again = _keygen("--key-file", str(path))
    assert again.returncode == 2 and "Traceback" not in again.stderr
    (line,) = again.stderr.strip().splitlines()
    assert line.startswith("error: key file:") and "exists" in line
    assert read_key_file(path) == key


def test_keygen_default_path_is_outside_the_run_folders(tmp_path: Path) -> None:
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "config")}
    proc = _keygen(env=env)
    assert proc.returncode == 0, proc.stderr
    assert read_key_file(tmp_path / "config" / "cdf" / "fleet.key").key_id in proc.stdout
