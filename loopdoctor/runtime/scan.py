"""The scan loop: one scan per sample period h (ARCHITECTURE.md).

::

    clock.wait_until(k·h)              simulated: at once; real time: paced
    m = plant.read()                   y(k) with status
    u = realtime.update(m.y, m.ok)     PID / relay / manual generator
    plant.write(u)
    supervisor.on_scan(sample)         the charts scan on the newest data; commands
                                       they give act from the next sample on
    recorder.record(sample) ...        the store, publishers
    plant.advance()                    a simulator integrates one period

The loop knows nothing of charts, SQLite or the web: those come in as a
supervisor object and recorders.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Protocol

from loopdoctor.control.sample import ScanSample
from loopdoctor.errors import SupervisorFailure
from loopdoctor.plant.base import Plant
from loopdoctor.runtime.clock import Clock, SimulatedClock

_INF = float("inf")

__all__ = ["RealTime", "Recorder", "ScanLoop", "ScanSample", "Supervisor", "SupervisorFailure"]


class RealTime(Protocol):
    """The real-time layer as the scan loop sees it."""

    @property
    def mode(self) -> str: ...

    @property
    def r(self) -> float: ...

    def update(self, y: float, ok: bool = True) -> float: ...


class Supervisor(Protocol):
    """The supervisory layer: the charts scan once per sample on the newest data."""

    def on_scan(self, sample: ScanSample) -> None: ...


class Recorder(Protocol):
    """A consumer of samples: the session store, a publisher, a CSV writer."""

    def record(self, sample: ScanSample) -> None: ...


class ScanLoop:
    """Plant + real-time layer + supervisor + recorders, on an injected clock.

    Parameters
    ----------
    plant
        The process (simulated, OPC UA, ...).
    realtime
        The real-time layer (:class:`loopdoctor.control.realtime.RealTimeController`).
    clock
        Paces the scans; by default simulated time.
    supervisor
        Optional; its ``on_scan`` runs after u has been written.
    recorders
        Each gets every sample after the supervisor.
    k0
        The index of the first sample (a resumed session continues its count).
    """

    def __init__(
        self,
        plant: Plant,
        realtime: RealTime,
        clock: Clock | None = None,
        supervisor: Supervisor | None = None,
        recorders: Iterable[Recorder] = (),
        k0: int = 0,
    ) -> None:
        self.plant = plant
        self.realtime = realtime
        self.clock: Clock = clock or SimulatedClock()
        self.supervisor = supervisor
        self.recorders = list(recorders)
        self.h = plant.sample_time
        self.k = k0
        self.last: ScanSample | None = None

    @property
    def t(self) -> float:
        """Process time of the next scan, s."""
        return self.k * self.h

    def scan(self) -> ScanSample:
        """One sample period."""
        k = self.k
        t = k * self.h
        self.clock.wait_until(t)
        plant = self.plant
        m = plant.read()
        y = m.y
        ok = m.status == "good" and -_INF < y < _INF
        rt = self.realtime
        u = rt.update(y, ok)
        plant.write(u)
        sample = ScanSample(k, t, y, rt.r, u, rt.mode, m.status, ok, m.link_ok, m.valve_position)
        self.last = sample
        if self.supervisor is not None:
            try:
                self.supervisor.on_scan(sample)
            except Exception as exc:
                # the sample is recorded whatever the supervisor made of it
                for recorder in self.recorders:
                    recorder.record(sample)
                plant.advance()
                self.k = k + 1
                raise SupervisorFailure(exc) from exc
        for recorder in self.recorders:
            recorder.record(sample)
        plant.advance()
        self.k = k + 1
        return sample

    def run(self, samples: int | None = None, until: Callable[[], bool] | None = None) -> int:
        """Scan ``samples`` times, or until ``until()`` is true after a scan.

        Returns the number of scans made.
        """
        if samples is None and until is None:
            raise ValueError("give samples or until")
        n = 0
        while samples is None or n < samples:
            self.scan()
            n += 1
            if until is not None and until():
                break
        return n
