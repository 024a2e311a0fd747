"""The closed-loop setpoint step (the paper's step 6.iii): the static gain.

With the temporary Ziegler–Nichols PI controller in the loop the setpoint is
stepped; between the stationary levels before and after, Kp = Δy/Δu
(Åström & Hägglund, *PID Controllers*, 1995, §2.7 — the static gain the
kappa-tau rules need with the ultimate point).  In closed loop u carries the
controller's answer to the noise, so its levels have their own uncertainty,
estimated from u itself.  :func:`combine_static_gains` weighs this gain with
the open-loop step test's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loopdoctor.analysis.closed_loop import stationary_level

__all__ = ["SetpointStepResult", "analyse_setpoint_step", "combine_static_gains"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SetpointStepResult:
    """A closed-loop setpoint step.

    Attributes
    ----------
    static_gain, static_gain_uncertainty
        Δy/Δu between the stationary levels, units of y per %, and its standard
        error (NaN and infinity when u did not move).
    setpoint_change
        Δr, units of y.
    delta_y, delta_u
        Changes of the levels of y (units of y) and u (%).
    overshoot
        (peak of y − its level before)/|Δr| − 1, a fraction ≥ 0 (None when Δr = 0).
    """

    static_gain: float
    static_gain_uncertainty: float
    setpoint_change: float
    delta_y: float
    delta_u: float
    overshoot: float | None


def analyse_setpoint_step(
    y: FloatArray,
    u: FloatArray,
    r: FloatArray,
    sample_time: float,
    *,
    step_index: int,
    window: float,
    allowed_deviation_y: float,
) -> SetpointStepResult:
    """The static gain from a closed-loop setpoint step recorded from a settled start.

    The levels of y and u are the means over up to ``window`` seconds before the
    step and over the newest ``window`` seconds (at most half the record after
    the step).  With integral action y settles exactly at r: when the measured Δy
    agrees with Δr within three standard errors of the noise (plus 0.3 % of the
    allowed deviation) Δr is taken as the exact Δy.

    Parameters
    ----------
    y, u, r
        The record (units of y, %, units of y), settled in closed loop before
        ``step_index`` and at its end.
    sample_time
        h, s.
    step_index
        The first sample with the new setpoint.
    window
        The averaging window, s (two closed-loop time scales; at least 20 samples).
    allowed_deviation_y
        The loop file's allowed deviation of y (units of y).

    Returns
    -------
    SetpointStepResult
    """
    h = sample_time
    i = step_index
    n = max(20, round(window / h))
    n_before = min(n, i)
    n_after = min(n, (len(y) - i) // 2)
    yb = stationary_level(y[i - n_before : i], h)
    ub = stationary_level(u[i - n_before : i], h)
    ya = stationary_level(y[-n_after:], h)
    ua = stationary_level(u[-n_after:], h)
    dy, du = ya.mean - yb.mean, ua.mean - ub.mean
    yb_e, ya_e = yb.std_error, ya.std_error
    dr = float(r[-1] - r[max(0, i - 1)])
    # (the noise model's errors only: a y still creeping towards r does not agree)
    yb_n = stationary_level(y[i - n_before : i], h, ringing=False).std_error
    ya_n = stationary_level(y[-n_after:], h, ringing=False).std_error
    if abs(dy - dr) <= 3.0 * math.hypot(yb_n, ya_n) + 0.003 * allowed_deviation_y:
        dy, yb_e, ya_e = dr, 0.0, 0.0
    gain = dy / du if du != 0 else math.nan
    gain_unc = (
        abs(gain)
        * math.hypot(
            math.hypot(yb_e, ya_e) / abs(dy),
            math.hypot(ub.std_error, ua.std_error) / abs(du),
        )
        if du != 0 and dy != 0
        else math.inf
    )
    overshoot = None
    if dr != 0:
        post = y[i:] - yb.mean
        overshoot = max(0.0, float(np.nanmax(post * math.copysign(1.0, dr))) / abs(dr) - 1.0)
    return SetpointStepResult(
        static_gain=gain,
        static_gain_uncertainty=gain_unc,
        setpoint_change=dr,
        delta_y=dy,
        delta_u=du,
        overshoot=overshoot,
    )


def combine_static_gains(
    step_test: tuple[float, float] | None, setpoint_step: tuple[float, float] | None
) -> float | None:
    """The static gain from the open-loop steps and the setpoint step, by inverse variance.

    Parameters
    ----------
    step_test, setpoint_step
        (gain, standard error) of each measurement, units of y per %, or None; a
        measurement whose error is not positive and finite is left out.

    Returns
    -------
    float or None
        The inverse-variance mean; the step test's gain alone when the two
        disagree by more than three combined standard errors (the direct,
        open-loop measurement is trusted); None when neither is usable.
    """
    parts = [
        (float(g), float(e))
        for g, e in (p for p in (step_test, setpoint_step) if p is not None)
        if e > 0 and math.isfinite(e)
    ]
    if not parts:
        return None
    if len(parts) == 2:
        (g1, e1), (g2, e2) = parts
        if abs(g1 - g2) > 3.0 * math.hypot(e1, e2):
            return g1
    w = [1.0 / e**2 for _, e in parts]
    return sum(g * wi for (g, _), wi in zip(parts, w, strict=True)) / sum(w)
