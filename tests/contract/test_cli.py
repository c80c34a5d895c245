"""The command lines' contract (sim.cli, ground_station.cli, vehicle.__main__), no sockets.

- options in any order: `--rerun MODE` is one word and never swallows the scenario;
- bad input, and only bad input, is exit 2 with one line `error: <message>`;
- an internal error (any other exception) prints its traceback and exits 1;
- `--version` on each command, from the installed distribution's metadata;
- `-v` / `-q` set the level of the human messages (stdlib logging), before or after the
  command, and `sim run` passes them on to the sim children it starts;
- the launcher's child command lines parse with the children's own parsers.
"""

from __future__ import annotations

import importlib
import logging
import tomllib
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest

from sim import cli
from sim.errors import SimError, SimInputError, SimRunError

pytestmark = pytest.mark.contract

REPO = Path(__file__).resolve().parents[2]
CASE1 = "sim/scenarios/case1.toml"
ALL = {"debug", "info", "warning", "error"}


def _parse(*argv: str) -> Any:
    return cli.build_parser().parse_args(list(argv))


# ---- options in any order -----------------------------------------------------------------


def test_options_after_and_before_the_scenario() -> None:
    a = _parse("run", "--log-dir", "D", "--rerun", "off", CASE1)  # exit 2 before issue 12
    assert (a.scenario, a.log_dir, a.rerun, a.rerun_target) == (CASE1, "D", "off", None)
    b = _parse("run", CASE1, "--rerun", "off", "--log-dir", "D")
    assert (b.scenario, b.log_dir, b.rerun) == (CASE1, "D", "off")
    c = _parse("run", "--rerun", "save", "--rerun-target", "x.rrd", CASE1, "--log-dir", "D")
    assert (c.scenario, c.rerun, c.rerun_target) == (CASE1, "save", "x.rrd")
    assert _parse("run", CASE1, "--log-dir", "D").rerun == "save"  # default: DIR/run.rrd


@pytest.mark.parametrize("command", ["run", "record", "view"])
def test_every_rerun_option_takes_one_word(command: str) -> None:
    required = {"run": ["--log-dir", "D", CASE1], "record": ["--out", "x.mcap"],
                "view": ["--plan", "p"]}  # fmt: skip
    a = _parse(command, "--rerun", "connect", "--rerun-target", "rerun+http://h:9876/proxy",
               *required[command])  # fmt: skip
    assert (a.rerun, a.rerun_target) == ("connect", "rerun+http://h:9876/proxy")
    with pytest.raises(SystemExit) as exc:
        _parse(command, "--rerun", "save", "file.rrd", *required[command])
    assert exc.value.code == 2  # the old two-word form: FILE is not the mode's any more


def test_rerun_words() -> None:
    from sim.view.pipeline import ViewInputError, rerun_argv, rerun_words

    assert rerun_words("off", None) == ["off"]
    assert rerun_words(None, None) is None
    assert rerun_words("save", "a.rrd") == ["save", "a.rrd"]
    assert rerun_words("save", None, save_needs_target=False) == ["save"]
    assert rerun_words("connect", None) == ["connect"]
    for mode, target in (("save", None), ("spawn", "x"), ("off", "x"), (None, "x")):
        with pytest.raises(ViewInputError, match="--rerun"):
            rerun_words(mode, target)
    assert rerun_argv(["save", "a.rrd"]) == ["--rerun", "save", "--rerun-target", "a.rrd"]
    assert rerun_argv(["off"]) == ["--rerun", "off"]


def test_the_launcher_children_parse_with_their_parsers(tmp_path: Path) -> None:
    """The recorder's and the view's argv of `sim run` (rerun mode, target, verbosity)."""
    from sim.run.launcher import LaunchConfig, _observer_argv_builder, _verbosity_argv

    sim_cmd = ["py", "-m", "sim", *_verbosity_argv(-1)]
    for record in (True, False):
        config = LaunchConfig(CASE1, None, tmp_path, record=record, verbosity=-1)
        build = _observer_argv_builder(
            config, sim_cmd, "tcp/127.0.0.1:7447", tmp_path / "plan.json",
            ("save", str(tmp_path / "run.rrd")), ["--bus-auth-stdin"],
        )  # fmt: skip
        for k in (1, 2):
            argv = build(k, None if k == 1 else "segment 2: why")
            assert argv[:4] == ["py", "-m", "sim", "-q"]
            args = cli.build_parser().parse_args(argv[3:])
            assert args.command == ("record" if record else "view")
            assert args.verbosity == -1
            assert args.rerun == "save"
            assert args.rerun_target == str(tmp_path / ("run.rrd" if k == 1 else "run-2.rrd"))
    assert _verbosity_argv(0) == [] and _verbosity_argv(1) == ["-v"]


# ---- exit statuses ----------------------------------------------------------------------------


def _fail_with(monkeypatch: pytest.MonkeyPatch, exc: BaseException) -> None:
    def boom(args: Any) -> int:
        raise exc

    monkeypatch.setattr(cli, "_cmd_run", boom)


@pytest.mark.parametrize("exc", [RuntimeError("a bug"), ValueError("a bare ValueError"),
                                 KeyError("k"), OSError("no file named")])  # fmt: skip
