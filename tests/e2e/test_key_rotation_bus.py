"""`python -m ground_station rotate-key` against a real keyed vehicle process on the bus
(issue 11, point 1: the key rotatable with SETUP_SIGNING over a signed link), with the
recorder on: every vehicle confirms (its frames verify with the new key), and neither key's
secret is in the record, although the SETUP_SIGNING frames are (their secret blanked)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_wire.signing import SETUP_SIGNING_ID, SigningKey, write_key_file
from ground_station.scenario import load_scenario
from sim.run.files import fleet_file
from tests.e2e.test_world_clock import REPO, Proc, free_port
from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

TIMEOUT_S = 120.0


def test_a_running_fleet_switches_to_a_new_key_and_the_record_never_holds_it(
    tmp_path: Path,
) -> None:
    from sim.record.mcap_io import read_record

    scenario_path = tmp_path / "small.toml"
    scenario_path.write_text(small_scenario_toml())
    n = load_scenario(scenario_path).n_uavs
    fleet = tmp_path / "fleet.json"
    fleet.write_text(json.dumps(fleet_file(load_scenario(scenario_path))))
    old, new = SigningKey.generate(), SigningKey.generate()
    old_file, new_file = tmp_path / "keys" / "old.key", tmp_path / "keys" / "new.key"
    write_key_file(old_file, old)
    write_key_file(new_file, new)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    record = tmp_path / "run.mcap"
    procs: list[Proc] = []
    try:
        world = Proc(["-m", "sim", "world", "--listen", endpoint, "--participants", "veh"])
        procs.append(world)
        world.expect("world ready")
        recorder = Proc(["-m", "sim", "record", "--connect", endpoint, "--out", str(record),
                         "--key-file", str(old_file), "--fleet-recorder"])  # fmt: skip
        procs.append(recorder)
        recorder.expect("record ready")
        host = Proc(["-m", "vehicle", "--config", str(fleet), "--sysids", f"1-{n}", "--name",
                     "veh", "--connect", endpoint, "--key-file", str(old_file)])  # fmt: skip
        procs.append(host)
        host.expect('{"ready"', TIMEOUT_S)
        done = subprocess.run(
            [sys.executable, "-m", "ground_station", "rotate-key", "--key-file", str(old_file),
             "--new-key-file", str(new_file), "--sysids", f"1-{n}", "--connect", endpoint],
            cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout + done.stderr
        assert f"key {old.key_id} -> {new.key_id}: vehicles 1,2,3,4,5,6 confirmed" in done.stdout
        world.popen.terminate()  # the stop tick: the host and the recorder end by themselves
        assert world.popen.wait(timeout=60) == 0, world.stderr()
        assert host.popen.wait(timeout=60) == 0, host.stderr()
        assert recorder.popen.wait(timeout=60) == 0, recorder.stderr()
    finally:
        for p in procs:
            if p.popen.poll() is None:
                p.popen.kill()
                p.popen.wait()
    assert f"signing key {old.key_id} replaced by {new.key_id}" in host.stderr()
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.parent.name != "keys"]
    outputs = done.stdout + done.stderr + host.stderr() + world.stderr() + recorder.stderr()
    rec = read_record(record)
    # the MCAP's chunks are compressed: its messages are searched as read back
    contents = [(str(p), p.read_bytes()) for p in written]
    contents += [(f"{record}:{m.topic}", bytes(m.data)) for m in rec.messages]
    for key in (old, new):
        assert key.secret.hex() not in outputs
        for where, data in contents:
            assert key.secret not in data and key.secret.hex().encode() not in data, where
    setup = [
        m for m in rec.messages
        if m.topic.endswith("/in") and int.from_bytes(m.data[7:10], "little") == SETUP_SIGNING_ID
    ]  # fmt: skip
    assert setup, "the record holds the SETUP_SIGNING frames (blanked)"
