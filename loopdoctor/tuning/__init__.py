"""Tuning: process models, robustness (Ms) of the sampled loop, tuning rules, optimal PID.

Modules::

    sampled     the real-time PID on the process's exact ZOH discretisation
                (:meth:`loopdoctor.model.ProcessModel.discretise`): closed loop,
                load-step response and IAE
    robustness  Ms, Mt, gain and phase margins, continuous or sampled (LoopAnalyzer)
    optimal     best_pid_for_ms: least load IAE under an Ms bound; setpoint weight
    fit         FOPDT/SOPDT step fits, the model fitted to all experiments
    kappatau    the kappa-tau tables, their verification and refit
    rules       Ziegler–Nichols, kappa-tau, AMIGO (both forms), SIMC, lambda, model-based
    tune        tune(rule, evidence, robustness, sample_time)

The process model itself is :class:`loopdoctor.model.ProcessModel` (re-exported
here with :class:`~loopdoctor.model.UltimatePoint` and
:func:`~loopdoctor.model.as_process_model`, the types of the tuning functions).

Errors: :class:`TuningInputError` (a ``ModelInputError``, an ``InputError``: exit
code 2 on the CLI).
"""

from loopdoctor.model import ProcessModel, UltimatePoint, as_process_model
from loopdoctor.tuning.errors import TuningInputError
from loopdoctor.tuning.fit import (
    StepFit,
    fit_fopdt,
    fit_sopdt,
    fit_to_experiments,
    reconcile_with_ultimate,
    reduce_model,
    ultimate_matched_model,
)
from loopdoctor.tuning.optimal import OptimalPID, best_pid_for_ms, setpoint_weight
from loopdoctor.tuning.result import Tuning, TuningEvidence
from loopdoctor.tuning.robustness import (
    LoopAnalyzer,
    Robustness,
    maximum_sensitivity,
    robustness,
)
from loopdoctor.tuning.rules import (
    amigo_frequency,
    amigo_step,
    kappa_tau,
    lambda_tuning,
    model_based,
    simc,
    ziegler_nichols,
)
from loopdoctor.tuning.sampled import (
    LoadResponse,
    load_iae,
    load_response,
)
from loopdoctor.tuning.tune import RULES, model_from_evidence, tune

__all__ = [
    "RULES",
    "LoadResponse",
    "LoopAnalyzer",
    "OptimalPID",
    "ProcessModel",
    "Robustness",
    "StepFit",
    "Tuning",
    "TuningEvidence",
    "TuningInputError",
    "UltimatePoint",
    "amigo_frequency",
    "amigo_step",
    "as_process_model",
    "best_pid_for_ms",
    "fit_fopdt",
    "fit_sopdt",
    "fit_to_experiments",
    "kappa_tau",
    "lambda_tuning",
    "load_iae",
    "load_response",
    "maximum_sensitivity",
    "model_based",
    "model_from_evidence",
    "reconcile_with_ultimate",
    "reduce_model",
    "robustness",
    "setpoint_weight",
    "simc",
    "tune",
    "ultimate_matched_model",
    "ziegler_nichols",
]
