"""The plant features of the loop file against analytic truth, and their error messages.

Integrating processes (slope K·(f − balance)), valve characteristics, the
actuator's rate limit, quantised readings, the random-walk load (variance σ²·t),
the backlash band; the per-sample plant and the batch path agree on all of them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from loopdoctor.cli import main
from loopdoctor.control.params import PIDParameters
from loopdoctor.errors import LoopFileError
from loopdoctor.loopfile import (
    EventConfig,
    LoadConfig,
    NoiseConfig,
    ProcessConfig,
    SimulatedPlantConfig,
    ValveConfig,
    parse_loopfile,
)
from loopdoctor.plant.simulated import SimulatedPlant, run_open_loop
from loopdoctor.runtime.simulate import simulate_batch, simulate_scan

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"

#: A static process seen through one sample of dead time: y(k) = f(x(k − 1)).
STATIC = ProcessConfig(gain=1.0, delay=1.0, time_constants=())


def _plant(process: ProcessConfig = STATIC, **kw: object) -> SimulatedPlantConfig:
    return SimulatedPlantConfig(1.0, process, **kw)  # type: ignore[arg-type]


# ------------------------------------------------------------------ integrating processes


@pytest.mark.parametrize(("tcs", "delay"), [((), 0.0), ((), 3.0), ((10.0, 5.0), 3.7)])
def test_integrating_slope_is_gain_times_flow_minus_balance(
    tcs: tuple[float, ...], delay: float
) -> None:
    K, balance, bias = 0.02, 45.0, 30.0
    proc = ProcessConfig(
        gain=K, delay=delay, time_constants=tcs, bias=bias, integrating=True, balance=balance
    )
    # at rest for its input at t = 0: y = bias and drifts at once at K (f(x0) − balance)
    y = run_open_loop(_plant(proc), np.full(200, 50.0)).y
    assert_allclose(y, bias + K * (50.0 - balance) * np.arange(200), rtol=0, atol=1e-9)
    # at the balance it holds still; a step to 60 % sets the slope K (60 − 45) after the lags
    u = np.r_[np.full(50, balance), np.full(400, 60.0)]
    y = run_open_loop(_plant(proc), u).y
    assert_allclose(y[:50], bias, atol=1e-9)
    assert (y[-1] - y[-101]) / 100.0 == pytest.approx(K * (60.0 - balance), rel=1e-6)


def test_integrating_process_under_pi_holds_the_setpoint() -> None:
    proc = ProcessConfig(
        gain=0.01, delay=2.0, time_constants=(8.0,), bias=50.0, integrating=True, balance=40.0
    )
    cfg = _plant(proc, noise=NoiseConfig(std=0.05, time_constant=3.0), seed=4)
    res = simulate_batch(cfg, 3000, u0=40.0, pid=PIDParameters(K=3.0, Ti=200.0), setpoint=52.0)
    assert np.mean(res.y[-1000:]) == pytest.approx(52.0, abs=0.05)
    assert np.mean(res.u[-1000:]) == pytest.approx(40.0, abs=0.2)  # u at the balance


# ------------------------------------------------------------------ the valve


def _flow(characteristic: str, x: np.ndarray, rangeability: float = 50.0) -> np.ndarray:
    valve = ValveConfig(characteristic=characteristic, rangeability=rangeability)  # type: ignore[arg-type]
    return run_open_loop(_plant(valve=valve), x).y[1:]  # y(k) = f(x(k − 1))


def test_equal_percentage_and_quick_opening_flow() -> None:
    x = np.linspace(0.0, 100.0, 41)
    xs = np.r_[x, x[-1]]
    z = x / 100.0
    assert_allclose(_flow("linear", xs), x, rtol=0, atol=1e-12)
    assert_allclose(_flow("equal_percentage", xs, 30.0), 100.0 * 30.0 ** (z - 1.0), rtol=1e-12)
    assert_allclose(_flow("quick_opening", xs), 100.0 * (1.0 - (1.0 - z) ** 2), rtol=1e-12)
    # the local gain a commissioning finds is K f'(x0): equal percentage f' = f ln R / 100
    f = _flow("equal_percentage", np.array([60.0, 61.0, 61.0]))
    assert (f[1] - f[0]) == pytest.approx(100.0 * 50.0**-0.4 * (50.0**0.01 - 1.0), rel=1e-12)


def test_rate_limit_bounds_the_valve_speed() -> None:
    valve = ValveConfig(rate_limit=0.5)
    cfg = SimulatedPlantConfig(2.0, ProcessConfig(gain=1.0, delay=2.0, time_constants=()))
    run = run_open_loop(replace_valve(cfg, valve), np.r_[40.0, np.full(30, 50.0)], u0=40.0)
    # 1 % per sample of 2 s: 10 samples from 40 to 50, then it stays
    assert_allclose(run.valve_position[:12], [40.0, *np.arange(41.0, 51.0), 50.0], atol=1e-12)
    assert np.all(run.valve_position[11:] == 50.0)
    # after the friction: a backlash valve ramps to u − d/2
    bl = ValveConfig(model="backlash", backlash=2.0, rate_limit=0.5)
    run = run_open_loop(replace_valve(cfg, bl), np.r_[40.0, np.full(30, 50.0)], u0=40.0)
    assert run.valve_position[-1] == 49.0 and np.max(np.diff(run.valve_position)) <= 1.0


def replace_valve(cfg: SimulatedPlantConfig, valve: ValveConfig) -> SimulatedPlantConfig:
    return SimulatedPlantConfig(cfg.sample_time, cfg.process, valve=valve)


def test_backlash_band_of_a_triangle_sweep() -> None:
    # up and down between 40 and 60 at 0.5 %/sample: x = u − d/2 up, u + d/2 down
    d = 3.0
    up = np.arange(40.0, 60.0, 0.5)
    u = np.r_[up, up[::-1] + 0.5, up]
    run = run_open_loop(_plant(valve=ValveConfig(model="backlash", backlash=d)), u, u0=40.0)
    x = run.valve_position
    du = np.r_[0.0, np.diff(u)]
    # after a reversal the play d is taken up by d / 0.5 = 6 samples of travel
    for sign, offset in ((1.0, -d / 2), (-1.0, d / 2)):
        run_length = np.zeros(u.size, dtype=int)
        for k in range(1, u.size):
            run_length[k] = run_length[k - 1] + 1 if np.sign(du[k]) == sign else 0
        engaged = run_length > 6
        assert engaged.sum() > 30
        assert_allclose(x[engaged], u[engaged] + offset, atol=1e-12)
    # within the band the valve stays: its position never leaves [u − d/2, u + d/2]
    assert np.all(np.abs(x - u) <= d / 2 + 1e-12)
    assert_allclose(run.y[1:], x[:-1], atol=1e-12)  # the process sees the position


def test_characteristic_and_rate_limit_in_valve_events() -> None:
    loop = parse_loopfile(
        (EXAMPLES / "paper.toml")
        .read_text()
        .replace(
            "[setup]",
            '[[plant.event]]\nat = 5.0\nkind = "valve"\ncharacteristic = "quick_opening"\n'
            "rate_limit = 0.25\n\n[setup]",
        )
    )
    assert isinstance(loop.plant, SimulatedPlantConfig)
    (ev,) = loop.plant.events
    assert ev.valve is not None
    assert (ev.valve.model, ev.valve.characteristic, ev.valve.rate_limit) == (
        "linear",
        "quick_opening",
        0.25,
    )
    plant = SimulatedPlant(loop.plant, u0=40.0)
    for _ in range(6):
        plant.write(40.0)
        plant.advance()
    assert plant.valve.characteristic == "quick_opening"
    plant.repair_valve()  # the friction goes, the characteristic and the actuator stay
    assert plant.valve.characteristic == "quick_opening" and plant.valve.rate_limit == 0.25


# ------------------------------------------------------------------ measurement and load


def test_quantised_readings_are_whole_multiples() -> None:
    q = 0.25
    noise = NoiseConfig(std=0.3, time_constant=2.0)
    fine = run_open_loop(_plant(noise=noise, seed=5), np.full(500, 47.3)).y
    coarse = run_open_loop(
        _plant(noise=NoiseConfig(0.3, 2.0, quantisation=q), seed=5), np.full(500, 47.3)
    ).y
    steps = coarse / q
    assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert np.max(np.abs(coarse - fine)) <= q / 2 + 1e-12  # the nearest multiple
    assert len(np.unique(coarse)) > 3  # the noise still shows


def test_random_walk_variance_grows_as_sigma_squared_t() -> None:
    sigma, h, seeds = 0.2, 2.0, 300
    times = (50, 200)  # samples: t = 100 s and 400 s
    ends = np.empty((seeds, len(times)))
    for s in range(seeds):
        cfg = SimulatedPlantConfig(h, STATIC, seed=s, load=LoadConfig(random_walk=sigma))
        plant = SimulatedPlant(cfg, u0=50.0)
        for k in range(times[-1]):
            if k in times:
                ends[s, times.index(k)] = plant.load
            plant.write(50.0)
            plant.advance()
        ends[s, -1] = plant.load
    for j, k in enumerate(times):
        # the sample variance of 300 normal values is within ±25 % (3.1 standard errors)
        assert np.var(ends[:, j]) == pytest.approx(sigma**2 * k * h, rel=0.25)
    assert abs(np.mean(ends[:, -1])) < 4 * sigma * math.sqrt(times[-1] * h / seeds)


def test_random_walk_leaves_the_noise_of_the_seed() -> None:
    noise = NoiseConfig(std=0.2, time_constant=5.0)
    quiet = SimulatedPlantConfig(1.0, STATIC, seed=9, noise=noise)
    walk = SimulatedPlantConfig(1.0, STATIC, seed=9, noise=noise, load=LoadConfig(0.1))
    a, b = SimulatedPlant(quiet, 50.0), SimulatedPlant(walk, 50.0)
    for _ in range(5000):
        assert a.noise == b.noise
        for p in (a, b):
            p.write(50.0)
            p.advance()
    assert b.load != 0.0


# ------------------------------------------------------------------ one simulator


def test_batch_and_per_sample_agree_with_every_feature() -> None:
    proc = ProcessConfig(
        gain=0.015, delay=4.3, time_constants=(6.0,), bias=50.0, integrating=True, balance=48.0
    )
    events = (
        EventConfig(kind="load_step", at=300.0, size=2.0),
        EventConfig(
            kind="valve",
            at=600.0,
            valve=ValveConfig(model="stiction", stiction=1.5, slip_jump=0.5, rate_limit=0.4),
        ),
        EventConfig(kind="sensor", at=800.0, fault="frozen", duration=20.0),
    )
    cfg = SimulatedPlantConfig(
        1.0,
        proc,
        seed=12,
        noise=NoiseConfig(std=0.1, time_constant=4.0, quantisation=0.05),
        valve=ValveConfig(characteristic="equal_percentage", rangeability=20.0, rate_limit=1.0),
        events=events,
        load=LoadConfig(random_walk=0.05),
    )
    kw: dict[str, object] = {"u0": 70.0, "pid": PIDParameters(K=2.0, Ti=150.0), "setpoint": 51.0}
    a = simulate_batch(cfg, 1500, **kw)  # type: ignore[arg-type]
    b = simulate_scan(cfg, 1500, **kw)  # type: ignore[arg-type]
    for f in ("y", "u", "valve_position"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f


def test_state_and_restore_with_a_random_walk() -> None:
    cfg = SimulatedPlantConfig(
        1.0, STATIC, seed=2, noise=NoiseConfig(0.1), load=LoadConfig(random_walk=0.3)
    )
    a = SimulatedPlant(cfg, 50.0)
    for _ in range(5000):
        a.write(50.0)
        a.advance()
    snap = a.state()
    b = SimulatedPlant(cfg, 50.0)
    b.restore(snap)
    for _ in range(5000):
        assert a.read() == b.read()
        for p in (a, b):
            p.write(51.0)
            p.advance()


# ------------------------------------------------------------------ error messages

BASE = (EXAMPLES / "paper.toml").read_text()


@pytest.mark.parametrize(
    ("old", "new", "key", "needle"),
    [
        ("bias = 14.0", "bias = 14.0\nbalance = 40.0", "plant.process.balance", "integrating"),
        (
            'model = "linear"',
            'characteristic = "butterfly"',
            "plant.valve.characteristic",
            "one of",
        ),
        ('model = "linear"', "rangeability = 1.0", "plant.valve.rangeability", "> 1"),
        ('model = "linear"', "rate_limit = -0.5", "plant.valve.rate_limit", ">= 0"),
        (
            "time_constant = 10.0",
            "time_constant = 10.0\nquantisation = -0.1",
            "plant.noise.quantisation",
            ">= 0",
        ),
        (
            "[setup]",
            "[plant.load]\nrandom_walk = -1.0\n\n[setup]",
            "plant.load.random_walk",
            ">= 0",
        ),
        (
            "bias = 14.0",
            "bias = 14.0\nintegrating = 1",
            "plant.process.integrating",
            "true or false",
        ),
        (
            "[setup]",
            "[plant.load]\nrandom_wlak = 1.0\n\n[setup]",
            "plant.load.random_wlak",
            "unknown",
        ),
    ],
)
def test_bad_plant_features_are_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, key: str, needle: str
) -> None:
    text = BASE.replace(old, new, 1)
    with pytest.raises(LoopFileError) as info:
        parse_loopfile(text)
    err = info.value
    assert err.key == key and needle in str(err) and err.line is not None
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    code = main(["simulate", str(bad), "--duration", "10", "--csv", str(tmp_path / "o.csv")])
    assert code == 2
    assert key in capsys.readouterr().err


def test_new_keys_read() -> None:
    text = (
        BASE.replace("bias = 14.0", "bias = 14.0\nintegrating = true\nbalance = 40.0")
        .replace("time_constant = 10.0", "time_constant = 10.0\nquantisation = 0.1")
        .replace(
            'model = "linear"',
            'model = "linear"\ncharacteristic = "equal_percentage"\nrangeability = 30\n'
            "rate_limit = 2.0",
        )
        .replace("[setup]", "[plant.load]\nrandom_walk = 0.02\n\n[setup]")
    )
    loop = parse_loopfile(text)
    plant = loop.plant
    assert isinstance(plant, SimulatedPlantConfig)
    assert plant.process.integrating and plant.process.balance == 40.0
    assert plant.noise.quantisation == 0.1 and plant.load.random_walk == 0.02
    v = plant.valve
    assert (v.characteristic, v.rangeability, v.rate_limit) == ("equal_percentage", 30.0, 2.0)
