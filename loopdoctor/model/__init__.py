"""The process model: one linear process type, its discretisation and its ultimate point.

Pure numerics (numpy/scipy) below analysis, tuning, monitor and plant; it
imports none of them.

- :class:`ProcessModel` — rational transfer function with dead time and an
  optional integrator: frequency response, continuous phase, ultimate point,
  state-space realisation, step responses, exact ZOH discretisation.
- :class:`DiscreteModel` — Φ, Γ0, Γ1, C, D and the whole-sample delay m of the
  exact discretisation with a fractional dead time.
- :class:`UltimatePoint` — Ku, ωu, Tu.
"""

from __future__ import annotations

from loopdoctor.model.discrete import DiscreteModel, DiscreteStepper
from loopdoctor.model.errors import ModelInputError
from loopdoctor.model.frequency import UltimatePoint
from loopdoctor.model.process import LagModel, ProcessModel, as_process_model
from loopdoctor.model.realise import StateSpace, hold_integrals
from loopdoctor.model.response import convolve_causal

__all__ = [
    "DiscreteModel",
    "DiscreteStepper",
    "LagModel",
    "ModelInputError",
    "ProcessModel",
    "StateSpace",
    "UltimatePoint",
    "as_process_model",
    "convolve_causal",
    "hold_integrals",
]
