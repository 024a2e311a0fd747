"""Input checks shared by the analysis functions: one clear error per bad argument."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from loopdoctor.errors import AnalysisInputError

__all__ = ["AnalysisInputError", "as_series", "check_finite", "check_positive"]

FloatArray = NDArray[np.float64]


def check_positive(name: str, value: float) -> float:
    """``value`` as a float, which must be finite and > 0."""
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise AnalysisInputError(name, value, "must be a finite number > 0")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """``value`` as a float, which must be finite and >= 0."""
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise AnalysisInputError(name, value, "must be a finite number >= 0")
    return v


def check_finite(name: str, value: float) -> float:
    """``value`` as a finite float."""
    v = float(value)
    if not math.isfinite(v):
        raise AnalysisInputError(name, value, "must be a finite number")
    return v


def as_series(
    name: str,
    values: Sequence[float] | NDArray[Any],
    *,
    length: int | None = None,
    min_length: int = 2,
    allow_nan: bool = False,
) -> FloatArray:
    """A 1-D float array copy of ``values``, checked for length and finiteness."""
    try:
        a = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise AnalysisInputError(name, values, "must be a sequence of numbers") from None
    if a.ndim != 1:
        raise AnalysisInputError(name, a, "must be one-dimensional")
    if length is not None and a.size != length:
        raise AnalysisInputError(name, a, f"must have the same length as t ({length} samples)")
    if a.size < min_length:
        raise AnalysisInputError(name, a, f"needs at least {min_length} samples")
    if not allow_nan and not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise AnalysisInputError(name, a, f"must be finite (sample {bad} is {a[bad]!r})")
    return a


def check_time(t: Sequence[float] | NDArray[Any], sample_time: float) -> FloatArray:
    """The time vector, checked to be evenly spaced at ``sample_time``."""
    h = check_positive("sample_time", sample_time)
    ta = as_series("t", t)
    steps = np.diff(ta)
    if np.any(np.abs(steps - h) > 1e-6 * h + 1e-9 * np.abs(ta[1:])):
        raise AnalysisInputError("t", ta, f"must be evenly spaced at sample_time = {h} s")
    return ta
