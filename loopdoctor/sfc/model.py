"""The compiled, immutable structure of a chart (what the builder produces).

A :class:`Chart` holds one :class:`Body` for the main chart and one per
procedure. A body is a *frame namespace*: every step of the body, including the
steps inside its macro steps, has a unique name and an index; the index order is
the declaration order and decides every tie in the engine (firing order, action
order), so the engine is deterministic.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeAlias, TypeVar

from loopdoctor.errors import ChartError

if TYPE_CHECKING:
    from loopdoctor.sfc.context import Ctx

__all__ = [
    "Action",
    "Args",
    "Body",
    "Chart",
    "Condition",
    "JSONValue",
    "StepDef",
    "StepKind",
    "TransitionDef",
    "check_json",
]

D = TypeVar("D")

#: A value that survives ``json.dumps``/``json.loads`` unchanged.
JSONValue: TypeAlias = bool | int | float | str | list["JSONValue"] | dict[str, "JSONValue"] | None

#: A transition condition: true (truthy) lets the transition fire.
Condition: TypeAlias = Callable[["Ctx[D]"], object]
#: A step action; its return value is ignored.
Action: TypeAlias = Callable[["Ctx[D]"], object]
#: The arguments of a procedure call: fixed, or computed from the caller's context at call time.
Args: TypeAlias = Mapping[str, Any] | Callable[["Ctx[D]"], Mapping[str, Any]]


def check_json(value: Any, where: str) -> None:
    """Raise :class:`ChartError` unless ``value`` is made of JSON values only.

    Floats must be finite (JSON has no NaN or infinity); keys must be strings.
    """
    if value is None or isinstance(value, bool | int | str):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ChartError(f"{where}: {value!r} is not a finite number (JSON has no NaN/inf)")
        return
    if isinstance(value, list | tuple):
        for k, item in enumerate(value):
            check_json(item, f"{where}[{k}]")
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ChartError(f"{where}: key {key!r} is not a string")
            check_json(item, f"{where}[{key!r}]")
        return
    raise ChartError(
        f"{where}: {value!r} ({type(value).__name__}) is not a JSON value"
        " (None, bool, int, float, str, list, dict)"
    )


class StepKind(enum.Enum):
    """What a step is."""

    STEP = "step"
    MACRO = "macro"
    PROCEDURE = "procedure"
    PROCESS = "process"


@dataclass(frozen=True, slots=True, eq=False)
class TransitionDef(Generic[D]):
    """One transition of a body.

    ``sources`` and ``targets`` are step indices in declaration order; ``waits``
    are the sources that are macro or procedure steps (the transition is
    enabled only once they have finished). Exception transitions have exactly
    one source, a macro or procedure step. ``simple`` marks an ordinary
    transition with one source that is an ordinary or process step (enabled
    whenever that step is active).
    """

    name: str
    index: int
    sources: tuple[int, ...]
    targets: tuple[int, ...]
    condition: Condition[D] | None
    priority: int | None
    exception: bool
    label: str
    scope: int
    waits: tuple[int, ...]
    simple: bool = False

    @property
    def rank(self) -> tuple[float, int]:
        """Sort key: lower priority number first, unprioritised last, then declaration."""
        return (float("inf") if self.priority is None else float(self.priority), self.index)


@dataclass(frozen=True, slots=True, eq=False)
class StepDef(Generic[D]):
    """One step of a body (an ordinary, macro, procedure or process step).

    ``scope`` is the index of the macro step whose body holds this step, or
    ``-1`` at the top level of the body. ``initials``/``finals`` are the enter
    and exit steps of a macro step. ``out`` are the ordinary transitions whose
    first source is this step (each transition is listed once, at its first
    source); ``exceptions`` are sorted by rank.
    """

    name: str
    index: int
    kind: StepKind
    initial: bool
    final: bool
    scope: int
    text: str
    S: tuple[Action[D], ...]
    X: tuple[Action[D], ...]
    P: tuple[Action[D], ...]
    A: tuple[Action[D], ...]
    N: tuple[str, ...]
    procedure: str | None = None
    args: Args[D] | None = None
    returns_to: str | None = None
    initials: tuple[int, ...] = ()
    finals: tuple[int, ...] = ()
    out: tuple[TransitionDef[D], ...] = ()
    exceptions: tuple[TransitionDef[D], ...] = ()


@dataclass(frozen=True, slots=True, eq=False)
class Body(Generic[D]):
    """A frame namespace: the main chart or one procedure.

    ``initials``/``finals`` are the top-level initial and final steps;
    ``params`` the procedure's parameter names (empty for the main chart).
    """

    name: str
    is_procedure: bool
    params: tuple[str, ...]
    description: str
    steps: tuple[StepDef[D], ...]
    transitions: tuple[TransitionDef[D], ...]
    by_name: Mapping[str, int]
    initials: tuple[int, ...]
    finals: tuple[int, ...]
    periodic: frozenset[int] = frozenset()
    has_macros: bool = False

    def step(self, name: str) -> StepDef[D]:
        """The step called ``name`` (``KeyError`` if there is none)."""
        return self.steps[self.by_name[name]]


@dataclass(frozen=True, slots=True, eq=False)
class Chart(Generic[D]):
    """A validated chart: the main body, the procedures it uses, build warnings.

    ``fingerprint`` is a hash of the structure (names, kinds, connections,
    priorities); a snapshot restores only onto a chart with the same one.
    """

    name: str
    description: str
    main: Body[D]
    procedures: Mapping[str, Body[D]]
    warnings: tuple[str, ...]
    fingerprint: str

    def bodies(self) -> tuple[Body[D], ...]:
        """The main body first, then the procedures in name order."""
        return (self.main, *(self.procedures[k] for k in sorted(self.procedures)))
