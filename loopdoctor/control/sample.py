"""What one scan saw and did: the record the scan loop hands to the supervisor.

:class:`ScanSample` lives here, below both the supervisor and the runtime, so
that the supervisory layer reads samples without importing the runtime that
produces them (``loopdoctor.runtime.scan`` re-exports it).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

__all__ = ["SampleStatus", "ScanSample"]

#: The quality of a sample as the plant reports it (the plant layer re-exports it).
SampleStatus = Literal["good", "uncertain", "bad"]


class ScanSample(NamedTuple):
    """What one scan saw and did (a named tuple: cheap to make every scan).

    Attributes
    ----------
    k
        Sample index from the start of the session.
    t
        Process time, s (k·h).
    y
        The measurement, units of y (NaN when there is none).
    r
        The setpoint of the real-time layer (its reference in relay mode), units of y.
    u
        The control signal written to the plant, %.
    mode
        ``"manual"``, ``"auto"`` or ``"relay"``.
    status
        The measurement's status.
    ok
        A usable measurement (good status, finite value).
    link_ok
        False while a remote plant is unreachable.
    valve_position
        The true valve position where the plant knows it, %.
    """

    k: int
    t: float
    y: float
    r: float
    u: float
    mode: str
    status: SampleStatus
    ok: bool
    link_ok: bool
    valve_position: float | None
