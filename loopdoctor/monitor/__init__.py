"""loopdoctor.monitor: Hägglund's oscillation detector (on line and off line), the
oscillation and stiction indices and the assessment of a loop's recorded data.

Pure functions of arrays here (no I/O, no plant, no store, no Dask, no pyarrow);
reading historian files, the Dask distribution and the report writers live in
:mod:`loopdoctor.historian`.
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
