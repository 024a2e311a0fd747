"""Argument checks and state (de)serialisation helpers of the real-time layer.

These run when a command is given or a state restored, never in the per-sample path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from loopdoctor.errors import ControlInputError, ControlStateError

__all__ = [
    "ControlInputError",
    "ControlStateError",
    "JSONScalar",
    "JSONValue",
    "check_direction",
    "check_finite",
    "check_limits",
    "check_nonnegative",
    "check_positive",
    "get_bool",
    "get_float",
    "get_int",
    "get_optional_float",
    "get_optional_int",
]

JSONScalar = float | int | bool | str | None
JSONValue = JSONScalar | Mapping[str, "JSONValue"]


def _as_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ControlInputError(name, value, "must be a number")
    return float(value)


def check_finite(name: str, value: Any) -> float:
    """``value`` as a finite float."""
    v = _as_float(name, value)
    if not math.isfinite(v):
        raise ControlInputError(name, value, "must be a finite number")
    return v


def check_positive(name: str, value: Any) -> float:
    """``value`` as a float, which must be finite and > 0."""
    v = _as_float(name, value)
    if not (math.isfinite(v) and v > 0):
        raise ControlInputError(name, value, "must be a finite number > 0")
    return v


def check_nonnegative(name: str, value: Any) -> float:
    """``value`` as a float, which must be finite and >= 0."""
    v = _as_float(name, value)
    if not (math.isfinite(v) and v >= 0):
        raise ControlInputError(name, value, "must be a finite number >= 0")
    return v


def check_limits(name: str, value: Any) -> tuple[float, float]:
    """``value`` as a pair ``(low, high)`` of finite floats with low < high."""
    try:
        low, high = value
    except (TypeError, ValueError):
        raise ControlInputError(name, value, "must be a pair (low, high)") from None
    lo = check_finite(name, low)
    hi = check_finite(name, high)
    if not lo < hi:
        raise ControlInputError(name, value, "must be a pair (low, high) with low < high")
    return lo, hi


def check_direction(name: str, value: Any) -> int:
    """``value`` as +1 or -1."""
    if isinstance(value, bool) or value not in (1, -1):
        raise ControlInputError(name, value, "must be +1 or -1")
    return int(value)


def _missing(name: str) -> ControlInputError:
    return ControlInputError(name, None, "missing from the state")


def get_float(state: Mapping[str, Any], key: str) -> float:
    """The finite float ``state[key]``."""
    if key not in state:
        raise _missing(key)
    return check_finite(key, state[key])


def get_optional_float(state: Mapping[str, Any], key: str) -> float | None:
    """The finite float ``state[key]``, or None."""
    if key not in state:
        raise _missing(key)
    value = state[key]
    return None if value is None else check_finite(key, value)


def get_int(state: Mapping[str, Any], key: str) -> int:
    """The integer ``state[key]``."""
    if key not in state:
        raise _missing(key)
    value = state[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ControlInputError(key, value, "must be an integer")
    return value


def get_optional_int(state: Mapping[str, Any], key: str) -> int | None:
    """The integer ``state[key]``, or None."""
    if key not in state:
        raise _missing(key)
    return None if state[key] is None else get_int(state, key)


def get_bool(state: Mapping[str, Any], key: str) -> bool:
    """The boolean ``state[key]``."""
    if key not in state:
        raise _missing(key)
    value = state[key]
    if not isinstance(value, bool):
        raise ControlInputError(key, value, "must be true or false")
    return value
