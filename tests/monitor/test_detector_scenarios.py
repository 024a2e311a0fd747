"""The detector on the paper's process in closed loop (the supervision scenarios).

G(s) = 0.9 e^{-10 s}/(1 + 10 s)^3, noise std 0.22 through a 10 s filter, h = 1 s,
a kappa-tau PID for Ms = 1.4 from Ku, Tu and κ = 1/(Kp·Ku) (Åström & Hägglund,
PID Controllers, 1995, Table 7.7, frequency-response method): K = 0.88,
Ti = 26 s, Td = 6.9 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopdoctor.control.params import PIDParameters
from loopdoctor.loopfile import (
    EventConfig,
    NoiseConfig,
    ProcessConfig,
    SimulatedPlantConfig,
    ValveConfig,
)
from loopdoctor.model import ProcessModel
from loopdoctor.monitor.detector import OscillationDetector, parameters_from_tuning
from loopdoctor.monitor.offline import detect
from loopdoctor.runtime.simulate import run_closed_loop

PROCESS = ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0), bias=14.0)
PID_KT = PIDParameters(K=0.88, Ti=26.0, Td=6.9, N=10.0)
NOISE = NoiseConfig(std=0.22, time_constant=10.0)


def _plant(valve: ValveConfig | None = None, events: tuple[EventConfig, ...] = (), seed: int = 11):
    return SimulatedPlantConfig(
        sample_time=1.0,
        process=PROCESS,
        seed=seed,
        noise=NOISE,
        valve=valve or ValveConfig(),
        events=events,
    )


def _params():
    tu = ProcessModel.from_config(PROCESS).ultimate_point().period
    return parameters_from_tuning(
        sample_time=1.0,
        noise_std=0.22,
        noise_time_constant=10.0,
        ultimate_period=tu,
        pid=PID_KT,
    )


def _error(plant: SimulatedPlantConfig, duration: float) -> np.ndarray:
    rec = run_closed_loop(plant, PID_KT, duration, u0=40.0)
    return rec.r - rec.y


def test_ultimate_point_of_the_paper_process() -> None:
    # phase: −10ω − 3·atan(10ω) = −π  →  ω_u = 0.0916 rad/s
    up = ProcessModel.from_config(PROCESS).ultimate_point()
    w = 2 * math.pi / up.period
    assert -10 * w - 3 * math.atan(10 * w) == pytest.approx(-math.pi, abs=1e-9)
    assert up.gain == pytest.approx((1 + (10 * w) ** 2) ** 1.5 / 0.9, rel=1e-9)


def test_healthy_valve_24_hours_of_noise_and_load_steps_never_alarms() -> None:
    rng = np.random.default_rng(5)
    steps = tuple(
        EventConfig(kind="load_step", at=float(t), size=float(s))
        for t, s in zip(
            np.arange(1800.0, 86400.0, 3600.0), rng.choice([-5.0, -3.0, 3.0, 5.0], 24), strict=True
        )
    )
    e = _error(_plant(events=steps), 86400.0)
    det = OscillationDetector(_params())
    assert [a for x in e.tolist() if (a := det.update(x))] == []
    assert detect(e, _params()).max_count < 0.6 * 10


def test_sticky_valve_alarms_within_a_few_periods() -> None:
    valve = ValveConfig(model="stiction", stiction=2.0, slip_jump=1.0)
    kick = (EventConfig(kind="load_step", at=100.0, size=2.0),)
    e = _error(_plant(valve=valve, events=kick), 6000.0)
    res = detect(e, _params())
    assert res.alarms
    first = res.alarms[0]
    assert first.time - 100.0 < 10 * first.period


def test_external_sinusoidal_load_alarms_with_its_period() -> None:
    sine = (EventConfig(kind="load_sine", at=1000.0, amplitude=2.0, period=300.0),)
    res = detect(_error(_plant(events=sine), 6000.0), _params())
    assert res.alarms
    assert res.alarms[0].period == pytest.approx(300.0, rel=0.1)


def test_tripled_process_gain_alarms_near_the_ultimate_period() -> None:
    gain = (EventConfig(kind="gain", at=1000.0, factor=3.0),)
    res = detect(_error(_plant(events=gain), 6000.0), _params())
    assert res.alarms
    assert res.alarms[0].time < 1000.0 + 3000.0
    # a loop at its stability limit oscillates near the (new) crossover, within Tu ± 20 %
    assert res.alarms[0].period == pytest.approx(
        ProcessModel.from_config(PROCESS).ultimate_point().period, rel=0.2
    )
