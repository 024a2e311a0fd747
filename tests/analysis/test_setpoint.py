"""The setpoint step's static gain against a known process, and the gains' combination."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopdoctor.analysis.setpoint import analyse_setpoint_step, combine_static_gains

H = 1.0
T = 30.0  # the process' time constant, s


def pi_loop(gain: float, sigma: float, seed: int = 2) -> tuple[np.ndarray, ...]:
    """A first-order process K/(1 + sT) (exact zero-order hold) under PI control with
    Ti = T (the pole cancelled: a first-order closed loop); r steps by 2 at 300 s."""
    a = math.exp(-H / T)
    kc, ti = 0.5 / gain, T
    n, k_step = 1200, 300
    rng = np.random.default_rng(seed)
    y, u, r = np.zeros(n), np.zeros(n), np.zeros(n)
    x, integral, u0 = gain * 40.0, 40.0, 40.0
    for k in range(n):
        y[k] = x + sigma * rng.standard_normal()
        r[k] = gain * u0 + (2.0 if k >= k_step else 0.0)
        e = r[k] - y[k]
        integral += kc * H / ti * e
        u[k] = integral + kc * e
        x = a * x + gain * (1.0 - a) * u[k]
    return y, u, r


@pytest.mark.parametrize("gain", [0.9, -1.7])
def test_the_static_gain_of_a_noiseless_loop_is_exact(gain: float) -> None:
    y, u, r = pi_loop(gain, 0.0)
    res = analyse_setpoint_step(y, u, r, H, step_index=300, window=120.0, allowed_deviation_y=5.0)
    assert res.setpoint_change == pytest.approx(2.0)
    assert res.delta_y == pytest.approx(2.0)  # integral action: y settles at r
    assert res.delta_u == pytest.approx(2.0 / gain, rel=1e-6)
    assert res.static_gain == pytest.approx(gain, rel=1e-6)
    assert res.overshoot == pytest.approx(0.0, abs=1e-9)  # a first-order closed loop


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_the_static_gain_with_noise_is_within_its_uncertainty(seed: int) -> None:
    gain = 0.9
    y, u, r = pi_loop(gain, 0.05, seed)
    res = analyse_setpoint_step(y, u, r, H, step_index=300, window=120.0, allowed_deviation_y=5.0)
    assert 0 < res.static_gain_uncertainty < 0.1 * gain
    assert abs(res.static_gain - gain) < 4.0 * res.static_gain_uncertainty


def test_inverse_variance_combination() -> None:
    # (1/0.1² · 1.0 + 1/0.2² · 1.2) / (1/0.1² + 1/0.2²) = 130/125
    assert combine_static_gains((1.0, 0.1), (1.2, 0.2)) == pytest.approx(1.04)
    # disagreeing by more than three combined errors: the open-loop steps are trusted
    assert combine_static_gains((1.0, 0.01), (2.0, 0.01)) == 1.0
    # an unusable error leaves that measurement out
    assert combine_static_gains((1.0, math.inf), (1.2, 0.2)) == pytest.approx(1.2)
    assert combine_static_gains(None, (1.2, 0.0)) is None
    assert combine_static_gains(None, None) is None
