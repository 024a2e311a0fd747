"""The manual check: a decaying against a persisting sinusoid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopdoctor.analysis.oscillation import oscillation_persists

H = 1.0
P = 100.0  # period, s
A = 1.0  # amplitude seen in automatic


def sinusoid(duration: float, decay: float | None, sigma: float = 0.01) -> np.ndarray:
    t = np.arange(0.0, duration, H)
    env = np.ones_like(t) if decay is None else np.exp(-t / decay)
    rng = np.random.default_rng(5)
    return 3.0 + A * env * np.sin(2 * math.pi * t / P + 0.3) + sigma * rng.standard_normal(t.size)


def check(y: np.ndarray):
    return oscillation_persists(y, H, period=P, amplitude=A, time_scale=20.0, noise_std=0.01)


def test_a_persisting_sinusoid_loads_every_whole_half_period() -> None:
    res = check(sinusoid(400.0, None))
    # after the skipped half period, 350 s hold 7 half periods, the first and last partial
    assert res.persists
    assert 5 <= res.loaded_half_periods <= 6
    assert res.amplitude == pytest.approx(A, rel=0.05)
    assert res.iae_limit == pytest.approx(2 * (A / 3) / (2 * math.pi / P))


def test_a_sinusoid_that_dies_out_does_not_persist() -> None:
    # envelope e^{−t/50}: under a third of A (the IAE limit's amplitude) after 55 s
    res = check(sinusoid(400.0, 50.0))
    assert not res.persists
    assert res.loaded_half_periods == 0


def test_a_slowly_decaying_sinusoid_still_persists() -> None:
    res = check(sinusoid(400.0, 2000.0))  # still 0.82 A at the end
    assert res.persists and res.loaded_half_periods >= 5


def test_too_short_a_record_is_no_evidence() -> None:
    res = check(sinusoid(8.0, None))
    assert not res.persists and res.loaded_half_periods == 0 and res.iae_limit is None
