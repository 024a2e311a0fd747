"""The evidence a tuning rule works from, and the tuning it returns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from loopdoctor.control.params import PIDParameters
from loopdoctor.model import LagModel, ProcessModel, as_process_model
from loopdoctor.tuning.errors import TuningInputError

__all__ = ["Tuning", "TuningEvidence"]


def _opt_number(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise TuningInputError(name, value, "must be a finite number or None")
    if positive and not value > 0:
        raise TuningInputError(name, value, "must be > 0")
    if nonneg and not value >= 0:
        raise TuningInputError(name, value, "must be >= 0")


@dataclass(frozen=True, slots=True)
class TuningEvidence:
    """What the experiments of the installation procedure found; every field is optional.

    Attributes
    ----------
    static_gain
        Kp, units of y per % of u (from the steps and the closed-loop setpoint
        step); negative for a reverse-acting process.
    ultimate_gain
        Ku from the relay experiment, % per unit of y (a magnitude; a negative
        value is read as |Ku| and, without ``static_gain``, as the process sign).
    ultimate_period
        Tu from the relay experiment, s.
    dead_time
        Apparent dead time L from the step tests, s.
    time_constant
        Apparent time constant T from the step tests, s.
    model
        A fitted low-order model with delay, if any (a :class:`ProcessModel` or
        any object with gain, delay, time_constants and zeros).
    relay_sampled
        True when Ku and Tu were measured on the sampled loop (a relay running at
        the sample time), so they already contain the hold's extra phase lag;
        rules then do not add h/2 of dead time to them.
    ultimate_gain_uncertainty, ultimate_period_uncertainty
        Standard errors of Ku and Tu, if known: a fitted model within twice
        them (and at least 5 % and 3 %) of the relay's point is consistent
        with it and is not forced through it.
    """

    static_gain: float | None = None
    ultimate_gain: float | None = None
    ultimate_period: float | None = None
    dead_time: float | None = None
    time_constant: float | None = None
    model: ProcessModel | LagModel | None = field(default=None, compare=False)
    relay_sampled: bool = False
    ultimate_gain_uncertainty: float | None = None
    ultimate_period_uncertainty: float | None = None

    def __post_init__(self) -> None:
        _opt_number("static_gain", self.static_gain)
        if self.static_gain == 0:
            raise TuningInputError("static_gain", self.static_gain, "must be non-zero")
        _opt_number("ultimate_gain", self.ultimate_gain)
        if self.ultimate_gain == 0:
            raise TuningInputError("ultimate_gain", self.ultimate_gain, "must be non-zero")
        _opt_number("ultimate_period", self.ultimate_period, positive=True)
        _opt_number("dead_time", self.dead_time, nonneg=True)
        _opt_number("time_constant", self.time_constant, positive=True)
        _opt_number("ultimate_gain_uncertainty", self.ultimate_gain_uncertainty, nonneg=True)
        _opt_number("ultimate_period_uncertainty", self.ultimate_period_uncertainty, nonneg=True)
        if self.model is not None and not isinstance(self.model, ProcessModel):
            object.__setattr__(self, "model", as_process_model(self.model))

    @property
    def process_model(self) -> ProcessModel | None:
        """``model`` as a :class:`ProcessModel` (None when absent)."""
        return self.model if isinstance(self.model, ProcessModel) else None

    @property
    def sign(self) -> float:
        """+1 for a direct-acting process, −1 for a reverse-acting one."""
        for v in (
            self.static_gain,
            None if self.model is None else self.model.gain,
            self.ultimate_gain,
        ):
            if v is not None:
                return 1.0 if v > 0 else -1.0
        return 1.0


@dataclass(frozen=True, slots=True)
class Tuning:
    """A controller computed by a tuning rule.

    Attributes
    ----------
    controller
        The PID parameters; K has the sign of the process gain.
    rule
        The rule's name (as in ``loopdoctor.loopfile.TUNING_RULES``).
    robustness
        The target maximum sensitivity Ms the rule aimed at (None for
        Ziegler–Nichols, which has none).
    predicted_ms
        Ms of the sampled loop on the evidence's model, when one exists.
    sample_time
        h the controller was tuned for, s (0: continuous).
    structure
        "PI" or "PID".
    notes
        What was assumed, approximated or outside a rule's range, for a person.
    model
        The process model the prediction used, if any.
    """

    controller: PIDParameters
    rule: str
    robustness: float | None
    predicted_ms: float | None
    sample_time: float
    structure: str
    notes: tuple[str, ...] = ()
    model: ProcessModel | None = field(default=None, compare=False)

    def as_dict(self) -> dict[str, Any]:
        """The ``"controller"`` object of the result document (LOOPFILE.md)."""
        d: dict[str, Any] = dict(self.controller.as_dict())
        d.update(
            {"rule": self.rule, "robustness": self.robustness, "sample_time": self.sample_time}
        )
        return d
