"""The strategy of the paper's Section 2 as Grafcet charts.

The main chart ``loopdoctor`` runs the installation
(:mod:`loopdoctor.supervisor.installation`: noise estimate, step test, ramp
test, relay experiment, setpoint step, final tuning) and, for ``supervise``,
the supervision with its diagnosis (:mod:`loopdoctor.supervisor.supervision`).
Every experiment (:mod:`loopdoctor.supervisor.procedures`) is a procedure
called from a procedure step that carries the safety net as exception
transitions (:mod:`loopdoctor.supervisor.net`, the paper's Figure 10).

The charts only say *when*; :mod:`loopdoctor.supervisor.experiments` and
:mod:`loopdoctor.supervisor.tuning` say what.
"""

from __future__ import annotations

from collections.abc import Callable

from loopdoctor.sfc import ChartBuilder, Procedure
from loopdoctor.sfc.model import Chart
from loopdoctor.supervisor.catalog import register
from loopdoctor.supervisor.data import LoopData
from loopdoctor.supervisor.installation import installation_procedure
from loopdoctor.supervisor.net import MAX_REDOS
from loopdoctor.supervisor.procedures import (
    ramp_procedure,
    relay_procedure,
    setpoint_step_procedure,
    step_series_procedure,
)
from loopdoctor.supervisor.results import Outcome
from loopdoctor.supervisor.supervision import diagnosis_procedure, supervision_procedure

__all__ = ["MAX_REDOS", "build_main_chart"]


def build_main_chart(supervise: bool = True) -> Chart[LoopData]:
    """The whole procedure: installation, then (for ``supervise``) supervision."""
    b = ChartBuilder[LoopData]("loopdoctor", "installation, supervision and diagnosis of a loop")
    b.procedure_step("Install", installation_procedure(), initial=True, returns_to="install")
    b.procedure_step("Supervise", supervision_procedure(), text="automatic, monitored")
    b.step("End", text="done")
    b.transition(
        "Install",
        "Supervise",
        lambda c: c.data.outcome is Outcome.TUNED and (c.data.supervise or supervise),
        priority=1,
    )
    b.transition("Install", "End", priority=2)
    b.transition("Supervise", "End")
    return b.build()


def _procedure_chart(proc: Callable[[], Procedure[LoopData]]) -> Callable[[], Chart[LoopData]]:
    def build() -> Chart[LoopData]:
        p = proc()
        b = ChartBuilder[LoopData](p.name, p.description)
        b.procedure_step("Run", p, initial=True)
        b.step("End")
        b.transition("Run", "End")
        return b.build()

    return build


register("loopdoctor", "the main chart: installation, then supervision", build_main_chart)
register(
    "installation",
    "the installation procedure (the paper's steps 1–5)",
    _procedure_chart(installation_procedure),
)
register("step_series", "the step test (Figure 10)", _procedure_chart(step_series_procedure))
register("ramp_test", "the ramp test for stiction", _procedure_chart(ramp_procedure))
register("relay", "the relay experiment", _procedure_chart(relay_procedure))
register(
    "setpoint_step",
    "the setpoint step under a temporary Ziegler–Nichols PI",
    _procedure_chart(setpoint_step_procedure),
)
register(
    "supervision",
    "automatic with the oscillation detector",
    _procedure_chart(supervision_procedure),
)
register("diagnosis", "the diagnosis of an oscillation", _procedure_chart(diagnosis_procedure))
