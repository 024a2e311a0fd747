"""The plant protocol: what the runtime needs from a process.

One scan per sample period h (ARCHITECTURE.md)::

    m = plant.read()      # the measurement at the current sample instant
    u = realtime(m.y)     # the real-time layer
    plant.write(u)        # held until the next instant (zero-order hold)
    plant.advance()       # simulated: integrate one period; real: nothing (the clock paces)

A plant never reads the wall clock; pacing belongs to the runtime's clock.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

from loopdoctor.control.sample import SampleStatus

__all__ = ["Measurement", "Plant", "SampleStatus"]


class Measurement(NamedTuple):
    """One sample of the process variable (a named tuple: cheap to make every scan).

    Attributes
    ----------
    t
        Process time of the sample, s (k·h from the start of the run).
    y
        The process variable in engineering units; NaN when there is none.
    status
        ``"good"``, or ``"uncertain"``/``"bad"`` as a plant reports it (an OPC UA
        status code, an offline sensor); not good counts as a sensor fault.
    valve_position
        The true valve position in %, where known (simulator, an OPC UA node).
    source_time
        The plant's own time stamp of the sample, s since the epoch, where known.
    link_ok
        False while the link to a remote plant is down (the sample is then not
        new: ``y`` is NaN and ``status`` is ``"bad"``).
    """

    t: float
    y: float
    status: SampleStatus = "good"
    valve_position: float | None = None
    source_time: float | None = None
    link_ok: bool = True

    @property
    def ok(self) -> bool:
        """A usable sample: good status and a finite value."""
        return self.status == "good" and math.isfinite(self.y)


@runtime_checkable
class Plant(Protocol):
    """A process the runtime can scan: simulated, OPC UA, ..."""

    @property
    def sample_time(self) -> float:
        """The sampling and control period h, s."""
        ...

    def read(self) -> Measurement:
        """The measurement at the current sample instant."""
        ...

    def write(self, u: float) -> None:
        """The control signal in %, held until the next sample instant."""
        ...

    def advance(self) -> None:
        """Move to the next sample instant (a simulator integrates one period)."""
        ...

    def installed(self) -> None:
        """The controller went to automatic: start the ``after_installed`` clock."""
        ...

    def close(self) -> None:
        """Release connections; the plant is left at its last output."""
        ...
