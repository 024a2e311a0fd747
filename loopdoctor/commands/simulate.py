"""``loopdoctor simulate LOOP.toml --duration S [--manual U | --pid K,Ti,Td,b] --csv OUT``."""

from __future__ import annotations

import argparse
from typing import Any

from loopdoctor.commands._common import parse_duration, parse_pid
from loopdoctor.errors import UsageError
from loopdoctor.loopfile import load_loopfile


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "simulate",
        help="what-if simulation of a loop file (manual or a fixed PID)",
        description="Simulate the loop file's plant from its operating point and write "
        "t, y, u, r and the valve position as CSV.",
    )
    p.add_argument("loop", metavar="LOOP.toml", help="the loop file (docs/LOOPFILE.md)")
    p.add_argument("--duration", required=True, help="process time: 3600, 90m, 6h, ...")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--manual", type=float, metavar="U", help="constant control signal, %%")
    group.add_argument("--pid", metavar="K,Ti,Td,b", help="a PID in automatic from t = 0")
    p.add_argument("--setpoint", type=float, help="the PID's setpoint (default: y at the start)")
    p.add_argument("--csv", required=True, metavar="OUT", help="output CSV file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from loopdoctor.runtime.simulate import simulate

    duration = parse_duration(args.duration)
    pid = parse_pid(args.pid) if args.pid else None
    loop = load_loopfile(args.loop)
    result = simulate(loop, duration, manual=args.manual, pid=pid, setpoint=args.setpoint)
    try:
        result.write_csv(args.csv)
    except OSError as exc:
        raise UsageError(f"--csv {args.csv!r}: cannot write ({exc.strerror})") from None
    print(f"wrote {len(result.t)} samples to {args.csv}")
    return 0
