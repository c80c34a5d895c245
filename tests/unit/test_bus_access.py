"""fleet_wire.bus_access: per-run credentials and the router's access configuration (pure)."""

from __future__ import annotations

import io
import json
import os
import stat
import tempfile
from pathlib import Path

import pytest

from fleet_wire import bus_access as ba

pytestmark = pytest.mark.unit

HOSTS = {"vehicles-1-9": range(1, 10), "vehicles-10-12": [10, 11, 12]}
OBSERVERS = ["recorder", "view", "bridge"]


def test_roles_and_fresh_passwords() -> None:
    a = ba.generate_credentials(HOSTS, OBSERVERS)
    b = ba.generate_credentials(HOSTS, OBSERVERS)
    names = [c.username for c in a.all()]
    assert names == [
        "world",
        "ground_station",
        "launcher",
        "vehicles-1-9",
        "vehicles-10-12",
        "recorder",
        "view",
        "bridge",
    ]
    assert a.by_name("vehicles-10-12").sysids == (10, 11, 12)
    passwords = {c.password for c in (*a.all(), *b.all())}
    assert len(passwords) == 16  # unique per role and per run
    assert all(len(p) >= 43 for p in passwords)


def test_passwords_never_in_repr_or_str() -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    shown = repr(fleet) + str(fleet)
    for cred in fleet.all():
        shown += repr(cred) + str(cred) + f"{cred}" + f"{cred!r}"
        assert cred.username in repr(cred)
    for cred in fleet.all():
        assert cred.password not in shown


def test_config_round_trips_through_zenoh() -> None:
    import zenoh

    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    router = zenoh.Config()
    ba.insert_config(router, ba.router_access_config(fleet, "/nonexistent/usrpwd.txt"))
    acl = json.loads(router.get_json("access_control"))
    assert acl["default_permission"] == "deny"
    assert [s["usernames"] for s in acl["subjects"]] == [[c.username] for c in fleet.clients()]
    assert json.loads(router.get_json("transport/auth/usrpwd/user")) == "world"
    for cred in fleet.clients():
        client = zenoh.Config()
        ba.insert_config(client, ba.client_auth_config(cred))
        assert json.loads(client.get_json("transport/auth/usrpwd/user")) == cred.username


def test_dictionary_lists_every_client_but_not_the_world() -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    lines = ba.dictionary_file_text(fleet).splitlines()
    assert lines == [f"{c.username}:{c.password}" for c in fleet.clients()]
    assert not any(line.startswith("world:") for line in lines)


def test_rules_of_a_vehicle_host_name_only_its_own_keys() -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    rules = {r.id: r for r in ba.role_rules(fleet.by_name("vehicles-10-12"))}
    put = rules["vehicles-10-12/put/own-out"]
    assert put.flows == ("ingress",) and put.messages == ("put",)
    assert put.key_exprs == (
        "cdf/mav/10/out",
        "cdf/mav/11/out",
        "cdf/mav/12/out",
        "cdf/sim/done/vehicles-10-12",
    )
    assert rules["vehicles-10-12/token"].key_exprs == ("cdf/sim/participant/vehicles-10-12",)
    # observers put nothing and declare no publisher
    for name in OBSERVERS:
        for rule in ba.role_rules(fleet.by_name(name)):
            assert "put" not in rule.messages or rule.flows == ("egress",)
    assert ba.role_rules(fleet.world) == ()


@pytest.mark.parametrize(
    ("hosts", "observers", "match"),
    [
        ({"a": [1], "b": [1]}, [], "hosted by both"),
        ({"a": []}, [], "hosts no vehicle"),
        ({"a": [0]}, [], "1..255"),
        ({"a": [1, 1]}, [], "repeated system id"),
        ({"a/b": [1]}, [], "key chunk"),
        ({"a:b": [1]}, [], "key chunk"),
        ({"launcher": [1]}, [], "repeated user names"),
        ({"a": [1]}, ["a"], "repeated user names"),
        ({"a": [1]}, "recorder", "not one string"),
    ],
)
def test_refusals(hosts: dict[str, list[int]], observers: list[str], match: str) -> None:
    with pytest.raises(ba.BusAccessError, match=match):
        ba.generate_credentials(hosts, observers)


def test_given_credentials_are_checked() -> None:
    with pytest.raises(ba.BusAccessError, match="':'"):
        ba.BusCredentials(ba.OBSERVER, "recorder", "pass:word")
    with pytest.raises(ba.BusAccessError, match="non-empty"):
        ba.BusCredentials(ba.OBSERVER, "recorder", "")
    with pytest.raises(ba.BusAccessError, match="start or end with a space"):
        ba.BusCredentials(ba.OBSERVER, "recorder", " secret")
    with pytest.raises(ba.BusAccessError, match="user name is"):
        ba.BusCredentials(ba.GROUND_STATION, "gcs", "x")
    with pytest.raises(ba.BusAccessError, match="does not log in"):
        ba.client_auth_config(ba.generate_credentials({"a": [1]}).world)


