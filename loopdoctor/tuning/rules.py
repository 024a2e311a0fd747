"""Tuning rules: each a pure function of the evidence that returns a :class:`Tuning`.

Conventions shared by all rules:

- The process gain may be negative (reverse acting); the formulas use |Kp| and
  the controller gain K takes the sign of the process gain.
- The sampled loop at h has, roughly, an extra dead time h/2 (the hold); a
  rule working from an apparent dead time adds it, and the frequency rules
  move the ultimate point accordingly (unless the relay already ran sampled).
- ``model`` (keyword) is the process model the predicted Ms is computed on;
  by default the model the rule's own inputs imply (a FOPDT from K, L, T; the
  FOPDT through the ultimate point for frequency rules).
"""

from __future__ import annotations

import math
from typing import Literal

from loopdoctor.control.params import PIDParameters
from loopdoctor.model import ProcessModel
from loopdoctor.tuning.errors import TuningInputError
from loopdoctor.tuning.fit import reduce_model, ultimate_matched_model
from loopdoctor.tuning.kappatau import KAPPA_RANGE, kappa_tau_ratios
from loopdoctor.tuning.optimal import best_pid_for_ms, setpoint_weight
from loopdoctor.tuning.result import Tuning
from loopdoctor.tuning.robustness import LoopAnalyzer
from loopdoctor.tuning.sampled import check_sample_time

__all__ = [
    "amigo_frequency",
    "amigo_step",
    "effective_ultimate_point",
    "kappa_tau",
    "lambda_tuning",
    "model_based",
    "simc",
    "ziegler_nichols",
]

Structure = Literal["PI", "PID"]
MS_RANGE = (1.2, 3.0)


# --------------------------------------------------------------------------- checks


def _structure(structure: str) -> Structure:
    if structure == "PI":
        return "PI"
    if structure == "PID":
        return "PID"
    raise TuningInputError("controller", structure, 'must be "PI" or "PID"')


def _ms(ms: float) -> float:
    if not (isinstance(ms, int | float) and math.isfinite(ms) and MS_RANGE[0] <= ms <= MS_RANGE[1]):
        raise TuningInputError(
            "robustness", ms, f"the target Ms must be between {MS_RANGE[0]} and {MS_RANGE[1]}"
        )
    return float(ms)


def _need(name: str, value: float | None, *, positive: bool = True, nonzero: bool = False) -> float:
    if value is None:
        raise TuningInputError(name, None, "this rule needs it (missing from the evidence)")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0) or (nonzero and v == 0):
        want = "> 0" if positive else "non-zero"
        raise TuningInputError(name, value, f"must be a finite number {want}")
    return v


def _n(derivative_filter: float) -> float:
    if not (math.isfinite(derivative_filter) and derivative_filter > 0):
        raise TuningInputError("derivative_filter", derivative_filter, "N must be > 0")
    return float(derivative_filter)


def _sign(gain: float) -> float:
    return 1.0 if gain > 0 else -1.0


def _finish(
    pid: PIDParameters,
    rule: str,
    ms: float | None,
    h: float,
    structure: str,
    notes: list[str],
    model: ProcessModel | None,
    analyzer: LoopAnalyzer | None = None,
) -> Tuning:
    predicted = None
    if model is not None:
        an = analyzer if analyzer is not None else LoopAnalyzer(model, h)
        predicted = an.maximum_sensitivity(pid)
        if not math.isfinite(predicted):
            notes.append("the loop is unstable on the evidence's model")
    return Tuning(
        controller=pid,
        rule=rule,
        robustness=ms,
        predicted_ms=predicted,
        sample_time=h,
        structure=structure,
        notes=tuple(notes),
        model=model,
    )


def effective_ultimate_point(
    static_gain: float | None,
    ultimate_gain: float,
    ultimate_period: float,
    sample_time: float,
    relay_sampled: bool = False,
) -> tuple[float, float, str | None]:
    """(Ku, Tu) of the process with h/2 more dead time (the hold of the sampled loop).

    The process is approximated near ωu by the FOPDT through the ultimate point
    (needs |Kp|·Ku > 1); without Kp, by a pure dead time π/ωu.  Unchanged for
    h = 0 or when the relay already ran at the sample time.
    """
    ku, tu, h = abs(ultimate_gain), ultimate_period, sample_time
    if h == 0 or relay_sampled:
        return ku, tu, None
    wu = 2 * math.pi / tu
    if static_gain is not None and abs(static_gain) * ku > 1.0:
        kp = abs(static_gain)
        x = math.sqrt((kp * ku) ** 2 - 1.0)
        T = x / wu
        L = (math.pi - math.atan(x)) / wu + h / 2
        moved = ProcessModel.fopdt(kp, L, T).ultimate_point()
        return (
            moved.gain,
            moved.period,
            (
                f"ultimate point moved for the hold (h/2 = {h / 2:g} s more dead time; "
                "FOPDT near ωu)"
            ),
        )
    w2 = math.pi / (math.pi / wu + h / 2)
    return (
        ku,
        2 * math.pi / w2,
        (
            f"ultimate period moved for the hold (h/2 = {h / 2:g} s more dead time; "
            "pure delay near ωu)"
        ),
    )


