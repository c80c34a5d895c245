"""A keyed vehicle process on a real bus (issue 11, vehicle side): the key is in no argv and
no output; a stranger's unsigned command is dropped and reported; what it sends is signed.

Real processes on loopback (`tests.e2e.test_world_clock`'s helpers): the world (router and
clock), `python -m vehicle --key-file` hosting case1's vehicle 1, and a zenoh client in the
test that puts an unsigned COMMAND_LONG from system 77 and a genuine signed GCS HEARTBEAT on
`cdf/mav/1/in` and reads `cdf/mav/1/out`. And a bad key file: one error line, exit 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fleet_wire.bus import vehicle_in_key, vehicle_out_key
from fleet_wire.decoder import WireDecoder
from fleet_wire.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from fleet_wire.mavlink import MavlinkCodec, mav
from fleet_wire.signing import OK, FrameSigner, SignatureVerifier, SigningKey, write_key_file
from tests.e2e.test_clock_robustness import fleet_file
from tests.e2e.test_world_clock import (
    Observer,
    Proc,
    endpoint,
    observer_factory,
    procs,
    start_world,
)

pytestmark = pytest.mark.e2e

__all__ = ["endpoint", "fleet_file", "observer_factory", "procs"]  # fixtures used here

REPO = Path(__file__).resolve().parents[2]


def test_a_keyed_vehicle_process_keeps_its_key_out_of_argv_and_output(
    procs: list[Proc],
    endpoint: str,
    observer_factory: list[Observer],
    fleet_file: Path,
    tmp_path: Path,
) -> None:
    key = SigningKey.generate()
    key_file = tmp_path / "fleet.key"
    write_key_file(key_file, key)
    secret_hex = key.secret.hex()
    world = start_world(procs, endpoint, "--participants", "v", "--period-s", "0.1",
                        "--max-sim-s", "3.0")  # fmt: skip
    vehicle = Proc(["-m", "vehicle", "--config", str(fleet_file), "--sysids", "1",
                    "--name", "v", "--connect", endpoint, "--key-file", str(key_file)])  # fmt: skip
    procs.append(vehicle)
    vehicle.expect('{"ready"', timeout_s=60.0)
    cmdline = Path(f"/proc/{vehicle.popen.pid}/cmdline").read_bytes()
    assert b"--key-file" in cmdline
    assert secret_hex.encode() not in cmdline.lower()

    obs = Observer(endpoint)
    observer_factory.append(obs)
    out: list[bytes] = []
    lock = threading.Lock()

    def on_out(sample: object) -> None:
        with lock:
            out.append(sample.payload.to_bytes())  # type: ignore[attr-defined]

    obs.subs.append(obs.session.declare_subscriber(vehicle_out_key(1), obs._direct(on_out)))
    disarm = mav.MAVLink_command_long_message(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0)
    obs.session.put(vehicle_in_key(1), MavlinkCodec(77, 1).encode(disarm))
    gcs = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    heartbeat = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 4, 3)
    obs.session.put(vehicle_in_key(1), FrameSigner(key, 1).sign(gcs.encode(heartbeat)))
    obs.start()
    assert world.wait(timeout_s=120.0) == 0, world.stderr()
    assert vehicle.wait(timeout_s=60.0) == 0, vehicle.stderr()
    stopped = json.loads(vehicle.expect('{"stopped"'))
    err = vehicle.stderr()
    assert secret_hex not in err.lower() and "Traceback" not in err, err
    assert "dropped unsigned frames from system 77" in err, err
    assert secret_hex not in "".join(vehicle.stdout).lower()
    assert stopped["dropped"]["signing_unsigned"] == 1
    assert stopped["signing"]["key_id"] == key.key_id
    assert stopped["signing"]["dropped_by_source"] == {"77": 1}
    assert stopped["signing"]["accepted"] >= 1 and stopped["signing"]["signed"] > 0

    at_gcs = SignatureVerifier(key)
    wire = WireDecoder()
    parser = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    with lock:
        samples = list(out)
    assert samples
    texts = []
    for sample in samples:
        for frame in wire.frame_bytes("out", sample):
            assert at_gcs.verify_on_key(frame, 1, "out") == OK
        texts += [str(m.text) for m in parser.decode(sample) if m.get_type() == "STATUSTEXT"]
    assert texts.count("unsigned frames from system 77 dropped") == 1, texts


@pytest.mark.parametrize("problem", ["missing", "mode", "content"])
def test_a_bad_key_file_is_one_error_line(problem: str, fleet_file: Path, tmp_path: Path) -> None:
    path = tmp_path / "fleet.key"
    if problem == "mode":
        path.write_text(SigningKey.generate().secret.hex() + "\n")
        path.chmod(0o644)
        needle = "must be 0600"
    elif problem == "content":
        path.write_text("not a key\n")
        path.chmod(0o600)
        needle = "64 hex digits"
    else:
        needle = "cannot open"
    run = subprocess.run(
        [sys.executable, "-m", "vehicle", "--config", str(fleet_file), "--sysids", "1",
         "--key-file", str(path)],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 2
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --key-file: key file:"), run.stderr
    assert needle in lines[0] and run.stdout == ""