def test_credentials_lines_round_trip() -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    for cred in fleet.clients():
        line = ba.credentials_line(cred)
        assert line.endswith("\n") and line.count("\n") == 1
        assert ba.read_role_credentials(io.StringIO(line), cred.kind) == cred
    line = ba.fleet_credentials_line(fleet)
    assert line.count("\n") == 1
    assert ba.fleet_credentials_from_json(ba.read_credentials_line(io.StringIO(line))) == fleet


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "no credentials line"),
        ("\n", "no credentials line"),
        ("{not json\n", "not JSON"),
        ('{"kind": "observer"}\n', "expected an object"),
        ('{"kind": "observer", "username": "r", "password": "p", "sysids": 3}\n', "a list"),
    ],
)
def test_bad_credentials_lines(text: str, match: str) -> None:
    with pytest.raises(ba.BusAccessError, match=match):
        ba.read_role_credentials(io.StringIO(text), ba.OBSERVER)


def test_a_role_reads_only_its_own_kind() -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    line = ba.credentials_line(fleet.ground_station)
    with pytest.raises(ba.BusAccessError, match="kind ground_station, not observer") as info:
        ba.read_role_credentials(io.StringIO(line), ba.OBSERVER)
    assert fleet.ground_station.password not in str(info.value)


def _secret_file(path: Path, text: str, mode: int = 0o600) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, mode)
    return path


def test_password_file_and_given_credentials(tmp_path: Path) -> None:
    passwords = {n: f"secret-{n}" for n in ["world", "ground_station", "launcher"]}
    passwords.update({"vehicles-1-9": "s1", "vehicles-10-12": "s2", "recorder": "s3", "spy": "s4"})
    path = _secret_file(tmp_path / "bus.json", json.dumps(passwords))
    read = ba.read_password_file(path)
    fleet = ba.given_credentials(HOSTS, ["recorder"], read)
    assert fleet.by_name("vehicles-10-12").sysids == (10, 11, 12)
    assert [c.username for c in fleet.observers] == ["recorder", "spy"]  # more: observers
    assert {c.username: c.password for c in fleet.all()} == passwords
    with pytest.raises(ba.BusAccessError, match=r"no password for view$"):
        ba.given_credentials(HOSTS, ["view"], read)
    with pytest.raises(ba.BusAccessError, match="no password for launcher, vehicles-1-9"):
        ba.given_credentials(HOSTS, [], {"world": "a", "ground_station": "b"})


@pytest.mark.parametrize(
    ("text", "mode", "match"),
    [
        ('{"world": "a"}', 0o644, "must be 0600"),
        ('{"world": "a"}', 0o640, "must be 0600"),
        ("[1, 2]", 0o600, "JSON object of user: password"),
        ('{"world": 3}', 0o600, "JSON object of user: password"),
        ("world:secret-a", 0o600, "not a JSON object"),
    ],
)
def test_unusable_password_files(tmp_path: Path, text: str, mode: int, match: str) -> None:
    path = _secret_file(tmp_path / "bus.json", text, mode)
    with pytest.raises(ba.BusAccessError, match=match) as info:
        ba.read_password_file(path)
    assert "secret" not in str(info.value)


def test_missing_password_file(tmp_path: Path) -> None:
    with pytest.raises(ba.BusAccessError, match="cannot open"):
        ba.read_password_file(tmp_path / "none.json")
    with pytest.raises(ba.BusAccessError, match="not a regular file"):
        ba.read_password_file(tmp_path)


def test_router_dictionary_is_private_and_removed(tmp_path: Path) -> None:
    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    with ba.router_dictionary(fleet) as path:
        assert path.read_text() == ba.dictionary_file_text(fleet)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert Path(tempfile.gettempdir()) == path.parent.parent
    assert not path.parent.exists()
    with pytest.raises(RuntimeError), ba.router_dictionary(fleet) as path:
        raise RuntimeError("the router did not open")
    assert not path.parent.exists()


def test_a_vehicle_host_logs_in_only_as_itself() -> None:
    from vehicle.bus_link import BusLinkConfig

    fleet = ba.generate_credentials(HOSTS, OBSERVERS)
    own = fleet.by_name("vehicles-10-12")
    BusLinkConfig(name="vehicles-10-12", sysids=(10, 11, 12), credentials=own)
    with pytest.raises(ValueError, match="credentials of vehicles-10-12") as info:
        BusLinkConfig(name="vehicles-1-9", sysids=tuple(range(1, 10)), credentials=own)
    assert own.password not in str(info.value)
    with pytest.raises(ValueError, match="not of vehicles-10-12"):
        BusLinkConfig(name="vehicles-10-12", sysids=(10, 11), credentials=own)
