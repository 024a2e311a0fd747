"""loopdoctor.monitor: Hägglund's oscillation detector (on-line and offline) and the
historian assessment of many loops.

Pure algorithms here (no I/O); reading historian files, Dask and the report
writers live in :mod:`loopdoctor.historian`.
"""

from loopdoctor.monitor.detector import (
    DetectorParameters,
    OscillationAlarm,
    OscillationDetector,
    parameters_from_tuning,
)
from loopdoctor.monitor.offline import OfflineDetection, detect

__all__ = [
    "DetectorParameters",
    "OfflineDetection",
    "OscillationAlarm",
    "OscillationDetector",
    "detect",
    "parameters_from_tuning",
]
