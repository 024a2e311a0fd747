"""The ramp test: stiction found and sized through the process dynamics; none on a linear valve."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopdoctor.analysis._validate import AnalysisInputError
from loopdoctor.analysis.ramp import analyse_ramp, design_ramp
from loopdoctor.loopfile import ValveConfig
from loopdoctor.model import ProcessModel
from tests.analysis.signals import backlash, open_loop, plant, step_sequence, stiction

# the paper's process and the FOPDT the step series finds for it (L + T ≈ 40 s)
STEP_MODEL = ProcessModel.from_time_constants(0.9, 21.3, (19.3,))


def ramp_u(h: float, model: ProcessModel = STEP_MODEL, u0: float = 40.0) -> np.ndarray:
    d = design_ramp(
        u0=u0,
        static_gain=model.gain,
        dead_time=model.delay,
        time_constant=sum(model.time_constants),
        allowed_deviation_y=10.0,
        allowed_deviation_u=10.0,
    )
    return np.array([d.command(t) for t in np.arange(0.0, d.duration, h)])


def test_design_follows_the_paper() -> None:
    d = design_ramp(
        u0=40.0,
        static_gain=0.9,
        dead_time=20.0,
        time_constant=20.0,
        allowed_deviation_y=10.0,
        allowed_deviation_u=10.0,
    )
    assert d.sweep == pytest.approx(0.8 * 10.0 / 0.9)
    # the output lags by ~10 % of the sweep range 2R
    assert d.expected_lag == pytest.approx(0.1 * 2 * d.sweep)
    assert d.command(0.0) == 40.0 and d.command(d.duration) == pytest.approx(40.0)
    top = max(p[1] for p in d.breakpoints)
    assert top == pytest.approx(40.0 + d.sweep)
    # near the upper limit the sweep shrinks to fit; down first on request
    d2 = design_ramp(
        u0=97.0,
        static_gain=-2.0,
        dead_time=5.0,
        time_constant=5.0,
        allowed_deviation_y=10.0,
        allowed_deviation_u=10.0,
        direction=-1,
    )
    assert d2.direction == -1 and d2.sweep == pytest.approx(3.0)
    assert min(p[1] for p in d2.breakpoints) == pytest.approx(94.0)
    with pytest.raises(AnalysisInputError, match="static_gain"):
        design_ramp(
            u0=40.0,
            static_gain=0.0,
            dead_time=1.0,
            time_constant=1.0,
            allowed_deviation_y=1.0,
            allowed_deviation_u=1.0,
        )
    with pytest.raises(AnalysisInputError, match="probe_count"):
        design_ramp(
            u0=40.0,
            static_gain=1.0,
            dead_time=1.0,
            time_constant=1.0,
            allowed_deviation_y=1.0,
            allowed_deviation_u=1.0,
            probe_count=-1,
        )


def test_probing_steps_end_each_ramp_and_are_sized_by_the_noise() -> None:
    kw = {
        "u0": 40.0,
        "static_gain": 0.9,
        "dead_time": 15.0,
        "time_constant": 35.0,
        "allowed_deviation_y": 10.0,
        "allowed_deviation_u": 10.0,
        "sample_time": 1.0,
    }
    plain = design_ramp(**kw, probe_count=0)  # type: ignore[arg-type]
    d = design_ramp(**kw, noise_std=0.22, noise_time_constant=10.0, probe_count=8)  # type: ignore[arg-type]
    n, H = d.probe_count, d.probe_hold
    assert n == 8
    assert round(0.75 * 50.0) == H  # whole samples
    # J_res = sqrt(30·σ²·h·(1+φ)/((1−φ)·K²·n·(H − L))), δ = J_res/4 within [R/50, R/(2n)]
    phi = math.exp(-0.1)
    j_res = math.sqrt(30 * 0.22**2 * (1 + phi) / ((1 - phi) * 0.81 * n * (H - 15.0)))
    assert d.resolvable_slip_jump == pytest.approx(j_res)
    assert d.probe_step == pytest.approx(min(max(j_res / 4, d.sweep / 50), d.sweep / (2 * n)))
    # the same sweep; each of the three ramps ends in n holds and n one-sample steps
    # instead of ramping its last n·δ
    assert d.sweep == plain.sweep and d.expected_lag == plain.expected_lag
    # (the first hold of each staircase ends on the sample grid: up to h longer)
    extra = 3 * n * (H + 1.0) - 3 * n * d.probe_step / d.slope
    assert plain.duration + extra <= d.duration <= plain.duration + extra + 3.0
    assert max(p[1] for p in d.breakpoints) == pytest.approx(40.0 + d.sweep)
    assert min(p[1] for p in d.breakpoints) == pytest.approx(40.0 - d.sweep)
    # the steps at the top go up (the ramp's direction), each after a hold
    u = np.array([d.command(t) for t in np.arange(0.0, d.duration, 1.0)])
    jumps = np.diff(u)[np.abs(np.diff(u)) > 1.5 * d.slope]
    assert jumps.size == 3 * n
    assert jumps[:n] == pytest.approx(d.probe_step)
    assert jumps[n : 2 * n] == pytest.approx(-d.probe_step)
    # a noise-free loop: the probes take a fixed share of the sweep
    quiet = design_ramp(**kw, probe_count=8)  # type: ignore[arg-type]
    assert quiet.probe_step == pytest.approx(quiet.sweep / 32) and quiet.resolvable_slip_jump == 0


@pytest.mark.parametrize(
    ("S", "J"),
    [(2.0, 1.0), (2.0, 0.0), (3.0, 3.0)],
)
def test_stiction_sized_low_noise(S: float, J: float) -> None:
    cfg = plant(0.9, 10.0, (10.0,) * 3, 1.0, valve=stiction(S, J), noise_std=0.03, seed=5)
    r = open_loop(cfg, ramp_u(1.0))
    res = analyse_ramp(
        r.t,
        r.y,
        r.u,
        model=STEP_MODEL,
        noise_std=0.03,
        allowed_deviation_u=10.0,
        previous_direction=0,
    )
    assert res.stiction
    # S − J (the valve's lag while moving) is sharp; a small J is hard to tell from none
    assert res.stiction_size - res.slip_jump == pytest.approx(S - J, abs=0.1)
    assert res.stiction_size == pytest.approx(S, abs=0.3)
    assert res.kind == ("backlash" if J == 0 else "stiction")


@pytest.mark.parametrize(("S", "J", "seed"), [(2.0, 1.0, 1), (2.0, 0.0, 2)])
def test_stiction_detected_at_paper_noise(S: float, J: float, seed: int) -> None:
    cfg = plant(
        0.9,
        10.0,
        (10.0,) * 3,
        1.0,
        valve=stiction(S, J),
        noise_std=0.22,
        noise_time_constant=10.0,
        seed=seed,
    )
    r = open_loop(cfg, ramp_u(1.0))
    res = analyse_ramp(
        r.t,
        r.y,
        r.u,
        model=STEP_MODEL,
        noise_std=0.22,
        noise_time_constant=10.0,
        allowed_deviation_u=10.0,
        previous_direction=0,
    )
    assert res.stiction
    assert res.stiction_size == pytest.approx(S, rel=0.5)


@pytest.mark.parametrize("seed", [11, 12])
def test_no_false_alarm_on_linear_valve(seed: int) -> None:
    cfg = plant(0.9, 10.0, (10.0,) * 3, 1.0, noise_std=0.22, noise_time_constant=10.0, seed=seed)
    r = open_loop(cfg, ramp_u(1.0))
    res = analyse_ramp(
        r.t,
        r.y,
        r.u,
        model=STEP_MODEL,
        noise_std=0.22,
        noise_time_constant=10.0,
        allowed_deviation_u=10.0,
    )
    assert not res.stiction and res.kind == "none"
    assert res.likelihood_ratio < 18.42


def test_negative_gain_other_process_and_sample_time() -> None:
    # FOPDT, negative gain, h = Tar/50, the step model slightly off (as step fits are)
    model = ProcessModel.from_time_constants(-2.0, 4.5, (21.0,))
    cfg = plant(-2.0, 5.0, (20.0,), 0.5, valve=stiction(1.5, 0.5), noise_std=0.05, seed=8)
    r = open_loop(cfg, ramp_u(0.5, model, u0=60.0))
    res = analyse_ramp(r.t, r.y, r.u, model=model, noise_std=0.05, previous_direction=0)
    assert res.stiction and res.kind == "stiction"
    assert res.stiction_size == pytest.approx(1.5, abs=0.2)
    assert res.slip_jump == pytest.approx(0.5, abs=0.2)
    lin = open_loop(plant(-2.0, 5.0, (20.0,), 0.5, noise_std=0.05, seed=8), r.u)
    res0 = analyse_ramp(lin.t, lin.y, lin.u, model=model, noise_std=0.05)
    assert not res0.stiction


def test_ramp_needs_a_reversal() -> None:
    u = np.linspace(40.0, 50.0, 200)
    r = open_loop(plant(1.0, 1.0, (5.0,), 1.0, valve=ValveConfig()), u)
    with pytest.raises(AnalysisInputError, match="never reverses"):
        analyse_ramp(
            r.t, r.y, r.u, model=ProcessModel.from_time_constants(1.0, 1.0, (5.0,)), noise_std=0.0
        )


PAPER_NOISE = {"noise_std": 0.22, "noise_time_constant": 10.0}


@pytest.mark.parametrize(
    ("valve", "kind"),
    [(backlash(2.0), "backlash"), (stiction(2.0, 1.0), "stiction"), (ValveConfig(), "none")],
)
def test_step_series_and_ramp_fitted_together_at_the_papers_noise(
    valve: ValveConfig, kind: str
) -> None:
    # the paper's loop as the procedure runs it: a = 2.5 %, stages of about 4.5 time
    # scales, then the ramp with probes designed from the steps' FOPDT and the noise
    steps = step_sequence(40.0, [37.5, 40.0, 42.5, 40.0], 220, 150)
    d = design_ramp(
        u0=40.0,
        static_gain=0.9,
        dead_time=15.5,
        time_constant=35.6,
        allowed_deviation_y=10.0,
        allowed_deviation_u=10.0,
        sample_time=1.0,
        probe_count=8,
        **PAPER_NOISE,
    )
    ramp = np.array([d.command(t) for t in np.arange(0.0, d.duration, 1.0) + 1.0])
    cfg = plant(0.9, 10.0, (10.0,) * 3, 1.0, valve=valve, bias=14.0, seed=7, **PAPER_NOISE)
    r = open_loop(cfg, np.r_[steps, ramp])
    res = analyse_ramp(
        r.t,
        r.y,
        r.u,
        model=ProcessModel.from_time_constants(0.9, 15.5, (35.6,)),
        ramp_start=float(r.t[steps.size]),
        allowed_deviation_u=10.0,
        **PAPER_NOISE,
    )
    assert res.joint and res.kind == kind
    assert res.noise_ar == pytest.approx(math.exp(-0.1), abs=0.03)
    if kind == "backlash":
        assert abs(res.backlash - 2.0) < 3 * res.backlash_uncertainty
        assert res.backlash_uncertainty < 0.1  # 5 % of the play
        assert res.lr_slip < 13.8
    elif kind == "stiction":
        assert res.stiction_size == pytest.approx(2.0, abs=0.3)
        assert res.slip_jump == pytest.approx(1.0, abs=0.3)
        assert res.hysteresis == pytest.approx(1.0, abs=0.3)
        assert res.lr_slip > 13.8
    else:
        assert res.likelihood_ratio < 18.4


def test_ramp_start_must_leave_a_ramp() -> None:
    r = open_loop(
        plant(1.0, 1.0, (5.0,), 1.0),
        ramp_u(1.0, ProcessModel.from_time_constants(1.0, 1.0, (5.0,))),
    )
    with pytest.raises(AnalysisInputError, match="ramp_start"):
        analyse_ramp(
            r.t,
            r.y,
            r.u,
            model=ProcessModel.from_time_constants(1.0, 1.0, (5.0,)),
            noise_std=0.0,
            ramp_start=1e9,
        )
