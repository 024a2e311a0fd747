"""The supervisor sits above the real-time layer and below runtime, web, store,
commands and report: none of its modules may import those."""

from __future__ import annotations

import ast
from pathlib import Path

import loopdoctor.supervisor

FORBIDDEN = ("runtime", "web", "store", "commands", "report")


def imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` or ``from … import`` of the file names (top level or not)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def offending(names: set[str]) -> list[str]:
    bad = tuple(f"loopdoctor.{layer}" for layer in FORBIDDEN)
    return sorted(n for n in names if n in bad or n.startswith(tuple(b + "." for b in bad)))


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text(
        "import os\nfrom loopdoctor.runtime.scan import ScanSample\n"
        "def g():\n    import loopdoctor.web.console\n",
        encoding="utf-8",
    )
    assert offending(imported_modules(f)) == [
        "loopdoctor.runtime.scan",
        "loopdoctor.runtime.scan.ScanSample",
        "loopdoctor.web.console",
    ]


def test_no_supervisor_module_imports_a_layer_above_it() -> None:
    root = Path(loopdoctor.supervisor.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert len(files) >= 6
    found = {str(f.relative_to(root)): offending(imported_modules(f)) for f in files}
    assert {k: v for k, v in found.items() if v} == {}


def test_every_supervisor_module_is_under_600_lines() -> None:
    root = Path(loopdoctor.supervisor.__file__).parent
    lengths = {f.name: len(f.read_text(encoding="utf-8").splitlines()) for f in root.rglob("*.py")}
    assert {k: n for k, n in lengths.items() if n >= 600} == {}
