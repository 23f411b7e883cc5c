"""The layout holds: no import cycles, the core stands alone, the docs' package table matches
the tree, no module re-exports through ``__getattr__``, and ``--help`` stays light."""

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


def test_architecture_table_matches_the_tree() -> None:
    text = (REPO / "docs" / "architecture.md").read_text("utf-8")
    listed = set(
        re.findall(r"^\| `((?:controller|backend|sessions)(?:/[a-z_]+)*)/` \|", text, re.M)
    )
    packages = {
        str(p.parent.relative_to(REPO))
        for top in PACKAGES
        for p in (REPO / top).rglob("__init__.py")
        if "migrations" not in p.parts
    }
    assert listed == packages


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
