"""What-if simulation of a loop file: manual or a fixed PID, for ``loopdoctor simulate``.

The plant starts stationary at the setup's operating point.  With a PID the
controller is in automatic from t = 0 with the setpoint at the starting y (so
``after_installed`` events count from t = 0); in manual they never fire.

Two engines, one simulator (:mod:`loopdoctor.plant.kernel`):

- ``"batch"`` (the default): :func:`simulate_batch` advances the plant and the
  PID in the compiled loop, many samples per call (the PID of
  :mod:`loopdoctor.control.pid` driven as :class:`RealTimeController` drives it:
  bumpless start at the first good sample, back-calculation anti-windup, output
  limits, optional rate limit, held output and no derivative step after bad
  samples);
- ``"scan"``: :func:`simulate_scan`, the general path the supervisor runs
  (:class:`~loopdoctor.runtime.scan.ScanLoop` +
  :class:`~loopdoctor.plant.simulated.SimulatedPlant` +
  :class:`~loopdoctor.control.realtime.RealTimeController`), one sample per
  call of the same kernel.

Both give the same numbers (``tests/runtime/test_simulate_batch.py``).
:func:`run_closed_loop` is the batch run the monitor's data sets use; both batch
functions live in :mod:`loopdoctor.plant.batch` (below the runtime) and are
re-exported here.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from loopdoctor.control.params import PIDParameters
from loopdoctor.control.realtime import RealTimeController
from loopdoctor.errors import UsageError
from loopdoctor.loopfile import LoopFile, SimulatedPlantConfig
from loopdoctor.plant.batch import SimulationResult, check_run, run_closed_loop, simulate_batch
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime.scan import ScanLoop, ScanSample

__all__ = [
    "ENGINES",
    "Engine",
    "SimulationResult",
    "run_closed_loop",
    "simulate",
    "simulate_batch",
    "simulate_scan",
]

Engine = Literal["batch", "scan"]
ENGINES: tuple[Engine, ...] = ("batch", "scan")
FloatArray = NDArray[np.float64]


class _Arrays:
    def __init__(self, n: int) -> None:
        self.t = np.empty(n)
        self.y = np.empty(n)
        self.u = np.empty(n)
        self.r = np.empty(n)
        self.x = np.empty(n)
        self.i = 0

    def record(self, s: ScanSample) -> None:
        i = self.i
        self.t[i], self.y[i], self.u[i], self.r[i] = s.t, s.y, s.u, s.r
        self.x[i] = math.nan if s.valve_position is None else s.valve_position
        self.i = i + 1


def simulate_scan(
    config: SimulatedPlantConfig,
    samples: int,
    *,
    u0: float,
    output_limits: tuple[float, float] = (0.0, 100.0),
    manual: float | None = None,
    pid: PIDParameters | None = None,
    setpoint: float | None = None,
    rate_limit: float | None = None,
    tracking_time: float | None = None,
    installed: bool | None = None,
) -> SimulationResult:
    """The general path: N scans of ScanLoop(SimulatedPlant, RealTimeController).

    The arguments and the result are those of :func:`simulate_batch`.  The
    controller starts in manual at u0; with ``pid`` it goes to automatic before
    the first sample with the setpoint (default: y read at t = 0); else it
    steps to ``manual`` (default u0).  With ``installed`` (default: with a PID)
    the plant is told it is installed at t = 0.
    """
    check_run(samples, manual, pid)
    plant = SimulatedPlant(config, u0=u0)
    rt = RealTimeController(
        sample_time=config.sample_time,
        output_limits=output_limits,
        u0=u0,
        rate_limit=rate_limit,
        tracking_time=tracking_time,
    )
    arrays = _Arrays(samples)
    scan = ScanLoop(plant, rt, recorders=[arrays])
    if pid is not None:
        y0 = plant.read().y
        rt.set_auto(pid, setpoint=y0 if setpoint is None else setpoint)
    else:
        rt.set_manual(u0 if manual is None else manual)
    if pid is not None if installed is None else installed:
        plant.installed()
    scan.run(samples=samples)
    return SimulationResult(t=arrays.t, y=arrays.y, u=arrays.u, r=arrays.r, valve_position=arrays.x)


def simulate(
    loop: LoopFile,
    duration: float,
    manual: float | None = None,
    pid: PIDParameters | None = None,
    setpoint: float | None = None,
    *,
    engine: Engine = "batch",
) -> SimulationResult:
    """Simulate a loop for ``duration`` s of process time.

    Parameters
    ----------
    loop
        A loop file with a simulated plant.
    duration
        Process time, s.
    manual
        A constant control signal, % (default: the operating point), or
    pid
        a PID in automatic from the start (bumpless from the operating point).
    setpoint
        The PID's setpoint; by default the stationary y at the operating point.
    engine
        ``"batch"`` (the compiled loop, default) or ``"scan"`` (the general scan
        loop): the same numbers.
    """
    if not isinstance(loop.plant, SimulatedPlantConfig):
        raise UsageError('simulate needs a loop file with [plant] type = "simulated"')
    if not (math.isfinite(duration) and duration > 0):
        raise UsageError(f"--duration {duration!r}: must be > 0 s")
    if manual is not None and pid is not None:
        raise UsageError("give either --manual or --pid, not both")
    if engine not in ENGINES:
        raise UsageError(f"engine {engine!r}: must be one of {', '.join(ENGINES)}")
    setup = loop.setup
    lo, hi = setup.output_limits
    if manual is not None and not lo <= manual <= hi:
        raise UsageError(f"--manual {manual!r}: must lie within output_limits [{lo:g}, {hi:g}]")
    h = loop.plant.sample_time
    n = math.floor(duration / h + 1e-9) + 1
    run = simulate_batch if engine == "batch" else simulate_scan
    return run(
        loop.plant,
        n,
        u0=setup.operating_point_u,
        output_limits=setup.output_limits,
        manual=manual,
        pid=pid,
        setpoint=setpoint,
    )
