"""Logging in to an authenticated bus by hand (`fleet_wire.bus_access.login_from_passwords`):
`sim bridge --bus-credentials FILE | --bus-auth-stdin` and `sim fuzz --connect EP
--bus-credentials FILE --role NAME`, and their command-line errors (one line, exit 2, no
password), without a bus."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import pytest

from fleet_wire import bus_access as ba
from sim.__main__ import build_parser, main
from sim.bridge import _bridge_credentials

SECRET = "s3cret-password-of-the-test"


def _file(path: Path, doc: object | str, mode: int = 0o600) -> Path:
    text = doc if isinstance(doc, str) else json.dumps(doc)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    path.chmod(mode)
    return path


@pytest.fixture
def creds(tmp_path: Path) -> Path:
    return _file(
        tmp_path / "bus.json",
        {
            "world": "w" + SECRET,
            "bridge": "b" + SECRET,
            "spy": SECRET,
            "vehicles-1-3": "v" + SECRET,
        },
    )


def test_kinds_of_given_users() -> None:
    assert ba.kind_of_user("ground_station") == (ba.GROUND_STATION, ())
    assert ba.kind_of_user("launcher") == (ba.LAUNCHER, ())
    assert ba.kind_of_user("vehicles-4-6") == (ba.VEHICLE_HOST, (4, 5, 6))
    for observer in ("bridge", "recorder", "spy", "vehicles-6-4", "vehicles-1-999"):
        assert ba.kind_of_user(observer) == (ba.OBSERVER, ()), observer


def test_login_from_passwords() -> None:
    passwords = {"bridge": "b" + SECRET, "vehicles-1-3": "v" + SECRET, "world": SECRET}
    bridge = ba.login_from_passwords(passwords, ba.BRIDGE, "f.json")
    assert (bridge.kind, bridge.username, bridge.password) == (ba.OBSERVER, "bridge", "b" + SECRET)
    host = ba.login_from_passwords(passwords, "vehicles-1-3", "f.json")
    assert (host.kind, host.sysids) == (ba.VEHICLE_HOST, (1, 2, 3))
    for user, match in (
        ("nobody", "no entry 'nobody' in 'f.json'"),
        ("world", "'world' is the router"),
        ("a:b", "a role name must be"),
        ("", "a role name must be"),
    ):
        with pytest.raises(ba.BusAccessError, match=match):
            ba.login_from_passwords(passwords, user, "f.json")


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


def _one_error_line(err: str, prefix: str, needle: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {prefix}"), lines
    assert needle in lines[0], lines
    assert SECRET not in err and "Traceback" not in err


def test_bridge_reads_its_observer_entry(creds: Path) -> None:
    args = build_parser().parse_args(["bridge", "--bus-credentials", str(creds)])
    login = _bridge_credentials(args)
    assert login is not None and (login.kind, login.username) == (ba.OBSERVER, "bridge")
    assert login.password == "b" + SECRET
    assert _bridge_credentials(build_parser().parse_args(["bridge"])) is None


def test_bridge_reads_an_observer_line_on_stdin(monkeypatch: pytest.MonkeyPatch) -> None:
    line = ba.credentials_line(ba.BusCredentials(ba.OBSERVER, "bridge-2", SECRET))
    monkeypatch.setattr("sys.stdin", io.StringIO(line))
    login = _bridge_credentials(build_parser().parse_args(["bridge", "--bus-auth-stdin"]))
    assert login is not None and (login.username, login.password) == ("bridge-2", SECRET)


def test_bridge_refuses_to_command_an_authenticated_bus(
    creds: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    rc, err = _run(["bridge", "--bus-credentials", str(creds), "--allow-commands"], capsys)
    assert rc == 2
    _one_error_line(err, "--allow-commands: ", "refused with --bus-credentials")
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    rc, err = _run(["bridge", "--bus-auth-stdin", "--allow-commands"], capsys)
    assert rc == 2
    _one_error_line(err, "--allow-commands: ", "refused with --bus-auth-stdin")


def test_bridge_credentials_errors(
    tmp_path: Path, creds: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    loose = _file(tmp_path / "loose.json", {"bridge": SECRET}, 0o644)
    malformed = _file(tmp_path / "malformed.json", '{"bridge": "' + SECRET)
    no_bridge = _file(tmp_path / "no-bridge.json", {"spy": SECRET})
    not_strings = _file(tmp_path / "list.json", ["bridge", SECRET])
    bad_password = _file(tmp_path / "colon.json", {"bridge": "a:" + SECRET})
    for path, needle in (
        (tmp_path / "missing.json", "cannot open"),
        (loose, "must be 0600"),
        (malformed, "is not a JSON object"),
        (not_strings, "must be a JSON object of user: password"),
        (no_bridge, f"no entry 'bridge' in {str(no_bridge)!r}"),
        (bad_password, "the password may hold no ':'"),
    ):
        rc, err = _run(["bridge", "--bus-credentials", str(path)], capsys)
        assert rc == 2, (path, err)
        _one_error_line(err, "--bus-credentials: ", needle)
    rc, err = _run(["bridge", "--bus-credentials", str(creds), "--bus-auth-stdin"], capsys)
    assert rc == 2
    _one_error_line(err, "--bus-credentials, --bus-auth-stdin: ", "one of them")


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("", "no credentials line"),
        ("{not json " + SECRET + "\n", "not JSON"),
        ('{"kind": "observer"}\n', "expected an object"),
        (
            ba.credentials_line(ba.BusCredentials(ba.VEHICLE_HOST, "vehicles-1-3", SECRET, (1,))),
            "of role kind vehicle_host, not observer",
        ),
    ],
)
def test_bridge_stdin_errors(
    line: str, needle: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(line))
    rc, err = _run(["bridge", "--bus-auth-stdin"], capsys)
    assert rc == 2
    _one_error_line(err, "--bus-auth-stdin: ", needle)


def test_fuzz_login_errors(tmp_path: Path, creds: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ep = ["--connect", "tcp/127.0.0.1:7447"]
    loose = _file(tmp_path / "loose.json", {"spy": SECRET}, 0o644)
    malformed = _file(tmp_path / "malformed.json", "{")
    for argv, prefix, needle in (
        ([*ep, "--bus-credentials", str(creds), "--role", "nobody"], "--role: ",
         f"no entry 'nobody' in {str(creds)!r}"),
        ([*ep, "--bus-credentials", str(creds), "--role", "bad name"], "--role: ",
         "a role name must be"),
        ([*ep, "--bus-credentials", str(creds), "--role", "world"], "--role: ", "the router"),
        ([*ep, "--bus-credentials", str(creds)], "--bus-credentials: ", "needs --role NAME"),
        ([*ep, "--role", "spy"], "--role: ", "needs --bus-credentials FILE"),
        (["--bus-credentials", str(creds), "--role", "spy"], "--bus-credentials: ",
         "only with --connect"),
        ([*ep, "--bus-credentials", str(tmp_path / "missing.json"), "--role", "spy"],
         "--bus-credentials: ", "cannot open"),
        ([*ep, "--bus-credentials", str(loose), "--role", "spy"], "--bus-credentials: ",
         "must be 0600"),
        ([*ep, "--bus-credentials", str(malformed), "--role", "spy"], "--bus-credentials: ",
         "is not a JSON object"),
    ):  # fmt: skip
        rc, err = _run(["fuzz", *argv], capsys)
        assert rc == 2, (argv, err)
        _one_error_line(err, prefix, needle)


def test_fuzz_login_of_an_insider(creds: Path) -> None:
    from sim.fuzz import fuzz_credentials

    assert fuzz_credentials("tcp/127.0.0.1:7447", None, None) is None
    spy = fuzz_credentials("tcp/127.0.0.1:7447", str(creds), "spy")
    assert spy is not None and (spy.kind, spy.username, spy.password) == ("observer", "spy", SECRET)
    host = fuzz_credentials("tcp/127.0.0.1:7447", str(creds), "vehicles-1-3")
    assert host is not None and host.sysids == (1, 2, 3)
    assert SECRET not in repr(spy) and SECRET not in str(spy)
