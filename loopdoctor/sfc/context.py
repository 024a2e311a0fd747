"""The one argument of every condition and action: :class:`Ctx`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from loopdoctor.errors import ChartError
from loopdoctor.sfc.model import Body, JSONValue, check_json

__all__ = ["Ctx", "Event", "Frame", "ScanState"]

D = TypeVar("D")
D_co = TypeVar("D_co", covariant=True)


@dataclass(frozen=True, slots=True)
class Event:
    """An external event (operator "confirm", "abort", ...), consumed by one scan."""

    name: str
    data: JSONValue = None


class ScanState(Protocol[D_co]):
    """What a context reads of the engine that scans it (an :class:`Engine` is one).

    Declared here so that the context needs nothing of the engine module.
    """

    @property
    def now(self) -> float:
        """The time of the current scan (s, on the injected clock)."""
        ...

    @property
    def events(self) -> tuple[Event, ...]:
        """The events consumed by the current scan."""
        ...

    @property
    def outputs(self) -> frozenset[str]:
        """The level outputs true after the last scan."""
        ...

    @property
    def data(self) -> D_co:
        """The chart data shared by every frame."""
        ...


class Ctx(Generic[D]):
    """What a condition or an action sees: the data, its frame, step state, time.

    One context exists per frame (the main chart, each procedure call, each
    process instance); step names are those of the frame's body.

    Attributes
    ----------
    data
        The chart data shared by every frame (the supervisor's object).
    params
        The parameters of the procedure call (empty in the main chart),
        JSON values, read-only.
    locals
        The frame's local variables: a dict of JSON values, kept in snapshots
        (typed ``Any`` so lambdas stay short; checked when a snapshot is taken).
    path
        The frame's path: ``""`` for the main chart, ``"Call/"`` for the
        procedure called by step ``Call``, ``"Spawn#3/"`` for a process.
    step
        The name of the step whose action is running (``None`` in conditions).
    """

    __slots__ = (
        "_active",
        "_by_name",
        "_engine",
        "_frame",
        "data",
        "locals",
        "params",
        "path",
        "step",
    )

    def __init__(
        self,
        engine: ScanState[D],
        frame: Frame[D],
        data: D,
        params: Mapping[str, Any],
        local_vars: dict[str, Any],
        path: str,
    ) -> None:
        self._engine = engine
        self._frame = frame
        self._active = frame.active
        self._by_name = frame.body.by_name
        self.data = data
        self.params = params
        self.locals = local_vars
        self.path = path
        self.step: str | None = None

    @property
    def now(self) -> float:
        """The time of the current scan (s, on the injected clock)."""
        return self._engine.now

    def _unknown(self, step: str) -> ChartError:
        known = ", ".join(sorted(self._by_name))
        return ChartError(
            f"no step {step!r} in {self._frame.body.name!r} (frame {self.path or 'main'!r});"
            f" its steps are: {known}"
        )

    def x(self, step: str) -> bool:
        """Whether ``step`` (of this frame) is active."""
        index = self._by_name.get(step)
        if index is None:
            raise self._unknown(step)
        return index in self._active

    def t(self, step: str) -> float:
        """The time ``step`` has been active (s); 0.0 when it is inactive."""
        index = self._by_name.get(step)
        if index is None:
            raise self._unknown(step)
        since = self._active.get(index)
        return 0.0 if since is None else self._engine.now - since

    def event(self, name: str) -> bool:
        """Whether an event called ``name`` is consumed by this scan."""
        return any(e.name == name for e in self._engine.events)

    def event_data(self, name: str) -> Any:
        """The data of the first event ``name`` of this scan (``None`` if there is none)."""
        for e in self._engine.events:
            if e.name == name:
                return e.data
        return None

    @property
    def events(self) -> tuple[Event, ...]:
        """The events consumed by this scan, in the order they were posted."""
        return self._engine.events

    def output(self, name: str) -> bool:
        """Whether the level output ``name`` (an N action) is true after the last scan."""
        return name in self._engine.outputs

    def set(self, name: str, value: Any) -> None:
        """Set the local variable ``name`` of this frame (handy in lambdas).

        Locals must be JSON values for :meth:`Engine.snapshot` (checked there).
        """
        self.locals[name] = value

    def set_result(self, value: Any) -> None:
        """Set the value this procedure call returns to its caller.

        The caller's procedure step copies it into its own ``locals`` (under
        its ``returns_to`` name) when a final step of the call becomes active,
        after that step's S actions.

        Raises
        ------
        ChartError
            If ``value`` is not a JSON value.
        """
        check_json(value, f"result of {self.path or 'main'!r}")
        self._frame.result = value


class Frame(Generic[D]):
    """The live state of one frame: the main chart, a procedure call or a process.

    Internal to the engine; ``active`` maps the index of each active step to
    the time it became active; ``calls`` maps the index of each active
    procedure step to the frame it called; a process frame is owned by the
    scope ``(owner, owner_scope)`` (a frame and a macro step index, or ``-1``
    for the frame's top level) that spawned it.
    """

    __slots__ = (
        "active",
        "alive",
        "body",
        "caller",
        "caller_step",
        "calls",
        "ctx",
        "owner",
        "owner_scope",
        "path",
        "result",
    )

    def __init__(
        self,
        engine: ScanState[D],
        body: Body[D],
        path: str,
        params: Mapping[str, Any],
        local_vars: dict[str, Any],
    ) -> None:
        self.body = body
        self.path = path
        self.active: dict[int, float] = {}
        self.calls: dict[int, Frame[D]] = {}
        self.result: JSONValue = None
        self.alive = True
        self.caller: Frame[D] | None = None
        self.caller_step = -1
        self.owner: Frame[D] | None = None
        self.owner_scope = -1
        self.ctx: Ctx[D] = Ctx(engine, self, engine.data, params, local_vars, path)

    def finished(self) -> bool:
        """Whether a top-level final step of the frame is active."""
        active = self.active
        return any(f in active for f in self.body.finals)
