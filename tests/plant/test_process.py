"""The sampled process against the exact continuous response at the sample instants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from loopdoctor.loopfile import ProcessConfig, SimulatedPlantConfig
from loopdoctor.plant.simulated import run_open_loop


def _step(process: ProcessConfig, h: float, n: int, size: float = 1.0) -> np.ndarray:
    """y(k) of the simulator after a step from rest at 0 to ``size`` at k = 0."""
    cfg = SimulatedPlantConfig(sample_time=h, process=process)
    return run_open_loop(cfg, np.full(n, size), u0=0.0).y


def test_paper_process_step_is_exact() -> None:
    # 0.9 e^{-10 s} / (1 + 10 s)^3: y(t) = 0.9 (1 - e^{-x}(1 + x + x^2/2)), x = (t - 10)/10
    proc = ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0))
    y = _step(proc, 1.0, 200)
    t = np.arange(200.0)
    x = np.clip((t - 10.0) / 10.0, 0.0, None)
    exact = 0.9 * (1.0 - np.exp(-x) * (1.0 + x + x**2 / 2.0))
    assert_allclose(y, exact, atol=1e-9, rtol=0)


@pytest.mark.parametrize(("delay", "h"), [(2.3, 1.0), (0.37, 0.5), (7.0, 2.0), (0.0, 1.0)])
def test_first_order_fractional_delay_is_exact(delay: float, h: float) -> None:
    T, K = 6.0, -1.7
    proc = ProcessConfig(gain=K, delay=delay, time_constants=(T,))
    y = _step(proc, h, 60, size=2.0)
    t = np.arange(60) * h
    exact = np.where(t >= delay, 2.0 * K * (1.0 - np.exp(-(t - delay) / T)), 0.0)
    assert_allclose(y, exact, atol=1e-9, rtol=0)


def test_zero_and_num_den_forms_agree_with_scipy() -> None:
    # (1 - 4 s) / ((1 + 5 s)(1 + 2 s)) with a 1.5 s delay, step at t = 0
    a = ProcessConfig(gain=1.0, delay=1.5, time_constants=(5.0, 2.0), zeros=(-4.0,))
    b = ProcessConfig(gain=1.0, delay=1.5, num=(-4.0, 1.0), den=(10.0, 7.0, 1.0))
    ya, yb = _step(a, 0.5, 80), _step(b, 0.5, 80)
    assert_allclose(ya, yb, atol=1e-12)
    t = np.arange(80) * 0.5
    _, ys = signal.step(signal.lti([-4.0, 1.0], [10.0, 7.0, 1.0]), T=t)
    exact = np.r_[np.zeros(3), ys[:-3]]  # the delay is three samples
    assert_allclose(ya, exact, atol=1e-9)
    assert ya[int(1.5 / 0.5) + 1] < 0  # the right-half-plane zero: inverse response


def test_steady_state_start_and_bias() -> None:
    proc = ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0), bias=14.0)
    y = run_open_loop(SimulatedPlantConfig(1.0, proc), np.full(50, 40.0)).y
    for v in y:
        assert math.isclose(v, 14.0 + 0.9 * 40.0, abs_tol=1e-9)


def test_plant_starts_stationary_without_noise() -> None:
    cfg = SimulatedPlantConfig(
        sample_time=1.0,
        process=ProcessConfig(gain=2.0, delay=3.0, time_constants=(8.0, 3.0), bias=1.0),
    )
    run = run_open_loop(cfg, np.full(30, 25.0))
    assert_allclose(run.y, 51.0, atol=1e-9)
