"""``loopdoctor commission LOOP.toml [--json FILE] [--out DIR]``: the installation procedure."""

from __future__ import annotations

import argparse
from typing import Any

from loopdoctor.commands._session import add_session_arguments, run_command


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "commission",
        help="install a loop: noise estimate, step test, ramp test, relay experiment, "
        "setpoint step, tuning; find faulty valves",
        description="Run the installation procedure of the paper's Section 2 on the loop "
        "file's plant (noise estimate, step test, ramp test, relay experiment, setpoint "
        "step, tuning) and write the result document.",
    )
    p.add_argument("loop", metavar="LOOP.toml", help="the loop file (docs/LOOPFILE.md)")
    add_session_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    outcome, _ = run_command(args, "commission")
    r = outcome.result
    if not args.quiet:
        print(f"outcome: {r['outcome']} — {r['reason']}")
    return 0
