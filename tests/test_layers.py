"""The package's import structure: no circle, and no import that climbs a layer.

Every module of ``loopdoctor`` is parsed with :mod:`ast` (nothing is imported).
An import counts wherever it stands (module level or inside a function); only
the imports under ``if TYPE_CHECKING:`` are left out, because they never run.

The layers are read from the ``layers`` block of ``docs/ARCHITECTURE.md``: one
layer a line, lowest first.  A module may import from its own layer and the
ones below; packages of one layer must not import one another in a circle.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "loopdoctor"
ARCHITECTURE = REPO / "docs" / "ARCHITECTURE.md"

#: Violations known today, each with the work that removes it.  The coordinator
#: deletes an entry once that work has landed; any violation not listed fails.
KNOWN_VIOLATIONS: dict[str, str] = {}

#: Layers named in the architecture that do not exist yet, with the work that creates them.
KNOWN_MISSING_LAYERS: dict[str, str] = {}


@dataclass(frozen=True, slots=True)
class Import:
    """One import statement's target as seen from ``source``.

    Attributes
    ----------
    source
        The importing module, dotted (``loopdoctor.sfc.engine``).
    target
        The imported module, dotted; for ``from m import name`` the submodule
        ``m.name`` when it is one, else ``m``.
    line
        The line of the statement in the source file.
    """

    source: str
    target: str
    line: int


def module_name(path: Path, root: Path = PACKAGE) -> str:
    """The dotted name of the module in ``path`` (a package is its ``__init__``)."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


def imports_of(path: Path, modules: set[str], root: Path = PACKAGE) -> list[Import]:
    """The run-time imports of ``path`` that name a module in ``modules``.

    Imports inside ``if TYPE_CHECKING:`` are skipped (their ``else`` branch is kept).
    """
    source = module_name(path, root)
    package = source if path.name == "__init__.py" else source.rpartition(".")[0]
    found: list[Import] = []

    def add(target: str, line: int) -> None:
        if target in modules and target != source:
            found.append(Import(source, target, line))

    def walk(nodes: list[ast.stmt] | list[ast.AST]) -> None:
        for node in nodes:
            if isinstance(node, ast.If) and _is_type_checking(node.test):
                walk(list(node.orelse))
                continue
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(alias.name, node.lineno)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                for alias in node.names:
                    full = f"{base}.{alias.name}"
                    add(full if full in modules else base, node.lineno)
            walk(list(ast.iter_child_nodes(node)))

    walk(list(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)).body))
    return found


