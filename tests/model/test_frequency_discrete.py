"""The one process model: ultimate point, integrators and the exact ZOH discretisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import optimize, signal

from loopdoctor.loopfile import ProcessConfig
from loopdoctor.model import ModelInputError, ProcessModel


def test_third_order_lag_ultimate_point_is_ku_8() -> None:
    # (1+s)^-3: 3 atan(ω) = π → ω = √3, |G| = 1/(1+3)^(3/2) = 1/8
    u = ProcessModel.from_time_constants(1.0, 0.0, (1.0, 1.0, 1.0)).ultimate_point()
    assert u.frequency == pytest.approx(math.sqrt(3.0), rel=1e-12)
    assert u.gain == pytest.approx(8.0, rel=1e-12)
    assert u.period == pytest.approx(2 * math.pi / math.sqrt(3.0), rel=1e-12)


def test_delayed_integrator_ultimate_point() -> None:
    # e^{-s}/s: −π/2 − ω = −π → ωu = π/2, Ku = 1/|G(iωu)| = ωu
    u = ProcessModel(gain=1.0, delay=1.0, integrating=True).ultimate_point()
    assert u.frequency == pytest.approx(math.pi / 2, rel=1e-12)
    assert u.gain == pytest.approx(math.pi / 2, rel=1e-12)
    # K e^{-sL}/s with K = 0.5, L = 2: ωu = π/4, Ku = ωu/K = π/2
    u = ProcessModel(gain=0.5, delay=2.0, integrating=True).ultimate_point()
    assert u.frequency == pytest.approx(math.pi / 4, rel=1e-12)
    assert u.gain == pytest.approx(math.pi / 2, rel=1e-12)


def test_integrator_with_lag_ultimate_point_closed_form() -> None:
    # K e^{-sL}/(s(1+sT)): ωL + atan(ωT) = π/2, Ku = ω sqrt(1 + (ωT)^2)/K
    K, L, T = 0.02, 3.0, 7.0
    w = optimize.brentq(lambda x: x * L + math.atan(x * T) - math.pi / 2, 1e-9, math.pi / (2 * L))
    g = ProcessModel.from_time_constants(K, L, (T,), integrating=True)
    u = g.ultimate_point()
    assert u.frequency == pytest.approx(w, rel=1e-10)
    assert u.gain == pytest.approx(w * math.sqrt(1 + (w * T) ** 2) / K, rel=1e-10)


def test_long_delay_takes_the_first_crossing_not_an_aliased_one() -> None:
    # e^{-20s}/(1+s): the wrapped phase of G crosses −180° every 2π/20 rad/s; the
    # continuous phase does so once, at 20ω + atan ω = π
    g = ProcessModel.fopdt(1.0, 20.0, 1.0)
    w = optimize.brentq(lambda x: 20 * x + math.atan(x) - math.pi, 1e-9, math.pi / 20)
    assert g.ultimate_point().frequency == pytest.approx(w, rel=1e-10)
    ph = g.phase(np.array([w, 3 * w, 10 * w]))
    assert ph[0] == pytest.approx(-math.pi, abs=1e-10)
    assert np.all(np.diff(ph) < 0)  # monotone, no 2π jumps


@pytest.mark.parametrize(
    "model",
    [
        ProcessModel.fopdt(1.0, 0.0, 5.0),
        ProcessModel(gain=1.0, integrating=True),
        ProcessModel.from_time_constants(1.0, 0.0, (2.0,), integrating=True),
    ],
    ids=["first-order", "integrator", "integrator-lag"],
)
def test_no_ultimate_point_without_delay_or_enough_lag(model: ProcessModel) -> None:
    with pytest.raises(ModelInputError, match="no ultimate point"):
        model.ultimate_point()


def test_integrator_frequency_response() -> None:
    K, L, T = 0.3, 1.5, 4.0
    g = ProcessModel.from_time_constants(K, L, (T,), integrating=True)
    w = np.geomspace(1e-3, 10.0, 50)
    s = 1j * w
    assert_allclose(g.frequency_response(w), K * np.exp(-L * s) / (s * (1 + T * s)), rtol=1e-12)
    # the continuous phase starts at −90° and matches the unwrapped angle
    ph = np.unwrap(np.angle(g.frequency_response(w)))
    assert_allclose(g.phase(w), ph, atol=1e-10)
    assert g.phase(np.array([1e-9]))[0] == pytest.approx(-math.pi / 2, abs=1e-6)
    pure = ProcessModel(gain=2.0, integrating=True).frequency_response(np.array([0.5, 4.0]))
    assert_allclose(np.abs(pure), [4.0, 0.5], rtol=1e-14)
    assert_allclose(np.angle(pure), [-math.pi / 2] * 2, atol=1e-14)
    assert g.static_gain is None and g.integrating_gain == K
    assert ProcessModel.fopdt(2.0, 1.0, 3.0).static_gain == 2.0


def test_integrating_step_response_is_a_delayed_ramp() -> None:
    # K e^{-sL}/(s(1+sT)): y = K (τ − T (1 − e^{−τ/T})) for τ = t − L ≥ 0
    K, L, T = 0.5, 2.0, 3.0
    g = ProcessModel.from_time_constants(K, L, (T,), integrating=True)
    t = np.linspace(0.0, 30.0, 301)
    tau = np.maximum(t - L, 0.0)
    assert_allclose(g.step_response(t), K * (tau - T * (1 - np.exp(-tau / T))), atol=1e-12)
    assert_allclose(g.unit_step(t), tau - T * (1 - np.exp(-tau / T)), atol=1e-12)


def test_underdamped_pair_frequency_response() -> None:
    T, zeta, Z = 5.0, 0.3, 2.0
    g = ProcessModel.underdamped(1.5, 1.0, T, zeta, zero=Z)
    w = np.geomspace(1e-2, 5.0, 40)
    s = 1j * w
    want = 1.5 * (1 + Z * s) * np.exp(-s) / (T**2 * s**2 + 2 * zeta * T * s + 1)
    assert_allclose(g.frequency_response(w), want, rtol=1e-12)
    assert g.time_constants is None
    overdamped = ProcessModel.underdamped(1.0, 0.0, 2.0, 1.25)
    assert overdamped.time_constants is not None
    assert sorted(overdamped.time_constants) == pytest.approx([1.0, 4.0], rel=1e-12)


def _cont2discrete(g: ProcessModel, h: float) -> tuple[np.ndarray, np.ndarray]:
    ss = g.state_space()
    Ad, Bd, *_ = signal.cont2discrete((ss.A, ss.B[:, None], ss.C[None, :], ss.D), h, "zoh")
    return np.asarray(Ad), np.asarray(Bd)[:, 0]


@pytest.mark.parametrize(
    "model",
    [
        ProcessModel.from_time_constants(2.0, 3.0, (4.0, 1.5), (2.0,)),
        ProcessModel.from_polynomials(1.0, [1.0], [25.0, 4.0, 1.0], delay=2.0),
        ProcessModel.from_time_constants(0.1, 4.0, (3.0,), integrating=True),
    ],
    ids=["lead-lag", "underdamped", "integrating"],
)
def test_whole_sample_delay_matches_cont2discrete(model: ProcessModel) -> None:
    h = 0.5
    d = model.discretise(h)
    Ad, Bd = _cont2discrete(model, h)
    assert d.delay_samples == round(model.delay / h) and d.feedthrough_lag == d.delay_samples
    assert_allclose(d.Phi, Ad, rtol=1e-12, atol=1e-14)
    assert_allclose(d.Gamma0, Bd, rtol=1e-12, atol=1e-14)
    assert_allclose(d.Gamma1, 0.0)
    # the pulse transfer function is z^{-m} C (zI − Φ)^{-1} Γ + D
    w = np.linspace(0.01, math.pi / h * 0.99, 25)
    z = np.exp(1j * w * h)
    ss = model.state_space()
    want = [
        z_ ** (-d.delay_samples) * (ss.C @ np.linalg.solve(z_ * np.eye(d.order) - Ad, Bd) + ss.D)
        for z_ in z
    ]
    assert_allclose(d.frequency_response(w), want, rtol=1e-10)


def _fine_simulation(model: ProcessModel, w: np.ndarray, h: float, sub: int) -> np.ndarray:
    """y at the instants kh from a ZOH simulation at h/sub whose delay is whole there."""
    fine = model.discretise(h / sub)
    assert fine.Gamma1 == pytest.approx(0.0)  # the delay is a whole number of fine steps
    return fine.simulate(np.repeat(w, sub))[::sub]


@pytest.mark.parametrize(
    "model",
    [
        ProcessModel.from_time_constants(1.3, 2.3, (4.0, 1.0)),
        ProcessModel.from_time_constants(1.0, 0.7, (2.0,), (-0.5,)),
        ProcessModel.from_time_constants(0.05, 1.6, (2.0,), integrating=True),
    ],
    ids=["sopdt", "rhp-zero", "integrating"],
)
def test_fractional_delay_matches_a_fine_step_simulation(model: ProcessModel) -> None:
    h = 1.0
    rng = np.random.default_rng(7)
    w = rng.normal(size=60)
    d = model.discretise(h)
    assert d.fraction == pytest.approx(model.delay % h, abs=1e-12)
    assert np.any(d.Gamma1 != 0)
    assert_allclose(d.simulate(w), _fine_simulation(model, w, h, 10), rtol=1e-9, atol=1e-11)


def test_discrete_steady_state_and_errors() -> None:
    d = ProcessModel.sopdt(2.0, 1.5, 3.0, 1.0).discretise(1.0)
    x = d.steady_state(4.0)
    assert float(d.C @ x) + d.D * 4.0 == pytest.approx(8.0, rel=1e-12)
    with pytest.raises(ModelInputError, match="sample_time"):
        ProcessModel.fopdt(1.0, 1.0, 1.0).discretise(0.0)
    integ = ProcessModel(gain=1.0, delay=1.0, integrating=True).discretise(1.0)
    with pytest.raises(ModelInputError, match="integrating"):
        integ.steady_state(1.0)
    with pytest.raises(ModelInputError, match="biproper"):
        ProcessModel.from_time_constants(1.0, 0.0, (2.0,), (1.0,)).discretise(1.0)


def test_from_config_discretise_and_ultimate_point() -> None:
    cfg = ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0), bias=14.0)
    g = ProcessModel.from_config(cfg)
    u = g.ultimate_point()
    assert u.gain == pytest.approx(2.772, abs=5e-4) and u.period == pytest.approx(68.57, abs=5e-3)
    d = g.discretise(1.0)
    assert d.delay_samples == 10 and d.order == 3
    # unit step: y(k) = K (1 − Σ...) reaches 0.9 at the end
    y = d.simulate(np.ones(400))
    assert y[10] == pytest.approx(0.0, abs=1e-15) and y[-1] == pytest.approx(0.9, rel=1e-6)
    assert_allclose(y, g.step_response(np.arange(400.0)), atol=1e-12)


def test_impulse_response_is_the_derivative_of_the_step() -> None:
    g = ProcessModel.from_time_constants(1.0, 1.0, (2.0, 0.5))
    t = np.linspace(0.0, 10.0, 101)
    tau = np.maximum(t - 1.0, 0.0)
    want = (np.exp(-tau / 2.0) - np.exp(-tau / 0.5)) / 1.5
    want[t < 1.0] = 0.0
    assert_allclose(g.impulse_response(t), want, atol=1e-12)


def test_from_config_of_an_integrating_process() -> None:
    # a level: 0.02 %/s per % through a 5 s lag and a 3 s dead time
    cfg = ProcessConfig(
        gain=0.02, delay=3.0, time_constants=(5.0,), bias=50.0, integrating=True, balance=45.0
    )
    g = ProcessModel.from_config(cfg)
    assert g.integrating and g.integrating_gain == 0.02 and g.static_gain is None
    w = optimize.brentq(lambda x: 3.0 * x + math.atan(5.0 * x) - math.pi / 2, 1e-9, math.pi / 6)
    u = g.ultimate_point()
    assert u.frequency == pytest.approx(w, rel=1e-10)
    assert u.gain == pytest.approx(w * math.sqrt(1 + 25.0 * w * w) / 0.02, rel=1e-10)
    # a unit step of w − balance: the slope reaches 0.02 per s after the delay and lag
    d = g.discretise(0.5)
    y = d.simulate(np.ones(400))
    assert (y[-1] - y[-2]) / 0.5 == pytest.approx(0.02, rel=1e-9)
    polynomial = ProcessModel.from_config(
        ProcessConfig(gain=0.02, delay=3.0, num=(1.0,), den=(5.0, 1.0), integrating=True)
    )
    assert_allclose(polynomial.frequency_response([0.1, 1.0]), g.frequency_response([0.1, 1.0]))


def test_lags_constructor_and_time_constants() -> None:
    g = ProcessModel.lags(2.0, 1.0, 3.0, 4)
    assert g.lag_time_constants == pytest.approx((3.0,) * 4, rel=1e-15)
    assert g.zero_time_constants == ()
    w = np.array([0.05, 0.3])
    assert_allclose(g.frequency_response(w), 2.0 * np.exp(-1j * w) / (1 + 3j * w) ** 4, rtol=1e-12)
    with pytest.raises(ModelInputError, match="complex"):
        _ = ProcessModel.underdamped(1.0, 0.0, 2.0, 0.5).lag_time_constants
    # a zero time constant Z = 0 is the factor 1
    assert ProcessModel.from_time_constants(1.0, 0.0, (2.0,), (0.0,)).zeros == ()
