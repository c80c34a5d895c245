"""The ground station and the vehicles in separate network namespaces joined by a veth pair:
nothing assumes loopback (issue 4, section 7). Needs root and `ip netns`; where the sandbox
does not allow it the test is skipped with the reason.

Also secured (issue 11, point 5: "across hosts it still works"): the world's router with
authentication and the ACL (`--bus-auth-stdin`, every role's credentials on its stdin), the
vehicle host and the ground station logging in with their own, and the fleet key on both
sides (`--key-file`): the mission completes, every downlink frame verified."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ground_station.scenario import load_scenario
from sim.run.files import fleet_file
from tests.e2e.test_world_clock import REPO, Proc
from tests.scenarios_small import small_scenario_toml

pytestmark = pytest.mark.e2e

TIMEOUT_S = 300.0


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)


@pytest.fixture
def namespaces() -> Iterator[tuple[str, str, str]]:
    """(namespace of the vehicles, namespace of the ground station, the vehicles' address)."""
    if shutil.which("ip") is None:
        pytest.skip("network namespaces not available: no `ip` command")
    tag = f"{os.getpid() % 100000}"
    ns_a, ns_b = f"cdfa{tag}", f"cdfb{tag}"
    veth_a, veth_b = f"cdfva{tag}", f"cdfvb{tag}"
    octet = 1 + os.getpid() % 250
    addr_a, addr_b = f"10.213.{octet}.1", f"10.213.{octet}.2"
    made: list[str] = []
    try:
        probe = _ip("netns", "add", ns_a)
        if probe.returncode != 0:
            pytest.skip(f"network namespaces not available: {probe.stderr.strip()}")
        made.append(ns_a)
        steps = [
            ("netns", "add", ns_b),
            ("link", "add", veth_a, "type", "veth", "peer", "name", veth_b),
            ("link", "set", veth_a, "netns", ns_a),
            ("link", "set", veth_b, "netns", ns_b),
            ("-n", ns_a, "addr", "add", f"{addr_a}/24", "dev", veth_a),
            ("-n", ns_b, "addr", "add", f"{addr_b}/24", "dev", veth_b),
            ("-n", ns_a, "link", "set", veth_a, "up"),
            ("-n", ns_b, "link", "set", veth_b, "up"),
            ("-n", ns_a, "link", "set", "lo", "up"),
            ("-n", ns_b, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                pytest.skip(f"network namespaces not available: ip {' '.join(step)}: "
                            f"{done.stderr.strip()}")  # fmt: skip
            if step[:2] == ("netns", "add"):
                made.append(step[2])
        yield ns_a, ns_b, addr_a
    finally:
        for ns in made:
            _ip("netns", "del", ns)  # deleting a namespace removes its end of the veth


def _in_ns(ns: str, *args: str) -> list[str]:
    # `ip netns exec` execs the command, so the Proc's pid is the python process itself.
    return ["-c", "import os, sys; os.execvp('ip', sys.argv[1:])",
            "ip", "netns", "exec", ns, sys.executable, *args]  # fmt: skip


@pytest.mark.parametrize("secured", [False, True], ids=["plain", "signed-and-authenticated"])
def test_ground_station_and_vehicles_in_separate_namespaces(
    namespaces: tuple[str, str, str], tmp_path: Path, secured: bool
) -> None:
    ns_vehicles, ns_gcs, addr = namespaces
    scenario_path = tmp_path / "small.toml"
    scenario_path.write_text(small_scenario_toml())
    planned = subprocess.run(
        [sys.executable, "-m", "ground_station", "plan", scenario_path, "--out", tmp_path,
         "--no-figures"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert planned.returncode == 0, planned.stderr
    fleet = tmp_path / "fleet.json"
    fleet.write_text(json.dumps(fleet_file(load_scenario(scenario_path))))
    n = load_scenario(scenario_path).n_uavs
    endpoint = f"tcp/{addr}:7447"
    secure: list[str] = []
    lines: dict[str, str | None] = {"world": None, "veh": None, "gcs": None}
    if secured:
        from fleet_wire import bus_access as ba
        from fleet_wire.signing import SigningKey, write_key_file

        key_file = tmp_path / "keys" / "fleet.key"
        write_key_file(key_file, SigningKey.generate())
        creds = ba.generate_credentials({"veh": list(range(1, n + 1))})
        secure = ["--bus-auth-stdin"]
        lines = {
            "world": ba.fleet_credentials_line(creds),
            "veh": ba.credentials_line(creds.by_name("veh")),
            "gcs": ba.credentials_line(creds.ground_station),
        }
    keyed = ["--key-file", str(tmp_path / "keys" / "fleet.key")] if secured else []
    world = Proc(_in_ns(ns_vehicles, "-m", "sim", "world", "--listen", endpoint,
                        "--participants", "veh", *secure), lines["world"])  # fmt: skip
    vehicles: Proc | None = None
    try:
        ready = world.expect("world ready", TIMEOUT_S)
        assert ("authenticated" in ready) is secured, ready
        host_args = ["-m", "vehicle", "--config", str(fleet), "--sysids", f"1-{n}",
                     "--name", "veh", "--connect", endpoint, *keyed, *secure]  # fmt: skip
        vehicles = Proc(_in_ns(ns_vehicles, *host_args), lines["veh"])
        vehicles.expect('{"ready"', TIMEOUT_S)
        gcs = subprocess.run(
            ["ip", "netns", "exec", ns_gcs, sys.executable, "-m", "ground_station", "fly",
             str(tmp_path / "plan.json"), "--connect", endpoint, "--log-dir", str(tmp_path),
             "--no-status", *keyed, *secure],
            cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
            input=lines["gcs"] or "",
        )  # fmt: skip
        assert gcs.returncode == 0, gcs.stdout + gcs.stderr
        report = json.loads((tmp_path / "ground_station.json").read_text())
        assert report["mission_complete"] is True
        if secured:
            assert report["signing"]["downlink_accepted"] > 100
            assert report["signing"]["downlink_dropped"] == 0
    finally:
        world.popen.terminate()
        assert world.popen.wait(timeout=60) == 0
        if vehicles is not None:
            assert vehicles.popen.wait(timeout=60) == 0  # ended by the world's stop tick
