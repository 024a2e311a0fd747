"""Low-order models with delay fitted to a step response, and a model built from the evidence.

- :func:`fit_fopdt` / :func:`fit_sopdt`: least-squares fits of K·e^{−sL}/(1 + sT) and
  K·e^{−sL}/((1 + sT1)(1 + sT2)) to a (sampled) unit step response, started from
  the two-point method (28 % and 63 % times; Smith 1972, Seborg et al.,
  *Process Dynamics and Control*, §7.2).
- :func:`fit_to_experiments`: K(1 + bs)e^{−sL}/(1 + a1 s + a2 s²) (real or complex
  poles, optional zero) fitted to a step response and the relay's ultimate
  point together — the model of the model-based rule.
- :func:`reconcile_with_ultimate`: a given model's dead time and time scale
  adjusted so that it passes through a measured ultimate point.
- :func:`reduce_model`: the same fits applied to a model's exact step response
  (the "apparent dead time and time constant" of a step test).
- :func:`ultimate_matched_model`: the FOPDT/SOPDT that has exactly a given static
  gain and ultimate point (Ku, Tu), with the lag ratio chosen to match the
  step test's apparent L + T — a low-order model consistent with all the
  experiments of the installation procedure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from loopdoctor.model import ProcessModel
from loopdoctor.tuning.errors import TuningInputError

__all__ = [
    "StepFit",
    "cancel_near_pairs",
    "fit_fopdt",
    "fit_sopdt",
    "fit_to_experiments",
    "reconcile_with_ultimate",
    "reduce_model",
    "shows_inverse_response",
    "ultimate_matched_model",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class StepFit:
    """A fitted model and the root-mean-square residual of the fit (units of y)."""

    model: ProcessModel
    rms_error: float


def _sopdt_step(t: FloatArray, k: float, L: float, T1: float, r: float) -> FloatArray:
    tau = np.maximum(t - L, 0.0)
    T2 = r * T1
    if T2 < 1e-9 * T1:
        return k * (1.0 - np.exp(-tau / T1))
    if abs(T1 - T2) < 1e-6 * T1:
        T = 0.5 * (T1 + T2)
        return k * (1.0 - (1.0 + tau / T) * np.exp(-tau / T))
    return k * (1.0 - (T1 * np.exp(-tau / T1) - T2 * np.exp(-tau / T2)) / (T1 - T2))


def _checked(t: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    ta = np.asarray(t, dtype=float)
    ya = np.asarray(y, dtype=float)
    if ta.ndim != 1 or ta.shape != ya.shape or ta.size < 5:
        raise TuningInputError("t, y", (ta.shape, ya.shape), "two 1-D arrays of equal length >= 5")
    if not (np.all(np.isfinite(ta)) and np.all(np.isfinite(ya))):
        raise TuningInputError("t, y", "non-finite values", "finite numbers only")
    if not np.all(np.diff(ta) > 0):
        raise TuningInputError("t", "not increasing", "strictly increasing times, s")
    return ta, ya


def _two_point(t: FloatArray, y: FloatArray, k: float) -> tuple[float, float]:
    frac = y / k

    def cross(level: float) -> float:
        idx = np.nonzero(frac >= level)[0]
        return float(t[idx[0]]) if idx.size else float(t[-1])

    t28, t63 = cross(0.283), cross(0.632)
    T = max(1.5 * (t63 - t28), 1e-3 * (t[-1] - t[0]))
    return max(t63 - T, 0.0), T


def fit_fopdt(t: ArrayLike, y: ArrayLike, gain: float | None = None) -> StepFit:
    """Least-squares K·(1 − e^{−(t−L)/T}) to a unit step response y(t) starting at t = 0.

    Parameters
    ----------
    t, y
        Times, s (increasing, from the step), and the response per unit step.
    gain
        The static gain if known (then only L and T are fitted); else the final
        value of y starts the fit of K as well.
    """
    ta, ya = _checked(t, y)
    k0 = float(gain) if gain is not None else float(ya[-1])
    if k0 == 0:
        raise TuningInputError("gain", k0, "the step response must have a non-zero static gain")
    L0, T0 = _two_point(ta, ya, k0)
    span = float(ta[-1] - ta[0])

    def resid(p: FloatArray) -> FloatArray:
        k = k0 if gain is not None else p[2]
        return _sopdt_step(ta, k, p[0], p[1], 0.0) - ya

    x0 = [L0, T0] if gain is not None else [L0, T0, k0]
    lo = [0.0, 1e-6 * span] + ([] if gain is not None else [-np.inf])
    hi = [span, 20 * span] + ([] if gain is not None else [np.inf])
    x0 = list(np.clip(x0, lo, hi))
    res = optimize.least_squares(resid, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
    k = k0 if gain is not None else float(res.x[2])
    model = ProcessModel.fopdt(k, float(res.x[0]), float(res.x[1]))
    return StepFit(model, float(np.sqrt(np.mean(res.fun**2))))


def fit_sopdt(t: ArrayLike, y: ArrayLike, gain: float | None = None) -> StepFit:
    """Least-squares K·e^{−sL}/((1 + sT1)(1 + sT2)), T1 ≥ T2, to a unit step response."""
    ta, ya = _checked(t, y)
    k0 = float(gain) if gain is not None else float(ya[-1])
    if k0 == 0:
        raise TuningInputError("gain", k0, "the step response must have a non-zero static gain")
    L0, T0 = _two_point(ta, ya, k0)
    span = float(ta[-1] - ta[0])
    best: optimize.OptimizeResult | None = None
    for r0 in (0.05, 0.3, 0.9):

        def resid(p: FloatArray) -> FloatArray:
            k = k0 if gain is not None else p[3]
            return _sopdt_step(ta, k, p[0], p[1], p[2]) - ya

        T1 = T0 / (1 + r0)
        x0 = [max(L0 - 0.3 * r0 * T1, 0.0), T1, r0] + ([] if gain is not None else [k0])
        lo = [0.0, 1e-6 * span, 0.0] + ([] if gain is not None else [-np.inf])
        hi = [span, 20 * span, 1.0] + ([] if gain is not None else [np.inf])
        x0 = list(np.clip(x0, lo, hi))
        res = optimize.least_squares(resid, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    k = k0 if gain is not None else float(best.x[3])
    L, T1, r = (float(v) for v in best.x[:3])
    tcs = (T1,) if r * T1 < 1e-9 * T1 else (T1, r * T1)
    model = ProcessModel.from_time_constants(k, L, tcs)
    return StepFit(model, float(np.sqrt(np.mean(best.fun**2))))


def reduce_model(model: ProcessModel, order: int = 1, points: int = 2000) -> StepFit:
    """FOPDT (order 1) or SOPDT (order 2) fitted to ``model``'s exact unit step response.

    The response is taken over 10 average residence times, with the static
    gain fixed to the model's.
    """
    if order not in (1, 2):
        raise TuningInputError("order", order, "must be 1 (FOPDT) or 2 (SOPDT)")
    tar = model.time_scale()
    t = np.linspace(0.0, 10.0 * tar + model.delay, points)
    y = model.step_response(t)
    if order == 1:
        return fit_fopdt(t, y, gain=model.gain)
    return fit_sopdt(t, y, gain=model.gain)


def _quadratic_step(
    t: FloatArray, k: float, L: float, a1: float, a2: float, b: float
) -> FloatArray:
    """Unit step response of K(1 + b s)e^{−sL}/(1 + a1 s + a2 s²), a1 > 0, a2 >= 0."""
    tau = np.maximum(t - L, 0.0)
    disc = a1 * a1 - 4.0 * a2
    if a2 <= 1e-12 * a1 * a1:
        T = a1
        e = np.exp(-tau / T)
        s0, imp = 1.0 - e, e / T
    elif abs(disc) <= 1e-6 * a1 * a1:
        T = a1 / 2.0
        e = np.exp(-tau / T)
        s0, imp = 1.0 - (1.0 + tau / T) * e, tau * e / (T * T)
    elif disc > 0:
        r = math.sqrt(disc)
        T1, T2 = (a1 + r) / 2.0, (a1 - r) / 2.0
        e1, e2 = np.exp(-tau / T1), np.exp(-tau / T2)
        s0 = 1.0 - (T1 * e1 - T2 * e2) / (T1 - T2)
        imp = (e1 - e2) / (T1 - T2)
    else:
        wn = 1.0 / math.sqrt(a2)
        zeta = a1 * wn / 2.0
        q = math.sqrt(1.0 - zeta * zeta)
        wd = wn * q
        e = np.exp(-zeta * wn * tau)
        s0 = 1.0 - e * (np.cos(wd * tau) + zeta / q * np.sin(wd * tau))
        imp = wn / q * e * np.sin(wd * tau)
    y = k * (s0 + b * imp)
    return np.where(t >= L, y, 0.0)


def fit_to_experiments(
    t: ArrayLike,
    y: ArrayLike,
    gain: float,
    ultimate_gain: float | None = None,
    ultimate_period: float | None = None,
    *,
    weight: float = 1.0,
    noise_std: float | None = None,
    points: Sequence[tuple[float, complex, float]] = (),
) -> StepFit:
    """K(1 + b s)e^{−sL}/(1 + a1 s + a2 s²) fitted to a step response and the ultimate point.

    The denominator may have real or complex poles (ζ ≥ 0.2), the zero may lie in
    either half-plane (b < 0: inverse response) or be absent.  A right-half-plane
    zero is only accepted where the data show an inverse response: a smoothed
    excursion against the gain's sign deeper than three noise deviations before
    the response reaches a tenth of its final value (see :func:`shows_inverse_response`).
    Without that evidence an RHP zero and a dead time explain a step equally well,
    but differ above ωu, where the tuning's robustness is decided; the dead time
    is the usual physics of process loops, so it is the one kept.  The residual is
    the step-response error per unit of |K| at each sample plus, when Ku and Tu
    are given, the errors of ln(|G(iωu)|·Ku) and of the continuous phase
    arg G(iωu) + π (both 0 at the ultimate point), weighted by
    ``weight``·√(number of samples), so the relay experiment counts as much as
    the whole step test.

    Parameters
    ----------
    t, y
        Times from the step, s, and the response per unit step (units of y per %).
    gain
        The static gain Kp (fixed; e.g. from the setpoint step).
    ultimate_gain, ultimate_period
        The relay experiment's Ku (magnitude) and Tu, s.
    weight
        Relative weight of the ultimate point.
    noise_std
        The measurement noise per unit step (units of ``y``); decides whether an
        inverse response is visible.  None: estimated from the step's own
        sample-to-sample differences.
    points
        Further measured points (ω, G(iω), standard error), e.g. the relay's 3rd
        and 5th harmonics.  Each adds the complex error (G_model − G)/error,
        scaled to the step residual's units by the step's noise per unit of
        |K|: every measurement counts by its own accuracy.  Used only with
        ``noise_std``.
    """
    ta, ya = _checked(t, y)
    k = float(gain)
    if not (math.isfinite(k) and k != 0):
        raise TuningInputError("gain", gain, "must be finite and non-zero")
    has_u = ultimate_gain is not None and ultimate_period is not None
    ku = abs(float(ultimate_gain)) if ultimate_gain is not None else 0.0
    wu = 2.0 * math.pi / float(ultimate_period) if ultimate_period is not None else 0.0
    wt = weight * math.sqrt(ta.size)
    span = float(ta[-1] - ta[0])
    L0, T0 = _two_point(ta, ya, k)

    def resid(p: FloatArray) -> FloatArray:
        L, a1, c, b = (float(v) for v in p)
        a2 = c * a1 * a1
        r = (_quadratic_step(ta, k, L, a1, a2, b * a1) - ya) / abs(k)
        if pts:
            extra = []
            for w, g, e in pts:
                s = 1j * w
                gm = k * (1 + b * a1 * s) / (1 + a1 * s + a2 * s * s) * np.exp(-s * L)
                d = (gm - g) / e * sig_r
                extra += [d.real, d.imag]
            r = np.concatenate([r, extra])
        if not has_u:
            return r
        # log-magnitude and continuous phase (no 2π aliasing: a model whose phase
        # passes −540° at ωu does not count as passing through the ultimate point)
        x = a1 * wu
        mag = abs(k) * math.hypot(1.0, b * x) / math.hypot(1.0 - a2 * wu * wu, x)
        ph = math.atan(b * x) - math.atan2(x, 1.0 - a2 * wu * wu) - wu * L
        return np.concatenate([r, [wt * math.log(mag * ku), wt * (ph + math.pi)]])

    inverse = shows_inverse_response(ta, ya, k, noise_std)
    pts = [
        (float(w), complex(g), float(e))
        for w, g, e in points
        if noise_std is not None and w > 0 and e > 0 and math.isfinite(e)
    ]
    sig_r = float(noise_std) / abs(k) if noise_std is not None else 0.0
    lo = [0.0, 1e-6 * span, 0.0, -1.5 if inverse else 0.0]
    hi = [span, 20.0 * span, 6.25, 1.5]
    best: optimize.OptimizeResult | None = None
    for c0, b0, share in (
        (0.0, 0.0, 0.0),
        (0.2, 0.0, 0.3),
        (0.25, 0.0, 0.5),
        (1.0, 0.0, 0.5),
        (0.2, -0.3, 0.5),
        (0.2, 0.3, 0.2),
    ):
        a10 = T0 * (1 + share)
        x0 = np.clip([max(L0 - share * T0, 0.0), a10, c0, b0], lo, hi)
        res = optimize.least_squares(resid, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    L, a1, c, b = (float(v) for v in best.x)
    a2 = c * a1 * a1
    num = [b * a1, 1.0] if abs(b) > 1e-6 else [1.0]
    den = [a2, a1, 1.0] if a2 > 1e-12 * a1 * a1 else [a1, 1.0]
    model = cancel_near_pairs(ProcessModel.from_polynomials(k, num, den, L))
    rms = float(np.sqrt(np.mean(best.fun[: ta.size] ** 2))) * abs(k)
    return StepFit(model, rms)


def cancel_near_pairs(model: ProcessModel, tolerance: float = 0.1) -> ProcessModel:
    """``model`` without the real pole–zero pairs that nearly cancel.

    A real pole p and zero z with |z − p| ≤ ``tolerance``·|p| change the gain by
    at most the factor p/z (here ≤ 10 %) and the phase by a few degrees at any
    frequency; in a fit they are the trace of a slow drift, not of dynamics, and
    in a design model they add a slow closed-loop mode that the load-disturbance
    optimisation over-weights.  Each such pair is removed (the static gain is
    kept); the delay, the other poles and zeros stay.
    """
    poles = list(model.poles)
    zeros = list(model.zeros)
    changed = True
    while changed:
        changed = False
        for z in zeros:
            if abs(z.imag) > 0:
                continue
            near = [p for p in poles if p.imag == 0 and abs(z - p) <= tolerance * abs(p)]
            if near:
                p = min(near, key=lambda q: abs(z - q))
                zeros.remove(z)
                poles.remove(p)
                changed = True
                break
    if len(poles) == len(model.poles):
        return model
    return ProcessModel(model.gain, model.delay, tuple(poles), tuple(zeros))


def shows_inverse_response(
    t: ArrayLike, y: ArrayLike, gain: float, noise_std: float | None = None
) -> bool:
    """Whether a unit step response first moves against the sign of ``gain``, beyond noise.

    The response is smoothed by a centred moving average over ~2 % of the record
    (at least 3 samples) and searched, from its level right after the step, up
    to where it first reaches 10 % of the gain; a dip below that level deeper
    than 3√2·σ (σ the noise per unit step; √2 for the difference of two noisy
    levels, and no credit for the smoothing, since measurement noise is often
    filtered and low-frequency) counts.  σ defaults to the sample-to-sample
    differences' robust deviation / √2.
    """
    _, ya = _checked(t, y)
    k = float(gain)
    if k == 0 or not math.isfinite(k):
        return False
    z = ya * (1.0 if k > 0 else -1.0) / abs(k)
    if noise_std is None:
        d = np.diff(z)
        sigma = float(1.4826 * np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0)
    else:
        sigma = float(noise_std) / abs(k)
    w = max(3, round(0.02 * z.size))
    zs = np.convolve(z, np.ones(w) / w, mode="valid")
    zs = zs - zs[0]
    above = np.nonzero(zs >= 0.1)[0]
    head = zs[: above[0]] if above.size else zs
    if head.size == 0:
        return False
    return bool(float(np.min(head)) < -3.0 * math.sqrt(2.0) * sigma)


def _sopdt_at_ultimate(
    gain: float, ku: float, wu: float, ratio: float
) -> tuple[float, float, float] | None:
    """(L, T1, T2 = ratio·T1) with |G(iωu)| = 1/Ku and arg G(iωu) = −π, or None."""
    a = abs(gain) * ku
    if a <= 1.0:
        return None
    if ratio <= 0:
        x2 = a * a - 1.0
    else:
        r2 = ratio * ratio
        b = 1.0 + r2
        x2 = (-b + math.sqrt(b * b - 4.0 * r2 * (1.0 - a * a))) / (2.0 * r2)
    x = math.sqrt(x2)
    L = (math.pi - math.atan(x) - math.atan(ratio * x)) / wu
    return L, x / wu, ratio * x / wu


def ultimate_matched_model(
    gain: float,
    ultimate_gain: float,
    ultimate_period: float,
    apparent_time: float | None = None,
) -> ProcessModel | None:
    """A FOPDT/SOPDT with exactly the static gain and the ultimate point given.

    Among K·e^{−sL}/((1 + sT1)(1 + rT1 s)), 0 ≤ r ≤ 1, each of which can be made
    to pass through the ultimate point, r is chosen so that L + T1 + T2 (the
    average residence time) is closest to ``apparent_time`` (the step test's
    apparent dead time plus time constant); without it, r = 0 (FOPDT).

    Returns None when |Kp|·Ku ≤ 1 (κ ≥ 1: no such lag model exists).
    """
    ku = abs(ultimate_gain)
    wu = 2.0 * math.pi / ultimate_period
    if _sopdt_at_ultimate(gain, ku, wu, 0.0) is None:
        return None

    def tar(r: float) -> float:
        p = _sopdt_at_ultimate(gain, ku, wu, r)
        assert p is not None
        return p[0] + p[1] + p[2]

    ratio = 0.0
    if apparent_time is not None and apparent_time > 0:
        rs = np.linspace(0.0, 1.0, 41)
        errs = [abs(tar(float(r)) - apparent_time) for r in rs]
        i = int(np.argmin(errs))
        lo, hi = float(rs[max(i - 1, 0)]), float(rs[min(i + 1, rs.size - 1)])
        res = optimize.minimize_scalar(
            lambda r: abs(tar(r) - apparent_time), bounds=(lo, hi), method="bounded"
        )
        ratio = float(res.x) if res.fun < errs[i] else float(rs[i])
    p = _sopdt_at_ultimate(gain, ku, wu, ratio)
    assert p is not None
    L, T1, T2 = p
    tcs = (T1,) if T2 <= 1e-9 * T1 else (T1, T2)
    return ProcessModel.from_time_constants(gain, L, tcs)


def reconcile_with_ultimate(
    model: ProcessModel,
    ultimate_gain: float,
    ultimate_period: float,
    extra_delay: float = 0.0,
    max_scale: float = 3.0,
) -> tuple[ProcessModel, str | None]:
    """Adjust the dead time and the time scale of ``model`` to pass through (Ku, Tu).

    G(s) → G(αs)·e^{−sL'}: every pole and zero is divided by α and the dead time
    becomes L', the two unknowns of |G(iωu)|·Ku = 1 and arg G(iωu) = −π.  The
    shape (orders, lag ratios, zeros) and the static gain stay those of the fit.
    ``extra_delay`` is dead time the measured point contains beyond the process
    (h/2 of the hold when the relay ran sampled); it is removed again afterwards.

    Returns the model unchanged, with a note saying why, when no exact solution
    with 1/``max_scale`` ≤ α ≤ ``max_scale`` and L' ≥ 0 exists.
    """
    ku = abs(float(ultimate_gain))
    wu = 2.0 * math.pi / float(ultimate_period)

    def scaled(L: float, log_a: float) -> ProcessModel:
        a = math.exp(log_a)
        return ProcessModel(
            model.gain,
            max(L, 0.0),
            tuple(p / a for p in model.poles),
            tuple(z / a for z in model.zeros),
        )

    w1 = np.array([wu])

    def resid(x: FloatArray) -> list[float]:
        m = scaled(float(x[0]), float(x[1]))
        mag = float(abs(m.frequency_response(w1)[0]))
        ph = float(m.phase(w1)[0]) - wu * extra_delay  # continuous: no 2π aliasing
        return [math.log(mag * ku), ph + math.pi]

    lim = math.log(max_scale)
    res = optimize.least_squares(
        resid,
        [model.delay, 0.0],
        bounds=([0.0, -lim], [np.inf, lim]),
        xtol=1e-14,
        ftol=1e-14,
    )
    if float(np.max(np.abs(res.fun))) > 1e-6:
        return model, "the model could not be made to pass through the relay's ultimate point"
    L, la = float(res.x[0]), float(res.x[1])
    out = scaled(L, la)
    return out, (
        f"model reconciled with the relay's ultimate point: time scale x{math.exp(la):.3g}, "
        f"dead time {model.delay:.4g} -> {out.delay:.4g} s"
    )