def test_internal_error_is_exit_1_with_its_traceback(
    exc: Exception, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _fail_with(monkeypatch, exc)
    assert cli.main(["run", CASE1, "--log-dir", "D"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and type(exc).__name__ in err, err
    assert "boom" in err  # where it was raised


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_bad_input_is_exit_2_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from fleet_wire.signing import SigningError
    from ground_station.errors import ScenarioError
    from vehicle.errors import VehicleConfigError

    for exc in (
        cli.SimUsageError("--speed: must be a number > 0 (got 0.0)"),
        SigningError("--key-file k: not 64 hex digits"),
        VehicleConfigError("--disturbance sysid", 99, "not a UAV"),
        ScenarioError("s.toml", []),
        FileNotFoundError(2, "No such file or directory", "missing.toml"),
    ):
        _fail_with(monkeypatch, exc)
        assert cli.main(["run", CASE1, "--log-dir", "D"]) == 2, exc
        _one_error_line(capsys.readouterr().err)
    _fail_with(monkeypatch, SimRunError("world exited with status 1 before it was ready"))
    assert cli.main(["run", CASE1, "--log-dir", "D"]) == 1  # a failed run, not a bug
    assert "world exited" in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["view", "--plan", "p.json", "--rerun", "save"], "--rerun save"),
        (["view", "--plan", "p.json", "--rerun", "off", "--rerun-target", "x"], "--rerun-target"),
        (["record", "--out", "x.mcap", "--rerun", "spawn", "--rerun-target", "x"], "-target"),
        (["run", CASE1, "--log-dir", "D", "--rerun", "off", "--rerun-target", "x"], "-target"),
        (["run", CASE1, "--log-dir", "D", "--rerun", "sometimes"], "--rerun"),
        (["run", CASE1, "--log-dir", "D", "--in-process", "--key-file", "k"], "--key-file"),
        (["world", "--listen", "nonsense"], "--listen"),
    ],
)
def test_real_bad_input_is_exit_2_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    try:
        status = cli.main(argv)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    assert status == 2
    assert needle in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "D").exists()


def test_every_sim_error_class_derives_from_the_root() -> None:
    import inspect

    import sim.run.inprocess

    assert sim.run.inprocess.SimError is SimError  # the launcher's old import still works
    import pkgutil

    import sim

    found = []
    for info in pkgutil.walk_packages(sim.__path__, "sim."):  # sub-packages too
        if info.name.endswith("__main__"):
            continue  # the same main as sim.cli
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, BaseException)
                    and obj.__module__ == module.__name__):  # fmt: skip
                found.append(name)
                assert issubclass(obj, SimError), f"{info.name}.{name}"
    assert len(found) >= 10, found
    assert issubclass(SimInputError, ValueError) and SimRunError.exit_status == 1


# ---- --version, entry points ---------------------------------------------------------------


def _scripts() -> dict[str, str]:
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    return dict(doc["project"]["scripts"])


def test_version_of_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    name, expected = doc["project"]["name"], version(doc["project"]["name"])
    assert expected == doc["project"]["version"]
    scripts = _scripts()
    assert set(scripts) == {"cdf-sim", "cdf-gs", "cdf-vehicle"}
    for target in scripts.values():
        module, _, attr = target.partition(":")
        main = getattr(importlib.import_module(module), attr)
        with pytest.raises(SystemExit) as exc:
            main(["--version"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert f"({name} {expected})" in out, (target, out)


def test_python_dash_m_still_runs_the_same_main() -> None:
    import ground_station.cli
    import sim.__main__
    import vehicle.__main__

    assert sim.__main__.main is cli.main and sim.__main__.build_parser is cli.build_parser
    assert _scripts()["cdf-gs"] == "ground_station.cli:main" and callable(ground_station.cli.main)
    assert _scripts()["cdf-vehicle"] == "vehicle.__main__:main" and callable(vehicle.__main__.main)


# ---- -v / -q ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "shown"),
    [
        (["run", CASE1, "--log-dir", "D"], {"info", "warning", "error"}),
        (["-q", "run", CASE1, "--log-dir", "D"], {"warning", "error"}),
        (["run", CASE1, "--log-dir", "D", "-q"], {"warning", "error"}),
        (["run", "--quiet", CASE1, "--log-dir", "D"], {"warning", "error"}),
        (["-v", "run", CASE1, "--log-dir", "D"], ALL),
        (["-q", "run", CASE1, "--log-dir", "D", "--verbose"], ALL),
    ],
)
def test_verbosity(argv: list[str], shown: set[str], monkeypatch: pytest.MonkeyPatch,
                   capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    seen: list[int] = []

    def chatty(args: Any) -> int:
        seen.append(args.verbosity)  # what the launcher passes on to its children
        log = logging.getLogger("sim.run.launcher")
        log.debug("debug message")
        log.info("info message")
        log.warning("warning message")
        log.error("error message")
        print('{"record_counts": {}}')  # a machine-read line: stdout, whatever the level
        return 0

    monkeypatch.setattr(cli, "_cmd_run", chatty)
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert out == '{"record_counts": {}}\n'
    printed = {w for w in ("debug", "info", "warning", "error") if f"{w} message" in err}
    assert printed == shown, err
    assert "warning: warning message" in err and "error: error message" in err
    if "info" in shown:
        assert "\ninfo message" in "\n" + err  # INFO lines are the message alone
    assert seen == [1 if "debug" in shown else -1 if "info" not in shown else 0]


def test_dash_v_and_dash_q_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse("-v", "-q", "run", CASE1, "--log-dir", "D")
    assert exc.value.code == 2
    assert "not allowed with" in _one_error_line(capsys.readouterr().err)


@pytest.fixture(autouse=True)
def _restore_logging() -> Any:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
