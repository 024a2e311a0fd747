"""The safety-net detectors on simulated loops (the setpoint step: test_setpoint.py)."""

from __future__ import annotations

import math

import numpy as np

from loopdoctor.analysis.detectors import SensorFaultDetector
from loopdoctor.loopfile import EventConfig
from loopdoctor.plant.simulated import SimulatedPlant
from tests.analysis.signals import open_loop, plant, step_sequence

# ----------------------------------------------------------------------------- sensor faults


def feed(det: SensorFaultDetector, ys: np.ndarray, statuses: list[str] | None = None) -> list:
    out = []
    for k, yk in enumerate(ys):
        out.append(det.update(float(yk), statuses[k] if statuses else "good"))
    return out


def test_sensor_faults_each_kind() -> None:
    rng = np.random.default_rng(0)
    y = 5 + 0.1 * rng.standard_normal(400)
    det = SensorFaultDetector(0.1, 1.0)
    assert all(f is None for f in feed(det, y))  # clean noise: no false alarm
    frozen = y.copy()
    frozen[200:220] = frozen[199]
    res = feed(SensorFaultDetector(0.1, 1.0), frozen)
    # five unchanged samples in a row (200..204) where noise is expected
    assert res.index("frozen") == 204 and all(f is None for f in res[:204])
    spike = y.copy()
    spike[150] += 3.0
    res = feed(SensorFaultDetector(0.1, 1.0), spike)
    assert res.count("spike") == 1 and res.index("spike") == 151
    wide = y.copy()
    wide[150:153] += 3.0  # a spike lasting three samples
    assert feed(SensorFaultDetector(0.1, 1.0), wide).count("spike") == 1
    step = y.copy()
    step[150:] += 3.0  # a lasting jump is not a spike (the load detector's business)
    assert feed(SensorFaultDetector(0.1, 1.0), step).count("spike") == 0
    nan = y.copy()
    nan[10] = math.nan
    assert feed(SensorFaultDetector(0.1, 1.0), nan)[10] == "nan"
    st = ["good"] * 400
    st[20] = "bad"
    assert feed(SensorFaultDetector(0.1, 1.0), y, st)[20] == "bad_status"


def test_sensor_faults_from_the_simulator() -> None:
    cfg = plant(0.9, 10.0, (10.0,) * 3, 1.0, noise_std=0.22, noise_time_constant=10.0, seed=2)
    cfg = type(cfg)(
        sample_time=cfg.sample_time,
        process=cfg.process,
        seed=cfg.seed,
        noise=cfg.noise,
        valve=cfg.valve,
        events=(
            EventConfig(kind="sensor", at=300.0, fault="spike", duration=1.0),
            EventConfig(kind="sensor", at=600.0, fault="frozen", duration=30.0),
        ),
    )
    p = SimulatedPlant(cfg, 40.0)
    det = SensorFaultDetector(0.22, 1.0, noise_time_constant=10.0, gain=0.9, time_constant=10.0)
    found: dict[str, float] = {}
    for _ in range(900):
        m = p.read()
        f = det.update(m.y, m.status, 40.0)
        if f is not None and f not in found:
            found[f] = m.t
        p.write(40.0)
        p.advance()
    assert set(found) == {"spike", "frozen"}
    assert 300 <= found["spike"] <= 303
    assert 600 <= found["frozen"] <= 610


def test_no_spike_alarm_on_fast_process_pulses() -> None:
    # h = T: a two-sample pulse of u moves y far and back within a few samples
    cfg = plant(2.0, 0.0, (1.0,), 1.0, noise_std=0.01, seed=1)
    r = open_loop(cfg, step_sequence(40.0, [45.0, 40.0] * 5, 2, 30))
    u_before = np.r_[40.0, r.u[:-1]]  # the u applied before each sample
    blind = SensorFaultDetector(0.01, 1.0)
    flagged = [
        blind.update(float(yk), "good", float(uk)) for yk, uk in zip(r.y, u_before, strict=True)
    ]
    assert "spike" in flagged  # without the process, these look like spikes
    det = SensorFaultDetector(0.01, 1.0, gain=2.0, time_constant=1.0)
    res = [det.update(float(yk), "good", float(uk)) for yk, uk in zip(r.y, u_before, strict=True)]
    assert all(f is None for f in res)
