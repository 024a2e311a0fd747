"""Sizing the open-loop steps inside the band: a first guess, then advice from what a step did.

:func:`initial_step_size` plans the first step from the operator's estimates so
that its predicted response stands :func:`target_step_response` out of the
noise while staying inside the allowed deviation; :func:`advise_step_size` and
:func:`bracket_step_size` correct the size from the responses seen (a response
drowned in the noise grows the step by :data:`INVISIBLE_GROWTH`; sizes found too
small and too large are bracketed by a secant).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from loopdoctor.analysis._validate import (
    AnalysisInputError,
    check_finite,
    check_nonnegative,
    check_positive,
)

if TYPE_CHECKING:  # an annotation only: step.py imports this module
    from loopdoctor.analysis.step import StepResponse

__all__ = [
    "INVISIBLE_GROWTH",
    "StepSizeAdvice",
    "advise_step_size",
    "bracket_step_size",
    "initial_step_size",
    "target_step_response",
]

FloatArray = NDArray[np.float64]


def target_step_response(noise_std: float, allowed_deviation_y: float) -> float:
    """The |Δy| a step should give, units of y.

    Large against the noise (15 σ: a level averaged over a settled stage is then
    known to about 1 % of Δy) but at most half the allowed deviation, since the
    series swings y to both sides of y0 by about |K|·a; never below a quarter of it.
    """
    sigma = check_nonnegative("noise_std", noise_std)
    ay = check_positive("allowed_deviation_y", allowed_deviation_y)
    return min(0.5 * ay, max(15.0 * sigma, 0.25 * ay))


def initial_step_size(
    estimated_gain: float,
    noise_std: float,
    allowed_deviation_y: float,
    allowed_deviation_u: float,
) -> float:
    """The first step's size a from the operator's estimates, %.

    a = target |Δy| / |K_est| (:func:`target_step_response`), at most the allowed
    deviation of u.
    """
    k = check_finite("estimated_gain", estimated_gain)
    if k == 0:
        raise AnalysisInputError("estimated_gain", estimated_gain, "must be non-zero")
    au = check_positive("allowed_deviation_u", allowed_deviation_u)
    return min(target_step_response(noise_std, allowed_deviation_y) / abs(k), au)


@dataclass(frozen=True, slots=True)
class StepSizeAdvice:
    """Whether the first step's size was right, and the next one to try.

    Attributes
    ----------
    verdict
        ``"ok"``, ``"too_small"`` (y moved too little against the noise),
        ``"too_large"`` (y went too far towards its allowed deviation) or
        ``"at_limit"`` (too small, but u may not move further: accept it).
    accept
        True for ``"ok"`` and ``"at_limit"``: go on with the series at this size.
    next_size
        The size to redo the first step with, % (the current size when accepted).
    target_delta_y
        The |Δy| aimed at, units of y.
    reason
        One sentence for a person.
    """

    verdict: str
    accept: bool
    next_size: float
    target_delta_y: float
    reason: str


#: Growth of the first step after a response invisible against the noise: with the
#: target at most half the allowed deviation, the next step stays below 80 % of it
#: when the gain is as large as the size was planned for.
INVISIBLE_GROWTH = 1.6


def advise_step_size(
    step: StepResponse,
    noise_std: float,
    allowed_deviation_y: float,
    allowed_deviation_u: float,
) -> StepSizeAdvice:
    """Judge the first step (the paper's Figure 10: "Step too small" → redo).

    Too small: |Δy| below 40 % of the target or not significant against the
    noise.  Too large: y came within 20 % of its allowed deviation (the third
    step swings as far to the other side).  The next size scales the step by
    target/|Δy|, within the allowed deviation of u.  When the response was
    invisible, by :data:`INVISIBLE_GROWTH` only: the step may have stayed inside
    a valve's dead zone, past which y jumps by the whole gain at once, and the
    target is at most half the allowed deviation, so a gain as estimated then
    still keeps y inside its band.
    """
    sigma = check_nonnegative("noise_std", noise_std)
    ay = check_positive("allowed_deviation_y", allowed_deviation_y)
    au = check_positive("allowed_deviation_u", allowed_deviation_u)
    target = target_step_response(sigma, ay)
    a = abs(step.step_size)
    dy = abs(step.delta_y)
    reach = max(dy, step.peak_deviation)
    if reach > 0.8 * ay:
        nxt = a * target / reach
        return StepSizeAdvice(
            "too_large",
            False,
            nxt,
            target,
            f"y moved {reach:.3g} from its start, beyond 80 % of the allowed {ay:.3g}",
        )
    if dy < 0.4 * target or not step.significant:
        nxt = a * INVISIBLE_GROWTH if (not step.significant or dy == 0) else a * target / dy
        nxt = min(nxt, au)
        if nxt <= a * (1 + 1e-9):
            return StepSizeAdvice(
                "at_limit",
                True,
                a,
                target,
                f"y moved only {dy:.3g} (target {target:.3g}), but u may not move further",
            )
        return StepSizeAdvice(
            "too_small",
            False,
            nxt,
            target,
            f"y moved only {dy:.3g} against the noise {sigma:.3g} (target {target:.3g})",
        )
    return StepSizeAdvice("ok", True, a, target, f"y moved {dy:.3g} (target {target:.3g})")


def bracket_step_size(
    trials: Sequence[tuple[float, float, str]], proposed: float, target: float
) -> float:
    """The next first-step size, kept between the sizes already found too small and too large.

    ``advise_step_size`` scales the last step as if y were proportional to u.
    Through a valve's dead zone (backlash, stiction) it is not: a step inside the
    band moves nothing, and the next, three times larger, may then overshoot, so
    that scaling it back lands inside the band again, for ever.  With a size
    known too small (a_lo, |Δy|_lo) and one known too large (a_hi, |Δy|_hi), the
    next size is the secant through the two points at the target instead: y is
    taken to grow linearly between them, which holds for a linear valve (the
    secant is then exactly target/|K|) and past a dead zone, since a_lo is where
    it ends at most (kept within the inner 80 % of the bracket).

    Parameters
    ----------
    trials
        (size a, |Δy|, verdict) of each rejected first step so far, verdict
        ``"too_small"`` or ``"too_large"``.
    proposed
        The size ``advise_step_size`` proposes from the last one, %.
    target
        The |Δy| aimed at.

    Returns
    -------
    float
        The size to try, %.
    """
    small = [(a, dy) for a, dy, v in trials if v == "too_small"]
    large = [(a, dy) for a, dy, v in trials if v == "too_large"]
    if not small or not large:
        return float(proposed)
    a_lo, dy_lo = max(small)
    a_hi, dy_hi = min(large)
    if not a_lo < a_hi:  # contradictory trials (a load?): trust the last proposal
        return float(proposed)
    slope = (dy_hi - dy_lo) / (a_hi - a_lo)
    a = a_lo + (target - dy_lo) / slope if slope > 0 else 0.5 * (a_lo + a_hi)
    margin = 0.1 * (a_hi - a_lo)
    return float(min(max(a, a_lo + margin), a_hi - margin))


# ----------------------------------------------------------------------------- the series
