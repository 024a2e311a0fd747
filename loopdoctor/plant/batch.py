"""The one simulator's batch path: many samples per call of the compiled kernel.

:func:`simulate_batch` runs a simulated plant (:mod:`loopdoctor.plant.kernel`)
in manual or under the PID of :mod:`loopdoctor.control.pid` exactly as
:class:`~loopdoctor.control.realtime.RealTimeController` drives it (bumpless
start at the first good sample, back-calculation anti-windup, output limits,
optional rate limit, held output and no derivative step after bad samples);
:func:`run_closed_loop` is the closed-loop run the monitor's data sets use. The
per-sample path that the supervisor drives is
:class:`~loopdoctor.plant.simulated.SimulatedPlant` on the same kernel
(:func:`loopdoctor.runtime.simulate.simulate_scan` runs it through the scan loop);
both give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from loopdoctor.control.params import PIDParameters
from loopdoctor.control.realtime import RealTimeController
from loopdoctor.errors import InputError
from loopdoctor.loopfile import SimulatedPlantConfig
from loopdoctor.plant import kernel as kn
from loopdoctor.plant.simulated import SimulatedPlant

__all__ = ["SimulationResult", "check_run", "run_closed_loop", "simulate_batch"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """Sampled signals of a simulation; y[k] measured at t[k], u[k] held over [t[k], t[k+1]).

    ``valve_position[k]`` is where the valve stands when y[k] is read (before u[k]
    moves it); ``r`` is NaN in manual.
    """

    t: FloatArray
    y: FloatArray
    u: FloatArray
    r: FloatArray
    valve_position: FloatArray

    def write_csv(self, path: str | Path) -> None:
        """Columns t, y, u, r, valve_position with a header row."""
        data = np.column_stack([self.t, self.y, self.u, self.r, self.valve_position])
        np.savetxt(
            path, data, delimiter=",", header="t,y,u,r,valve_position", comments="", fmt="%.10g"
        )


def check_run(samples: int, manual: float | None, pid: PIDParameters | None) -> None:
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise InputError(f"samples = {samples!r}: must be an integer >= 1")
    if manual is not None and pid is not None:
        raise InputError("give either manual or pid, not both")


def _pid_array(rt: RealTimeController, r: float, *, start_on_setpoint: bool) -> FloatArray:
    """The kernel's controller array C for the PID of ``rt`` in automatic at setpoint r."""
    ctl = rt.pid
    assert ctl is not None
    p, h = ctl.params, rt.sample_time
    C = np.zeros(kn.C_SIZE)
    C[kn.C_MODE] = 1.0
    C[kn.C_LO], C[kn.C_HI] = rt.output_limits
    C[kn.C_STEP] = 0.0 if rt.rate_limit is None else rt.rate_limit * h
    C[kn.C_K], C[kn.C_B], C[kn.C_R] = p.K, p.b, r
    # the coefficients of PID._set_coefficients, in its order of operations
    if p.Td > 0:
        C[kn.C_AD] = p.Td / (p.Td + p.N * h)
        C[kn.C_BD] = p.K * p.Td * p.N / (p.Td + p.N * h)
    tt = ctl.tracking_time
    if p.Ti is not None and tt is not None:
        C[kn.C_BI] = p.K * h / p.Ti
        C[kn.C_AO] = h / tt
    C[kn.C_U] = rt.u
    C[kn.C_INIT] = 1.0
    C[kn.C_INIT_ON_R] = 1.0 if start_on_setpoint else 0.0
    return C


def simulate_batch(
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
    """Simulate a plant under a constant manual output or a fixed PID, many samples per call.

    The same numbers as ScanLoop(SimulatedPlant(config, u0), RealTimeController(...))
    driven as :func:`simulate_scan` does: the controller starts in manual at u0;
    with ``pid`` it goes to automatic before the first sample with the setpoint
    (default: y(0)) and the plant is told it is installed at t = 0
    (``after_installed`` events count from there); else it steps to ``manual``
    (default u0).

    Parameters
    ----------
    config
        The plant.
    samples
        The number of samples N ≥ 1 (t = 0, h, …, (N − 1)h).
    u0
        The operating point the plant starts stationary at, %.
    output_limits
        (u_min, u_max), %.
    manual
        The constant manual output, % (clipped to the limits), or
    pid
        the PID parameters of the automatic mode.
    setpoint
        The PID's setpoint r, engineering units; default the y read at t = 0.
    rate_limit
        Largest |u(k) − u(k−1)|/h, %/s, or None.
    tracking_time
        The anti-windup tracking time Tt, s, or None for the PID's default.
    installed
        Whether the plant is told it is installed at t = 0; default: with a PID.

    Returns
    -------
    SimulationResult
        t (s), y, u (%), r, valve_position (%).
    """
    check_run(samples, manual, pid)
    h = config.sample_time
    rt = RealTimeController(  # the general path's checks and errors
        sample_time=h,
        output_limits=output_limits,
        u0=u0,
        rate_limit=rate_limit,
        tracking_time=tracking_time,
    )
    plant = SimulatedPlant(config, u0=rt.u)
    n = samples
    commands = np.zeros(n)
    if pid is not None:
        rt.set_auto(pid, setpoint=plant.read().y if setpoint is None else setpoint)
        C = _pid_array(rt, rt.r, start_on_setpoint=False)
    else:
        rt.set_manual(u0 if manual is None else manual)
        C = np.zeros(kn.C_SIZE)
        C[kn.C_LO], C[kn.C_HI] = rt.output_limits
        C[kn.C_STEP] = 0.0 if rate_limit is None else rate_limit * h
        C[kn.C_U] = rt.u
        commands[:] = rt.manual.output
    if pid is not None if installed is None else installed:
        plant.installed()
    y, u, x = np.empty(n), np.empty(n), np.empty(n)
    plant.run(C, commands, n, y, u, x)
    return SimulationResult(
        t=np.arange(n, dtype=np.float64) * h, y=y, u=u, r=np.full(n, rt.r), valve_position=x
    )


def run_closed_loop(
    plant: SimulatedPlantConfig,
    pid: PIDParameters,
    duration: float,
    *,
    u0: float = 50.0,
    setpoint: float | None = None,
    output_limits: tuple[float, float] = (0.0, 100.0),
) -> SimulationResult:
    """The plant under the PID in automatic for ``duration`` s (the monitor's data sets).

    round(duration/h) samples.  The setpoint defaults to the noise-free
    stationary output at u0; the PID starts with output u0 whatever the first
    reading (I = u0 − K (b r − y(0))).  ``after_installed`` events do not fire
    (the loop is never "installed").

    Parameters
    ----------
    plant
        The simulated plant (process, valve, noise, events).
    pid
        The controller; K carries the sign of the process gain.
    duration
        s.
    u0
        %: the plant starts stationary at this control signal.
    setpoint
        Units of y; default: the stationary output at u0.
    output_limits
        %.
    """
    h = plant.sample_time
    n = round(duration / h)
    if n < 1:
        raise InputError(f"duration = {duration!r}: shorter than one sample")
    sim = SimulatedPlant(plant, u0)
    r = sim.process_output() if setpoint is None else float(setpoint)
    rt = RealTimeController(sample_time=h, output_limits=output_limits, u0=u0)
    rt.set_auto(pid, setpoint=r)
    C = _pid_array(rt, r, start_on_setpoint=True)
    y, u, x = np.empty(n), np.empty(n), np.empty(n)
    sim.run(C, np.zeros(n), n, y, u, x)
    return SimulationResult(
        t=np.arange(n, dtype=np.float64) * h, y=y, u=u, r=np.full(n, r), valve_position=x
    )
