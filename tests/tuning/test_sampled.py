"""The sampled loop: exact ZOH with fractional delay, the real-time PID, load IAE."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from loopdoctor.control.params import PIDParameters
from loopdoctor.model import DiscreteModel
from loopdoctor.tuning import ProcessModel, load_iae, load_response
from loopdoctor.tuning.sampled import closed_loop


def _c2d_with_delay(
    num: list[float], den: list[float], h: float, m: int
) -> control.TransferFunction:
    """python-control's ZOH discretisation times z^-m (an integer number of samples)."""
    z = control.tf([1.0, 0.0], [1.0], h)
    return control.c2d(control.tf(num, den), h, "zoh") * z ** (-m)


def test_integer_delay_frequency_response_matches_python_control() -> None:
    g = ProcessModel.from_time_constants(0.9, 3.0, (10.0, 5.0), (2.0,))
    sp = g.discretise(1.0)
    ref = _c2d_with_delay([0.9 * 2.0, 0.9], list(np.polymul([10, 1], [5, 1])), 1.0, 3)
    w = np.linspace(0.01, math.pi, 40)
    expected = np.array([complex(control.evalfr(ref, np.exp(1j * x))) for x in w])
    assert_allclose(sp.frequency_response(w), expected, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("delay", [0.3, 2.5, 7.75])
def test_fractional_delay_step_matches_continuous_response(delay: float) -> None:
    # a held step starting at k = 0 is a continuous step: y(kh) = s(kh − L) exactly
    g = ProcessModel.from_time_constants(1.5, delay, (4.0, 1.5))
    h = 1.0
    sp = g.discretise(h)
    n = 40
    x = np.zeros(sp.order)
    buf = [0.0] * (sp.delay_samples + 1)
    ys = []
    for _ in range(n):
        ys.append(float(sp.C @ x) + sp.D * buf[sp.feedthrough_lag - 1])
        w_now = 1.0
        w_m = w_now if sp.delay_samples == 0 else buf[sp.delay_samples - 1]
        x = sp.Phi @ x + sp.Gamma0 * w_m + sp.Gamma1 * buf[sp.delay_samples]
        buf = [w_now, *buf[:-1]]
    t = np.arange(n) * h
    tt, yy = signal.step(([1.5], np.polymul([4.0, 1.0], [1.5, 1.0])), T=np.linspace(0, n, 4001))
    assert_allclose(ys, np.interp(t - delay, tt, yy, left=0.0), atol=2e-6)


def _direct_loop(sp: DiscreteModel, pid: PIDParameters, n: int) -> np.ndarray:
    """The real-time PID law written out sample by sample, unit load at the input."""
    h = sp.sample_time
    assert pid.Ti is not None
    a = pid.Td / (pid.Td + pid.N * h)
    c = pid.K * pid.Td * pid.N / (pid.Td + pid.N * h)
    x = np.zeros(sp.order)
    buf = [0.0] * (sp.delay_samples + 1)
    i_part = d_part = y_prev = 0.0
    ys = []
    for _ in range(n):
        y = float(sp.C @ x)
        d_part = a * d_part - c * (y - y_prev)
        u = pid.K * (pid.b * 0.0 - y) + i_part + d_part
        w = u + 1.0
        w_m = w if sp.delay_samples == 0 else buf[sp.delay_samples - 1]
        x = sp.Phi @ x + sp.Gamma0 * w_m + sp.Gamma1 * buf[sp.delay_samples]
        buf = [w, *buf[:-1]]
        i_part += pid.K * h / pid.Ti * (0.0 - y)
        y_prev = y
        ys.append(y)
    return np.array(ys)


def test_closed_loop_matches_the_written_out_pid_law() -> None:
    g = ProcessModel.from_time_constants(0.9, 10.4, (10.0, 10.0, 10.0))
    sp = g.discretise(1.0)
    pid = PIDParameters(K=0.7, Ti=22.0, Td=8.0, N=10.0)
    r = load_response(sp, pid, duration=600.0)
    assert_allclose(r.y, _direct_loop(sp, pid, 600), atol=1e-12)


def test_load_iae_equals_ti_over_k_without_overshoot() -> None:
    # with integral action, h·Σ y(k) = Ti/K for a unit load; a response that never
    # changes sign therefore has IAE = Ti/K exactly
    g = ProcessModel.fopdt(2.0, 1.5, 8.0)
    pid = PIDParameters(K=0.2, Ti=8.0)
    r = load_response(g, pid, 0.5)
    assert np.all(r.y >= -1e-12)
    assert r.iae == pytest.approx(8.0 / 0.2, rel=1e-4)
    assert load_iae(g, pid, 0.5) == pytest.approx(40.0, rel=1e-4)


def test_unstable_loop_has_infinite_iae_and_spectral_radius_above_one() -> None:
    g = ProcessModel.fopdt(1.0, 5.0, 5.0)
    pid = PIDParameters(K=5.0, Ti=5.0)
    assert load_iae(g, pid, 0.5) == math.inf
    assert closed_loop(g.discretise(0.5), pid).spectral_radius() > 1.0


def test_closed_loop_poles_match_python_control() -> None:
    h = 1.0
    sp = ProcessModel.from_time_constants(1.0, 2.0, (6.0, 3.0)).discretise(h)
    pid = PIDParameters(K=1.2, Ti=9.0, Td=1.5, N=10.0)
    G = _c2d_with_delay([1.0], list(np.polymul([6, 1], [3, 1])), h, 2)
    a = pid.Td / (pid.Td + pid.N * h)
    c = pid.K * pid.Td * pid.N / (pid.Td + pid.N * h)
    z = control.tf([1.0, 0.0], [1.0], h)
    C = pid.K + pid.K * h / pid.Ti / (z - 1) + c * (z - 1) / (z - a)
    ref = np.sort(np.abs(control.poles(control.feedback(G, C))))[-1]
    assert closed_loop(sp, pid).spectral_radius() == pytest.approx(ref, rel=1e-8)
