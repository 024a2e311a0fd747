"""The supervisor's side of each experiment: plans and verdicts over ``loopdoctor.analysis``.

The charts (``loopdoctor.supervisor.charts``) say *when*; these functions say
*what*: the first step's size, whether a step has settled, the ramp and relay
plans, and they turn each analysis result into the JSON the result document,
the store and the report use.  They read :class:`LoopData` and call the pure
analysis functions on its recorded history.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from loopdoctor.analysis.closed_loop import closed_loop_settled as settled_in_closed_loop
from loopdoctor.analysis.closed_loop import closed_loop_time as closed_loop_time_of
from loopdoctor.analysis.fit import Experiment, fit_model
from loopdoctor.analysis.noise import check_stationarity, estimate_noise, stationarity_window
from loopdoctor.analysis.oscillation import oscillation_persists as manual_check
from loopdoctor.analysis.ramp import PROBE_COUNT, RampDesign, analyse_ramp, design_ramp
from loopdoctor.analysis.relay import (
    adapt_relay_amplitude,
    analyse_relay,
    check_relay_convergence,
    relay_hysteresis,
    relay_target_amplitude,
)
from loopdoctor.analysis.setpoint import analyse_setpoint_step, combine_static_gains
from loopdoctor.analysis.step import (
    advise_step_size,
    analyse_step,
    analyse_step_series,
    initial_step_size,
)
from loopdoctor.analysis.valve_verdict import classify_valve
from loopdoctor.control.params import PIDParameters
from loopdoctor.model import ProcessModel
from loopdoctor.supervisor.data import LoopData
from loopdoctor.tuning.result import Tuning, TuningEvidence
from loopdoctor.tuning.tune import tune

__all__ = [
    "evidence",
    "first_step_verdict",
    "learn_gain_from_ramp",
    "noise_duration",
    "noise_result",
    "plan_first_step",
    "ramp_design",
    "ramp_result",
    "relay_result",
    "relay_start",
    "relay_update",
    "setpoint_step_result",
    "setpoint_step_size",
    "settled",
    "stationary",
    "step_series_result",
]


def _round(x: float | None, digits: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


# ----------------------------------------------------------------------------- stationarity


def stationary(data: LoopData, k_from: int, min_time: float = 0.0) -> bool:
    """Is y stationary over the newest window since sample ``k_from``?

    Before the noise has been estimated its level comes from the same window
    (detrended), which is what an operator judging stationarity does by eye.
    """
    elapsed = data.t - data.history.t[data.index(k_from)] if data.history.t else 0.0
    if elapsed < min_time:
        return False
    _, y, _, _ = data.window(k_from)
    y = y[np.isfinite(y)]
    scale = data.time_scale
    if data.noise_std is None:
        if y.size < 20:
            return False
        est = estimate_noise(y[-max(20, round(2 * scale / data.h)) :], data.h)
        sigma, tau = max(est.std, 1e-12), est.time_constant
    else:
        sigma, tau = data.noise, data.noise_time_constant
    win = stationarity_window(scale, data.h, tau)
    if elapsed < win or y.size < 3:
        return False
    st = check_stationarity(y, data.h, sigma, scale, noise_time_constant=tau, window=win)
    return st.stationary


def settled(data: LoopData, k_step: int, y_before: float | None) -> bool:
    """Has the response to the step at ``k_step`` settled?

    Stationary over the newest window, and either y has visibly moved from
    ``y_before`` or so much time has passed (five time scales) that a tiny
    response is all there is: a flat y during an underestimated dead time is
    not mistaken for the end of the response.
    """
    elapsed = data.t - data.history.t[data.index(k_step)]
    scale = data.time_scale
    if elapsed < 1.5 * scale:
        return False
    if not stationary(data, k_step):
        return False
    if y_before is None or elapsed > 5.0 * scale:
        return True
    recent = data.recent_y(min(elapsed, scale))
    return bool(abs(float(np.mean(recent)) - y_before) > 4.0 * data.noise)


def timed_out(data: LoopData, k_from: int, scales: float = 12.0) -> bool:
    """More than ``scales`` time scales (of the operator's estimate, at least) since k_from."""
    elapsed = data.t - data.history.t[data.index(k_from)]
    guess = data.setup.estimated_delay + data.setup.estimated_time_constant
    return elapsed > scales * max(data.time_scale, guess)


# ----------------------------------------------------------------------------- noise


def noise_duration(data: LoopData) -> float:
    """How long to record the noise, s: four time scales, at least 200 samples."""
    return max(4.0 * data.time_scale, 200.0 * data.h)


def noise_enough(data: LoopData, k_from: int, stretch: float) -> bool:
    """Enough noise data: 40 effective (independent) samples, or three times the planned time."""
    if stretch >= 3.0:
        return True
    _, y, _, _ = data.window(k_from)
    y = y[np.isfinite(y)]
    if y.size < 20:
        return False
    return estimate_noise(y, data.h).effective_samples >= 40.0


def noise_result(data: LoopData, k_from: int) -> dict[str, Any]:
    """Estimate the noise; sets y0, the noise std and its correlation time."""
    _, y, _, _ = data.window(k_from)
    y = y[np.isfinite(y)]
    # a load during the record: the first and last thirds differ more than noise allows
    third = y.size // 3
    first, last = y[:third], y[-third:]
    e1, e3 = estimate_noise(first, data.h), estimate_noise(last, data.h)
    jump = float(np.mean(last) - np.mean(first))
    se = math.hypot(e1.mean_std(first.size), e3.mean_std(last.size))
    if abs(jump) > 5.0 * se and abs(jump) > 1.5 * min(e1.std, e3.std):
        data.results["_inconsistent"] = (
            f"y moved by {jump:+.3g} during the noise record with u at rest: a load disturbance?"
        )
    est = estimate_noise(y, data.h)
    data.noise_std = est.std
    data.noise_time_constant = est.time_constant
    data.y0 = est.mean
    return {
        "noise_std": _round(est.std),
        "noise_std_uncertainty": _round(est.std_uncertainty),
        "noise_time_constant": _round(est.time_constant),
        "y0": _round(est.mean, 9),
        "drift_rate": _round(est.drift_rate),
        "samples": est.samples,
    }


# ----------------------------------------------------------------------------- steps


def plan_first_step(data: LoopData, size: float | None = None) -> tuple[float, int]:
    """(a, direction) of the first step: down unless that would leave the allowed region."""
    s = data.setup
    a = size
    if a is None:
        # a redone series starts from the size an earlier first step was found to
        # need (a sticky valve may need more than the estimates suggest), else from them
        a = data.results.get("_step_size")
        if a is None:
            a = initial_step_size(
                s.estimated_gain, data.noise, s.allowed_deviation_y, s.allowed_deviation_u
            )
        a *= data.results.get("_step_scale", 1.0)
    lo, hi = s.output_limits
    a = min(a, s.allowed_deviation_u, max(hi - lo, 0.0) / 2)
    direction = -1
    if data.u0 - a < lo:
        direction = 1
    if direction > 0 and data.u0 + a > hi:
        a = max(data.u0 - lo, hi - data.u0)
        direction = -1 if data.u0 - lo >= hi - data.u0 else 1
    return a, direction


def first_step_verdict(data: LoopData, k_before: int, k_step: int) -> dict[str, Any]:
    """Analyse the first step; whether to go on with the series or redo it with another size."""
    t, y, u, _ = data.window(k_before)
    st = analyse_step(
        t,
        y,
        u,
        step_time=data.history.t[data.index(k_step - 1)] + data.h,
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
    )
    s = data.setup
    advice = advise_step_size(st, data.noise, s.allowed_deviation_y, s.allowed_deviation_u)
    if advice.accept and st.significant:
        data.gain = st.gain
        data.dead_time = max(st.dead_time, 0.0)
        data.time_constant = max(st.time_constant, data.h)
    return {
        "accept": advice.accept,
        "verdict": advice.verdict,
        "next_size": advice.next_size,
        "reason": advice.reason,
        "target": advice.target_delta_y,
        "gain": _round(st.gain),
        "delta_y": _round(st.delta_y),
    }


#: Misfit of the four step levels (standard errors, one degree of freedom) beyond which the
#: series is redone: p ≈ 6e-5 for a correct model.
CONSISTENCY_LIMIT = 4.0


def step_series_result(data: LoopData, k_from: int, step_times: list[float]) -> dict[str, Any]:
    """Analyse the four-step series: static gain, time scales, backlash."""
    t, y, u, _ = data.window(k_from)
    res = analyse_step_series(
        t,
        y,
        u,
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
        step_times=step_times[-4:] if len(step_times) >= 4 else None,
        allowed_deviation_u=data.setup.allowed_deviation_u,
    )
    out = {
        "static_gain": _round(res.static_gain),
        "static_gain_uncertainty": _round(res.static_gain_uncertainty),
        "backlash": _round(res.backlash),
        "backlash_uncertainty": _round(res.backlash_uncertainty),
        "backlash_significant": bool(res.backlash_significant),
        "dead_time": _round(res.dead_time),
        "dead_time_uncertainty": _round(res.dead_time_uncertainty),
        "time_constant": _round(res.time_constant),
        "time_constant_uncertainty": _round(res.time_constant_uncertainty),
        "hysteresis_y": _round(res.hysteresis_y),
        "step_size": _round(res.step_size),
        "direction": res.direction,
        "settled": bool(res.settled),
        "consistency": _round(res.consistency),
        "_step_times": [float(s.step_time) for s in res.steps],
        "_k_from": k_from,
    }
    return out


def step_series_weak(data: LoopData, res: dict[str, Any], k_from: int) -> str | None:
    """Why the step series cannot be used, or None.

    The static gain must stand out of its own uncertainty (four standard errors),
    and the apparent time scale (L + T) must fit in half the record: each of the
    four stages waited for y to settle, so a fitted response slower than that is
    the fit of noise (steps that did not move the valve, e.g. inside a sticky
    valve's band), not the process.
    """
    k = abs(float(res["static_gain"]))
    sk = float(res["static_gain_uncertainty"] or 0.0)
    if not math.isfinite(k) or (math.isfinite(sk) and k <= 4.0 * sk):
        return (
            f"the steps of {res['step_size']:.3g} % moved y too little to measure the gain "
            f"({k:.3g} ± {sk:.2g}): a valve stuck over the step size?"
        )
    record = data.t - float(data.history.t[data.index(k_from)])
    scale = max(float(res["dead_time"]), 0.0) + max(float(res["time_constant"]), 0.0)
    if not math.isfinite(scale) or scale > 0.5 * record:
        return (
            f"the step responses' apparent time scale ({scale:.3g} s) does not fit the "
            f"{record:.3g} s record in which each step settled: the steps did not move y?"
        )
    return None


# ----------------------------------------------------------------------------- ramp


def _step_model(data: LoopData) -> ProcessModel:
    return ProcessModel.from_time_constants(
        gain=data.gain,
        delay=max(data.dead_time, 0.0),
        time_constants=(max(data.time_constant, data.h),),
    )


def ramp_design(data: LoopData) -> RampDesign:
    """The ramp test's plan; right after the step series its first ramp reverses the last step."""
    s = data.setup
    st = data.results.get("step_test") or {}
    direction = int(st.get("direction", 1)) if data.installed_at is None else 1
    return design_ramp(
        u0=data.u0,
        static_gain=data.gain,
        dead_time=max(data.dead_time, 0.0),
        time_constant=max(data.time_constant, data.h),
        # after a ramp left the band (the gain has changed?) the next one sweeps less
        allowed_deviation_y=s.allowed_deviation_y * data.results.get("_ramp_scale", 1.0),
        allowed_deviation_u=s.allowed_deviation_u * data.results.get("_ramp_scale", 1.0),
        output_limits=s.output_limits,
        direction=direction if direction in (1, -1) else 1,
        # probing steps after each ramp tell a slip jump from backlash (analysis.ramp)
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
        sample_time=data.h,
        probe_count=PROBE_COUNT,
    )


def learn_gain_from_ramp(data: LoopData) -> None:
    """After a supervision ramp left the allowed band of y: the gain it met, if larger.

    K_seen, the largest |y − y0|/|u − u0| over the aborted ramp, is a lower bound
    of the gain the ramp met (y lags u).  When it exceeds the gain the ramp was
    designed with by a quarter, the process gain has grown (what a diagnosis may
    be looking for): the loop's gain becomes K_seen, which shrinks every later
    experiment (this ramp's redo, a relay).  During installation the step
    series' gain stands (an overshoot is no gain).
    """
    exp = data.experiment
    if exp is None or data.y0 is None or data.gain == 0 or not data.installed_at:
        return
    _, y, u, _ = data.window(exp.k_start)
    du = np.abs(u - data.u0)
    ok = (du > 0.05 * data.setup.allowed_deviation_u) & np.isfinite(y)
    if ok.any():
        seen = float(np.max(np.abs(y[ok] - data.y0) / du[ok]))
        if seen > 1.25 * abs(data.gain):
            data.gain = math.copysign(seen, data.gain)


def ramp_result(data: LoopData, k_from: int) -> dict[str, Any]:
    """Analyse the ramp test; during installation jointly with the step series.

    One fit of the valve (deadband and slip jump) and the dynamics to the steps and
    the ramp together (``analysis.ramp``), then one verdict — none, backlash or
    stiction — with the sizes and their uncertainties (``analysis.valve_verdict``).
    In supervision the ramp is judged alone.
    """
    st = data.results.get("step_test") or {}
    installing = data.installed_at is None and bool(st)
    k_steps = st.get("_k_from") if installing else None
    t, y, u, _ = data.window(k_steps if k_steps is not None else k_from)
    res = analyse_ramp(
        t,
        y,
        u,
        model=_step_model(data),
        previous_direction=-int(st["direction"]) if installing else None,
        ramp_start=data.history.t[data.index(k_from)] if k_steps is not None else None,
        hysteresis_hint=st.get("backlash") if installing else None,
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
        allowed_deviation_u=data.setup.allowed_deviation_u,
    )
    v = classify_valve(st if installing else None, res)
    key = "valve" if installing or data.installed_at is None else "diagnosis_valve"
    stuck = _stuck_over_the_ramp(data, u, res.gain) if not installing else None
    if stuck is not None and v.kind == "none":
        data.results[key] = {
            "kind": "stiction",
            "stiction": stuck["stiction_size"],
            "reason": stuck["reason"],
        }
        return stuck | {
            "likelihood_ratio": _round(res.likelihood_ratio),
            "slip_likelihood_ratio": _round(res.lr_slip),
            "gain": _round(res.gain),
        }
    data.results[key] = v.as_dict()
    return {
        "stiction": v.kind == "stiction",
        "kind": v.kind,
        "stiction_size": _round(v.stiction) if v.kind == "stiction" else None,
        "stiction_uncertainty": _round(v.stiction_uncertainty),
        "slip_jump": _round(v.slip_jump) if v.kind == "stiction" else None,
        "slip_jump_visible": v.kind == "stiction",
        "backlash": _round(v.backlash),
        "backlash_uncertainty": _round(v.backlash_uncertainty),
        "fault": bool(v.fault),
        "likelihood_ratio": _round(res.likelihood_ratio),
        "slip_likelihood_ratio": _round(res.lr_slip),
        "gain": _round(res.gain),
        "reason": v.reason,
    }


def _stuck_over_the_ramp(
    data: LoopData, u: NDArray[np.float64], ramp_gain: float
) -> dict[str, Any] | None:
    """The ramp's result when the valve did not move over the whole ramp, else None.

    In supervision the gain is known from the installation; a ramp whose response
    should stand well out of the noise (|K|·sweep > 6σ) but whose refined gain is
    under a quarter of it moved nothing: the valve is stuck over the whole sweep
    (the stuck band S is at least half the command's travel: the command never got
    further than that from where the valve stuck; the slip jump is unknown).
    """
    k = abs(data.gain)
    travel = float(np.ptp(u)) if u.size else 0.0
    if k == 0 or not math.isfinite(ramp_gain) or k * travel <= 6.0 * data.noise:
        return None
    if abs(ramp_gain) >= 0.25 * k:
        return None
    reason = (
        f"the valve did not follow the ramp: over a travel of {travel:.3g} % y moved as "
        f"with a gain of {ramp_gain:.2g} instead of {data.gain:.3g}; it is stuck "
        f"(a stuck band of at least {0.5 * travel:.3g} %)"
    )
    return {
        "stiction": True,
        "kind": "stiction",
        "stiction_size": _round(0.5 * travel),
        "stiction_uncertainty": None,
        "slip_jump": None,
        "slip_jump_visible": False,
        "backlash": None,
        "backlash_uncertainty": None,
        "fault": True,
        "reason": reason,
    }


# ----------------------------------------------------------------------------- relay


def relay_start(data: LoopData) -> dict[str, float]:
    """The relay's hysteresis, first amplitude and direction."""
    s = data.setup
    eps = max(relay_hysteresis(data.noise), 1e-6 * s.allowed_deviation_y)
    target = relay_target_amplitude(data.noise, s.allowed_deviation_y)
    # the oscillation of a relay loop is at most |K|·d·4/π (a delay-dominant process)
    d = target / (abs(data.gain) * 4.0 / math.pi)
    d *= data.results.get("_relay_scale", 1.0)
    lo, hi = s.output_limits
    d = min(d, s.allowed_deviation_u, data.u0 - lo, hi - data.u0)
    return {
        "hysteresis": eps,
        "amplitude": d,
        "target": target,
        "direction": 1.0 if data.gain > 0 else -1.0,
    }


def relay_update(data: LoopData, k_from: int, adapted: int) -> dict[str, Any]:
    """On each half period: a new amplitude, and whether the oscillation converged.

    ``adapted`` counts the amplitude judgements made so far.  The first, after
    two half-periods, scales d to the target; a second, two half-periods after
    that, only raises d again when the oscillation is still under half its
    target (the first judgement saw mostly noise: a lag-dominant loop at its
    noise floor), since an oscillation small against the hysteresis runs
    well off −180° and leaves the correction a long way to go.
    """
    _, y, u, _ = data.window(k_from)
    s = data.setup
    out: dict[str, Any] = {"converged": False, "amplitude": None}
    if u.size < 3:  # e.g. the first scan after a resume
        return out
    if adapted < 2:
        ad = adapt_relay_amplitude(
            y,
            u,
            bias=data.u0,
            noise_std=data.noise,
            allowed_deviation_y=s.allowed_deviation_y,
            allowed_deviation_u=s.allowed_deviation_u,
        )
        if ad.half_periods < 2:
            return out
        if adapted == 0:
            out["adapted"] = 2 if not ad.change else 1
            if ad.change:
                out["amplitude"] = ad.amplitude
            return out
        out["adapted"] = 2
        if ad.change and ad.measured_amplitude < 0.5 * ad.target_amplitude:
            out["amplitude"] = ad.amplitude
            return out
    # Ku to 1.5 % (one standard error): the ultimate point within 5 % at three; at most 12 periods
    conv = check_relay_convergence(
        y,
        u,
        bias=data.u0,
        sample_time=data.h,
        noise_std=data.noise,
        gain_tolerance=0.015,
        periods_needed=5,  # a spread judged from fewer periods is itself too uncertain
        max_periods=12,
    )
    out["converged"] = bool(conv.converged)
    out["periods"] = len(conv.periods)
    return out


def relay_result(data: LoopData, k_from: int) -> dict[str, Any]:
    t, y, u, _ = data.window(k_from)
    res = analyse_relay(
        t,
        y,
        u,
        bias=data.u0,
        static_gain=data.gain,
        time_scale=data.time_scale,
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
    )
    # a point far from −180° that could not be moved there is not the ultimate point (e.g. an
    # oscillation too small against the relay's hysteresis): the rules then do without it
    off = abs(res.harmonic_phase + 180.0)
    reliable = bool(res.corrected or off <= 15.0)
    return {
        "reliable": reliable,
        "ultimate_gain": _round(res.ultimate_gain),
        "ultimate_period": _round(res.ultimate_period),
        "ultimate_gain_uncertainty": _round(res.ultimate_gain_uncertainty),
        "ultimate_period_uncertainty": _round(res.ultimate_period_uncertainty),
        "amplitude": _round(res.amplitude),
        "relay_amplitude": _round(res.relay_amplitude),
        "periods_used": res.periods_used,
        "describing_function_gain": _round(res.describing_function_gain),
        "harmonic_phase": _round(res.harmonic_phase),
        "corrected": bool(res.corrected),
        # G(iω) at 3ω and 5ω for the model fit: [order, ω, Re, Im, standard error]
        "_harmonics": [
            [hk.order, hk.frequency, hk.response.real, hk.response.imag, hk.uncertainty]
            for hk in res.harmonics
            if math.isfinite(hk.uncertainty)
        ],
    }


# ----------------------------------------------------------------------------- setpoint step


def evidence(data: LoopData, *, any_relay: bool = False) -> TuningEvidence:
    """What the experiments found so far, for the tuning rules.

    A relay result that is not the ultimate point is left out unless ``any_relay``
    (the temporary controller, which only has to close the loop).
    """
    relay = data.results.get("relay") or {}
    if not any_relay and not relay.get("reliable", True):
        relay = {}
    gain = combined_gain(data)
    model: Any = data.process_model
    fit = data.results.get("_model")
    if model is None and fit is not None:
        model = ProcessModel.from_time_constants(
            gain=fit["gain"], delay=fit["delay"], time_constants=tuple(fit["time_constants"])
        )
    return TuningEvidence(
        static_gain=gain,
        ultimate_gain=relay.get("ultimate_gain"),
        ultimate_period=relay.get("ultimate_period"),
        dead_time=max(data.dead_time, 0.0),
        time_constant=max(data.time_constant, data.h),
        model=model,
        # the relay analysis divides by the hold's response: Ku and Tu are the
        # continuous process's, without the h/2 of the sampled loop
        relay_sampled=False,
        ultimate_gain_uncertainty=_finite_or_none(relay.get("ultimate_gain_uncertainty")),
        ultimate_period_uncertainty=_finite_or_none(relay.get("ultimate_period_uncertainty")),
    )


def _finite_or_none(v: Any) -> float | None:
    return float(v) if v is not None and math.isfinite(float(v)) else None


def temporary_controller(data: LoopData) -> PIDParameters:
    """The temporary Ziegler–Nichols controller that closes the loop for the setpoint step.

    The paper uses ZN's PID; here ZN's PI (K = 0.45 Ku, Ti = Tu/1.2) with
    setpoint weight b = 0: the derivative would only add measurement noise to
    u, whose stationary levels the static-gain estimate needs, and with b = 0
    the setpoint step moves u through the integral only, so u stays near its
    allowed band despite ZN's high gain.
    """
    t = tune("ziegler-nichols", evidence(data, any_relay=True), 2.0, data.h, controller="PI")
    return t.controller.with_changes(b=0.0)


def setpoint_step_size(data: LoopData) -> float:
    """Δr: a third of the allowed deviation of y, towards the side with room for u."""
    s = data.setup
    dr = 0.3 * s.allowed_deviation_y
    du = dr / abs(data.gain)
    if du > 0.5 * s.allowed_deviation_u:
        dr *= 0.5 * s.allowed_deviation_u / du
    lo, hi = s.output_limits
    up_room = (hi - data.u0) if data.gain > 0 else (data.u0 - lo)
    down_room = (data.u0 - lo) if data.gain > 0 else (hi - data.u0)
    return dr if up_room >= down_room else -dr


def closed_loop_time(data: LoopData) -> float:
    """The time scale of the loop closed by the temporary PI controller, s."""
    return closed_loop_time_of(
        data.time_scale, (data.results.get("relay") or {}).get("ultimate_period")
    )


def closed_loop_settled(data: LoopData, k_from: int, min_time: float) -> bool:
    """In automatic since ``k_from`` (at least ``min_time`` s): y at r and u at rest.

    Over the newest two closed-loop time scales (``analysis.closed_loop``).
    """
    elapsed = data.t - data.history.t[data.index(k_from)]
    if elapsed < min_time:
        return False
    _, y, u, r = data.window(k_from)
    s = data.setup
    return settled_in_closed_loop(
        y,
        u,
        r,
        data.h,
        window=2.0 * closed_loop_time(data),
        time_scale=data.time_scale,
        allowed_deviation_y=s.allowed_deviation_y,
        allowed_deviation_u=s.allowed_deviation_u,
    )


def setpoint_step_result(data: LoopData, k_from: int, k_step: int) -> dict[str, Any]:
    """Static gain Δy/Δu between the stationary closed-loop levels before and after Δr."""
    _t, y, u, r = data.window(k_from)
    res = analyse_setpoint_step(
        y,
        u,
        r,
        data.h,
        step_index=data.index(k_step) - data.index(k_from),
        window=2.0 * closed_loop_time(data),
        allowed_deviation_y=data.setup.allowed_deviation_y,
    )
    return {
        "static_gain": _round(res.static_gain),
        "static_gain_uncertainty": _round(res.static_gain_uncertainty),
        "setpoint_change": _round(res.setpoint_change),
        "delta_y": _round(res.delta_y),
        "delta_u": _round(res.delta_u),
        "overshoot": _round(res.overshoot),
    }


def combined_gain(data: LoopData) -> float:
    """The static gain from the open-loop steps and the setpoint step, by inverse variance."""
    st = data.results.get("step_test") or {}
    sp = data.results.get("setpoint_step") or {}
    if data.installed_at is not None and sp.get("static_gain"):
        # retuning in supervision: the installation's steps may be out of date (the
        # process changed); the new setpoint step is the measurement of now
        return float(sp["static_gain"])

    def part(src: dict[str, Any]) -> tuple[float, float] | None:
        g, e = src.get("static_gain"), src.get("static_gain_uncertainty")
        return None if g is None or e is None else (float(g), float(e))

    gain = combine_static_gains(part(st), part(sp))
    return data.gain if gain is None else gain


# ----------------------------------------------------------------------------- model fit


def fit_experiments(data: LoopData, ranges: list[tuple[int, int]]) -> dict[str, Any] | None:
    """A FOPDT/SOPDT fitted to the open-loop experiments (for the model-based rule)."""
    exps = []
    for k0, k1 in ranges:
        t, y, u, _ = data.window(k0, k1)
        ok = np.isfinite(y)
        if ok.sum() < 10 or not ok.all():
            continue
        exps.append(Experiment.of(t, y, u))
    if not exps:
        return None
    best = None
    for structure in ("fopdt", "sopdt"):
        try:
            fit = fit_model(exps, structure, noise_std=data.noise)
        except Exception:  # a fit that fails leaves the model out; the rules go on
            continue
        if best is None or fit.residual_rms < 0.97 * best.residual_rms:
            best = fit
    if best is None:
        return None
    return {
        "structure": best.structure,
        "gain": best.gain,
        "delay": best.delay,
        "time_constants": list(best.time_constants),
        "residual_rms": best.residual_rms,
    }


def fit_steps_and_relay(data: LoopData) -> Any:
    """K(1 + bs)e^{−sL}/(1 + a1 s + a2 s²) through the third step (the valve's play taken
    up), the relay's ultimate point and its 3rd and 5th harmonics, poles real or
    complex (``tuning.fit``).

    None when a piece is missing or the fit fails; the rules then use the other evidence.
    """
    from loopdoctor.tuning.fit import fit_to_experiments

    st = data.results.get("step_test") or {}
    relay = data.results.get("relay") or {}
    times = st.get("_step_times") or []
    if len(times) < 4 or not relay.get("ultimate_gain") or not relay.get("reliable", True):
        return None
    t, y, u, _ = data.window(data.k0)
    i3 = int(np.searchsorted(t, times[2] - 0.5 * data.h))
    i4 = int(np.searchsorted(t, times[3] - 0.5 * data.h))
    if i3 < 5 or i4 - i3 < 10:
        return None
    du = float(u[i3] - u[i3 - 1])
    if du == 0:
        return None
    pre = y[max(0, i3 - max(5, round(data.time_scale / data.h))) : i3]
    step = (y[i3:i4] - float(np.mean(pre))) / du
    try:
        fit = fit_to_experiments(
            t[i3:i4] - t[i3],
            step,
            combined_gain(data),
            relay["ultimate_gain"],
            relay["ultimate_period"],
            noise_std=data.noise / abs(du) if data.noise > 0 else None,
            points=[(w, complex(re, im), se) for _, w, re, im, se in relay.get("_harmonics", [])],
        )
    except Exception:  # a failed fit leaves the model out; the rules go on without it
        return None
    return fit.model


def final_tuning(data: LoopData) -> Tuning:
    """The final PID by the loop file's rule and robustness."""
    s = data.setup
    return tune(s.tuning_rule, evidence(data), s.robustness, data.h)


def controller_dict(t: Tuning) -> dict[str, Any]:
    """The ``"controller"`` object of the result document."""
    d = t.as_dict()
    d["predicted_ms"] = _round(t.predicted_ms)
    return d


def params_from_dict(d: dict[str, Any]) -> PIDParameters:
    return PIDParameters(K=d["K"], Ti=d["Ti"], Td=d["Td"], N=d["N"], b=d["b"])


# ----------------------------------------------------------------------------- diagnosis


def oscillation_persists(
    data: LoopData, k_from: int, period: float, amplitude: float
) -> dict[str, Any]:
    """Does the oscillation go on with the loop in manual since ``k_from``?
    (``analysis.oscillation``)"""
    _, y, _, _ = data.window(k_from)
    res = manual_check(
        y,
        data.h,
        period=period,
        amplitude=amplitude,
        time_scale=data.time_scale,
        noise_std=data.noise,
    )
    if res.iae_limit is None:
        return {"persists": False, "loaded_half_periods": 0, "amplitude": 0.0}
    return {
        "persists": res.persists,
        "loaded_half_periods": res.loaded_half_periods,
        "amplitude": _round(res.amplitude),
        "amplitude_before": _round(res.amplitude_before),
        "iae_limit": _round(res.iae_limit),
    }