def _frequency_model(
    model: ProcessModel | None, kp: float | None, ku: float, tu: float
) -> ProcessModel | None:
    if model is not None:
        return model
    if kp is None:
        return None
    return ultimate_matched_model(kp, ku, tu)


# --------------------------------------------------------------------------- rules


def ziegler_nichols(
    ultimate_gain: float,
    ultimate_period: float,
    *,
    controller: str = "PID",
    static_gain: float | None = None,
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
    relay_sampled: bool = False,
    model: ProcessModel | None = None,
) -> Tuning:
    """Ziegler–Nichols frequency-response rule (Ziegler & Nichols, Trans. ASME 64, 1942).

    PID: K = 0.6 Ku, Ti = Tu/2, Td = Tu/8; PI: K = 0.45 Ku, Ti = Tu/1.2; b = 1.
    The installation procedure's temporary PID (before the setpoint step gives
    the static gain).  The sign of K is that of ``static_gain``, else of
    ``ultimate_gain``.
    """
    kind = _structure(controller)
    ku0 = _need("ultimate_gain", ultimate_gain, positive=False, nonzero=True)
    tu0 = _need("ultimate_period", ultimate_period)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    sign = _sign(static_gain if static_gain is not None else ku0)
    ku, tu, note = effective_ultimate_point(static_gain, ku0, tu0, h, relay_sampled)
    notes = [note] if note else []
    notes.append("Ziegler–Nichols has no robustness target; it typically gives Ms of 2 or more")
    if kind == "PID":
        pid = PIDParameters(K=sign * 0.6 * ku, Ti=0.5 * tu, Td=0.125 * tu, N=n, b=1.0)
    else:
        pid = PIDParameters(K=sign * 0.45 * ku, Ti=tu / 1.2, N=n, b=1.0)
    pred = _frequency_model(model, static_gain, ku0, tu0)
    return _finish(pid, "ziegler-nichols", None, h, kind, notes, pred)


def kappa_tau(
    static_gain: float,
    ultimate_gain: float,
    ultimate_period: float,
    *,
    ms: float = 1.4,
    controller: str = "PID",
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
    relay_sampled: bool = False,
    model: ProcessModel | None = None,
    tables: str = "default",
) -> Tuning:
    """Kappa-tau, frequency version (Åström & Hägglund 1995): κ = 1/(Kp·Ku).

    K/Ku, Ti/Tu, Td/Tu and b are a0·exp(a1·κ + a2·κ²) from the Ms 1.4 and 2.0
    tables (:mod:`loopdoctor.tuning.kappatau`; ``tables`` = "default", "issue" or
    "refit": which coefficients, see there).  Other targets: interpolation
    between the tables for 1.4 < Ms < 2.0; outside, the nearest table's Ti, Td
    and b with K scaled to reach the target Ms on the evidence's model (kept
    from the table, with a note, when there is no model).
    """
    kind = _structure(controller)
    target = _ms(ms)
    kp = _need("static_gain", static_gain, positive=False, nonzero=True)
    ku0 = _need("ultimate_gain", ultimate_gain, positive=False, nonzero=True)
    tu0 = _need("ultimate_period", ultimate_period)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    ku, tu, note = effective_ultimate_point(kp, ku0, tu0, h, relay_sampled)
    notes = [note] if note else []
    kappa = 1.0 / (abs(kp) * ku)
    notes.append(f"κ = {kappa:.3f}")
    if not KAPPA_RANGE[0] < kappa < KAPPA_RANGE[1]:
        notes.append(f"κ outside the tables' range {KAPPA_RANGE}: extrapolated")
    (kr, tir, tdr, b), inote = kappa_tau_ratios(kappa, target, kind, tables)
    notes.append(f"{tables} kappa-tau tables (loopdoctor.tuning.kappatau)")
    if inote:
        notes.append(inote)
    pid = PIDParameters(
        K=_sign(kp) * kr * ku,
        Ti=tir * tu,
        Td=tdr * tu if kind == "PID" else 0.0,
        N=n,
        b=max(0.0, min(b, 1.0)),
    )
    pred = _frequency_model(model, kp, ku0, tu0)
    an = None
    if (target < 1.4 or target > 2.0) and pred is not None:
        an = LoopAnalyzer(pred, h)
        k = an.max_gain(pid, target)
        if math.isfinite(k):
            pid = pid.with_changes(K=_sign(kp) * k)
            notes.append("K scaled to the target Ms on the evidence's model")
    return _finish(pid, "kappa-tau", target, h, kind, notes, pred, an)


