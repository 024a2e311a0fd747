"""The monitor is pure: detectors and assessment as functions of arrays.

No module of ``loopdoctor.monitor`` imports the plant, the store, the runtime,
the historian's I/O, Dask or pyarrow, and none writes a file.
"""

from __future__ import annotations

import ast
from pathlib import Path

import loopdoctor.monitor

ROOT = Path(loopdoctor.monitor.__file__).parent

FORBIDDEN_MODULES = (
    "loopdoctor.plant",
    "loopdoctor.store",
    "loopdoctor.runtime",
    "loopdoctor.historian",
    "loopdoctor.supervisor",
    "loopdoctor.web",
    "loopdoctor.report",
    "loopdoctor.commands",
    "loopdoctor.cli",
    "asyncio",
    "asyncua",
    "dask",
    "distributed",
    "pandas",
    "pyarrow",
    "sqlite3",
)
#: Calls that write files (method or function names).
WRITERS = {
    "open",
    "write_text",
    "write_bytes",
    "to_csv",
    "to_parquet",
    "write_table",
    "savefig",
    "dump",
}


def offences(path: Path) -> list[str]:
    """Forbidden imports and file-writing calls in ``path``, as ``"line: what"``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[str] = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for name in names:
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN_MODULES):
                out.append(f"{getattr(node, 'lineno', 0)}: imports {name}")
        if isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called in WRITERS:
                out.append(f"{node.lineno}: calls {called}")
    return out


def test_the_checker_sees_imports_and_writes(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text(
        "import numpy as np\nimport pyarrow.parquet as pq\n"
        "def g(p):\n    from loopdoctor.store import x\n    p.write_text('a')\n    np.mean(p)\n",
        encoding="utf-8",
    )
    assert offences(f) == [
        "2: imports pyarrow.parquet",
        "4: imports loopdoctor.store",
        "5: calls write_text",
    ]


def test_monitor_modules_import_no_io_and_write_no_file() -> None:
    files = sorted(ROOT.rglob("*.py"))
    assert len(files) >= 5
    found = {p.name: offences(p) for p in files}
    assert {k: v for k, v in found.items() if v} == {}
