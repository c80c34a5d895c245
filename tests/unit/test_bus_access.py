"""fleet_wire.bus_access: per-run credentials and the router's access configuration (pure)."""

from __future__ import annotations

import json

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
    with pytest.raises(ba.BusAccessError, match="user name is"):
        ba.BusCredentials(ba.GROUND_STATION, "gcs", "x")
    with pytest.raises(ba.BusAccessError, match="does not log in"):
        ba.client_auth_config(ba.generate_credentials({"a": [1]}).world)