def amigo_frequency(
    static_gain: float,
    ultimate_gain: float,
    ultimate_period: float,
    *,
    controller: str = "PID",
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
    relay_sampled: bool = False,
    model: ProcessModel | None = None,
) -> Tuning:
    """AMIGO, frequency-response form (Åström & Hägglund, *Advanced PID Control*, 2006, ch. 7).

    PI: K = 0.16 Ku, Ti = Tu/(1 + 4.5κ).  PID: K = (0.3 − 0.1κ⁴) Ku,
    Ti = 0.6 Tu/(1 + 2κ), Td = 0.15 (1 − κ) Tu/(1 − 0.95κ).  Designed for Ms ≈ 1.4;
    b by :func:`setpoint_weight` on the evidence's model (1 without one).
    """
    kind = _structure(controller)
    kp = _need("static_gain", static_gain, positive=False, nonzero=True)
    ku0 = _need("ultimate_gain", ultimate_gain, positive=False, nonzero=True)
    tu0 = _need("ultimate_period", ultimate_period)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    ku, tu, note = effective_ultimate_point(kp, ku0, tu0, h, relay_sampled)
    notes = [note] if note else []
    kappa = 1.0 / (abs(kp) * ku)
    notes.append(f"κ = {kappa:.3f}")
    if kind == "PI":
        pid = PIDParameters(K=_sign(kp) * 0.16 * ku, Ti=tu / (1 + 4.5 * kappa), N=n)
    else:
        if not 0.1 <= kappa < 0.95:
            notes.append("κ outside 0.1–0.95, where the AMIGO PID formulas were fitted")
        td = 0.15 * (1 - kappa) * tu / (1 - 0.95 * kappa) if kappa < 1 else 0.0
        pid = PIDParameters(
            K=_sign(kp) * (0.3 - 0.1 * kappa**4) * ku,
            Ti=0.6 * tu / (1 + 2 * kappa),
            Td=max(td, 0.0),
            N=n,
        )
    pred = _frequency_model(model, kp, ku0, tu0)
    an = LoopAnalyzer(pred, h) if pred is not None else None
    if an is not None:
        pid = pid.with_changes(b=setpoint_weight(an, pid))
    return _finish(pid, "amigo", 1.4, h, kind, notes, pred, an)


def amigo_step(
    static_gain: float,
    dead_time: float,
    time_constant: float,
    *,
    controller: str = "PID",
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
    model: ProcessModel | None = None,
) -> Tuning:
    """AMIGO, step-response form (Åström & Hägglund, J. Process Control 14 (2004) 635–650).

    With L' = L + h/2, T and Kp: PI: K = 0.15/Kp + (0.35 − L'T/(L' + T)²)·T/(Kp L'),
    Ti = 0.35 L' + 13 L' T²/(T² + 12 L' T + 7 L'²).  PID: K = (0.2 + 0.45 T/L')/Kp,
    Ti = (0.4 L' + 0.8 T) L'/(L' + 0.1 T), Td = 0.5 L' T/(0.3 L' + T).
    Designed for Ms ≈ 1.4; b by :func:`setpoint_weight` on the evidence's model.
    """
    kind = _structure(controller)
    kp = _need("static_gain", static_gain, positive=False, nonzero=True)
    L0 = _need("dead_time", dead_time, positive=False)
    if L0 < 0:
        raise TuningInputError("dead_time", dead_time, "must be >= 0 s")
    T = _need("time_constant", time_constant)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    L = L0 + h / 2
    notes = [f"h/2 = {h / 2:g} s added to the dead time"] if h > 0 else []
    if L <= 0:
        raise TuningInputError("dead_time", dead_time, "AMIGO needs a dead time > 0 (or h > 0)")
    tau = L / (L + T)
    notes.append(f"τ = L/(L + T) = {tau:.3f}")
    k = abs(kp)
    if kind == "PI":
        K = 0.15 / k + (0.35 - L * T / (L + T) ** 2) * T / (k * L)
        Ti = 0.35 * L + 13 * L * T * T / (T * T + 12 * L * T + 7 * L * L)
        pid = PIDParameters(K=_sign(kp) * K, Ti=Ti, N=n)
    else:
        if tau < 0.1:
            notes.append("τ < 0.1: the AMIGO PID rule is conservative for lag-dominant processes")
        K = (0.2 + 0.45 * T / L) / k
        Ti = (0.4 * L + 0.8 * T) * L / (L + 0.1 * T)
        Td = 0.5 * L * T / (0.3 * L + T)
        pid = PIDParameters(K=_sign(kp) * K, Ti=Ti, Td=Td, N=n)
    pred = model if model is not None else ProcessModel.fopdt(kp, L0, T)
    an = LoopAnalyzer(pred, h)
    pid = pid.with_changes(b=setpoint_weight(an, pid))
    return _finish(pid, "amigo-step", 1.4, h, kind, notes, pred, an)


