"""Import boundaries between the packages, checked statically (ast) and at run time."""

from __future__ import annotations

import ast
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

pytestmark = pytest.mark.contract

ROOT = Path(__file__).resolve().parents[2]
STDLIB = set(sys.stdlib_module_names)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


def _files(package: str) -> list[Path]:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no python files in {package}"
    return files


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("ground_station", {"vehicle"}),
        ("vehicle", {"ground_station", "sim"}),
        ("fleet_wire", {"ground_station", "vehicle", "sim"}),
    ],
)
def test_forbidden_imports(package: str, forbidden: set[str]) -> None:
    bad = {str(f.relative_to(ROOT)): _imports(f) & forbidden for f in _files(package)}
    assert not {k: v for k, v in bad.items() if v}


def test_fleet_wire_only_stdlib_pymavlink_zenoh() -> None:
    # fastcrc: the CRC-16 of the bus decoder (pymavlink's own fast path uses it too)
    allowed = STDLIB | {"fleet_wire", "pymavlink", "zenoh", "fastcrc", "__future__"}
    bad = {str(f.relative_to(ROOT)): _imports(f) - allowed for f in _files("fleet_wire")}
    assert not {k: v for k, v in bad.items() if v}


def test_planner_import_does_not_load_vehicle() -> None:
    code = (
        "import sys, ground_station.planner.astar; "
        "print(sorted(m for m in sys.modules if m == 'vehicle' or m.startswith('vehicle.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
    assert sysconfig.get_paths()  # interpreter sanity
