"""The bus namespace (`--namespace NS`, `fleet_wire.bus`): validation, the session
configuration, the fleet's zenoh ids, the router's delivery rules and ACL on the prefixed wire
keys, every command's option; and the declared encodings."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_wire import bus
from fleet_wire import bus_access as ba

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("ns", ["fleetA", "site1/fleetA", "a-b_c.d", "x"])
def test_plain_chunks_are_namespaces(ns: str) -> None:
    assert bus.check_namespace(ns) == ns
    assert bus.wire_key("cdf/**", ns) == f"{ns}/cdf/**"


@pytest.mark.parametrize(
    "ns", ["", "/fleetA", "fleetA/", "a//b", "fleet*", "a/**", "a$b", "a?b", "a#b", " a", "a/ b"]
)
def test_bad_namespaces_are_refused_naming_the_option(ns: str) -> None:
    with pytest.raises(bus.BusKeyError, match=r"^--namespace: expected a zenoh key") as info:
        bus.check_namespace(ns)
    assert repr(ns) in str(info.value)
    with pytest.raises(bus.BusKeyError):
        bus.session_config(namespace=ns)


def test_no_namespace_is_todays_bus() -> None:
    assert bus.wire_key("cdf/mav/1/out") == "cdf/mav/1/out"
    config = bus.session_config(role=bus.RECORDER_ROLE)
    assert config.get_json("namespace") == "null"
    assert json.loads(config.get_json("id")) == bus.fleet_zid(bus.RECORDER_ROLE)
    # the id of today's bus, unchanged
    assert (
        bus.fleet_zid("recorder")
        == "cdf" + hashlib.blake2b(b"recorder", digest_size=14).hexdigest()
    )
    rules = bus.delivery_config([bus.RECORDER_ROLE])["qos/network"]
    assert all(r["key_exprs"] == ["cdf/**"] for r in rules)


def test_session_config_sets_the_namespace_and_its_ids() -> None:
    config = bus.session_config(role="vehicles-1-3", namespace="site1/fleetA")
    assert json.loads(config.get_json("namespace")) == "site1/fleetA"
    assert json.loads(config.get_json("id")) == bus.fleet_zid("vehicles-1-3", "site1/fleetA")


def test_two_fleets_never_share_a_zenoh_id() -> None:
    roles = [*bus.FLEET_SERVICE_ROLES, "vehicles-1-3", "vehicles-4-6"]
    ids = {ns: {bus.fleet_zid(r, ns) for r in roles} for ns in (None, "fleetA", "fleetB")}
    assert all(len(v) == len(roles) for v in ids.values())
    assert not ids[None] & ids["fleetA"] and not ids["fleetA"] & ids["fleetB"]
    for zid in ids["fleetA"]:  # a valid zenoh id: hex, at most 16 bytes
        assert zid.startswith("cdf") and len(zid) == 31
        int(zid[3:], 16)


def test_delivery_rules_cover_the_fleets_own_wire_keys_and_ids() -> None:
    rules = bus.delivery_config(["vehicles-1-3", bus.GROUND_STATION_ROLE], "fleetB")["qos/network"]
    assert [r["key_exprs"] for r in rules] == [["fleetB/cdf/**"], ["fleetB/cdf/**"]]
    assert rules[1]["zids"] == sorted(
        bus.fleet_zid(r, "fleetB") for r in ("vehicles-1-3", bus.GROUND_STATION_ROLE)
    )


def test_acl_rules_are_on_the_prefixed_wire_keys() -> None:
    creds = ba.generate_credentials({"vehicles-1-3": (1, 2, 3)}, ["recorder"])
    plain = ba.access_control_json(creds)
    spaced = ba.access_control_json(creds, "fleetA")
    assert [r["id"] for r in plain["rules"]] == [r["id"] for r in spaced["rules"]]
    for a, b in zip(plain["rules"], spaced["rules"], strict=True):
        assert b["key_exprs"] == [f"fleetA/{k}" for k in a["key_exprs"]]
        assert all(k.startswith("cdf/") for k in a["key_exprs"])
    config = ba.router_access_config(creds, "/nonexistent", "fleetA")
    assert config["access_control"] == spaced


def test_encodings_are_zenoh_encodings() -> None:
    assert str(bus.encoding(bus.MAVLINK_ENCODING)) == "application/mavlink2"
    assert str(bus.encoding(bus.CLOCK_ENCODING)) == "application/cdf-clock"
    assert str(bus.encoding(bus.JSON_ENCODING)) == "application/json"


COMMANDS = [
    ["sim", "world"],
    ["sim", "record", "--out", "x.mcap"],
    ["sim", "view", "--plan", "p.json"],
    ["sim", "bridge"],
    ["sim", "run", "s.toml", "--log-dir", "d"],
    ["sim", "fuzz", "--connect", "tcp/127.0.0.1:1"],
    ["vehicle", "--config", "f.json", "--sysids", "1"],
    ["ground_station", "fly", "p.json"],
]


@pytest.mark.slow  # a python process per command
@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: " ".join(a[:2]))
def test_every_bus_command_refuses_a_bad_namespace(argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", *argv, "--namespace", "fleet/*"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "--namespace" in proc.stderr and "'fleet/*'" in proc.stderr, proc.stderr
