"""Closed-loop settling against a first-order closed-loop response."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopdoctor.analysis.closed_loop import closed_loop_settled, closed_loop_time, stationary_level

H = 1.0
T = 20.0  # the closed loop's time constant, s
W = 40.0  # the window judged, s
DR = 1.0  # the setpoint step, units of y


def first_order_record(t_end: float, sigma: float, seed: int = 3) -> tuple[np.ndarray, ...]:
    """y → r = DR along 1 − e^{−t/T} with white measurement noise; u at rest."""
    t = np.arange(0.0, t_end + H / 2, H)
    rng = np.random.default_rng(seed)
    y = DR * (1.0 - np.exp(-t / T)) + sigma * rng.standard_normal(t.size)
    return y, np.full(t.size, 40.0), np.full(t.size, DR)


def window_mean_error(t_end: float) -> float:
    """The mean of e = DR·e^{−t/T} over [t_end − W, t_end], exactly."""
    return DR * (T / W) * math.exp(-(t_end - W) / T) * (1.0 - math.exp(-W / T))


def settled(y: np.ndarray, u: np.ndarray, r: np.ndarray) -> bool:
    return closed_loop_settled(
        y, u, r, H, window=W, time_scale=T, allowed_deviation_y=1.0, allowed_deviation_u=5.0
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_first_order_response_settles_when_its_remaining_error_is_within_the_noise(
    seed: int,
) -> None:
    sigma = 0.01
    allowance = 3.0 * sigma / math.sqrt(W / H) + 0.003  # white noise: the mean's error
    early = [t for t in np.arange(60.0, 400.0, 5.0) if window_mean_error(t) > 5.0 * allowance]
    late = [t for t in np.arange(60.0, 400.0, 5.0) if window_mean_error(t) < 0.1 * allowance]
    assert early and late
    for t_end in early:
        assert not settled(*first_order_record(t_end, sigma, seed)), t_end
    for t_end in late:
        assert settled(*first_order_record(t_end, sigma, seed)), t_end


def test_u_still_drifting_is_not_settled() -> None:
    y, u, r = first_order_record(400.0, 0.01)
    rng = np.random.default_rng(11)
    noisy = u + 0.05 * rng.standard_normal(u.size)
    t = np.arange(u.size) * H
    # 0.01 %/s: 0.2 % over a time scale, twice the 2 % of the allowed deviation (5 %)
    drifting = noisy + 0.2 * (t - t[-1]) / T
    assert settled(y, noisy, r)
    assert not settled(y, drifting, r)


def test_closed_loop_time_is_the_longer_of_the_time_scale_and_tu() -> None:
    assert closed_loop_time(30.0, None) == 30.0
    assert closed_loop_time(30.0, 68.0) == 68.0
    assert closed_loop_time(90.0, 68.0) == 90.0


def test_the_level_of_white_noise_has_the_standard_error_of_a_mean() -> None:
    rng = np.random.default_rng(7)
    x = 2.5 + 0.2 * rng.standard_normal(4000)
    lvl = stationary_level(x, H, ringing=False)
    assert lvl.mean == pytest.approx(2.5, abs=4 * 0.2 / math.sqrt(4000))
    assert lvl.std_error == pytest.approx(0.2 / math.sqrt(4000), rel=0.15)
    # a creep between the halves shows in the error with ``ringing``
    creep = x + np.linspace(0.0, 0.4, x.size)
    assert stationary_level(creep, H).std_error == pytest.approx(0.1, rel=0.05)
