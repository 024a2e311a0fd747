"""The simulated plant: noise, events, determinism, crash-recovery state."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from loopdoctor.loopfile import parse_loopfile
from loopdoctor.plant.simulated import SimulatedPlant, run_open_loop

LOOP = """
[plant]
type = "simulated"
sample_time = 1.0
seed = 7
[plant.process]
gain = 2.0
delay = 2.0
time_constants = [5.0]
bias = 10.0
[plant.noise]
std = {std}
time_constant = {tf}
{extra}
[setup]
operating_point_u = 50.0
allowed_deviation_y = 10.0
allowed_deviation_u = 10.0
estimated_gain = 1.0
estimated_delay = 2.0
estimated_time_constant = 5.0
"""


def _plant(extra: str = "", std: float = 0.0, tf: float = 0.0) -> SimulatedPlant:
    loop = parse_loopfile(LOOP.format(extra=extra, std=std, tf=tf))
    assert loop.plant.type == "simulated"
    return SimulatedPlant(loop.plant, u0=50.0)


def _run(plant: SimulatedPlant, n: int, u: float = 50.0) -> np.ndarray:
    ys = []
    for _ in range(n):
        ys.append(plant.read().y)
        plant.write(u)
        plant.advance()
    return np.array(ys)


@pytest.mark.parametrize("tf", [0.0, 10.0])
def test_noise_std_and_correlation(tf: float) -> None:
    y = _run(_plant(std=0.5, tf=tf), 60000) - 110.0
    assert np.std(y) == pytest.approx(0.5, rel=0.03)
    lag1 = np.corrcoef(y[:-1], y[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-1.0 / tf) if tf else 0.0, abs=0.02)


def test_same_seed_same_run_and_restore() -> None:
    a, b = _plant(std=0.3, tf=4.0), _plant(std=0.3, tf=4.0)
    assert_allclose(_run(a, 5000), _run(b, 5000), rtol=0, atol=0)
    snap = a.state()
    ya = _run(a, 6000, u=55.0)
    c = _plant(std=0.3, tf=4.0)
    c.restore(snap)
    assert_allclose(_run(c, 6000, u=55.0), ya, rtol=0, atol=0)


def test_load_step_and_gain_events() -> None:
    extra = (
        '[[plant.event]]\nat = 10.0\nkind = "load_step"\nsize = 5.0\n'
        '[[plant.event]]\nat = 100.0\nkind = "gain"\nfactor = 3.0\n'
    )
    p = _plant(extra)
    y = _run(p, 100)
    assert y[12] == pytest.approx(110.0)  # the delay of 2 s: load at the input at t = 10
    assert y[-1] == pytest.approx(120.0, abs=1e-6)  # 2 * 5 more
    y2 = _run(p, 100, u=51.0)  # the incremental gain is now 6: +1 % gives +6
    assert y2[0] == pytest.approx(120.0, abs=1e-6)
    assert y2[-1] == pytest.approx(126.0, abs=1e-6)


def test_load_sine_until_and_after_installed() -> None:
    extra = (
        '[[plant.event]]\nafter_installed = 20.0\nkind = "load_sine"\n'
        "amplitude = 1.0\nperiod = 40.0\nuntil = 200.0\n"
    )
    p = _plant(extra)
    assert np.ptp(_run(p, 50)) == 0.0  # nothing before installation
    p.installed()  # at t = 50: the sine starts at t = 70 and stops at t = 250
    y = _run(p, 400)
    assert np.ptp(y[:22]) == pytest.approx(0.0, abs=1e-12)
    assert 2.0 < np.ptp(y[40:200]) < 4.0  # |G(i 2π/40)| · 2 = 2 · 2 / √(1 + (π/4)²) ≈ 3.1
    assert np.ptp(y[-100:]) < 1e-6


@pytest.mark.parametrize("fault", ["frozen", "nan", "spike", "offline"])
def test_sensor_faults(fault: str) -> None:
    extra = f'[[plant.event]]\nat = 10.0\nkind = "sensor"\nfault = "{fault}"\nduration = 5.0\n'
    p = _plant(extra, std=0.1)
    ms = []
    for _ in range(30):
        ms.append(p.read())
        p.write(50.0)
        p.advance()
    during, after = ms[10:15], ms[15:]
    if fault == "frozen":
        assert len({m.y for m in during}) == 1 and during[0].y == ms[9].y
    elif fault == "nan":
        assert all(math.isnan(m.y) and m.status == "good" for m in during)
    elif fault == "spike":
        assert all(m.y - 110.0 > 15.0 for m in during)
    else:
        assert all(m.status == "bad" and not m.ok for m in during)
    assert all(m.ok and abs(m.y - 110.0) < 1.0 for m in after)
    assert len({m.y for m in after}) == len(after)


def test_valve_event_and_repair() -> None:
    extra = (
        '[plant.valve]\nmodel = "backlash"\nbacklash = 4.0\n'
        '[[plant.event]]\nat = 5.0\nkind = "valve"\nmodel = "stiction"\nstiction = 3.0\n'
        "slip_jump = 1.0\n"
    )
    p = _plant(extra)
    assert p.valve.model == "backlash"
    _run(p, 10)
    assert p.valve.model == "stiction"
    p.repair_valve()
    assert p.valve.model == "linear" and p.repairs == 1
    run = run_open_loop(p.config, [50.0, 51.0])
    assert run.valve_position.tolist() == [50.0, 50.0]  # a fresh plant with the backlash


def test_restore_refuses_a_foreign_state() -> None:
    p = _plant(std=0.1)
    with pytest.raises(ValueError, match="older"):
        p.restore({"k": 3, "process": {"x": [0.0], "buffer": [50.0]}})
    other = SimulatedPlant(parse_loopfile(LOOP.format(extra="", std=0.1, tf=0.0)).plant, 50.0)  # type: ignore[arg-type]
    state = other.state()
    state["arrays"] = state["arrays"][:-1]  # a plant with a shorter delay line
    with pytest.raises(ValueError, match="configuration"):
        p.restore(state)