def _solve_for_ms(
    an: LoopAnalyzer, make: object, target: float, lo: float, hi: float
) -> tuple[float, bool]:
    """The design parameter x in [lo, hi] (Ms decreasing in x) with Ms = target."""
    assert callable(make)

    def ms_at(x: float) -> float:
        return an.maximum_sensitivity(make(x), refine=False)

    if ms_at(hi) > target:
        return hi, False
    if ms_at(lo) <= target:
        return lo, False
    a, b = math.log(lo), math.log(hi)
    for _ in range(40):
        mid = 0.5 * (a + b)
        if ms_at(math.exp(mid)) > target:
            a = mid
        else:
            b = mid
        if b - a < 1e-5:
            break
    return math.exp(b), True


def _reduced(
    model: ProcessModel | None,
    static_gain: float | None,
    dead_time: float | None,
    time_constant: float | None,
    order: int,
) -> tuple[ProcessModel, str]:
    """A FOPDT (order 1) or SOPDT (2) from a model (step-response fit) or from K, L, T."""
    if model is not None:
        tcs = model.time_constants
        if not model.zeros and tcs is not None and 1 <= len(tcs) <= order:
            return model, "the evidence's model used as is"
        fit = reduce_model(model, order)
        return fit.model, f"model reduced to {'FOPDT' if order == 1 else 'SOPDT'} by a step fit"
    kp = _need("static_gain", static_gain, positive=False, nonzero=True)
    L = _need("dead_time", dead_time, positive=False)
    T = _need("time_constant", time_constant)
    return ProcessModel.fopdt(kp, max(L, 0.0), T), "FOPDT from the step test's K, L, T"


def simc(
    *,
    ms: float = 1.4,
    controller: str = "PID",
    static_gain: float | None = None,
    dead_time: float | None = None,
    time_constant: float | None = None,
    model: ProcessModel | None = None,
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
) -> Tuning:
    """SIMC (Skogestad, J. Process Control 13 (2003) 291–309), τc tied to the Ms target.

    On a FOPDT k, θ, τ1 (or SOPDT with τ2 for PID): Kc = τ1/(k(τc + θ)),
    τI = min(τ1, 4(τc + θ)), τD = τ2, in series form, converted to the parallel
    form K = Kc(1 + τD/τI), Ti = τI + τD, Td = τI τD/(τI + τD); θ includes h/2.
    Skogestad recommends τc = θ ("tight control", Ms ≈ 1.6–1.7); here τc is the
    value that gives exactly the target Ms for the sampled loop on the
    evidence's model (the reduced model when there is no other), so one
    robustness knob serves all rules.  PID only when τ2 > θ (Skogestad's
    advice), else PI.  A general model is reduced by a step-response fit.
    """
    kind = _structure(controller)
    target = _ms(ms)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    reduced, how = _reduced(model, static_gain, dead_time, time_constant, 2 if kind == "PID" else 1)
    notes = [how]
    tcs = reduced.time_constants
    assert tcs is not None
    k = abs(reduced.gain)
    tau1 = tcs[0] if tcs else 0.0
    tau2 = tcs[1] if len(tcs) > 1 else 0.0
    if tau2 > tau1:
        tau1, tau2 = tau2, tau1
    theta = reduced.delay + h / 2
    used = kind
    if kind == "PID" and tau2 <= theta:
        theta_pi = theta + tau2 / 2  # Skogestad's half rule folds τ2 into τ1 and θ
        tau1, tau2, theta, used = tau1 + tau2 / 2, 0.0, theta_pi, "PI"
        notes.append("τ2 <= θ: SIMC PI (Skogestad's advice), τ2 split by the half rule")
    if tau1 <= 0:
        raise TuningInputError("model", reduced.describe(), "SIMC needs a time constant > 0")
    theta = max(theta, 1e-3 * tau1)
    sign = _sign(reduced.gain)

    def make(tc: float) -> PIDParameters:
        kc = tau1 / (k * (tc + theta))
        ti_s = min(tau1, 4 * (tc + theta))
        if tau2 > 0:
            return PIDParameters(
                K=sign * kc * (1 + tau2 / ti_s),
                Ti=ti_s + tau2,
                Td=ti_s * tau2 / (ti_s + tau2),
                N=n,
            )
        return PIDParameters(K=sign * kc, Ti=ti_s, N=n)

    pred = model if model is not None else reduced
    an_pred = LoopAnalyzer(pred, h)
    tc, ok = _solve_for_ms(an_pred, make, target, 0.02 * theta, 200 * theta)
    notes.append(f"τc = {tc:.4g} s = {tc / theta:.3g}·θ for Ms = {target:g}")
    if not ok:
        notes.append("the target Ms could not be matched by τc; the limit value is used")
    pid = make(tc)
    pid = pid.with_changes(b=setpoint_weight(an_pred, pid))
    return _finish(pid, "simc", target, h, used, notes, pred, an_pred)


