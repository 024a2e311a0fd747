"""Exact zero-order-hold discretisation of a linear process with dead time.

The process of LOOPFILE.md is y = bias + Kp·G(s)·e^{-sL}·w with G(0) = 1, or, for
an integrating process, y = bias + Kp·G(s)/s·e^{-sL}·(w − balance), where w is
the process input (the valve's flow plus any load).  With w held constant
between samples (zero-order hold) the sampled system is exact, whatever the
dead time: write L = m·h + f with an integer m ≥ 0 and 0 ≤ f < h; over one period
the delayed input is w(k−m−1) for the first f seconds and w(k−m) for the rest, so

    x(k+1) = Φ x(k) + Γ0 w(k−m) + Γ1 w(k−m−1)
    Φ = e^{Ah},  Γ0 = ∫_0^{h−f} e^{As} ds B,  Γ1 = e^{A(h−f)} ∫_0^{f} e^{As} ds B
    y(k) = C x(k) + D w_delayed(k)

(Åström & Wittenmark, *Computer-Controlled Systems*, 3rd ed., §2.3, "Systems with
time delay").  The integrals are blocks of one matrix exponential of the
augmented matrix [[A, B], [0, 0]] (Van Loan 1978), which needs no inverse of A:
an integrating process is discretised the same way.

The simulator (:mod:`loopdoctor.plant.kernel`) advances these matrices.  The
realisation of a self-regulating process is scipy's controller canonical form
(``tf2ss``), which the simulator has always used: the same floats, so the same
runs for the same seed.  An integrating process is G(s) followed by an
integrator whose state is y − bias, so that "at rest at t = 0" is plain: the
lags are stationary for their input at t = 0 and y = bias.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from loopdoctor.loopfile import ProcessConfig

__all__ = ["Discretisation", "StateSpace", "discretise", "process_polynomials", "state_space"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class StateSpace:
    """A continuous-time state-space model dx/dt = A x + B w, y = C x + D w."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: float


def process_polynomials(config: ProcessConfig) -> tuple[FloatArray, FloatArray]:
    """Numerator and denominator of Kp·G(s) (highest power first), with G(0) = 1.

    The integrator of an integrating process is not included.

    Examples
    --------
    >>> from loopdoctor.loopfile import ProcessConfig
    >>> num, den = process_polynomials(ProcessConfig(gain=2.0, time_constants=(10.0,)))
    >>> num.tolist(), den.tolist()
    ([2.0], [10.0, 1.0])
    """
    if config.time_constants is not None:
        den = np.array([1.0])
        for tc in config.time_constants:
            den = np.polymul(den, [tc, 1.0])
        num = np.array([1.0])
        for tz in config.zeros:
            num = np.polymul(num, [tz, 1.0])
    else:
        assert config.num is not None and config.den is not None
        num = np.asarray(config.num, dtype=float)
        den = np.asarray(config.den, dtype=float)
        num = num / num[-1]
        den = den / den[-1]
    return config.gain * np.asarray(num, dtype=float), np.asarray(den, dtype=float)


def _lag_state_space(config: ProcessConfig) -> StateSpace:
    """A minimal realisation of Kp·G(s), the dead time and any integrator left out."""
    num, den = process_polynomials(config)
    if len(den) == 1:  # a static gain (pure dead-time process)
        return StateSpace(
            np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), float(num[0] / den[0])
        )
    A, B, C, D = signal.tf2ss(num, den)
    return StateSpace(
        np.asarray(A, dtype=float),
        np.asarray(B, dtype=float),
        np.asarray(C, dtype=float),
        float(np.asarray(D).reshape(-1)[0]) if np.size(D) else 0.0,
    )


def state_space(config: ProcessConfig) -> StateSpace:
    """A realisation of the process without the dead time: Kp·G(s), or Kp·G(s)/s.

    For an integrating process the last state is the integrator's output
    (y − bias): A = [[A_g, 0], [C_g, 0]], B = [B_g; D_g], C = [0 … 0, 1], D = 0.
    """
    g = _lag_state_space(config)
    if not config.integrating:
        return g
    n = g.A.shape[0]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = g.A
    A[n, :n] = g.C.reshape(-1)
    B = np.zeros((n + 1, 1))
    B[:n] = g.B.reshape(n, 1)
    B[n, 0] = g.D
    C = np.zeros((1, n + 1))
    C[0, n] = 1.0
    return StateSpace(A, B, C, 0.0)


