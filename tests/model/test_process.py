"""Process model: ultimate point, frequency and step response against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy import optimize, signal

from loopdoctor.loopfile import ProcessConfig
from loopdoctor.model import ModelInputError, ProcessModel, as_process_model


def test_paper_process_ultimate_point() -> None:
    # 0.9 e^{-10s}/(1+10s)^3: ω·10 + 3·atan(10ω) = π; the paper's Ku = 2.772, Tu = 68.57 s
    g = ProcessModel.from_time_constants(0.9, 10.0, (10.0, 10.0, 10.0))
    u = g.ultimate_point()
    assert u.gain == pytest.approx(2.772, abs=5e-4)
    assert u.period == pytest.approx(68.57, abs=5e-3)
    assert u.frequency * 10 + 3 * math.atan(10 * u.frequency) == pytest.approx(math.pi, abs=1e-10)


@pytest.mark.parametrize(("L", "T"), [(1.0, 20.0), (5.0, 5.0), (19.0, 1.0), (0.3, 0.1)])
def test_fopdt_ultimate_point_closed_form(L: float, T: float) -> None:
    # ωu L + atan(ωu T) = π, Ku = sqrt(1 + (ωu T)^2)/K
    K = 1.7
    w = optimize.brentq(lambda x: x * L + math.atan(x * T) - math.pi, 1e-9, math.pi / L)
    u = ProcessModel.fopdt(K, L, T).ultimate_point()
    assert u.frequency == pytest.approx(w, rel=1e-10)
    assert u.gain == pytest.approx(math.sqrt(1 + (w * T) ** 2) / K, rel=1e-10)


def test_third_order_lag_ultimate_point() -> None:
    # 1/(1+sT)^3: 3 atan(ωT) = π → ωT = √3, |G| = 1/8
    u = ProcessModel.from_time_constants(2.0, 0.0, (4.0, 4.0, 4.0)).ultimate_point()
    assert u.frequency == pytest.approx(math.sqrt(3) / 4.0, rel=1e-12)
    assert u.gain == pytest.approx(8.0 / 2.0, rel=1e-10)


def test_pure_delay_ultimate_point_and_negative_gain() -> None:
    u = ProcessModel(gain=-0.5, delay=3.0).ultimate_point()
    assert u.frequency == pytest.approx(math.pi / 3.0)
    assert u.gain == pytest.approx(2.0)  # a magnitude


def test_underdamped_ultimate_point_against_unwrapped_grid() -> None:
    g = ProcessModel.from_polynomials(1.0, [1.0], [25.0, 4.0, 1.0], delay=2.0)
    w = np.linspace(1e-4, 1.0, 400001)
    s = 1j * w
    ph = np.unwrap(np.angle(np.exp(-2 * s) / (25 * s**2 + 4 * s + 1)))
    i = int(np.argmax(ph <= -math.pi))
    assert g.ultimate_point().frequency == pytest.approx(w[i], abs=3e-6)


def test_first_order_without_delay_has_no_ultimate_point() -> None:
    with pytest.raises(ModelInputError, match="no ultimate point"):
        ProcessModel.fopdt(1.0, 0.0, 5.0).ultimate_point()


def test_frequency_response_matches_polynomial_form() -> None:
    g = ProcessModel.from_time_constants(1.3, 2.0, (10.0, 3.0, 1.0), (6.0, -2.0))
    w = np.geomspace(1e-3, 10, 50)
    s = 1j * w
    num = np.polyval(np.polymul([6.0, 1.0], [-2.0, 1.0]), s)
    den = np.polyval(np.polymul(np.polymul([10.0, 1.0], [3.0, 1.0]), [1.0, 1.0]), s)
    assert_allclose(g.frequency_response(w), 1.3 * num / den * np.exp(-2 * s), rtol=1e-12)


def test_step_response_of_fopdt_is_exact() -> None:
    g = ProcessModel.fopdt(2.0, 3.0, 5.0)
    t = np.linspace(0, 40, 401)
    expected = np.where(t >= 3.0, 2.0 * (1 - np.exp(-(t - 3.0) / 5.0)), 0.0)
    assert_allclose(g.step_response(t), expected, atol=1e-12)


@pytest.mark.parametrize(
    ("num", "den"),
    [
        ([1.0], [25.0, 4.0, 1.0]),  # underdamped
        ([-5.0, 1.0], [125.0, 75.0, 15.0, 1.0]),  # RHP zero, (1+5s)^3
        ([6.0, 1.0], [20.0, 32.0, 13.0, 1.0]),  # lead
    ],
)
def test_step_response_against_scipy(num: list[float], den: list[float]) -> None:
    g = ProcessModel.from_polynomials(1.0, num, den, delay=1.5)
    t = np.linspace(0, 60, 601)
    tt, yy = signal.step((num, den), T=t)
    expected = np.interp(t - 1.5, tt, yy, left=0.0)
    assert_allclose(g.step_response(t), expected, atol=1e-9)


def test_from_config_both_forms_agree() -> None:
    a = ProcessModel.from_config(
        ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0))
    )
    b = ProcessModel.from_config(
        ProcessConfig(gain=0.9, delay=10.0, num=(1.0,), den=(1000.0, 300.0, 30.0, 1.0))
    )
    w = np.geomspace(1e-3, 1, 30)
    assert_allclose(a.frequency_response(w), b.frequency_response(w), rtol=1e-6)
    assert a.time_scale() == pytest.approx(40.0)


def test_as_process_model_accepts_lag_descriptions() -> None:
    class Fit:
        gain = 2.0
        delay = 1.0
        time_constants = (3.0,)
        zeros = ()

    m = as_process_model(Fit())
    assert m.time_constants == (3.0,)
    with pytest.raises(ModelInputError, match="model"):
        as_process_model(42)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gain": 0.0}, "gain"),
        ({"gain": 1.0, "delay": -1.0}, "delay"),
        ({"gain": 1.0, "poles": (0.5 + 0j,)}, "poles"),
        ({"gain": 1.0, "poles": (-1 + 0j,), "zeros": (-1 + 0j, -2 + 0j)}, "zeros"),
    ],
)
def test_bad_models_are_refused(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ModelInputError, match=name):
        ProcessModel(**kwargs)  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(
    gain=st.floats(-5, 5).filter(lambda x: abs(x) > 0.05),
    delay=st.floats(0, 5),
    tcs=st.lists(st.floats(0.1, 20), min_size=1, max_size=4),
)
def test_static_gain_and_final_value(gain: float, delay: float, tcs: list[float]) -> None:
    g = ProcessModel.from_time_constants(gain, delay, tuple(tcs))
    assert g.frequency_response(np.array([0.0]))[0] == pytest.approx(gain)
    t = np.array([0.0, delay + 40 * sum(tcs)])
    assert g.step_response(t)[-1] == pytest.approx(gain, rel=1e-6)
