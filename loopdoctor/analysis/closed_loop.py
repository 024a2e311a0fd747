"""A loop closed by a controller with integral action: stationary levels and settling.

The paper's step 6.iii closes the loop with a temporary PI controller and waits
for it to settle before and after a setpoint step.  With integral action the
steady state has the control error at zero on average and u at rest; these
functions judge that from a record, as pure functions of arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loopdoctor.analysis.noise import estimate_noise

__all__ = ["Level", "closed_loop_settled", "closed_loop_time", "stationary_level"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Level:
    """The mean of a stationary stretch and its standard error (units of the signal)."""

    mean: float
    std_error: float


def stationary_level(x: FloatArray, sample_time: float, *, ringing: bool = True) -> Level:
    """Mean and its standard error of a stationary stretch.

    Parameters
    ----------
    x
        The stretch (non-finite values are left out).
    sample_time
        h, s.
    ringing
        Also allow for a slow ringing or creep the noise model does not describe:
        the error is then at least half the difference of the two halves' means.

    Returns
    -------
    Level
        The mean, and the error of the noise model (coloured noise allowed), or
        with ``ringing`` the half-difference of the halves' means where larger.
    """
    x = x[np.isfinite(x)]
    est = estimate_noise(x, sample_time)
    se = est.mean_std(x.size)
    half = x.size // 2
    if ringing and half >= 5:
        se = max(se, 0.5 * abs(float(np.mean(x[:half]) - np.mean(x[-half:]))))
    return Level(float(np.mean(x)), se)


def closed_loop_time(time_scale: float, ultimate_period: float | None) -> float:
    """The time scale of a loop closed by a Ziegler–Nichols controller, s.

    Parameters
    ----------
    time_scale
        The open loop's apparent dead time plus time constant, s.
    ultimate_period
        Tu from a relay experiment, s, or None.

    Returns
    -------
    float
        The open loop's time scale, or Tu where that is longer: a Ziegler–Nichols
        loop rings near Tu, and its levels are only stationary over whole periods.
    """
    return max(time_scale, float(ultimate_period) if ultimate_period else 0.0)


def closed_loop_settled(
    y: FloatArray,
    u: FloatArray,
    r: FloatArray,
    sample_time: float,
    *,
    window: float,
    time_scale: float,
    allowed_deviation_y: float,
    allowed_deviation_u: float,
) -> bool:
    """In automatic: y has reached r (the integral action's steady state) and u is at rest.

    Judged over the newest ``window`` seconds of the record (at least 20 samples):

    - the means of u over the window's two halves agree within 2 % of u's allowed
      deviation, or three standard errors of u's level (no ringing left);
    - the mean control error r − y is within three standard errors of zero
      (coloured noise allowed) plus 0.3 % of y's allowed deviation;
    - u's fitted drift over one ``time_scale`` is within three of its standard
      errors, or 2 % of u's allowed deviation.

    Parameters
    ----------
    y, u, r
        The record since the loop was closed or the setpoint stepped (units of
        y, %, units of y).
    sample_time
        h, s.
    window
        The stretch judged, s (two closed-loop time scales).
    time_scale
        The open loop's time scale, s (the drift's horizon).
    allowed_deviation_y, allowed_deviation_u
        The loop file's allowed deviations (units of y, %).

    Returns
    -------
    bool
    """
    h = sample_time
    n = min(y.size, max(20, round(window / h)))
    un = u[-n:]
    un = un[np.isfinite(un)]
    half = un.size // 2
    if half >= 5 and abs(float(np.mean(un[:half]) - np.mean(un[half:]))) > max(
        0.02 * allowed_deviation_u, 3.0 * stationary_level(un, h).std_error
    ):
        return False
    e = (r - y)[-n:]
    e = e[np.isfinite(e)]
    if e.size < 10:
        return False
    est = estimate_noise(e, h)
    if abs(float(np.mean(e))) > 3.0 * est.mean_std(e.size) + 0.003 * allowed_deviation_y:
        return False
    ue = estimate_noise(u[-n:], h)
    drift = abs(ue.drift_rate) * time_scale
    limit = max(3.0 * ue.drift_rate_uncertainty * time_scale, 0.02 * allowed_deviation_u)
    return bool(drift <= limit)
