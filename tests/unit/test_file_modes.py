"""File modes (issue 13, point 7a): outputs 0666 & ~umask (0644 under the usual 022), as any
program's output; secrets (the signing key, the router's credentials dictionary, a secret
written atomically) 0600 whatever the umask.

The run folder's own files (plan.json, summary.json, ground_station.json, the figures, run.mcap
renamed from its .part) are checked on a real run in tests/e2e/test_sim_run_inprocess.py and
tests/e2e/test_recorder.py.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from ground_station.plan_io import SECRET_MODE, write_bytes_atomic, write_json_atomic


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture(params=[0o022, 0o027, 0o002, 0o077, 0o000])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_atomic_outputs_respect_the_umask(umask: int, tmp_path: Path) -> None:
    plan = write_json_atomic(tmp_path / "plan.json", {"a": 1})
    figure = write_bytes_atomic(tmp_path / "fig1.png", b"\x89PNG")
    for path in (plan, figure):
        assert _mode(path) == 0o666 & ~umask, (oct(_mode(path)), oct(umask))
    # a rewrite keeps the rule (the new file replaces the old one, with its own mode)
    os.chmod(plan, 0o600)
    write_json_atomic(plan, {"a": 2})
    assert _mode(plan) == 0o666 & ~umask
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_an_atomic_secret_is_0600_whatever_the_umask(umask: int, tmp_path: Path) -> None:
    secret = write_bytes_atomic(tmp_path / "credentials.json", b"{}", mode=SECRET_MODE)
    assert _mode(secret) == 0o600


def test_the_signing_key_is_0600_whatever_the_umask(umask: int, tmp_path: Path) -> None:
    from fleet_wire.signing import SigningKey, read_key_file, write_key_file

    path = tmp_path / "keys" / "fleet.key"
    key = SigningKey.generate()
    write_key_file(path, key)
    assert _mode(path) == 0o600
    assert read_key_file(path).key_id == key.key_id


def test_the_keygen_command_writes_a_0600_key(tmp_path: Path) -> None:
    from ground_station.cli import main

    old = os.umask(0o000)
    try:
        path = tmp_path / "fleet.key"
        assert main(["keygen", "--key-file", str(path)]) == 0
    finally:
        os.umask(old)
    assert _mode(path) == 0o600


def test_the_router_credentials_dictionary_is_0600(umask: int) -> None:
    from fleet_wire import bus_access as ba

    credentials = ba.generate_credentials({"vehicles-1-2": range(1, 3)}, ["recorder"])
    with ba.router_dictionary(credentials) as path:
        assert _mode(path) == 0o600
        assert _mode(path.parent) == 0o700
