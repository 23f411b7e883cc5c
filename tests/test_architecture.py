"""The layout holds: the packages stand in one order of layers (an import, at any depth of a
module, goes only down), no import cycles, the core stands alone, the docs' package table
matches the tree and names every module, no module re-exports through ``__getattr__``, and
``--help`` stays light."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

from tests.paths import REPO

PACKAGES = ("controller", "backend", "sessions")


def _modules() -> dict[str, Path]:
    found = {}
    for top in PACKAGES:
        for path in (REPO / top).rglob("*.py"):
            if "migrations" in path.parts:
                continue
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_time_targets(tree: ast.Module, name: str, modules: dict[str, Path]) -> set[str]:
    """Modules imported when ``name`` is imported (module level, TYPE_CHECKING aside)."""
    targets: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If):
                if not _is_type_checking(node):
                    visit(node.body)
                    visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
            elif isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets.add(node.module)
                # ``from pkg import submodule``
                targets.update(
                    f"{node.module}.{a.name}"
                    for a in node.names
                    if f"{node.module}.{a.name}" in modules
                )

    visit(tree.body)
    resolved = set()
    for target in targets:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            resolved.add(target)
    return resolved


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text("utf-8"))
        deps = _import_time_targets(tree, name, modules)
        # importing a.b.c imports its parent packages too
        graph[name] = {d for d in deps if not name.startswith(d + ".")}
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return [*stack[stack.index(dep) :], dep]
            if dep not in state and (cycle := dfs(dep)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := dfs(node)):
            return cycle
    return None


def test_no_import_cycles() -> None:
    assert _find_cycle(_graph()) is None


def test_cycle_finder_finds_a_cycle() -> None:
    # the check itself can fail: a two-module loop is reported
    assert _find_cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]


def test_the_core_imports_neither_backend_nor_sessions() -> None:
    for path in (REPO / "controller").rglob("*.py"):
        tree = ast.parse(path.read_text("utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert n.split(".")[0] not in ("backend", "sessions"), f"{path}: imports {n}"


def test_no_module_getattr() -> None:
    for name, path in _modules().items():
        tree = ast.parse(path.read_text("utf-8"))
        assert not any(
            isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body
        ), f"{name} defines a module __getattr__"


LAYERS: tuple[tuple[str, ...], ...] = (
    ("controller.errors",),
    ("controller.types", "controller.validation", "controller.registry"),
    ("controller.model",),
    ("controller.system",),
    ("controller.phase", "controller.estimation"),
    ("controller.control",),
    ("controller.runtime",),
    ("controller.hardware",),
    ("controller.sim", "controller.analysis"),
    ("controller.bench",),
    ("controller.cli",),
    ("controller.__main__",),
    ("sessions",),
    ("backend",),
)
"""The order of the packages, lowest first: a module imports only from its own package, from
lower layers, or from the package root ``controller`` (its version). The names of one layer
are independent of each other. docs/architecture.md lists the same order."""


def _layer_of(name: str) -> tuple[int, str] | None:
    """(layer index, layer entry) of module ``name``; None outside the table."""
    for index, layer in enumerate(LAYERS):
        for entry in layer:
            if name == entry or name.startswith(entry + "."):
                return index, entry
    return None


def _all_imports(tree: ast.Module, name: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, module) of every import in the module, at any depth: in functions, in
    ``TYPE_CHECKING`` blocks, relative ones resolved."""
    package = name if is_package else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join([*parts, *([base] if base else [])])
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return found


def _layer_violations(modules: dict[str, Path]) -> list[str]:
    bad = []
    for name, path in sorted(modules.items()):
        if name == "controller":
            continue  # the root package: its version, no imports
        own = _layer_of(name)
        assert own is not None, f"{name}: in no layer of LAYERS"
        tree = ast.parse(path.read_text("utf-8"))
        for line, target in _all_imports(tree, name, path.name == "__init__.py"):
            there = _layer_of(target)
            if there is None or there[1] == own[1]:
                continue  # a third-party module, the root package, or its own package
            if there[0] >= own[0]:  # up, or sideways within a layer
                bad.append(f"{name}:{line}: {own[1]} imports {there[1]}")
    return sorted(set(bad))


def test_packages_import_only_lower_layers() -> None:
    assert _layer_violations(_modules()) == []


def test_layer_check_sees_an_import_inside_a_function(tmp_path: Path) -> None:
    # the check itself can fail: the model reaching up into the simulator, in a function
    module = tmp_path / "up.py"
    module.write_text("def f():\n    from controller.sim.simulator import Simulator\n")
    assert _layer_violations({"controller.model.up": module}) != []


def test_the_docs_list_the_layers_in_order() -> None:
    text = (REPO / "docs" / "architecture.md").read_text("utf-8")
    section = text.split("\n## Layers\n", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\d+\. (.*)$", section, re.M)
    listed = [
        tuple(p.replace("/", ".") for p in re.findall(r"`([a-z_/]+)`", row.partition(":")[0]))
        for row in rows
    ]
    assert listed == list(LAYERS)


def _package_rows() -> dict[str, str]:
    """The package table of docs/architecture.md: package folder → its modules cell."""
    text = (REPO / "docs" / "architecture.md").read_text("utf-8")
    return dict(
        re.findall(
            r"^\| `((?:controller|backend|sessions)(?:/[a-z_]+)*)/` \|.*\|([^|\n]*)\|$", text, re.M
        )
    )


def test_architecture_table_matches_the_tree() -> None:
    packages = {
        str(p.parent.relative_to(REPO))
        for top in PACKAGES
        for p in (REPO / top).rglob("__init__.py")
        if "migrations" not in p.parts
    }
    assert set(_package_rows()) == packages


def test_architecture_table_names_every_module() -> None:
    for package, cell in _package_rows().items():
        named = set(re.findall(r"`([a-z_0-9]+)`", cell))
        modules = {p.stem for p in (REPO / package).glob("*.py") if p.name != "__init__.py"}
        assert named == modules, f"{package}/: docs/architecture.md names {sorted(named)}"


HELP_PROBE = """
import sys
from backend.cli import build_app
from typer.main import get_command
from typer.testing import CliRunner

def walk(command, path):
    yield path
    for name, sub in getattr(command, "commands", {}).items():
        yield from walk(sub, [*path, name])

app = build_app()
# pydantic: Typer (0.29) imported it for the parent groups' --help flags (controller.cli._app)
heavy = ("numpy", "numba", "scipy", "fastapi", "sqlalchemy", "viser", "matplotlib", "can", "pydantic")
paths = list(walk(get_command(app), []))
for path in paths:
    result = CliRunner().invoke(app, [*path, "--help"])
    assert result.exit_code == 0, (path, result.output)
    loaded = [m for m in heavy if m in sys.modules]
    if loaded:  # the first command whose help imported them is the culprit
        print("exotutor", *path, "--help imports", ",".join(loaded))
        break
else:
    print(len(paths), "commands")
"""


def test_no_help_imports_a_heavy_module() -> None:
    # `exotutor --help` and every command's and group's --help, in one process, in the
    # order of the tree: each command imports its numerical and web code when it runs.
    out = subprocess.run(
        [sys.executable, "-c", HELP_PROBE], cwd=REPO, capture_output=True, text=True, check=True
    )
    count, _, tail = out.stdout.strip().partition(" ")
    assert tail == "commands", out.stdout
    assert int(count) > 30  # the walk reached the whole tree, groups' commands included
