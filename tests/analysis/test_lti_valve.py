"""The sampled model simulation and the valve models against independent truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from loopdoctor.analysis.fit import Experiment, fit_model
from loopdoctor.analysis.valve import backlash_position, stiction_position
from loopdoctor.model import DiscreteStepper, ProcessModel
from loopdoctor.plant.valve import BacklashValve, StictionValve
from tests.analysis.signals import open_loop, plant


def test_step_response_matches_scipy() -> None:
    m = ProcessModel.from_time_constants(1.0, 0.0, (5.0, 7.0, 1.0), (2.0,))
    t = np.arange(0, 100, 0.1)
    _, ref = signal.step(signal.lti([2, 1], np.polymul(np.polymul([5, 1], [7, 1]), [1, 1])), T=t)
    assert np.max(np.abs(m.unit_step(t) - ref)) < 1e-9


@pytest.mark.parametrize(
    ("K", "L", "tcs", "zeros", "h"),
    [
        (0.9, 10.3, (10.0, 10.0, 10.0), (), 1.0),
        (-2.0, 0.0, (5.0,), (), 0.5),
        (1.0, 3.7, (4.0, 2.0), (-1.5,), 1.0),  # right-half-plane zero
        (1.3, 2.0, (5.0,) * 8, (), 2.0),
    ],
)
def test_simulation_matches_the_simulator(
    K: float, L: float, tcs: tuple[float, ...], zeros: tuple[float, ...], h: float
) -> None:
    rng = np.random.default_rng(1)
    u = 50 + np.cumsum(rng.standard_normal(400))
    run = open_loop(plant(K, L, tcs, h, zeros=zeros), u)
    m = ProcessModel.from_time_constants(K, L, tcs, zeros)
    y = K * u[0] + m.simulate(u, h)
    assert np.max(np.abs(y - run.y)) < 1e-8 * max(1.0, np.max(np.abs(run.y)))
    rec = DiscreteStepper(m.discretise(h))
    out = []
    for uk in u:
        out.append(rec.output())
        rec.update(float(uk) - u[0])
    assert np.max(np.abs(K * u[0] + np.array(out) - run.y)) < 1e-8 * np.max(np.abs(run.y))


def test_fopdt_ultimate_point_closed_form() -> None:
    K, L, T = 2.0, 3.0, 7.0
    _up = ProcessModel.from_time_constants(K, L, (T,)).ultimate_point()
    ku, tu = _up.gain, _up.period
    w = 2 * math.pi / tu
    assert w * L + math.atan(w * T) == pytest.approx(math.pi, abs=1e-9)
    assert ku == pytest.approx(math.sqrt(1 + (w * T) ** 2) / K, rel=1e-9)


@pytest.mark.parametrize("structure", ["fopdt", "sopdt"])
def test_fit_recovers_its_own_structure(structure: str) -> None:
    tcs = (12.0,) if structure == "fopdt" else (12.0, 4.0)
    true = ProcessModel.from_time_constants(-1.4, 6.3, tcs)
    t = np.arange(600.0)
    u = 30 + 4 * np.sign(np.sin(2 * math.pi * t / 150))
    y = 7.0 + true.simulate(u, 1.0)
    fit = fit_model([Experiment.of(t, y, u)], structure)
    assert fit.gain == pytest.approx(-1.4, rel=1e-4)
    assert fit.delay == pytest.approx(6.3, abs=0.01)
    assert fit.time_constants == pytest.approx(tcs, rel=1e-3)
    cfg = fit.process_config()
    # stationary at y = 7 with u[0] = 30 before the start: y = bias + K·u
    assert cfg.bias == pytest.approx(7.0 - (-1.4) * 30.0, rel=1e-6)
    assert cfg.gain == fit.gain and cfg.time_constants == fit.time_constants


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(st.floats(-3, 3), min_size=5, max_size=60),
    d=st.floats(0.0, 4.0),
    S=st.floats(0.0, 4.0),
    frac=st.floats(0.0, 1.0),
)
def test_valves_match_the_plant_and_stay_within_their_play(
    steps: list[float], d: float, S: float, frac: float
) -> None:
    u = 50 + np.cumsum(np.round(steps, 1))  # includes stops (zero steps)
    J = frac * S
    xb = backlash_position(u, d)
    bv = BacklashValve(float(u[0]), d)
    assert np.allclose(xb, [bv.update(float(v)) for v in u])
    assert np.all(np.abs(xb - u) <= d / 2 + 1e-9)
    xs = stiction_position(u, S, J)
    sv = StictionValve(float(u[0]), S, J)
    assert np.allclose(xs, [sv.update(float(v)) for v in u])
    assert np.all(np.abs(xs - u) <= (S + J) / 2 + 1e-9)