def import_graph(root: Path = PACKAGE) -> list[Import]:
    """Every run-time import between the modules under ``root``."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    modules = set(files)
    return [imp for path in files.values() for imp in imports_of(path, modules, root)]


def circles(edges: list[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), sorted."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def layers(text: str) -> list[list[str]]:
    """The ``layers`` block of the architecture text: one list of names a line, lowest first."""
    match = re.search(r"^```layers\n(.*?)^```", text, re.MULTILINE | re.DOTALL)
    assert match, "docs/ARCHITECTURE.md has no ```layers block"
    return [
        [name.strip() for name in line.split(",") if name.strip()]
        for line in match.group(1).splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]


def unit(module: str) -> str:
    """The layer unit of a module: its top-level package or module under ``loopdoctor``."""
    parts = module.split(".")
    if len(parts) == 1:
        return "loopdoctor"  # the package root: the lowest of all, imports nothing
    return "cli" if parts[1] == "__main__" else parts[1]


def violations(graph: list[Import], order: list[list[str]]) -> dict[str, str]:
    """Every import that climbs a layer, or whose unit is in no layer, with why."""
    rank = {"loopdoctor": -1}
    for level, names in enumerate(order):
        for name in names:
            rank[name] = level
    found: dict[str, str] = {}
    for imp in graph:
        a, b = unit(imp.source), unit(imp.target)
        key = f"{imp.source} -> {imp.target}"
        if a not in rank or b not in rank:
            found[key] = f"line {imp.line}: {(a if a not in rank else b)!r} is in no layer"
        elif rank[b] > rank[a]:
            found[key] = f"line {imp.line}: {a} (layer {rank[a]}) imports {b} (layer {rank[b]})"
    return found


GRAPH = import_graph()
ORDER = layers(ARCHITECTURE.read_text(encoding="utf-8"))


def test_the_graph_sees_imports_everywhere_but_under_type_checking(tmp_path: Path) -> None:
    root = tmp_path / "loopdoctor"
    (root / "low").mkdir(parents=True)
    (root / "high").mkdir()
    for f in ("__init__.py", "low/__init__.py", "low/a.py", "high/__init__.py", "high/b.py"):
        (root / f).write_text("", encoding="utf-8")
    (root / "low" / "a.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from loopdoctor.high.b import B\n"
        "def f():\n    from ..high import b\n    return b\n",
        encoding="utf-8",
    )
    (root / "high" / "b.py").write_text("from loopdoctor.low import a\n", encoding="utf-8")
    graph = import_graph(root)
    assert sorted((i.source, i.target, i.line) for i in graph) == [
        ("loopdoctor.high.b", "loopdoctor.low.a", 1),
        ("loopdoctor.low.a", "loopdoctor.high.b", 5),
    ]
    assert circles([(i.source, i.target) for i in graph]) == [
        ["loopdoctor.high.b", "loopdoctor.low.a"]
    ]
    assert violations(graph, [["low"], ["high"]]) == {
        "loopdoctor.low.a -> loopdoctor.high.b": "line 5: low (layer 0) imports high (layer 1)"
    }


def test_circles_finds_each_circle_once() -> None:
    edges = [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("e", "d"), ("f", "a")]
    assert circles(edges) == [["a", "b", "c"], ["d", "e"]]
    assert circles([("a", "b"), ("b", "c")]) == []


def test_the_layers_block_names_each_package_once() -> None:
    names = [n for line in ORDER for n in line]
    assert len(names) == len(set(names))
    assert names[:2] == ["errors", "loopfile"] and names[-1] == "cli"
    packages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    on_disk = packages | {p.stem for p in PACKAGE.glob("*.py") if not p.stem.startswith("__")}
    assert on_disk - set(names) == set(), "a package is in no layer of docs/ARCHITECTURE.md"
    missing = set(names) - on_disk - set(KNOWN_MISSING_LAYERS)
    assert missing == set(), "docs/ARCHITECTURE.md names a layer that does not exist"


@pytest.mark.parametrize("layer", sorted(KNOWN_MISSING_LAYERS))
@pytest.mark.xfail(reason="known: the layer is being created", strict=False)
def test_a_known_missing_layer_exists(layer: str) -> None:
    assert (PACKAGE / layer / "__init__.py").exists(), KNOWN_MISSING_LAYERS[layer]


def test_no_import_circle_among_modules() -> None:
    assert len(GRAPH) > 300
    assert circles([(i.source, i.target) for i in GRAPH]) == []


def test_no_import_circle_among_packages() -> None:
    edges = [
        (unit(i.source), unit(i.target))
        for i in GRAPH
        if unit(i.source) != unit(i.target) and f"{i.source} -> {i.target}" not in KNOWN_VIOLATIONS
    ]
    assert circles(edges) == []


def test_no_import_climbs_a_layer_beyond_the_known_ones() -> None:
    found = violations(GRAPH, ORDER)
    assert {k: v for k, v in found.items() if k not in KNOWN_VIOLATIONS} == {}


@pytest.mark.parametrize("edge", sorted(KNOWN_VIOLATIONS))
@pytest.mark.xfail(reason="known layer violation, being removed", strict=False)
def test_a_known_violation_is_gone(edge: str) -> None:
    assert edge not in violations(GRAPH, ORDER), KNOWN_VIOLATIONS[edge]
