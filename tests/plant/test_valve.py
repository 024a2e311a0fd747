"""Valve models against hand-worked input sequences (LOOPFILE.md definitions)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loopdoctor.loopfile import ProcessConfig, SimulatedPlantConfig, ValveConfig
from loopdoctor.plant.simulated import run_open_loop
from loopdoctor.plant.valve import BacklashValve, LinearValve, StictionValve, make_valve


def _run(valve: object, us: list[float]) -> list[float]:
    return [round(valve.update(u), 9) for u in us]  # type: ignore[attr-defined]


def test_backlash_hand_sequence() -> None:
    # d = 2, start x = u = 40 (play centred): moves once u leaves [x - 1, x + 1]
    v = BacklashValve(40.0, 2.0)
    us = [40.5, 41.0, 42.0, 43.0, 42.5, 41.5, 41.0, 40.0, 40.5]
    assert _run(v, us) == [40.0, 40.0, 41.0, 42.0, 42.0, 42.0, 42.0, 41.0, 41.0]


def test_stiction_hand_sequence() -> None:
    # S = 2, J = 1: lag (S - J)/2 = 0.5, break-away (S + J)/2 = 1.5 from rest at x = 40
    v = StictionValve(40.0, 2.0, 1.0)
    us = [40.5, 41.0, 41.5, 41.6, 42.0, 42.0, 42.5, 43.1, 43.0, 42.0, 41.1, 40.9, 40.5]
    expected = [
        40.0,  # |u - x| = 0.5 < 1.5: stuck
        40.0,
        40.0,  # 1.5 is not more than 1.5
        41.1,  # breaks away: x = u - 0.5, a jump of 1.1 (J plus the 0.1 overshoot of u)
        41.5,  # moving: x = u - 0.5
        41.5,  # stop: sticks
        41.5,  # same direction again: needs u > 42 + J = 43
        42.6,  # 43.1 > 43: slips, x = u - 0.5
        42.6,  # reversal: sticks at u_s = 43.1; needs u < 43.1 - S = 41.1
        42.6,
        42.6,  # 41.1 is not below 41.1
        41.4,  # 40.9 < 41.1: slips down, x = u + 0.5 (jump of J = 1 plus 0.2)
        41.0,  # moving down
    ]
    assert _run(v, us) == expected


def test_stiction_without_slip_jump_is_backlash() -> None:
    us = [40.0, 40.7, 41.2, 42.0, 41.5, 40.1, 39.0, 39.5, 41.9, 42.3]
    assert _run(StictionValve(40.0, 2.0, 0.0), us) == _run(BacklashValve(40.0, 2.0), us)


def test_travel_limits() -> None:
    assert _run(LinearValve(50.0), [120.0, -5.0, 30.0]) == [100.0, 0.0, 30.0]
    v = BacklashValve(99.0, 4.0)
    assert _run(v, [130.0, 95.0]) == [99.0, 97.0]  # u is limited to 100 first


@given(
    st.lists(st.floats(-20, 120, allow_nan=False), min_size=1, max_size=60),
    st.floats(0.1, 5.0),
    st.floats(0.0, 1.0),
)
def test_valves_stay_in_travel_and_near_command(us: list[float], s: float, frac: float) -> None:
    j = s * frac
    for valve, band in ((BacklashValve(50.0, s), s / 2), (StictionValve(50.0, s, j), (s + j) / 2)):
        for u in us:
            x = valve.update(u)
            assert 0.0 <= x <= 100.0
            uc = min(max(u, 0.0), 100.0)
            assert abs(x - uc) <= band + 1e-9


@pytest.mark.parametrize("s,j", [(2.0, 1.0), (3.0, 3.0), (1.0, 0.2)])
def test_stiction_jump_is_j_on_slow_reversal(s: float, j: float) -> None:
    v = StictionValve(50.0, s, j)
    u = 50.0
    for _ in range(400):  # up slowly
        u += 0.01
        v.update(u)
    before = v.x
    jumps = []
    for _ in range(800):  # then down slowly
        u -= 0.01
        x = v.update(u)
        if x != before:
            jumps.append(before - x)
            break
    assert jumps and jumps[0] == pytest.approx(j, abs=0.011)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-20, 120, allow_nan=False), min_size=2, max_size=80),
    st.sampled_from(["linear", "backlash", "stiction"]),
    st.floats(0.1, 5.0),
    st.floats(0.0, 1.0),
)
def test_simulator_valve_is_the_reference_model(
    us: list[float], model: str, s: float, frac: float
) -> None:
    # the compiled simulator's friction against these hand-checked classes, sample for sample
    config = ValveConfig(
        model=model,  # type: ignore[arg-type]
        backlash=s if model == "backlash" else 0.0,
        stiction=s if model == "stiction" else 0.0,
        slip_jump=s * frac if model == "stiction" else 0.0,
    )
    plant = SimulatedPlantConfig(1.0, ProcessConfig(gain=1.0, delay=1.0, time_constants=()))
    run = run_open_loop(replace(plant, valve=config), us, u0=50.0)
    reference = make_valve(config, 50.0)
    assert run.valve_position.tolist() == [reference.update(u) for u in us]
