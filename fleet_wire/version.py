"""The version of the installed distribution, for every command's `--version`."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

DISTRIBUTION = "cdflight"
"""The distribution name of pyproject.toml's [project] (what pip installs)."""


def distribution_version() -> str:
    """The installed version of DISTRIBUTION, or "unknown" when it is not installed."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown"


def version_text(prog: str) -> str:
    """The `--version` line of command `prog`: `<prog> (cdflight <version>)`."""
    return f"{prog} ({DISTRIBUTION} {distribution_version()})"
