"""``loopdoctor demo [--out DIR]``: the paper's Section 4 on the simulator.

The session of ``examples/paper-session.toml``: the step test finds the
backlash valve, which is replaced, and the experiments are repeated; the ramp
test finds no friction, the relay experiment and the setpoint step tune the
loop, and it goes to automatic; an hour later the
new valve starts to stick, the monitor sees the oscillation, the loop is put in
manual, the oscillation disappears, and a repeated ramp test finds the sticky
valve.  The story is printed as it happens; the HTML report has the figures.
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopdoctor.commands._session import add_session_arguments, run_command

if TYPE_CHECKING:
    from loopdoctor.supervisor.data import LoopData

#: What ``demo --help`` says (plain text: the docstring above is reStructuredText).
DESCRIPTION = """\
The paper's Section 4 on the simulator: the session of examples/paper-session.toml.

The step test finds the backlash valve, which is replaced, and the experiments
are repeated; the ramp test finds no friction, the relay experiment and the
setpoint step tune the loop, and it goes to automatic.  An hour later the new
valve starts to stick: the monitor sees the oscillation, the loop is put in
manual, the oscillation disappears, and a repeated ramp test finds the sticky
valve.  The story is printed as it happens; the HTML report has the figures.
"""

#: Supervision after installation: the valve sticks an hour in; this leaves room for the story.
DEMO_SUPERVISION = 4 * 3600.0


def example_path(name: str) -> Path:
    """A loop file shipped with the package (``loopdoctor/examples``)."""
    return Path(str(resources.files("loopdoctor") / "examples" / name))


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "demo",
        help="the paper's whole session on the simulator, with a printed story and a report",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_session_arguments(p, default_out="demo-out")
    p.set_defaults(func=run)


def _story_told(d: LoopData) -> bool:
    """Stop once the oscillation has been diagnosed and acted on."""
    return any(e.get("kind") == "diagnosis" for e in d.monitor_events) and (
        d.rt.mode == "auto" or d.outcome != "tuned"
    )


def run(args: argparse.Namespace) -> int:
    path = example_path("paper-session.toml")
    outcome, out = run_command(
        args,
        "demo",
        loop_path=str(path),
        supervise=True,
        duration=DEMO_SUPERVISION,
        stop_when=_story_told,
    )
    r = outcome.result
    c = r["commission"]
    events = (r["monitor"] or {}).get("events", [])
    causes = [e["cause"] for e in events if e.get("kind") == "diagnosis"]
    if not args.quiet:
        print(
            f"installation: {c['outcome']} after {c['repairs']} valve repair(s); "
            f"diagnosis: {', '.join(causes) or 'none'}; files in {out}"
        )
    return 0
