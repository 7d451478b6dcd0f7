"""The package layers: the library never imports click, and no module imports itself back.

Imports are read from the source (every ``import`` statement, at module level or inside a
function), so a lazy import counts as much as an eager one.
"""

import ast
from pathlib import Path

import pytest
from conftest import ROOT

#: certgrid subpackage -> its folder, in layer order: a module may import its own layer and those before it.
LAYERS = {
    "readers": "readers",
    "fusion": "fusion",
    "writers": "writers",
    "analysis": "analysis",
    "": "api",
    "cli": "cli",
}


def module_name(package: str, path: Path, folder: Path) -> str:
    parts = [p for p in ["certgrid", package] if p] + list(path.relative_to(folder).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(name: str, path: Path) -> set[str]:
    """The certgrid modules (and top-level third-party names) ``path`` imports."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                base = ".".join(up[: len(up) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}  # ``from pkg import module``
    return found


def modules() -> dict[str, set[str]]:
    graph = {}
    for package, folder in LAYERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = module_name(package, path, ROOT / folder)
            graph[name] = imports_of(name, path)
    return graph


GRAPH = modules()


def layer_of(module: str) -> int:
    sub = module.split(".")[1] if module.count(".") else ""
    return list(LAYERS).index(sub if sub in LAYERS else "")


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if not m.startswith("certgrid.cli")))
def test_the_library_does_not_import_click(module):
    assert not {i for i in GRAPH[module] if i == "click" or i.startswith("click.")}


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_go_down_the_layers_only(module):
    upward = {i for i in GRAPH[module] if i in GRAPH and layer_of(i) > layer_of(module)}
    assert not upward, f"{module} imports {sorted(upward)} from a later layer"


def test_no_import_cycle():
    edges = {m: {i for i in deps if i in GRAPH and i != m} for m, deps in GRAPH.items()}
    # a package's __init__ importing its own modules is how packages export: not a cycle by itself
    for m in edges:
        edges[m] = {i for i in edges[m] if not (m.startswith(i + ".") and i in GRAPH)}
    state: dict[str, int] = {}

    def visit(m, trail):
        state[m] = 1
        for i in sorted(edges[m]):
            if state.get(i) == 1:
                raise AssertionError(" -> ".join([*trail, m, i]))
            if not state.get(i):
                visit(i, [*trail, m])
        state[m] = 2

    for m in sorted(edges):
        if not state.get(m):
            visit(m, [])


def test_the_command_line_stays_thin():
    """cli/ parses options and prints: the work is the library's (at most 150 lines a command,
    options and help text included, and 300 of plumbing the commands share)."""
    from certgrid.cli.main import cli

    lines = sum(len(path.read_text().splitlines()) for path in (ROOT / "cli").glob("*.py"))
    budget = 150 * len(cli.list_commands(None)) + 300
    assert lines <= budget, f"cli/ holds {lines} lines, over {budget}"
