"""The scan-cycle interpreter: :class:`Engine` (semantics in ``loopdoctor.sfc``)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Any, Generic, TypeVar

from loopdoctor.errors import ChartError
from loopdoctor.sfc.context import Event, Frame
from loopdoctor.sfc.model import (
    Chart,
    JSONValue,
    StepDef,
    StepKind,
    TransitionDef,
    check_json,
)
from loopdoctor.sfc.record import ActiveStep, FrameState, ScanRecord
from loopdoctor.sfc.snapshot import restore, take

__all__ = ["Engine"]

D = TypeVar("D")

_MACRO = StepKind.MACRO
_PROCEDURE = StepKind.PROCEDURE
_PROCESS = StepKind.PROCESS


class Engine(Generic[D]):
    """Runs one chart, one evolution per :meth:`scan`.

    Parameters
    ----------
    chart
        A built chart (:meth:`ChartBuilder.build`).
    data
        The chart data every condition and action sees as ``ctx.data``.
    max_depth
        The deepest nesting of procedure calls allowed (guards against
        unbounded recursion).

    Examples
    --------
    >>> from loopdoctor.sfc import ChartBuilder, Engine
    >>> b = ChartBuilder[dict[str, float]]("blink")
    >>> b.step("Off", initial=True)
    'Off'
    >>> b.step("On", N="lamp")
    'On'
    >>> b.transition("Off", "On", when=lambda c: c.t("Off") >= 1.0)
    >>> b.transition("On", "Off", when=lambda c: c.t("On") >= 1.0)
    >>> engine = Engine(b.build(), {})
    >>> [engine.scan(t).active for t in (0.0, 0.5, 1.0, 1.5, 2.0)]
    [('Off',), ('Off',), ('On',), ('On',), ('Off',)]
    """

    def __init__(self, chart: Chart[D], data: D, *, max_depth: int = 32) -> None:
        if not isinstance(chart, Chart):
            raise ChartError(f"Engine needs a built Chart, got {type(chart).__name__}")
        self.chart = chart
        self._data = data
        self.max_depth = max_depth
        self.now = math.nan
        self.scans = 0
        self.events: tuple[Event, ...] = ()
        self.outputs: frozenset[str] = frozenset()
        self._pending: list[Event] = []
        self._counts: dict[str, int] = {}
        self._spawned = 0
        self._processes: list[Frame[D]] = []
        self._main: Frame[D] = Frame(self, chart.main, "", MappingProxyType({}), {})
        self._reset_record()

    # ------------------------------------------------------------------ public

    @property
    def data(self) -> D:
        """The chart data, fixed for the engine's life (mutate it; do not replace it)."""
        return self._data

    @property
    def started(self) -> bool:
        """Whether the first scan (activating the initial steps) has run."""
        return self.scans > 0

    def post(self, name: str, data: JSONValue = None) -> None:
        """Queue an external event; the next scan consumes every queued event."""
        if not isinstance(name, str) or not name:
            raise ChartError(f"event name {name!r} must be a non-empty string")
        check_json(data, f"event {name!r} data")
        self._pending.append(Event(name, data))

    def scan(self, now: float) -> ScanRecord:
        """Run one scan at time ``now`` (s, on the injected clock) and return its record.

        Raises
        ------
        ValueError
            If ``now`` is not finite or earlier than the previous scan's time.
        ChartError
            If a procedure call is malformed (arguments, depth) at run time.
        """
        now = float(now)
        if not math.isfinite(now) or (self.scans and now < self.now):
            raise ValueError(f"scan time {now!r} must be finite and >= the last one ({self.now})")
        self.now = now
        if self._pending:
            self.events = tuple(self._pending)
            self._pending.clear()
        elif self.events:
            self.events = ()
        self._reset_record()
        if not self.scans:
            self._start(self._main)
        else:
            self._evolve()
        frames = self._frame_list()
        self._periodic(frames)
        self.outputs = frozenset(self._counts)
        record = self._record(frames)
        self.scans += 1
        return record

    def active(self) -> tuple[str, ...]:
        """Every active step by path, frames in tree order, steps in declaration order."""
        return self._active_paths(self._frame_list())

    @staticmethod
    def _active_paths(frames: list[Frame[D]]) -> tuple[str, ...]:
        out: list[str] = []
        for f in frames:
            path, steps, active = f.path, f.body.steps, f.active
            if len(active) == 1:
                for i in active:
                    out.append(path + steps[i].name)
            else:
                out.extend([path + steps[i].name for i in sorted(active)])
        return tuple(out)

    def frames(self) -> tuple[FrameState, ...]:
        """Copies of the live frames: main, its calls (depth first), then processes."""
        out = []
        for f in self._frames():
            kind = "main" if f is self._main else ("call" if f.caller is not None else "process")
            out.append(
                FrameState(
                    f.path,
                    f.body.name,
                    kind,
                    dict(f.ctx.params),
                    dict(f.ctx.locals),
                    f.result,
                    tuple(
                        ActiveStep(f.body.steps[i].name, f.active[i], self.now - f.active[i])
                        for i in sorted(f.active)
                    ),
                    f.finished(),
                )
            )
        return tuple(out)

    @property
    def locals(self) -> dict[str, JSONValue]:
        """The main frame's local variables (where top-level procedure results land)."""
        return self._main.ctx.locals

    def snapshot(self) -> dict[str, Any]:
        """The live state as JSON values (see :func:`loopdoctor.sfc.snapshot.take`)."""
        return take(self)

    def restore(self, snapshot: Mapping[str, Any]) -> None:
        """Replace the live state by ``snapshot`` (taken from an identical chart)."""
        restore(self, snapshot)

    # --------------------------------------------------------------- the scan

    def _reset_record(self) -> None:
        self._fired: list[str] = []
        self._exceptions: list[str] = []
        self._activated: list[str] = []
        self._deactivated: list[str] = []
        self._aborted: list[str] = []
        self._started: list[str] = []
        self._ended: list[str] = []
        self._conflicts: list[str] = []

    def _frame_list(self) -> list[Frame[D]]:
        main = self._main
        if not main.calls and not self._processes:
            return [main]
        return list(self._frames())

    def _frames(self) -> Iterator[Frame[D]]:
        yield from self._tree(self._main)
        for p in self._processes:
            yield from self._tree(p)

    def _tree(self, f: Frame[D]) -> Iterator[Frame[D]]:
        yield f
        calls = f.calls
        if calls:
            for i in sorted(calls):
                yield from self._tree(calls[i])

    def _evolve(self) -> None:
        marked: list[tuple[Frame[D], TransitionDef[D] | None]] = []
        self._mark_frame(self._main, marked)
        for p in tuple(self._processes):
            if p.finished():
                marked.append((p, None))
            else:
                self._mark_frame(p, marked)
        fired: list[tuple[Frame[D], TransitionDef[D]]] = []
        for f, t in marked:
            if not f.alive:
                continue
            if t is None:
                self._end_process(f)
                continue
            active = f.active
            if any(i not in active for i in t.sources):
                continue  # pre-empted by an enclosing transition fired before it
            name = f.path + t.name
            self._fired.append(name)
            if t.exception:
                self._exceptions.append(name)
                self._leave_by_exception(f, t.sources[0])
            else:
                for i in t.sources:
                    self._leave(f, i)
            fired.append((f, t))
        for f, t in fired:
            for j in t.targets:
                self._activate(f, j)

    def _mark_frame(
        self, f: Frame[D], marked: list[tuple[Frame[D], TransitionDef[D] | None]]
    ) -> None:
        active = f.active
        if not active:
            return
        body = f.body
        if not body.has_macros:  # one scope: the top level
            members = sorted(active) if len(active) > 1 else list(active)
            leaving = self._mark_scope(f, members, marked)
            calls = f.calls
            if calls:
                for i in sorted(calls) if len(calls) > 1 else list(calls):
                    if i not in leaving:
                        self._mark_frame(calls[i], marked)
            return
        steps = body.steps
        scopes: dict[int, list[int]] = {}
        for i in sorted(active):
            scopes.setdefault(steps[i].scope, []).append(i)
        dead: set[int] = set()
        for scope in sorted(scopes):
            if scope >= 0 and (scope in dead or steps[scope].scope in dead):
                dead.add(scope)
                continue
            members = scopes[scope]
            leaving = self._mark_scope(f, members, marked)
            for i in members:
                kind = steps[i].kind
                if kind is _MACRO:
                    if i in leaving:
                        dead.add(i)
                elif kind is _PROCEDURE and i not in leaving:
                    self._mark_frame(f.calls[i], marked)

    def _mark_scope(
        self,
        f: Frame[D],
        members: list[int],
        marked: list[tuple[Frame[D], TransitionDef[D] | None]],
    ) -> set[int]:
        steps = f.body.steps
        ctx = f.ctx
        leaving: set[int] = set()
        for i in members:
            exceptions = steps[i].exceptions
            if exceptions:
                for t in exceptions:
                    if t.condition is None or t.condition(ctx):
                        marked.append((f, t))
                        leaving.add(i)
                        break
        candidates: list[TransitionDef[D]] = []
        for i in members:
            if leaving and i in leaving:
                continue
            for t in steps[i].out:
                if not t.simple and not self._enabled(f, t, leaving):
                    continue
                condition = t.condition
                if condition is None or condition(ctx):
                    candidates.append(t)
        if len(candidates) == 1:
            t = candidates[0]
            marked.append((f, t))
            leaving.update(t.sources)
        elif candidates:
            candidates.sort(key=_rank)
            taken: dict[int, TransitionDef[D]] = {}
            for t in candidates:
                clash = [i for i in t.sources if i in taken]
                if clash:
                    winner = taken[clash[0]]
                    if winner.priority == t.priority:
                        self._conflicts.append(
                            f"{f.path}{steps[clash[0]].name}: {f.path}{winner.name} and"
                            f" {f.path}{t.name} both true with equal priority;"
                            f" {f.path}{winner.name} fired"
                        )
                    continue
                marked.append((f, t))
                for i in t.sources:
                    taken[i] = t
            leaving.update(taken)
        return leaving

    def _enabled(self, f: Frame[D], t: TransitionDef[D], leaving: set[int]) -> bool:
        active = f.active
        for i in t.sources:
            if i not in active or i in leaving:
                return False
        if t.waits:
            steps = f.body.steps
            for i in t.waits:
                s = steps[i]
                if s.kind is _MACRO:
                    if not any(k in active for k in s.finals):
                        return False
                elif not f.calls[i].finished():
                    return False
        return True

    def _periodic(self, frames: list[Frame[D]]) -> None:
        for f in frames:
            periodic = f.body.periodic
            if not periodic:
                continue
            due = [i for i in f.active if i in periodic]
            if not due:
                continue
            due.sort()
            ctx = f.ctx
            steps = f.body.steps
            for i in due:
                s = steps[i]
                ctx.step = s.name
                for action in s.P:
                    action(ctx)
            ctx.step = None

    def _record(self, frames: list[Frame[D]]) -> ScanRecord:
        activated = self._activated
        deactivated = self._deactivated
        reentered: tuple[str, ...] = ()
        if activated and deactivated:
            both = set(activated).intersection(deactivated)
            if both:
                reentered = tuple(p for p in dict.fromkeys(activated) if p in both)
                activated = [p for p in activated if p not in both]
                deactivated = [p for p in deactivated if p not in both]
        return ScanRecord(
            self.scans,
            self.now,
            tuple(e.name for e in self.events),
            tuple(self._fired),
            tuple(self._exceptions),
            tuple(activated),
            tuple(deactivated),
            tuple(p for p in self._aborted if p not in reentered),
            reentered,
            tuple(self._started),
            tuple(self._ended),
            tuple(self._conflicts),
            self._active_paths(frames),
            tuple(sorted(self.outputs)) if self.outputs else (),
        )

    # ------------------------------------------------- activation and leaving

    def _start(self, f: Frame[D]) -> None:
        if f is not self._main:
            self._started.append(f.path)
        for i in f.body.initials:
            self._activate(f, i)

    def _activate(self, f: Frame[D], i: int) -> None:
        active = f.active
        if i in active:
            return  # a step already active stays active: no S actions, its time runs on
        s = f.body.steps[i]
        active[i] = self.now
        self._activated.append(f.path + s.name)
        if s.N:
            counts = self._counts
            for n in s.N:
                counts[n] = counts.get(n, 0) + 1
        ctx = f.ctx
        if s.S:
            ctx.step = s.name
            for action in s.S:
                action(ctx)
            ctx.step = None
        kind = s.kind
        if kind is _MACRO:
            for k in s.initials:
                self._activate(f, k)
        elif kind is _PROCEDURE:
            callee = self._new_frame(f, s, f"{f.path}{s.name}/")
            callee.caller = f
            callee.caller_step = i
            f.calls[i] = callee
            self._start(callee)
        elif kind is _PROCESS:
            self._spawned += 1
            proc = self._new_frame(f, s, f"{f.path}{s.name}#{self._spawned}/")
            proc.owner = f
            proc.owner_scope = s.scope
            self._processes.append(proc)
            self._start(proc)
        if s.final and s.scope < 0 and f.caller is not None:
            returns_to = f.caller.body.steps[f.caller_step].returns_to
            if returns_to is not None:
                f.caller.ctx.locals[returns_to] = f.result

    def _new_frame(self, f: Frame[D], s: StepDef[D], path: str) -> Frame[D]:
        assert s.procedure is not None
        body = self.chart.procedures[s.procedure]
        where = f"step {f.path}{s.name} calling {body.name!r}"
        if path.count("/") > self.max_depth:
            raise ChartError(f"{where}: calls nested deeper than max_depth={self.max_depth}")
        if callable(s.args):
            f.ctx.step = s.name
            args = s.args(f.ctx)
            f.ctx.step = None
        else:
            args = s.args or {}
        if not isinstance(args, Mapping) or set(args) != set(body.params):
            got = sorted(args) if isinstance(args, Mapping) else args
            raise ChartError(f"{where}: arguments {got!r} do not match parameters {body.params!r}")
        params = dict(args)
        check_json(params, f"{where}: argument")
        return Frame(self, body, path, MappingProxyType(params), {})

    def _deactivate(self, f: Frame[D], i: int, aborted: bool) -> None:
        s = f.body.steps[i]
        del f.active[i]
        name = f.path + s.name
        self._deactivated.append(name)
        if aborted:
            self._aborted.append(name)
        if s.N:
            counts = self._counts
            for n in s.N:
                left = counts[n] - 1
                if left:
                    counts[n] = left
                else:
                    del counts[n]
        actions = s.A if aborted else s.X
        if actions:
            ctx = f.ctx
            ctx.step = s.name
            for action in actions:
                action(ctx)
            ctx.step = None

    def _inside(self, f: Frame[D], scope: int) -> list[int]:
        steps = f.body.steps
        return sorted(k for k in f.active if steps[k].scope == scope)

    def _owned(self, f: Frame[D], scope: int) -> list[Frame[D]]:
        return [p for p in self._processes if p.owner is f and p.owner_scope == scope]

    def _leave(self, f: Frame[D], i: int) -> None:
        """Leave step ``i`` through one of its own ordinary transitions."""
        s = f.body.steps[i]
        if s.kind is _MACRO:
            for k in self._inside(f, i):
                if f.body.steps[k].final:
                    self._deactivate(f, k, aborted=False)
                else:
                    self._abort(f, k)
            for p in self._owned(f, i):
                p.owner_scope = s.scope
        elif s.kind is _PROCEDURE:
            callee = f.calls.pop(i)
            self._close(callee, f, s.scope)
            self._ended.append(callee.path)
        self._deactivate(f, i, aborted=False)

    def _leave_by_exception(self, f: Frame[D], i: int) -> None:
        """Leave step ``i`` through its exception transition: abort inside, then X."""
        s = f.body.steps[i]
        if s.kind is _MACRO:
            self._abort_inside(f, i)
        else:
            self._abort_frame(f.calls.pop(i))
        self._deactivate(f, i, aborted=False)

    def _abort(self, f: Frame[D], i: int) -> None:
        s = f.body.steps[i]
        if s.kind is _MACRO:
            self._abort_inside(f, i)
        elif s.kind is _PROCEDURE:
            self._abort_frame(f.calls.pop(i))
        self._deactivate(f, i, aborted=True)

    def _abort_inside(self, f: Frame[D], scope: int) -> None:
        for k in self._inside(f, scope):
            self._abort(f, k)
        for p in self._owned(f, scope):
            self._abort_frame(p)

    def _abort_frame(self, g: Frame[D]) -> None:
        self._abort_inside(g, -1)
        g.alive = False
        if g.owner is not None:
            self._processes.remove(g)

    def _close(self, g: Frame[D], owner: Frame[D], scope: int) -> None:
        """End frame ``g`` normally: final steps leave (X), the rest is aborted (A)."""
        steps = g.body.steps
        for k in self._inside(g, -1):
            if steps[k].final:
                self._deactivate(g, k, aborted=False)
            else:
                self._abort(g, k)
        for p in self._owned(g, -1):
            p.owner = owner
            p.owner_scope = scope
        g.alive = False

    def _end_process(self, p: Frame[D]) -> None:
        assert p.owner is not None
        self._close(p, p.owner, p.owner_scope)
        self._processes.remove(p)
        self._ended.append(p.path)


def _rank(t: TransitionDef[Any]) -> tuple[float, int]:
    return t.rank
