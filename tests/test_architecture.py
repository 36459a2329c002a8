"""The import graph of the project's packages, read with ``ast``: imports flow one way, as
docs/ARCHITECTURE.md's package table documents, and no module cycle exists inside a package.

Every import counts, module-level and inside functions alike: an import moved into a function
to dodge a cycle is still a cycle of concepts.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cadret", "geometry", "readers", "synth", "model", "index", "evaluation", "service")

# the documented layers (docs/ARCHITECTURE.md, "Packages"): package -> packages it may import.
# `cadret` holds the stdlib helpers every package may use; its CLI reaches the packages' verbs
# through module names (cadret.cli.VERB_MODULES), not imports.
ALLOWED: dict[str, set[str]] = {
    "cadret": set(),
    "geometry": {"cadret"},
    "readers": {"cadret", "geometry"},
    "synth": {"cadret", "geometry", "readers"},
    "model": {"cadret", "geometry", "readers"},
    "index": {"cadret", "geometry", "readers", "model"},
    "evaluation": {"cadret", "geometry", "readers", "model", "index"},
    "service": {"cadret", "geometry", "readers", "synth", "model", "index"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Returns the first-party modules ``path`` imports (absolute and relative)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import sub` names a submodule or a name of pkg: resolved in _graph
            names = [f"{mod}:{a.name}" for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0].split(":")[0] in PACKAGES)
    return out


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {_module_name(p): p for p in files}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for imp in _imports(path):
            mod, _, attr = imp.partition(":")
            imp = f"{mod}.{attr}" if attr and f"{mod}.{attr}" in modules else mod
            # the longest prefix that is a module of ours
            parts = imp.split(".")
            while parts and ".".join(parts) not in modules:
                parts.pop()
            if parts and ".".join(parts) != name:
                targets.add(".".join(parts))
        graph[name] = targets
    return graph


GRAPH = _graph()


def test_the_graph_sees_the_project():
    assert len(GRAPH) > 100
    assert "geometry.box" in GRAPH["geometry"] or any(m.startswith("geometry.") for m in GRAPH["geometry"])
    assert any(t.startswith("geometry") for t in GRAPH["service.query"])


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_flow_one_way(package):
    wrong = sorted(
        f"{mod} -> {target}"
        for mod, targets in GRAPH.items() if mod.split(".")[0] == package
        for target in targets
        if target.split(".")[0] != package and target.split(".")[0] not in ALLOWED[package]
    )
    assert not wrong, f"imports that run up the layers (docs/ARCHITECTURE.md): {wrong}"


def _cycles(nodes: set[str]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), within ``nodes``."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH[v] & nodes:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_no_cycle_inside_a_package(package):
    nodes = {m for m in GRAPH if m.split(".")[0] == package and m != package}
    assert not _cycles(nodes), f"module cycles in {package}/: {_cycles(nodes)}"


def test_no_cycle_between_packages():
    pkg_graph = {p: {t.split(".")[0] for m, ts in GRAPH.items() if m.split(".")[0] == p for t in ts} - {p}
                 for p in PACKAGES}
    # a cycle between packages shows as a pair reachable both ways
    def reach(a: str) -> set[str]:
        seen, todo = set(), [a]
        while todo:
            for b in pkg_graph[todo.pop()]:
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
        return seen

    both = sorted((a, b) for a in PACKAGES for b in reach(a) if a < b and a in reach(b))
    assert not both, f"packages importing each other: {both}"


# cadret/ is the standard-library helpers every package may import, plus one leaf: the HTTP
# client, which applications import without the rest of the project (docs/ARCHITECTURE.md)
CADRET_THIRD_PARTY = {"cadret.client": {"httpx", "numpy", "trimesh"}}


def test_cadret_helpers_import_only_the_standard_library():
    import sys

    wrong = []
    for path in sorted((ROOT / "cadret").rglob("*.py")):
        name = _module_name(path)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                tops = {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level:
                tops = {(node.module or "").split(".")[0]}
            else:
                continue
            allowed = sys.stdlib_module_names | {"__future__", "cadret"} | CADRET_THIRD_PARTY.get(name, set())
            wrong += [f"{name} -> {top}" for top in sorted(tops - allowed)]
    assert not wrong, f"cadret/ imports beyond the standard library (docs/ARCHITECTURE.md): {wrong}"
    assert "cadret.client" not in GRAPH["cadret.cli"]  # the CLI stays light: verbs import the client
