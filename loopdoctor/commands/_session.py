"""What ``commission``, ``supervise`` and ``demo`` share: options, output files, errors."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopdoctor.errors import StoreError, UsageError
from loopdoctor.loopfile import LoopFile, load_loopfile

if TYPE_CHECKING:  # the runtime (numpy, scipy, the charts) loads when a run starts
    from loopdoctor.runtime.session import SessionOutcome

__all__ = ["add_session_arguments", "run_command"]


def add_session_arguments(p: argparse.ArgumentParser, *, default_out: str | None = None) -> None:
    p.add_argument(
        "--json", metavar="FILE", help="write the result document (docs/LOOPFILE.md) here"
    )
    shown = default_out or "loopdoctor-out/NAME, NAME the loop file's name"
    p.add_argument(
        "--out",
        metavar="DIR",
        default=default_out,
        help=f"output directory: session.db, result.json, the report (default: {shown})",
    )
    p.add_argument("--db", metavar="PATH", help="the session file (default: OUT/session.db)")
    p.add_argument(
        "--resume", action="store_true", help="resume an interrupted session (kill -9, crash)"
    )
    p.add_argument("--quiet", action="store_true", help="no story, no progress bar")
    p.add_argument(
        "--no-report", action="store_true", help="do not write the HTML report at the end"
    )


def _paths(args: argparse.Namespace, loop_path: str) -> tuple[Path, Path]:
    out = Path(args.out) if args.out else Path("loopdoctor-out") / Path(loop_path).stem
    db = Path(args.db) if args.db else out / "session.db"
    return out, db


def _prepare_db(db: Path, resume: bool) -> None:
    """A finished session at the path is replaced; an unfinished one needs --resume."""
    if resume:
        if not db.exists():
            raise UsageError(f"--resume: no session file {db} to resume")
        return
    if not db.exists():
        return
    from loopdoctor.store import SessionStore
    from loopdoctor.store.files import remove_session_files

    try:
        with SessionStore.open(db, readonly=True) as store:
            info = store.info()
    except StoreError:
        raise UsageError(
            f"--db {db}: exists and is not a readable loopdoctor session; remove it or "
            "choose another --db/--out"
        ) from None
    if not info.finished:
        raise UsageError(
            f"--db {db}: an unfinished session is there; continue it with --resume, or remove it"
        )
    remove_session_files(db)


def run_command(
    args: argparse.Namespace,
    command: str,
    *,
    loop: LoopFile | None = None,
    loop_path: str | None = None,
    supervise: bool = False,
    duration: float | None = None,
    **extra: Any,
) -> tuple[SessionOutcome, Path]:
    """Load, run, write result.json (+ --json) and the report; the outcome."""
    from loopdoctor.runtime.session import SessionOptions, run_session

    path = loop_path or args.loop
    if loop is None:
        loop = load_loopfile(path)
    out, db = _paths(args, path)
    _prepare_db(db, args.resume)
    options = SessionOptions(
        command=command,
        supervise=supervise,
        duration=duration,
        db=db,
        resume=args.resume,
        argv=list(sys.argv[1:]),
        story=None if args.quiet else sys.stdout,
        progress=not args.quiet and sys.stderr.isatty(),
        **extra,
    )
    outcome = run_session(loop, options)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(outcome.result, indent=2, allow_nan=False, default=str)
    (out / "result.json").write_text(text + "\n")
    if args.json:
        try:
            Path(args.json).write_text(text + "\n")
        except OSError as exc:
            raise UsageError(f"--json {args.json!r}: cannot write ({exc.strerror})") from None
    if not args.no_report:
        from loopdoctor.report import build_report

        report = build_report(db, out)
        if not args.quiet:
            print(f"report: {report.html_path}")
    return outcome, out
