"""Does an oscillation go on with the loop in manual? (the paper's diagnosis, Section 2)

An oscillation seen in automatic is diagnosed by putting the loop in manual at
its mean output for a few periods.  If it goes on, its cause is outside the
loop (a load from elsewhere); if it dies out, it came from the loop (valve
friction or the controller's tuning).  The test is Hägglund's load-detection
criterion applied to the manual record: a half period of y around its mean
whose integrated absolute error exceeds 2a/ω is a "loaded" half period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ManualCheckResult", "oscillation_persists"]

FloatArray = NDArray[np.float64]

#: Loaded half periods that make an oscillation persistent.
PERSISTENT_HALF_PERIODS = 3


@dataclass(frozen=True, slots=True)
class ManualCheckResult:
    """The manual check of an oscillation.

    Attributes
    ----------
    persists
        At least three loaded half periods: the oscillation goes on in manual.
    loaded_half_periods
        Half periods (between zero crossings of the detrended y, the first and
        last partial ones left out) whose IAE exceeds ``iae_limit``.
    amplitude
        √2 × the standard deviation of the detrended y, units of y (a sinusoid's
        amplitude).
    amplitude_before
        The amplitude seen in automatic, units of y.
    iae_limit
        2a/ω, units of y·s, with a a third of ``amplitude_before`` (at least three
        noise deviations) and ω = 2π/period.
    """

    persists: bool
    loaded_half_periods: int
    amplitude: float
    amplitude_before: float | None = None
    iae_limit: float | None = None


def oscillation_persists(
    y: FloatArray,
    sample_time: float,
    *,
    period: float,
    amplitude: float,
    time_scale: float,
    noise_std: float,
) -> ManualCheckResult:
    """Hägglund's test on the manual record, after the loop's own transient.

    Parameters
    ----------
    y
        y since the loop went to manual (non-finite values are left out).
    sample_time
        h, s.
    period, amplitude
        The oscillation seen in automatic: period (s) and amplitude (units of y).
    time_scale
        The open loop's time scale, s: the transient skipped is one time scale or
        half a period, whichever is longer (at most 1.6 periods).
    noise_std
        The measurement noise, units of y.

    Returns
    -------
    ManualCheckResult
    """
    h = sample_time
    y = y[np.isfinite(y)]
    skip = round(min(max(time_scale, 0.5 * period), 0.4 * period * 4) / h)
    seg = y[min(skip, max(y.size - 10, 0)) :]
    n = seg.size
    if n < 10:
        return ManualCheckResult(persists=False, loaded_half_periods=0, amplitude=0.0)
    tc = np.arange(n) - 0.5 * (n - 1)
    e = seg - np.mean(seg) - tc * (np.dot(tc, seg - np.mean(seg)) / np.dot(tc, tc))
    omega = 2.0 * math.pi / max(period, 2.0 * h)
    a = max(amplitude / 3.0, 3.0 * noise_std)
    limit = 2.0 * a / omega
    sign = np.sign(e)
    sign[sign == 0] = 1
    cuts = np.flatnonzero(np.diff(sign) != 0) + 1
    edges = np.r_[0, cuts, n]
    iae = np.add.reduceat(np.abs(e), edges[:-1]) * h
    loaded = int(np.sum(iae[1:-1] > limit)) if iae.size > 2 else 0
    return ManualCheckResult(
        persists=loaded >= PERSISTENT_HALF_PERIODS,
        loaded_half_periods=loaded,
        amplitude=float(math.sqrt(2.0) * np.std(e)),
        amplitude_before=amplitude,
        iae_limit=limit,
    )
