"""The README and the ``--help`` texts tell the truth about the command line.

``python -m tests.test_docs`` prints the README's command table as the parsers
define it (paste it into the README when a command or a flag changes).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from loopdoctor.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
TEXT_FILES = ("README.md", "docs", "loopdoctor", "tests", "benchmarks")


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:  # type: ignore[type-arg]
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _help(action: argparse.Action) -> str:
    text = action.help or ""
    if "%" in text:
        text = text % {**vars(action), "default": action.default}
    return text.replace("|", "\\|")


def _spelling(action: argparse.Action) -> str:
    if not action.option_strings:
        name = action.metavar or action.dest
        return f"[{name}]" if action.nargs == "?" else str(name)
    flag = max(action.option_strings, key=len)
    if action.nargs == 0:
        return flag
    metavar = action.metavar or action.dest.upper()
    return f"{flag} {metavar}"


def command_flags() -> dict[str, list[str]]:
    """Every subcommand with the spellings of its arguments and flags (``--help`` left out)."""
    sub = _subparsers(build_parser())
    return {
        name: [_spelling(a) for a in p._actions if not isinstance(a, argparse._HelpAction)]
        for name, p in sub.choices.items()
    }


def command_table() -> str:
    """The README's table of commands: one row per command, then one per argument or flag."""
    parser = build_parser()
    sub = _subparsers(parser)
    summary = {a.dest: a.help or "" for a in sub._choices_actions}
    rows = ["| command | argument or flag | what it does |", "|---|---|---|"]
    rows.append("| `loopdoctor` | `--version` | print the version |")
    for name, p in sub.choices.items():
        rows.append(f"| `loopdoctor {name}` | | {summary[name]} |")
        for a in p._actions:
            if not isinstance(a, argparse._HelpAction):
                rows.append(f"| | `{_spelling(a)}` | {_help(a)} |")
    return "\n".join(rows) + "\n"


def readme_table() -> dict[str, list[str]]:
    """The README's command table read back: each command with the flags of its rows."""
    text = README.read_text(encoding="utf-8")
    out: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        m = re.match(r"^\| `loopdoctor(?: (\S+))?` \|", line)
        if m:
            current = m.group(1) or ""
            out.setdefault(current, [])
            continue
        m = re.match(r"^\| \| `([^`]+)` \|", line)
        if m and current is not None:
            out[current].append(m.group(1))
        elif not line.startswith("|"):
            current = None
    return out


def test_every_command_and_flag_is_in_the_readme_table() -> None:
    flags = command_flags()
    assert len(flags) >= 10
    table = readme_table()
    assert {k: v for k, v in table.items() if k} == flags


def test_the_table_reader_sees_a_missing_flag() -> None:
    flags = command_flags()
    name = next(iter(flags))
    assert flags[name], name
    assert command_table().count(f"| `loopdoctor {name}` |") == 1
    table = readme_table()
    table[name] = table[name][:-1]
    assert {k: v for k, v in table.items() if k} != flags


def test_the_readme_starts_with_make_demo_and_make_test() -> None:
    text = README.read_text(encoding="utf-8")
    block = re.search(r"```\n(.*?)```", text, re.DOTALL)
    assert block and text.index("```") < text.index("## ")
    commands = [line.split("#")[0].strip() for line in block.group(1).splitlines()]
    assert commands == ["make demo", "make test"]


RST = re.compile(r"``|:(?:class|func|meth|mod|data|attr|ref|doc):`|^[ \t]*::[ \t]*$", re.MULTILINE)


def test_no_restructured_text_in_any_help() -> None:
    parser = build_parser()
    texts = {"loopdoctor": parser.format_help()}
    texts.update({name: p.format_help() for name, p in _subparsers(parser).choices.items()})
    assert {name: RST.findall(t) for name, t in texts.items() if RST.search(t)} == {}


def test_the_rst_check_sees_double_backquotes_and_roles() -> None:
    assert RST.findall("a ``b`` :class:`C` and\n  ::\n") == ["``", "``", ":class:`", "  ::"]
    assert RST.findall("plain text: a -- b, `x`") == []


def test_demo_help_states_the_true_default_of_out() -> None:
    demo = _subparsers(build_parser()).choices["demo"]
    out = next(a for a in demo._actions if "--out" in a.option_strings)
    text = " ".join(demo.format_help().split())
    assert f"(default: {out.default})" in text


@pytest.mark.parametrize("pattern", [r"issue\s+#?[0-9]", r"\.\./shared|/work/shared"])
def test_no_text_refers_to_issues_or_outside_the_repository(pattern: str) -> None:
    found = []
    for top in TEXT_FILES:
        root = REPO / top
        files = [root] if root.is_file() else sorted(root.rglob("*"))
        for f in files:
            if f.suffix not in {".py", ".md", ".toml", ".html", ".js", ".css", ".txt"}:
                continue
            if "node_modules" in f.parts or "vendor" in f.parts or f == Path(__file__):
                continue
            for k, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
                if re.search(pattern, line, re.IGNORECASE):
                    found.append(f"{f.relative_to(REPO)}:{k}: {line.strip()}")
    assert found == []


@pytest.mark.parametrize("doc", ["README.md", "docs/ARCHITECTURE.md", "docs/LOOPFILE.md"])
def test_every_path_a_document_names_exists(doc: str) -> None:
    text = (REPO / doc).read_text(encoding="utf-8")
    named = set(re.findall(r"`((?:loopdoctor|tests|benchmarks|examples|docs)/[\w./-]*)`", text))
    assert len(named) > (5 if doc != "docs/LOOPFILE.md" else -1)
    assert sorted(n for n in named if not (REPO / n).exists()) == []


if __name__ == "__main__":
    print(command_table(), end="")
