"""Step responses of a process model on time grids, and the sampled response to a held input.

A sampled input is held constant over each period (zero-order hold) and
``y[k]`` is taken at ``t[k]`` *before* ``u[k]`` is applied, the convention of the
simulated plant (LOOPFILE.md).  With the input's increments ``Δu[j]`` the
output is the superposition of delayed step responses (exact for a held input;
Åström & Wittenmark, *Computer-Controlled Systems*, ch. 2)::

    y[k] = K · Σ_{j<k} Δu[j] · s((k − j)·h)

evaluated as one causal convolution, so a simulation costs O(N log N).  ``s`` is
the unit step response without the gain (G(0) = 1; for an integrating process
the response of R(s)/s, a ramp of slope 1 per s at the end).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from loopdoctor.model.errors import ModelInputError
from loopdoctor.model.realise import hold_integrals

if TYPE_CHECKING:
    from loopdoctor.model.process import ProcessModel

__all__ = ["convolve_causal", "simulate", "step_response", "step_table", "unit_step"]

FloatArray = NDArray[np.float64]


def step_response(model: ProcessModel, t: ArrayLike) -> FloatArray:
    """y(t) for a unit step of the input at t = 0 (exact), units of y per %.

    ``t`` must be increasing; uniform spacing is evaluated by recursion,
    anything else by one matrix exponential per point.
    """
    times = np.asarray(t, dtype=float)
    tau = times - model.delay
    y = np.zeros_like(times)
    pos = np.nonzero(tau >= 0)[0]
    if pos.size == 0:
        return y
    ss = model.state_space()
    n = ss.A.shape[0]
    if n == 0:
        y[pos] = ss.D
        return y
    taus = tau[pos]
    steps = np.diff(taus)
    x_of = np.zeros((taus.size, n))
    uniform = steps.size > 0 and np.allclose(steps, steps[0], rtol=1e-9, atol=1e-12)
    if uniform and steps[0] > 0:
        _, x0 = hold_integrals(ss.A, ss.B, float(taus[0]))
        Phi, Gam = hold_integrals(ss.A, ss.B, float(steps[0]))
        x = x0
        for k in range(taus.size):
            x_of[k] = x
            x = Phi @ x + Gam
    else:
        for k, tk in enumerate(taus):
            _, x_of[k] = hold_integrals(ss.A, ss.B, float(tk))
    y[pos] = x_of @ ss.C + ss.D
    return y


def unit_step(model: ProcessModel, tau: ArrayLike) -> FloatArray:
    """Unit step response s(τ) = y(τ)/K without the gain, τ in s (0 for τ ≤ L).

    Closed forms for one or two real lags with at most one zero, the exact
    state-space response otherwise.
    """
    ta = np.asarray(tau, dtype=float)
    r = np.maximum(ta - model.delay, 0.0)
    lags = model.time_constants
    zeros = [(-1.0 / z).real for z in model.zeros]
    if model.integrating or lags is None or len(lags) > 2 or len(zeros) > 1:
        flat = r.ravel()
        order = np.argsort(flat, kind="stable")
        unit = model.with_gain(1.0).with_delay(0.0)
        vals = np.empty_like(flat)
        vals[order] = step_response(unit, flat[order])
        out = vals.reshape(r.shape)
    else:
        out = _closed_form(lags, zeros[0] if zeros else 0.0, r)
    out[ta <= model.delay] = 0.0
    return out


def _closed_form(lags: tuple[float, ...], z: float, r: FloatArray) -> FloatArray:
    """Step response of (1 + sZ)/Π(1 + sT) for at most two lags T, at times r >= 0 s."""
    if not lags:
        return np.ones_like(r)
    if len(lags) == 1:
        T = lags[0]
        e = np.exp(-r / T)
        return np.asarray(1.0 - e + (z / T) * e, dtype=float)
    T1, T2 = lags
    if abs(T1 - T2) <= 1e-6 * max(T1, T2):
        T = 0.5 * (T1 + T2)
        e = np.exp(-r / T)
        step = 1.0 - (1.0 + r / T) * e
        impulse = r * e / (T * T)
    else:
        e1, e2 = np.exp(-r / T1), np.exp(-r / T2)
        step = 1.0 - (T1 * e1 - T2 * e2) / (T1 - T2)
        impulse = (e1 - e2) / (T1 - T2)
    return np.asarray(step + z * impulse, dtype=float)


def step_table(model: ProcessModel, sample_time: float, n: int) -> FloatArray:
    """s(i·h)/K for i = 0…n−1 with s(0) = 0 (the sampling convention); h in s."""
    h = float(sample_time)
    if not (np.isfinite(h) and h > 0):
        raise ModelInputError("sample_time", sample_time, "must be a finite number > 0 s")
    table = unit_step(model, np.arange(n, dtype=float) * h)
    if n:
        table[0] = 0.0
    return table


def simulate(
    model: ProcessModel,
    u: ArrayLike,
    sample_time: float,
    u_initial: float | None = None,
) -> FloatArray:
    """Deviation of y from its initial steady state for the held input ``u``.

    Parameters
    ----------
    model
        The process.
    u
        Input samples, % (u[k] is held over [t_k, t_k + h)).
    sample_time
        h, s.
    u_initial
        The input before the first sample, at which the process was stationary
        (default ``u[0]``).

    Returns
    -------
    ndarray
        y[k] − y(0⁻), units of y; y[k] depends on u[0..k−1] only.
    """
    ua = np.asarray(u, dtype=float)
    if ua.size == 0:
        return np.zeros(0)
    u0 = float(ua[0]) if u_initial is None else float(u_initial)
    du = np.diff(ua, prepend=u0)
    table = step_table(model, sample_time, ua.size)
    return model.gain * convolve_causal(du, table)


def convolve_causal(x: FloatArray, kernel: FloatArray) -> FloatArray:
    """(x ∗ kernel)[k] for k < len(x): a causal convolution, by FFT for long inputs."""
    n = x.size
    if n == 0:
        return np.zeros(0)
    if n < 200:
        return np.asarray(np.convolve(x, kernel[:n])[:n], dtype=float)
    return np.asarray(signal.oaconvolve(x, kernel[:n])[:n], dtype=float)
