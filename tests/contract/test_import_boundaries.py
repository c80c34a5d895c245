"""Import boundaries between the packages, checked statically (ast) and at run time.

Static checks parse every .py under the four packages with `ast` and see every import
statement in the file: module level, inside functions (lazy imports) and under
`if TYPE_CHECKING:` alike; relative imports are resolved against the file's package, and
`from pkg import name` counts as importing `pkg.name` when `name` is a submodule (else `pkg`).

- No import cycle among the project's modules (strongly connected components of the graph).
- `fleet_wire` (the wire contract) imports none of the other three packages.
- Neither side (`ground_station`, `vehicle`) imports the other, nor the `sim` tooling.
- `sim`'s sub-packages import only downwards, in the order of `SIM_LAYERS` (the order the
  `sim` package's docstring documents).
- `pymavlink` is imported directly only in `fleet_wire` (and `PYMAVLINK_ALLOWED`): everyone
  else takes the dialect and the codec from `fleet_wire.mavlink`, so both sides agree on it.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

pytestmark = pytest.mark.contract

ROOT = Path(__file__).resolve().parents[2]
STDLIB = set(sys.stdlib_module_names)
PACKAGES = ("fleet_wire", "ground_station", "vehicle", "sim")

# Modules outside `fleet_wire` allowed to import `pymavlink` directly, each with its reason.
# Empty today: the one former importer (`sim.view.pipeline`, for the dialect's message ids and
# enums) takes the same module object from `fleet_wire.mavlink.mav`. Add a module here only
# for a real MAVLink adapter that needs pymavlink beyond what `fleet_wire.mavlink` exports.
PYMAVLINK_ALLOWED: dict[str, str] = {}

SIM_LAYERS: tuple[tuple[str, ...], ...] = (
    ("sim.__main__",),
    ("sim.cli",),
    ("sim.fuzz", "sim.reliability"),
    ("sim.bench", "sim.bench_flight", "sim.bridge"),
    ("sim.run",),
    ("sim.record",),
    ("sim.view",),
    ("sim.world",),
    ("sim.bus",),
    ("sim", "sim.errors"),
)
"""`sim`'s units (a sub-package or a top-level module) from the top down: a module may import
from its own unit and from the units of later layers only (never upwards, never sideways)."""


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


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def _project_modules() -> dict[str, Path]:
    return {_module_name(f): f for package in PACKAGES for f in _files(package)}


def _imported_modules(path: Path, modules: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """(module, line) for every import in `path`, absolute dotted names, any module (not
    only the project's); relative imports resolved; `from a import b` yields `a.b` when
    `a.b` is a project module, else `a`."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level - 1 > 0:
                    base_parts = base_parts[: -(node.level - 1)]
                base = ".".join(p for p in [*base_parts, node.module or ""] if p)
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield (sub if sub in modules else base), node.lineno


@cache
def _graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (itself excluded)."""
    modules = _project_modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        for target, _ in _imported_modules(path, modules):
            # `import a.b.c` names a.b.c; the closest project module it names is the edge
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != mod:
                graph[mod].add(target)
    return graph


def strongly_connected_components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative); every component, singletons included, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for succ in successors:
                if succ not in index:
                    index[succ] = low[succ] = len(index)
                    stack.append(succ)
                    on_stack.add(succ)
                    work.append((succ, iter(sorted(graph[succ]))))
                    break
                if succ in on_stack:
                    low[node] = min(low[node], index[succ])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component: list[str] = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return sorted(components)


def test_scc_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    cycles = [c for c in strongly_connected_components(graph) if len(c) > 1]
    assert cycles == [["a", "b", "c"]]


@pytest.mark.slow
def test_graph_sees_the_project() -> None:
    graph = _graph()
    assert {
        "fleet_wire.mavlink",
        "ground_station.fleet",
        "vehicle.host",
        "sim.run.launcher",
    } <= set(graph)
    assert "fleet_wire.decoder" in graph["fleet_wire.mavlink"]  # a module-level import
    assert "ground_station.fleet.link" in graph["ground_station.fleet"]  # a lazy import


def test_no_import_cycle() -> None:
    cycles = [c for c in strongly_connected_components(_graph()) if len(c) > 1]
    assert not cycles, "import cycles (modules of each strongly connected component): " + (
        "; ".join(", ".join(c) for c in cycles)
    )


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("ground_station", {"vehicle", "sim"}),
        ("vehicle", {"ground_station", "sim"}),
        ("fleet_wire", {"ground_station", "vehicle", "sim"}),
    ],
)
def test_forbidden_imports(package: str, forbidden: set[str]) -> None:
    bad = {str(f.relative_to(ROOT)): _imports(f) & forbidden for f in _files(package)}
    assert not {k: v for k, v in bad.items() if v}


def test_forbidden_imports_in_graph() -> None:
    # the same rules on the resolved graph (catches relative imports that climb packages)
    forbidden = {
        "ground_station": {"vehicle", "sim"},
        "vehicle": {"ground_station", "sim"},
        "fleet_wire": {"ground_station", "vehicle", "sim"},
    }
    bad = {
        (mod, target)
        for mod, targets in _graph().items()
        for target in targets
        if target.split(".")[0] in forbidden.get(mod.split(".")[0], set())
    }
    assert not bad, sorted(bad)


def _sim_unit(module: str) -> str:
    """The `SIM_LAYERS` unit a sim module belongs to (its sub-package, else itself)."""
    units = [u for layer in SIM_LAYERS for u in layer]
    matches = [u for u in units if module == u or module.startswith(u + ".")]
    assert matches, f"{module} is in no layer of SIM_LAYERS: add it"
    return max(matches, key=len)


def _sim_layer(unit: str) -> int:
    return next(i for i, layer in enumerate(SIM_LAYERS) if unit in layer)


def test_sim_imports_only_downwards() -> None:
    bad = []
    for mod, targets in _graph().items():
        if mod.split(".")[0] != "sim":
            continue
        unit = _sim_unit(mod)
        for target in targets:
            if target.split(".")[0] != "sim":
                continue
            other = _sim_unit(target)
            if other != unit and _sim_layer(other) <= _sim_layer(unit):
                bad.append(f"{mod} -> {target}")
    assert not bad, "sim imports upwards or sideways (see SIM_LAYERS): " + "; ".join(sorted(bad))


def test_sim_layers_name_real_units() -> None:
    modules = _project_modules()
    for layer in SIM_LAYERS:
        for unit in layer:
            assert unit in modules, f"SIM_LAYERS names {unit}, which is not a module"


def test_layer_rule_catches_an_upward_import() -> None:
    # the rule itself, on names: a world module importing the recorder is upwards
    assert _sim_layer(_sim_unit("sim.world.process")) > _sim_layer(_sim_unit("sim.record.x"))
    assert _sim_unit("sim.record.recorder") == "sim.record"


@pytest.mark.slow
def test_pymavlink_only_in_fleet_wire() -> None:
    modules = _project_modules()
    bad = sorted(
        f"{mod}:{line}"
        for mod, path in modules.items()
        if not mod.startswith("fleet_wire") and mod not in PYMAVLINK_ALLOWED
        for target, line in _imported_modules(path, modules)
        if target.split(".")[0] == "pymavlink"
    )
    assert not bad, f"direct pymavlink imports (use fleet_wire.mavlink): {bad}"
    assert set(PYMAVLINK_ALLOWED) <= set(modules), "stale PYMAVLINK_ALLOWED entry"


def test_fleet_wire_only_stdlib_pymavlink_zenoh() -> None:
    # fastcrc: the CRC-16 of the bus decoder (pymavlink's own fast path uses it too)
    allowed = STDLIB | {"fleet_wire", "pymavlink", "zenoh", "fastcrc", "__future__"}
    bad = {str(f.relative_to(ROOT)): _imports(f) - allowed for f in _files("fleet_wire")}
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.slow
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
