"""The valve fit through the process dynamics: exact valve positions, exact sampled
responses, and known valves recovered from records of known processes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from loopdoctor.analysis.ramp import design_ramp
from loopdoctor.analysis.valve_fit import fit_valve_models
from loopdoctor.analysis.valve_model import _dynamics, _pulse_filter, valve_positions
from loopdoctor.loopfile import ProcessConfig, SimulatedPlantConfig
from loopdoctor.model import ProcessModel
from loopdoctor.plant.valve import StictionValve
from tests.analysis.signals import backlash, open_loop, plant, stiction


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(st.floats(-3, 3), min_size=1, max_size=80),
    lag=st.floats(0.0, 2.0),
    jump=st.floats(0.0, 2.0),
    hold=st.booleans(),
)
def test_positions_match_the_plants_stiction_valve(
    steps: list[float], lag: float, jump: float, hold: bool
) -> None:
    # ramps (repeated increments), stops (zero steps) and reversals
    inc = np.repeat(np.round(steps, 2), 3 if hold else 1)
    u = 50 + np.cumsum(inc)
    valve = StictionValve(float(u[0]), 2 * lag + jump, jump)
    expected = [valve.update(float(v)) for v in u]
    assert np.allclose(valve_positions(u, lag, jump), expected, atol=1e-9)


@pytest.mark.parametrize(
    ("structure", "theta", "h"),
    [
        ("sopdt", (10.3, math.log(10.0), math.log(4.0)), 1.0),
        ("sopdt", (7.0, math.log(3.0), math.log(3.0)), 1.0),  # a double lag
        ("sopdt", (2.5, math.log(600.0), math.log(120.0)), 5.0),
        ("lags3", (10.0, math.log(10.0), math.log(10.0), math.log(10.0)), 1.0),
        ("sopdt_zero", (1.0, math.log(5.0), math.log(5.0), -5.0), 0.5),  # RHP zero
    ],
)
def test_pulse_filter_is_the_exact_sampled_response(
    structure: str, theta: tuple[float, ...], h: float
) -> None:
    rng = np.random.default_rng(2)
    w = 40 + np.cumsum(rng.standard_normal(300))
    th = np.array(theta)
    b, a = _pulse_filter(th, h, structure)
    # against the simulator's own exact sampling of the same transfer function
    m = _dynamics(th, structure)
    run = open_loop(plant(1.0, m.delay, m.time_constants, h, zeros=m.zero_time_constants), w)
    y = signal.lfilter(b, a, w - w[0]) + w[0]
    assert np.max(np.abs(y - run.y)) < 1e-9 * np.max(np.abs(run.y))


def _ramp(model: ProcessModel, h: float, **kw: float) -> np.ndarray:
    d = design_ramp(
        u0=50.0,
        static_gain=model.gain,
        dead_time=model.delay,
        time_constant=sum(model.time_constants),
        allowed_deviation_y=10.0 * abs(model.gain),
        allowed_deviation_u=10.0,
        sample_time=h,
        probe_count=8,
        **kw,
    )
    return np.array([d.command(t) for t in np.arange(0.0, d.duration, h) + h])


@pytest.mark.parametrize(("S", "J"), [(1.5, 0.0), (2.0, 1.0), (1.0, 1.0)])
def test_noise_free_sopdt_recovers_the_valve(S: float, J: float) -> None:
    # the model's own structure, no noise
    true = ProcessModel.from_time_constants(-1.3, 4.0, (12.0, 3.0))
    u = _ramp(true, 0.5)
    cfg = plant(-1.3, 4.0, (12.0, 3.0), 0.5, valve=stiction(S, J), bias=80.0)
    r = open_loop(cfg, u)
    fits = fit_valve_models(
        r.y,
        r.u,
        0.5,
        start=ProcessModel.from_time_constants(-1.0, 6.0, (13.0,)),
        phi=0.0,
        stuck_max=5.0,
    )
    best = fits.stiction if J > 0 else fits.backlash
    # to 1 % of the stuck band: the search's own tolerance on a non-smooth model
    assert best.stiction == pytest.approx(S, abs=0.02)
    assert best.slip_jump == pytest.approx(J, abs=0.02)
    assert best.model.gain == pytest.approx(-1.3, rel=3e-3)
    tar = best.model.delay + sum(best.model.time_constants) - sum(best.model.zero_time_constants)
    assert tar == pytest.approx(19.0, rel=1e-2)
    assert fits.lr_valve > 1e3
    if J > 0:
        assert fits.lr_slip > 1e3
    else:
        assert fits.lr_slip < 1e-3 * fits.lr_valve


def test_slow_process_many_samples_is_decimated_and_still_exact() -> None:
    # 2.5 e^{-60s}/((1 + 600s)(1 + 120s)) at h = 5 s: 156 samples per time scale
    true = ProcessModel.from_time_constants(2.5, 60.0, (600.0, 120.0))
    u = _ramp(true, 5.0)
    r = open_loop(plant(2.5, 60.0, (600.0, 120.0), 5.0, valve=backlash(2.0), bias=60.0), u)
    fits = fit_valve_models(
        r.y,
        r.u,
        5.0,
        start=ProcessModel.from_time_constants(2.5, 150.0, (650.0,)),
        phi=0.0,
        stuck_max=5.0,
    )
    assert fits.backlash.stiction == pytest.approx(2.0, abs=0.02)
    assert fits.whitened_samples < r.y.size / 4  # blocks of five samples


def test_white_noise_innovation_variance_and_no_slip_for_backlash() -> None:
    true = ProcessModel.from_time_constants(0.9, 10.0, (20.0, 8.0))
    u = _ramp(true, 1.0, noise_std=0.1)
    r = open_loop(plant(0.9, 10.0, (20.0, 8.0), 1.0, valve=backlash(1.0), noise_std=0.1, seed=4), u)
    fits = fit_valve_models(
        r.y,
        r.u,
        1.0,
        start=ProcessModel.from_time_constants(0.9, 14.0, (24.0,)),
        phi=0.0,
        stuck_max=4.0,
    )
    # the whitened residual is the white measurement noise
    assert math.sqrt(fits.innovation_variance) == pytest.approx(0.1, rel=0.1)
    assert fits.phi < 0.1
    assert fits.backlash.stiction == pytest.approx(1.0, abs=4 * 2 * fits.backlash_lag_uncertainty)
    assert fits.lr_slip < 13.8


def _underdamped(
    T: float, zeta: float, delay: float, h: float, **kw: object
) -> SimulatedPlantConfig:
    base = plant(1.0, delay, (1.0,), h, **kw)  # type: ignore[arg-type]
    proc = ProcessConfig(
        gain=float(kw.get("gain", 1.0)),  # type: ignore[arg-type]
        delay=delay,
        num=(1.0,),
        den=(T * T, 2.0 * zeta * T, 1.0),
        bias=base.process.bias if base.process is not None else 0.0,
    )
    return dataclasses.replace(base, process=proc)


def test_underdamped_pulse_filter_is_the_exact_sampled_response() -> None:
    rng = np.random.default_rng(5)
    w = 40 + np.cumsum(rng.standard_normal(300))
    T, zeta, L, h = 6.0, 0.3, 3.3, 0.7
    b, a = _pulse_filter(np.array([L, math.log(T), math.log(zeta)]), h, "under")
    run = open_loop(_underdamped(T, zeta, L, h), w)
    y = signal.lfilter(b, a, w - w[0]) + w[0]
    assert np.max(np.abs(y - run.y)) < 1e-9 * np.max(np.abs(run.y))


@pytest.mark.parametrize("zeta", [0.3, 0.6])
def test_a_ringing_process_with_backlash_shows_no_slip_jump(zeta: float) -> None:
    # an underdamped process's overshoot is not a slip jump: the fit has a ringing structure
    T, L, h, d = 8.0, 4.0, 0.5, 2.0
    true = ProcessModel.from_time_constants(1.0, L, (zeta * T, zeta * T))
    u = _ramp(true, h, noise_std=0.05)
    cfg = dataclasses.replace(
        _underdamped(T, zeta, L, h, noise_std=0.05, seed=3), valve=backlash(d)
    )
    r = open_loop(cfg, u)
    fits = fit_valve_models(
        r.y,
        r.u,
        h,
        start=ProcessModel.from_time_constants(1.0, 6.0, (2 * zeta * T,)),
        phi=0.0,
        stuck_max=5.0,
    )
    assert fits.lr_slip < 13.8
    assert fits.backlash.stiction == pytest.approx(d, abs=0.1)
    assert fits.backlash.model.gain == pytest.approx(1.0, rel=0.03)