def lambda_tuning(
    *,
    ms: float = 1.4,
    controller: str = "PI",
    static_gain: float | None = None,
    dead_time: float | None = None,
    time_constant: float | None = None,
    model: ProcessModel | None = None,
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
) -> Tuning:
    """Lambda tuning (Dahlin 1968; IMC form of Rivera, Morari & Skogestad 1986).

    On a FOPDT Kp, L (+ h/2), T: PI: K = T/(Kp(λ + L)), Ti = T.  PID (IMC with a
    first-order Padé delay): K = (2T + L)/(Kp(2λ + L)), Ti = T + L/2,
    Td = T L/(2T + L).  The closed-loop time constant λ is the one that gives the
    target Ms for the sampled loop on the evidence's model (else the FOPDT).
    """
    kind = _structure(controller)
    target = _ms(ms)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    reduced, how = _reduced(model, static_gain, dead_time, time_constant, 1)
    notes = [how]
    tcs = reduced.time_constants
    assert tcs is not None and len(tcs) == 1
    T = tcs[0]
    L = reduced.delay + h / 2
    k = abs(reduced.gain)
    sign = _sign(reduced.gain)
    scale = max(L, 1e-3 * T)

    def make(lam: float) -> PIDParameters:
        if kind == "PI":
            return PIDParameters(K=sign * T / (k * (lam + L)), Ti=T, N=n)
        return PIDParameters(
            K=sign * (2 * T + L) / (k * (2 * lam + L)),
            Ti=T + L / 2,
            Td=T * L / (2 * T + L),
            N=n,
        )

    pred = model if model is not None else reduced
    an_pred = LoopAnalyzer(pred, h)
    lam, ok = _solve_for_ms(an_pred, make, target, 0.01 * scale, 1000 * scale)
    notes.append(f"λ = {lam:.4g} s for Ms = {target:g}")
    if not ok:
        notes.append("the target Ms could not be matched by λ; the limit value is used")
    pid = make(lam)
    pid = pid.with_changes(b=setpoint_weight(an_pred, pid))
    return _finish(pid, "lambda", target, h, kind, notes, pred, an_pred)


def model_based(
    model: ProcessModel,
    *,
    ms: float = 1.4,
    controller: str = "PID",
    sample_time: float = 0.0,
    derivative_filter: float = 10.0,
) -> Tuning:
    """The PI/PID with the least load-step IAE on ``model`` under Ms ≤ target.

    The optimisation of :func:`best_pid_for_ms` on the sampled loop at h, then b
    by :func:`setpoint_weight`.  The model is typically fitted to all the
    experiments (see :func:`loopdoctor.tuning.fit.ultimate_matched_model`).
    """
    kind = _structure(controller)
    target = _ms(ms)
    h = check_sample_time(sample_time)
    n = _n(derivative_filter)
    if not isinstance(model, ProcessModel):
        raise TuningInputError("model", model, "a ProcessModel")
    an = LoopAnalyzer(model, h)
    opt = best_pid_for_ms(model, target, h, structure=kind, derivative_filter=n, analyzer=an)
    pid = opt.controller.with_changes(b=setpoint_weight(an, opt.controller))
    notes = [f"optimised on {model.describe()}: load IAE {opt.iae:.4g}"]
    return _finish(pid, "model-based", target, h, kind, notes, model, an)
