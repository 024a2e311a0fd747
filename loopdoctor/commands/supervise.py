"""``loopdoctor supervise LOOP.toml --duration 6h [--json FILE] [--out DIR]``."""

from __future__ import annotations

import argparse
from typing import Any

from loopdoctor.commands._common import parse_duration
from loopdoctor.commands._session import add_session_arguments, run_command


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "supervise",
        help="install a loop, then supervise it in automatic and diagnose oscillations",
        description="Installation, then supervision for the given process time with the loop "
        'file\'s events; the result document with "monitor".',
    )
    p.add_argument("loop", metavar="LOOP.toml", help="the loop file (docs/LOOPFILE.md)")
    p.add_argument(
        "--duration", required=True, help="supervision time after installation: 6h, 90m, 3600"
    )
    add_session_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    duration = parse_duration(args.duration)
    outcome, _ = run_command(args, "supervise", supervise=True, duration=duration)
    r = outcome.result
    if not args.quiet:
        c = r["commission"]
        events = (r["monitor"] or {}).get("events", [])
        print(f"outcome: {c['outcome']} — {c['reason']}; {len(events)} monitor events")
    return 0
