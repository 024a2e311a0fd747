"""The batch path against the general path (ScanLoop + SimulatedPlant + RealTimeController).

Each case runs the same loop both ways and asserts the sampled t, y, u, r and
valve position agree to 1e-9 (both advance the same compiled kernel, the batch
path with the PID in the kernel, the general path one sample per call with
RealTimeController's PID, so in practice they are identical).  The reference
here is wired by hand from the general classes, independently of
``simulate_batch`` and of ``simulate_scan``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from loopdoctor.control.params import PIDParameters
from loopdoctor.control.realtime import RealTimeController
from loopdoctor.errors import InputError
from loopdoctor.loopfile import (
    EventConfig,
    NoiseConfig,
    ProcessConfig,
    SimulatedPlantConfig,
    ValveConfig,
    load_loopfile,
)
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime.scan import ScanLoop, ScanSample
from loopdoctor.runtime.simulate import SimulationResult, simulate, simulate_batch, simulate_scan

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"

PI = PIDParameters(K=0.5, Ti=30.0)
PID_D = PIDParameters(K=0.8, Ti=25.0, Td=4.0, N=8.0, b=0.6)
LINEAR = ValveConfig()
BACKLASH = ValveConfig(model="backlash", backlash=1.5)
STICTION = ValveConfig(model="stiction", stiction=2.0, slip_jump=1.0)
NOISE = NoiseConfig(std=0.2, time_constant=8.0)


class _Record:
    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float, float]] = []

    def record(self, s: ScanSample) -> None:
        x = math.nan if s.valve_position is None else s.valve_position
        self.rows.append((s.t, s.y, s.u, s.r, x))


def _reference(
    config: SimulatedPlantConfig,
    samples: int,
    *,
    u0: float,
    output_limits: tuple[float, float] = (0.0, 100.0),
    manual: float | None = None,
    pid: PIDParameters | None = None,
    setpoint: float | None = None,
    rate_limit: float | None = None,
    tracking_time: float | None = None,
    installed: bool | None = None,
) -> np.ndarray:
    """The general path, wired by hand: columns t, y, u, r, valve position."""
    plant = SimulatedPlant(config, u0=u0)
    rt = RealTimeController(
        sample_time=config.sample_time,
        output_limits=output_limits,
        u0=u0,
        rate_limit=rate_limit,
        tracking_time=tracking_time,
    )
    rec = _Record()
    if pid is not None:
        y0 = plant.read().y
        rt.set_auto(pid, setpoint=y0 if setpoint is None else setpoint)
    else:
        rt.set_manual(u0 if manual is None else manual)
    if (pid is not None) if installed is None else installed:
        plant.installed()
    ScanLoop(plant, rt, recorders=[rec]).run(samples=samples)
    return np.array(rec.rows)


def _check(config: SimulatedPlantConfig, samples: int, **kw: Any) -> SimulationResult:
    ref = _reference(config, samples, **kw)
    res = simulate_batch(config, samples, **kw)
    got = np.column_stack([res.t, res.y, res.u, res.r, res.valve_position])
    assert got.shape == ref.shape
    for j, name in enumerate(["t", "y", "u", "r", "valve_position"]):
        assert_allclose(got[:, j], ref[:, j], rtol=0, atol=1e-9, equal_nan=True, err_msg=name)
    return res


def _plant(
    tcs: tuple[float, ...] = (10.0, 10.0, 10.0),
    delay: float = 10.0,
    h: float = 1.0,
    valve: ValveConfig = LINEAR,
    noise: NoiseConfig = NOISE,
    events: tuple[EventConfig, ...] = (),
    **process: Any,
) -> SimulatedPlantConfig:
    proc = ProcessConfig(gain=0.9, delay=delay, time_constants=tcs, bias=14.0, **process)
    return SimulatedPlantConfig(h, proc, seed=3, noise=noise, valve=valve, events=events)


# ------------------------------------------------------------------ process structure


@pytest.mark.parametrize("order", range(1, 9))
def test_orders_1_to_8_fractional_delay_pid(order: int) -> None:
    tcs = tuple(40.0 / order * (1.0 + 0.15 * i) for i in range(order))
    cfg = _plant(tcs=tcs, delay=7.4, valve=STICTION)
    _check(cfg, 1000, u0=40.0, pid=PID_D, setpoint=51.0)


@pytest.mark.parametrize(
    ("delay", "h"),
    [
        (0.0, 1.0),
        (1.0, 1.0),
        (10.0, 1.0),
        (0.3, 1.0),
        (2.5, 1.0),
        (4.2, 0.5),
        (9.0, 2.0),
        (3.3, 0.1),
    ],
)
def test_integer_and_fractional_delays_and_sample_times(delay: float, h: float) -> None:
    cfg = _plant(tcs=(8.0, 3.0), delay=delay, h=h, valve=BACKLASH)
    _check(cfg, 1200, u0=45.0, pid=PI, setpoint=53.0)


@pytest.mark.parametrize("delay", [0.0, 2.0, 2.6])
def test_biproper_process_direct_term(delay: float) -> None:
    # (1 + 5s)/(1 + 10s)(1 + 2s) with an extra zero: D ≠ 0 in the realisation
    cfg = _plant(tcs=(10.0, 2.0), zeros=(5.0, 1.0), delay=delay, valve=STICTION)
    _check(cfg, 800, u0=40.0, pid=PI, setpoint=50.0)
    _check(cfg, 400, u0=40.0, manual=47.0)


@pytest.mark.parametrize("delay", [3.0, 3.5])
def test_static_process_pure_delay(delay: float) -> None:
    cfg = _plant(tcs=(), delay=delay)
    _check(cfg, 300, u0=40.0, manual=45.0)
    _check(cfg, 300, u0=40.0, pid=PIDParameters(K=0.2, Ti=8.0), setpoint=50.0)


def test_num_den_process() -> None:
    proc = ProcessConfig(gain=-1.3, delay=4.7, num=(3.0, 1.0), den=(20.0, 9.0, 1.0), bias=60.0)
    cfg = SimulatedPlantConfig(0.7, proc, seed=11, noise=NOISE, valve=BACKLASH)
    _check(cfg, 1000, u0=55.0, pid=PIDParameters(K=-0.6, Ti=12.0, Td=1.0), setpoint=54.0)


# ------------------------------------------------------------------ valves, noise, controller


@pytest.mark.parametrize("valve", [LINEAR, BACKLASH, STICTION, replace(STICTION, slip_jump=0.0)])
@pytest.mark.parametrize("noise", [NoiseConfig(), NoiseConfig(std=0.3), NOISE])
def test_valves_and_noise(valve: ValveConfig, noise: NoiseConfig) -> None:
    cfg = _plant(valve=valve, noise=noise)
    _check(cfg, 1000, u0=40.0, pid=PI, setpoint=52.0)


@pytest.mark.parametrize("valve", [LINEAR, BACKLASH, STICTION])
def test_manual_constant_and_rate_limited(valve: ValveConfig) -> None:
    cfg = _plant(valve=valve)
    res = _check(cfg, 600, u0=40.0, manual=47.0)
    assert np.all(res.u == 47.0) and np.all(np.isnan(res.r))
    res = _check(cfg, 600, u0=40.0, manual=47.0, rate_limit=0.25)
    assert res.u[0] == pytest.approx(40.25) and res.u[40] == 47.0  # 7 % at 0.25 %/s


def test_pid_saturation_windup_and_rate_limit() -> None:
    cfg = _plant(valve=STICTION, h=0.5)
    # a setpoint the limits cannot reach: u stays at the limit, the integral does not wind up
    res = _check(cfg, 2000, u0=40.0, output_limits=(30.0, 50.0), pid=PID_D, setpoint=70.0)
    assert np.all(res.u <= 50.0) and res.u[-1] == 50.0
    res = _check(cfg, 2000, u0=40.0, pid=PID_D, setpoint=60.0, rate_limit=0.2, tracking_time=9.0)
    assert np.max(np.abs(np.diff(res.u))) <= 0.2 * 0.5 + 1e-12
    _check(cfg, 1000, u0=40.0, pid=PIDParameters(K=1.5), setpoint=45.0)  # P only: no integral


def test_valve_travel_narrower_than_output_limits() -> None:
    cfg = _plant(valve=replace(STICTION, range=(10.0, 45.0)))
    res = _check(cfg, 1500, u0=40.0, output_limits=(0.0, 100.0), pid=PI, setpoint=56.0)
    assert np.max(res.valve_position) <= 45.0


# ------------------------------------------------------------------ events


def _ev(kind: str, at: float | None = None, after: float | None = None, **kw: Any) -> EventConfig:
    return EventConfig(kind=kind, at=at, after_installed=after, **kw)  # type: ignore[arg-type]


EVENTS = {
    "valve": (_ev("valve", at=300.0, valve=STICTION), _ev("valve", after=700.3, valve=LINEAR)),
    "load_step": (_ev("load_step", at=0.0, size=2.0), _ev("load_step", at=250.5, size=-6.0)),
    "load_sine": (
        _ev("load_sine", at=100.0, amplitude=3.0, period=70.0, until=500.0),
        _ev("load_sine", after=600.0, amplitude=1.0, period=33.3),
    ),
    "gain": (_ev("gain", at=200.0, factor=2.0), _ev("gain", after=600.0, factor=0.5)),
    "frozen": (_ev("sensor", at=150.0, fault="frozen", duration=30.0),),
    "nan": (_ev("sensor", at=150.0, fault="nan", duration=30.0),),
    "spike": (
        _ev("sensor", at=150.0, fault="spike"),
        _ev("sensor", after=400.0, fault="spike", duration=5.5),
    ),
    "offline": (_ev("sensor", after=150.2, fault="offline", duration=30.0),),
    "overlapping": (
        _ev("sensor", at=100.0, fault="offline", duration=50.0),
        _ev("sensor", at=120.0, fault="frozen", duration=50.0),
        _ev("load_step", at=120.0, size=3.0),
        _ev("sensor", at=300.0, fault="nan", duration=1.0),
        _ev("sensor", at=301.0, fault="spike", duration=2.0),
        _ev("sensor", at=302.0, fault="frozen", duration=4.0),  # frozen at y(299), not a spike
    ),
    "at_zero": (
        _ev("sensor", at=0.0, fault="spike", duration=3.0),
        _ev("gain", at=0.0, factor=1.5),
        _ev("sensor", after=0.0, fault="frozen", duration=20.0),
        _ev("valve", after=0.0, valve=BACKLASH),
    ),
}


@pytest.mark.parametrize("name", list(EVENTS))
@pytest.mark.parametrize("h", [1.0, 0.7])
def test_events_pid(name: str, h: float) -> None:
    cfg = _plant(valve=BACKLASH, h=h, events=EVENTS[name])
    _check(cfg, round(1000 / h), u0=40.0, pid=PID_D, setpoint=52.0, rate_limit=0.5)


@pytest.mark.parametrize("name", list(EVENTS))
def test_events_manual_installed_or_not(name: str) -> None:
    cfg = _plant(valve=STICTION, events=EVENTS[name])
    _check(cfg, 900, u0=40.0, manual=44.0)
    _check(cfg, 900, u0=40.0, manual=44.0, installed=True)


def test_identical_floats_not_only_close() -> None:
    # the batch kernel does RealTimeController's and the PID's operations in their order
    events = EVENTS["overlapping"] + EVENTS["gain"] + EVENTS["load_sine"]
    cfg = _plant(tcs=(12.0, 5.0, 3.0, 1.0), delay=6.3, valve=STICTION, events=events)
    kw: dict[str, Any] = {"u0": 40.0, "pid": PID_D, "setpoint": 52.0, "rate_limit": 0.5}
    ref = _reference(cfg, 1000, **kw)
    res = simulate_batch(cfg, 1000, **kw)
    got = np.column_stack([res.t, res.y, res.u, res.r, res.valve_position])
    assert np.array_equal(got, ref, equal_nan=True)


def test_sensor_fault_before_the_first_sample_holds_u0() -> None:
    # offline from t = 0: auto needs the setpoint given; the PID starts at the first good sample
    cfg = _plant(events=(_ev("sensor", at=0.0, fault="offline", duration=12.0),))
    res = _check(cfg, 400, u0=40.0, pid=PI, setpoint=51.0)
    assert np.all(np.isnan(res.y[:12])) and np.all(res.u[:12] == 40.0)
    # bumpless start at the first good sample: u = u0 + K b (r − y)
    assert res.u[12] == pytest.approx(40.0 + 0.5 * (51.0 - res.y[12]), abs=1e-12)
    with pytest.raises(InputError, match="setpoint"):  # no y to default the setpoint to
        simulate_batch(cfg, 10, u0=40.0, pid=PI)


# ------------------------------------------------------------------ property: any loop


@st.composite
def _loops(draw: st.DrawFn) -> tuple[SimulatedPlantConfig, dict[str, Any]]:
    order = draw(st.integers(0, 4))
    tcs = tuple(draw(st.floats(1.0, 30.0)) for _ in range(order))
    h = draw(st.sampled_from([0.25, 1.0, 1.7]))
    delay = draw(st.floats(0.0 if order else h, 12.0))
    valve = draw(st.sampled_from([LINEAR, BACKLASH, STICTION]))
    noise = draw(st.sampled_from([NoiseConfig(), NoiseConfig(std=0.1), NOISE]))
    kinds = draw(st.lists(st.sampled_from(sorted(EVENTS)), max_size=2))
    events = tuple(e for k in kinds for e in EVENTS[k])
    cfg = SimulatedPlantConfig(
        h,
        ProcessConfig(gain=draw(st.sampled_from([0.9, -2.0])), delay=delay, time_constants=tcs),
        seed=draw(st.integers(0, 2**31)),
        noise=noise,
        valve=valve,
        events=events,
    )
    kw: dict[str, Any] = {"u0": draw(st.floats(20.0, 80.0))}
    if draw(st.booleans()):
        K = math.copysign(draw(st.floats(0.05, 1.0)), cfg.process.gain)
        Ti = draw(st.one_of(st.none(), st.floats(3.0, 50.0)))
        Td = draw(st.sampled_from([0.0, 2.0]))
        kw["pid"] = PIDParameters(K=K, Ti=Ti, Td=Td, b=draw(st.sampled_from([0.0, 0.5, 1.0])))
        kw["setpoint"] = draw(st.floats(-20.0, 20.0)) + cfg.process.gain * kw["u0"]
    else:
        kw["manual"] = draw(st.floats(0.0, 100.0))
    if draw(st.booleans()):
        kw["rate_limit"] = draw(st.floats(0.05, 5.0))
    return cfg, kw


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_loops())
def test_property_batch_equals_general(case: tuple[SimulatedPlantConfig, dict[str, Any]]) -> None:
    cfg, kw = case
    _check(cfg, 400, **kw)


# ------------------------------------------------------------------ analytic truth, API


def _noise_sequence(cfg: SimulatedPlantConfig, samples: int) -> np.ndarray:
    plant = SimulatedPlant(cfg, u0=40.0)
    out = np.empty(samples)
    for k in range(samples):
        out[k] = plant.noise
        plant.write(43.0)
        plant.advance()
    return out


def test_noise_sequence_std_and_correlation() -> None:
    cfg = _plant(noise=NoiseConfig(std=0.5, time_constant=10.0))
    n = _noise_sequence(cfg, 60000)
    assert np.std(n) == pytest.approx(0.5, rel=0.05)
    # the exact sampling of a first-order filter: lag-1 correlation e^{−h/Tf}
    assert np.corrcoef(n[:-1], n[1:])[0, 1] == pytest.approx(math.exp(-0.1), abs=0.01)
    # it is the noise of the simulated plant: y − the noise-free y
    quiet = simulate_batch(replace(cfg, noise=NoiseConfig()), 500, u0=40.0, manual=43.0)
    noisy = simulate_batch(cfg, 500, u0=40.0, manual=43.0)
    assert_allclose(noisy.y - quiet.y, n[:500], atol=1e-12)


def test_closed_loop_truths() -> None:
    # integral action: mean y at the setpoint, mean u at the static inverse (r − bias)/Kp
    cfg = _plant(valve=BACKLASH)
    res = simulate_batch(cfg, 6000, u0=40.0, pid=PI, setpoint=52.0)
    assert np.mean(res.y[-3000:]) == pytest.approx(52.0, abs=0.1)
    assert np.mean(res.valve_position[-3000:]) == pytest.approx((52.0 - 14.0) / 0.9, abs=0.3)
    # open loop, no noise: the static gain
    res = simulate_batch(_plant(noise=NoiseConfig()), 800, u0=40.0, manual=45.0)
    assert res.y[0] == pytest.approx(14.0 + 0.9 * 40.0)
    assert res.y[-1] == pytest.approx(14.0 + 0.9 * 45.0, abs=1e-6)
    assert np.all(res.y[:11] == res.y[0])  # 10 s delay: y(10) still sees u0


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"samples": 0}, "samples"),
        ({"samples": 2.5}, "samples"),
        ({"manual": 40.0, "pid": PI}, "either"),
        ({"u0": 120.0}, "u0"),
        ({"rate_limit": -1.0}, "rate_limit"),
        ({"pid": PI, "tracking_time": 0.1}, "tracking_time"),
    ],
)
def test_bad_input(kw: dict[str, Any], needle: str) -> None:
    args: dict[str, Any] = {"samples": 10, "u0": 40.0, **kw}
    samples = args.pop("samples")
    for run in (simulate_batch, simulate_scan):
        with pytest.raises(InputError, match=needle):
            run(_plant(), samples, **args)


@pytest.mark.parametrize("name", ["paper", "paper-stiction", "paper-backlash", "paper-session"])
def test_simulate_engines_agree_on_examples(name: str) -> None:
    loop = load_loopfile(EXAMPLES / f"{name}.toml")
    duration = 4000.0 if name == "paper-session" else 1500.0
    runs: list[dict[str, Any]] = [{"pid": PIDParameters(K=0.5, Ti=30.0)}, {"manual": 44.0}]
    for kw in runs:
        a = simulate(loop, duration, **kw)
        b = simulate(loop, duration, engine="scan", **kw)
        for f in ("t", "y", "u", "r", "valve_position"):
            assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-9, equal_nan=True)
