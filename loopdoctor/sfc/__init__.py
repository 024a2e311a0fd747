"""Extended Grafcet (Grafchart, Årzén, Automatica 30:10, 1994): a small, exact engine.

Pure and free of I/O: time enters only as the argument of :meth:`Engine.scan`.

Building
--------
:class:`ChartBuilder` (the main chart), :class:`Procedure` (a reusable,
parameterised sub-chart) and :meth:`ChartBuilder.macro` (a macro body) declare
steps, transitions and exception transitions by name; ``build()`` validates
everything at once (unknown steps, transitions without source or target,
transitions crossing bodies, unreachable steps, missing initial/final steps,
exception transitions on ordinary steps, final steps with outgoing transitions,
static arguments that do not match a procedure's parameters) and raises one
:class:`~loopdoctor.errors.ChartError` listing every problem. Alternatives of
one step without distinct priorities give a warning in ``Chart.warnings``.

Conditions and actions are callables of one :class:`Ctx`: ``c.data`` (the
shared chart data), ``c.params`` and ``c.locals`` (the frame's parameters and
local variables), ``c.x(step)``/``c.t(step)`` (activity and active time of a
step of the same frame), ``c.now``, ``c.event(name)``, ``c.set_result(v)``.

The scan
--------
``Engine.scan(now)`` performs exactly one evolution and returns a
:class:`ScanRecord`:

0. The events posted since the last scan become ``ctx.events`` for this scan.
   The first scan only activates the initial steps of the main chart (S
   actions, calls of initial procedure steps), then runs step 4.
1. **Mark** (on the state at the start of the scan; the order in which
   conditions are evaluated never matters). Frames are visited from the main
   chart down (a procedure call after its caller, macro bodies after the level
   that holds them, processes after the main tree in spawn order). At each
   level, the exception transitions of active macro and procedure steps are
   evaluated first (several on one step: lowest ``priority``, then declaration
   order); a step with a true exception transition is being left and none of
   its ordinary transitions is considered. Then every enabled ordinary
   transition is evaluated: enabled means all its source steps are active
   and, for a macro step source, an exit step of the macro is active, for a
   procedure step source, a final step of its call is active. Of true
   transitions sharing a source step the one with the lowest ``priority``
   wins (unprioritised after prioritised, then declaration order; equal
   priorities true together are reported in ``ScanRecord.conflicts``).
   Nothing inside a step that is being left at an outer level is considered.
   A process whose final step was active at the start of the scan ends now.
2. **Fire, deactivation** (all marked transitions together, outer ones first).
   A step left through its own ordinary transition runs its X actions; a
   macro step left that way first deactivates its body (exit steps: X;
   anything else still active: aborted); a procedure step first ends its
   call (final steps: X; other steps: aborted), storing nothing more (the
   result was returned when the call finished). A step left through an
   exception transition first aborts everything inside it, then runs its own
   X actions. Aborting a step runs its A actions (not X), innermost first
   (a call's steps before the procedure step, a macro's body before the macro
   step, steps in declaration order, then the processes the scope owns).
3. **Fire, activation**: the targets of every fired transition become active
   (S actions), a macro step then activates its enter steps, a procedure step
   evaluates its arguments (after its S actions) and calls the procedure
   (a new frame, its initial steps activated), a process step spawns an
   instance the same way and goes on at once. When a final step of a call
   becomes active, after its S actions the call's result is copied into the
   caller's ``locals[returns_to]``. A transition into a step that is still
   active does nothing (no S actions; the step time runs on). A step left and
   entered in the same scan (a self-loop) runs X then S, restarts its time and
   is listed in ``ScanRecord.reentered``.
4. **Periodic**: P actions of every step active after firing (the steps
   activated in this scan included), frames in tree order, steps in
   declaration order. N outputs are then true exactly while a step naming
   them is active (``Engine.outputs``).

So in one scan the actions run in the order A/X (deactivation, innermost
first), S (activation, outermost first), P, and N outputs are updated last.
A new step's transitions are evaluated from the next scan on: a step is active
for at least one scan. Step time ``c.t(step)`` is ``now`` minus the scan time at
which the step became active (0.0 when inactive).

Procedures and processes
------------------------
Every call has its own frame (parameters, locals, result, step state), so one
procedure may run in several calls at once, also recursively up to
``Engine(max_depth=...)``. A process (spawned by a process step) belongs to the
scope of its process step (the enclosing macro step, or the frame): aborting
that scope aborts it, leaving the scope normally hands it to the enclosing
scope; it ends one scan after one of its final steps became active.

State and export
----------------
:meth:`Engine.snapshot` gives the live state as JSON values and
:meth:`Engine.restore` puts it back on a freshly built identical chart (the
chart data is the caller's to save). :func:`chart_to_json`, :func:`chart_to_dot`,
:func:`chart_to_svg` and :func:`chart_to_plcopen` export the structure, the
first three with the live state of an engine when one is given.

Errors raised by conditions or actions propagate out of ``scan``; the engine is
then in an unspecified state (restore a snapshot to go on).
"""

from loopdoctor.sfc.builder import ChartBuilder, MacroBuilder, Procedure
from loopdoctor.sfc.context import Ctx, Event
from loopdoctor.sfc.engine import Engine
from loopdoctor.sfc.export import chart_to_dot, chart_to_json, engine_state
from loopdoctor.sfc.model import Chart, JSONValue, StepKind, check_json
from loopdoctor.sfc.plcopen import chart_to_plcopen
from loopdoctor.sfc.record import ActiveStep, FrameState, ScanRecord
from loopdoctor.sfc.svg import chart_to_svg

__all__ = [
    "ActiveStep",
    "Chart",
    "ChartBuilder",
    "Ctx",
    "Engine",
    "Event",
    "FrameState",
    "JSONValue",
    "MacroBuilder",
    "Procedure",
    "ScanRecord",
    "StepKind",
    "chart_to_dot",
    "chart_to_json",
    "chart_to_plcopen",
    "chart_to_svg",
    "check_json",
    "engine_state",
]
