"""Hägglund's detector on the paper's process in closed loop: delay and false alarms.

A batch of runs of G(s) = 0.9 e^{-10s}/(1 + 10s)^3 under a kappa-tau PID
(K = 0.88, Ti = 26 s, Td = 6.9 s), h = 1 s, parameters from
:func:`parameters_from_tuning` (Tu from the model, the noise as configured):

* external sinusoidal loads of several periods and amplitudes at several noise
  levels: detection delay in periods after the load starts (— = never);
* healthy valve, noise (std and filter time constant varied) and a load step
  every hour: false alarms per 100 h.
"""

from __future__ import annotations

import time

import numpy as np

from loopdoctor.control.params import PIDParameters
from loopdoctor.loopfile import EventConfig, NoiseConfig, ProcessConfig, SimulatedPlantConfig
from loopdoctor.model import ProcessModel
from loopdoctor.monitor.detector import parameters_from_tuning
from loopdoctor.monitor.offline import detect
from loopdoctor.runtime.simulate import run_closed_loop

PROCESS = ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0), bias=14.0)
PID_KT = PIDParameters(K=0.88, Ti=26.0, Td=6.9)
ONSET = 1000.0


def _error(noise: NoiseConfig, events: tuple[EventConfig, ...], duration: float, seed: int):
    plant = SimulatedPlantConfig(
        sample_time=1.0, process=PROCESS, seed=seed, noise=noise, events=events
    )
    rec = run_closed_loop(plant, PID_KT, duration, u0=40.0)
    return rec.r - rec.y


def main() -> None:
    tu = ProcessModel.from_config(PROCESS).ultimate_point().period
    t0 = time.perf_counter()
    print(
        f"Tu = {tu:.1f} s; delay in periods after a load sine starts (— = no alarm in 30 periods)"
    )
    print(
        f"{'noise std':>9} {'Tf s':>5} {'a':>5} | "
        + " ".join(f"{f'P={p:g}Tu A={a:g}%':>14}" for p in (1.0, 2.5, 5.0) for a in (1.0, 3.0))
    )
    for std, tf in ((0.05, 0.0), (0.22, 10.0), (0.5, 10.0)):
        params = parameters_from_tuning(
            sample_time=1.0, noise_std=std, noise_time_constant=tf, ultimate_period=tu, pid=PID_KT
        )
        cells = []
        for pf in (1.0, 2.5, 5.0):
            for amp in (1.0, 3.0):
                period = pf * tu
                ev = (EventConfig(kind="load_sine", at=ONSET, amplitude=amp, period=period),)
                e = _error(NoiseConfig(std, tf), ev, ONSET + 30 * period, seed=3)
                res = detect(e, params)
                late = [a for a in res.alarms if a.time >= ONSET]
                cells.append(f"{(late[0].time - ONSET) / period:14.1f}" if late else f"{'—':>14}")
        print(f"{std:9.2f} {tf:5.0f} {params.acceptable_amplitude:5.2f} | " + " ".join(cells))
    print()
    print(
        f"{'noise std':>9} {'Tf s':>5} {'hours':>6} {'alarms':>6} {'per 100 h':>9} {'max count':>9}"
    )
    rng = np.random.default_rng(7)
    for std, tf in ((0.05, 0.0), (0.22, 10.0), (0.22, 30.0), (0.5, 10.0)):
        params = parameters_from_tuning(
            sample_time=1.0, noise_std=std, noise_time_constant=tf, ultimate_period=tu, pid=PID_KT
        )
        hours = 48.0
        steps = tuple(
            EventConfig(kind="load_step", at=float(t), size=float(s))
            for t, s in zip(
                np.arange(1800.0, hours * 3600, 3600.0),
                rng.choice([-5.0, -3.0, 3.0, 5.0], int(hours)),
                strict=False,
            )
        )
        res = detect(_error(NoiseConfig(std, tf), steps, hours * 3600, seed=5), params)
        n = len(res.alarms)
        print(
            f"{std:9.2f} {tf:5.0f} {hours:6.0f} {n:6d} {100 * n / hours:9.1f} {res.max_count:9.2f}"
        )
    print(f"\n({time.perf_counter() - t0:.0f} s)")