def _integrals(A: FloatArray, B: FloatArray, tau: float) -> tuple[Any, Any]:
    """e^{Aτ} and ∫_0^τ e^{As} ds B, from one exponential of the augmented matrix."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n:] = B
    E = linalg.expm(M * tau)
    return E[:n, :n], E[:n, n]


@dataclass(frozen=True, slots=True, eq=False)
class Discretisation:
    """The sampled process at sample time h (see the module docstring).

    Attributes
    ----------
    phi
        Φ = e^{Ah}, n×n.
    gamma0
        Γ0, the weight of w(k−m) in x(k+1).
    gamma1
        Γ1, the weight of w(k−m−1) in x(k+1) (zero for a whole-sample delay).
    c
        C of y = bias + C x + D w.
    d
        D, the direct term (non-zero for a biproper process only), units of y per %.
    delay_samples
        m = floor(L/h).
    fractional
        True when L is not a whole number of samples: D then sees w(k−m−1).
    integrating
        True for an integrating process (its input is w − balance).
    """

    phi: FloatArray
    gamma0: FloatArray
    gamma1: FloatArray
    c: FloatArray
    d: float
    delay_samples: int
    fractional: bool
    integrating: bool

    @property
    def order(self) -> int:
        """The number of states n."""
        return int(self.phi.shape[0])

    def steady_state(self, w: float) -> FloatArray:
        """The state at rest for a constant input w, % (integrating: y − bias = 0).

        For an integrating process the lags are stationary for w and the
        integrator's state is 0, so y = bias; it drifts from there unless w = 0.
        """
        n = self.order
        if not n:
            return np.zeros(0)
        G = self.gamma0 + self.gamma1
        if not self.integrating:
            return np.asarray(np.linalg.solve(np.eye(n) - self.phi, G * w), dtype=float)
        x = np.zeros(n)
        if n > 1:
            lags = slice(0, n - 1)
            x[lags] = np.linalg.solve(np.eye(n - 1) - self.phi[lags, lags], G[lags] * w)
        return x


@lru_cache(maxsize=128)
def discretise(config: ProcessConfig, sample_time: float) -> Discretisation:
    """The exact ZOH discretisation of a loop file's process at h = ``sample_time``, s.

    Cached (the configuration is a frozen value); the arrays are read-only.

    Examples
    --------
    A first-order process with a delay of 2.5 samples:

    >>> from loopdoctor.loopfile import ProcessConfig
    >>> d = discretise(ProcessConfig(gain=1.0, delay=2.5, time_constants=(4.0,)), 1.0)
    >>> d.delay_samples, d.fractional, round(float(d.phi[0, 0]), 6)
    (2, True, 0.778801)
    """
    if not sample_time > 0:
        raise ValueError(f"sample_time = {sample_time!r}: must be > 0")
    h = float(sample_time)
    ss = state_space(config)
    n = ss.A.shape[0]
    L = config.delay
    m = math.floor(L / h + 1e-12)
    f = L - m * h
    if f < 1e-12 * max(1.0, h):
        f = 0.0
    if n:
        Phi, Gamma_full = _integrals(ss.A, ss.B, h)
        if f == 0.0:
            G0, G1 = Gamma_full, np.zeros(n)
        else:
            E_hf, Gamma_hf = _integrals(ss.A, ss.B, h - f)
            _, Gamma_f = _integrals(ss.A, ss.B, f)
            G0, G1 = Gamma_hf, E_hf @ Gamma_f
    else:
        Phi, G0, G1 = np.zeros((0, 0)), np.zeros(0), np.zeros(0)
    arrays = [
        np.array(a, dtype=float).reshape(shape)
        for a, shape in ((Phi, (n, n)), (G0, (n,)), (G1, (n,)), (ss.C, (n,)))
    ]
    for a in arrays:
        a.flags.writeable = False
    return Discretisation(
        phi=arrays[0],
        gamma0=arrays[1],
        gamma1=arrays[2],
        c=arrays[3],
        d=ss.D,
        delay_samples=m,
        fractional=f > 0.0,
        integrating=config.integrating,
    )
