"""Crash recovery: the live state of an engine as JSON values, and back.

The snapshot holds what the engine owns: the scan count and time, the queued
events, the process counter and every frame (path, body, parameters, locals,
result, active steps with their activation times, and for a process its owner
scope). The chart data (``ctx.data``) belongs to the caller and is not in it.
A snapshot restores only onto a chart of the same name and structure
(``Chart.fingerprint``); floats survive ``json`` exactly, so a restored run
continues with the same trace.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, TypeVar

from loopdoctor.errors import ChartError
from loopdoctor.sfc.context import Event, Frame
from loopdoctor.sfc.model import Body, JSONValue, StepKind, check_json

if TYPE_CHECKING:
    from loopdoctor.sfc.engine import Engine

__all__ = ["FORMAT", "restore", "take"]

#: The snapshot format tag; a snapshot of another format is refused.
FORMAT = "loopdoctor.sfc.snapshot/1"

D = TypeVar("D")


def take(engine: Engine[D]) -> dict[str, Any]:
    """The live state of ``engine`` as a JSON-serialisable dict.

    Raises
    ------
    ChartError
        If a parameter, local variable or result is not a JSON value.
    """
    frames: list[JSONValue] = []
    for f in engine._frames():
        kind = "main" if f is engine._main else ("call" if f.caller is not None else "process")
        steps = f.body.steps
        entry: dict[str, JSONValue] = {
            "path": f.path,
            "body": f.body.name,
            "kind": kind,
            "params": dict(f.ctx.params),
            "locals": dict(f.ctx.locals),
            "result": f.result,
            "active": [[steps[i].name, f.active[i]] for i in sorted(f.active)],
        }
        if f.owner is not None:
            entry["owner"] = f.owner.path
            entry["owner_scope"] = (
                None if f.owner_scope < 0 else f.owner.body.steps[f.owner_scope].name
            )
        check_json(entry, f"snapshot of frame {f.path or 'main'!r}")
        frames.append(entry)
    pending: list[JSONValue] = [[e.name, e.data] for e in engine._pending]
    return {
        "format": FORMAT,
        "chart": engine.chart.name,
        "fingerprint": engine.chart.fingerprint,
        "scans": engine.scans,
        "now": None if math.isnan(engine.now) else engine.now,
        "spawned": engine._spawned,
        "pending": pending,
        "frames": frames,
    }


def _fail(what: str) -> ChartError:
    return ChartError(f"cannot restore snapshot: {what}")


def restore(engine: Engine[D], snap: Mapping[str, Any]) -> None:
    """Replace the live state of ``engine`` by ``snap`` (from :func:`take`).

    Raises
    ------
    ChartError
        If the snapshot is of another format, chart or structure, or is inconsistent.
    """
    chart = engine.chart
    if not isinstance(snap, Mapping) or snap.get("format") != FORMAT:
        got = snap.get("format") if isinstance(snap, Mapping) else type(snap).__name__
        raise _fail(f"format {got!r}; expected {FORMAT!r}")
    if snap.get("chart") != chart.name or snap.get("fingerprint") != chart.fingerprint:
        raise _fail(
            f"it is of chart {snap.get('chart')!r} (structure {snap.get('fingerprint')!r});"
            f" this engine runs {chart.name!r} (structure {chart.fingerprint!r})"
        )
    try:
        frames: dict[str, Frame[D]] = {}
        owners: list[tuple[Frame[D], str, str | None]] = []
        processes: list[Frame[D]] = []
        main: Frame[D] | None = None
        for fs in snap["frames"]:
            kind, path = fs["kind"], fs["path"]
            body: Body[D] = chart.main if kind == "main" else chart.procedures[fs["body"]]
            f = Frame(engine, body, path, MappingProxyType(dict(fs["params"])), dict(fs["locals"]))
            f.result = fs["result"]
            for name, since in fs["active"]:
                f.active[body.by_name[name]] = float(since)
            if path in frames:
                raise _fail(f"frame {path!r} appears twice")
            frames[path] = f
            if kind == "main":
                main = f
            elif kind == "call":
                head, _, step = path[:-1].rpartition("/")
                caller = frames[head + "/" if head else ""]
                index = caller.body.by_name[step]
                if caller.body.steps[index].kind is not StepKind.PROCEDURE:
                    raise _fail(f"frame {path!r}: {step!r} is not a procedure step")
                f.caller, f.caller_step = caller, index
                caller.calls[index] = f
            elif kind == "process":
                owners.append((f, fs["owner"], fs["owner_scope"]))
                processes.append(f)
            else:
                raise _fail(f"frame {path!r} has unknown kind {kind!r}")
        for f, owner_path, scope in owners:
            owner = frames[owner_path]
            f.owner = owner
            f.owner_scope = -1 if scope is None else owner.body.by_name[scope]
        if main is None:
            raise _fail("it has no main frame")
        for f in frames.values():
            for i in f.active:
                is_call = f.body.steps[i].kind is StepKind.PROCEDURE
                if is_call != (i in f.calls):
                    raise _fail(f"step {f.path}{f.body.steps[i].name} and its call disagree")
            if set(f.calls) - set(f.active):
                raise _fail(f"frame {f.path!r} has a call from an inactive step")
        pending = [Event(str(name), data) for name, data in snap["pending"]]
        scans, now, spawned = int(snap["scans"]), snap["now"], int(snap["spawned"])
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(f"it is incomplete or inconsistent ({type(exc).__name__}: {exc})") from exc
    counts: dict[str, int] = {}
    for f in frames.values():
        for i in f.active:
            for n in f.body.steps[i].N:
                counts[n] = counts.get(n, 0) + 1
    engine._main = main
    engine._processes = processes
    engine._counts = counts
    engine._pending = pending
    engine._spawned = spawned
    engine.outputs = frozenset(counts)
    engine.scans = scans
    engine.now = math.nan if now is None else float(now)
    engine.events = ()
