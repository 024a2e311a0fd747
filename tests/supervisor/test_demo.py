"""``loopdoctor demo``: the paper's whole session, every phase in the story and the report.

The demo runs once (about a minute on the simulator); every test here reads that run.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from loopdoctor.cli import main

README = Path(__file__).resolve().parents[2] / "README.md"


@dataclass(frozen=True, slots=True)
class DemoRun:
    """What one ``loopdoctor demo --out OUT`` printed and wrote."""

    out: Path
    story: str


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> DemoRun:
    out = tmp_path_factory.mktemp("demo") / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["demo", "--out", str(out)]) == 0
    return DemoRun(out, printed.getvalue())


def test_demo_tells_the_papers_story(demo: DemoRun) -> None:
    out, story = demo.out, demo.story
    phases = [
        "valve backlash",  # the steps and the ramp find the play of the first valve
        "the faulty valve was replaced",
        "no stiction, no backlash",  # the new valve: no friction
        "Ku = ",  # relay tuning
        "the controller is in automatic",
        "oscillation detected",  # the new valve starts to stick
        "manual at u",
        "the oscillation disappeared in manual",
        "valve stiction: valve maintenance required",
    ]
    position = 0
    for phase in phases:
        found = story.find(phase, position)
        assert found >= 0, f"{phase!r} missing (in order) from the story:\n{story}"
        position = found
    r = json.loads((out / "result.json").read_text())
    assert r["commission"]["outcome"] == "tuned" and r["commission"]["repairs"] == 1
    kinds = [e["kind"] for e in r["monitor"]["events"]]
    assert kinds[:2] == ["oscillation", "diagnosis"]
    assert r["monitor"]["events"][1]["cause"] == "valve_stiction"
    html = (out / "report.html").read_text()
    for title in ("step", "ramp", "relay", "manual"):
        assert title in html.lower()
    assert html.count("<img") >= 8


def readme_story() -> list[str]:
    """The lines of the README's printed story (the first code block of its demo section)."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## The paper's session") :]
    block = re.search(r"```\n(.*?)```", section, re.DOTALL)
    assert block, "the README's demo section has no code block"
    return block.group(1).splitlines()


def test_the_readme_prints_the_story_the_demo_prints(demo: DemoRun) -> None:
    printed = demo.story.replace(str(demo.out), "demo-out").splitlines()
    assert readme_story() == printed
