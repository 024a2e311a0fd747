"""``loopdoctor serve LOOP.toml [--host 127.0.0.1] [--port 8080] [--speed X] [--db PATH]``.

Serves the operator console (a web page) for one loop: the setup form, live
trends, the active chart, the experiments' results with Acknowledge and Redo,
Abort, Manual/Automatic in supervision, the event log and the report.

The operator's and the viewer's access URLs (with their tokens in the URL
fragment) are printed at start; set ``LOOPDOCTOR_TOKEN`` and
``LOOPDOCTOR_VIEWER_TOKEN`` to choose the tokens.  Binds to 127.0.0.1 unless
``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path
from typing import Any

from loopdoctor.errors import UsageError


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "serve",
        help="the web operator console: setup form, trends, chart, acknowledge, abort",
        description="Run the loop (simulated, paced at --speed × real time, or a real plant) "
        "and serve the operator console. Actions need the operator token printed at start "
        "(or LOOPDOCTOR_TOKEN); the viewer token (LOOPDOCTOR_VIEWER_TOKEN) may only watch.",
    )
    p.add_argument("loop", metavar="LOOP.toml", help="the loop file (docs/LOOPFILE.md)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0: a free one)")
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        help="process time per wall time for a simulated plant (default 1; "
        "an OPC UA plant: its own speed)",
    )
    p.add_argument(
        "--db",
        metavar="PATH",
        help="the first session's file (default loopdoctor-out/NAME/console.db); "
        "later sessions go beside it: console-2.db, console-3.db, ...",
    )
    p.add_argument(
        "--no-supervise",
        action="store_true",
        help="end after the installation instead of supervising the loop",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from loopdoctor.loopfile import OpcUaPlantConfig, load_loopfile
    from loopdoctor.web.console import Conflict, check_db
    from loopdoctor.web.server import bind, is_loopback, make_console, serve_console
    from loopdoctor.web.tokens import Tokens

    loop = load_loopfile(args.loop)
    speed = args.speed
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise UsageError(f"--speed {speed!r}: must be a number > 0")
    if speed is None:
        speed = loop.plant.speed if isinstance(loop.plant, OpcUaPlantConfig) else 1.0
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: must be 0 … 65535")
    db = Path(args.db) if args.db else Path("loopdoctor-out") / Path(args.loop).stem / "console.db"
    try:
        check_db(db)  # an unfinished session there is refused now, not at Start
    except Conflict as exc:
        raise UsageError(str(exc)) from None
    tokens = Tokens.from_env()
    sock = bind(args.host, args.port)
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in str(host) else str(host)
    base = f"http://{shown}:{port}/"
    console = make_console(
        loop, db, speed=speed, supervise=not args.no_supervise, argv=list(sys.argv[1:])
    )
    print(f"loopdoctor console for {args.loop} at {base} (speed {speed:g}×)")
    print(f"  operator: {base}#token={tokens.operator}")
    print(f"  viewer:   {base}#token={tokens.viewer}")
    if not tokens.generated:
        print("  (tokens from LOOPDOCTOR_TOKEN / LOOPDOCTOR_VIEWER_TOKEN)")
    if not is_loopback(str(host)):
        print(
            f"  warning: listening on {host}, reachable from other machines; "
            "the tokens travel unencrypted over plain HTTP",
            file=sys.stderr,
        )
    print(f"  session file: {db}")
    sys.stdout.flush()
    with contextlib.suppress(KeyboardInterrupt):  # uvicorn re-raises Ctrl-C after shutting down
        serve_console(console, tokens, sock)
    print("loopdoctor console stopped")
    return 0
