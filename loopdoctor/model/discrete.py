"""Exact zero-order-hold discretisation of a process model, with a fractional dead time.

With the input w held over [kh, (k+1)h) and L = m·h + ε, 0 ≤ ε < h, the held
input reaches the process ε seconds into the period, so (Åström & Wittenmark,
*Computer-Controlled Systems*, 3rd ed., §2.3, "Systems with time delay")::

    x(k+1) = Φ x(k) + Γ0 w(k−m) + Γ1 w(k−m−1),   y(k) = C x(k) + D w(k−j),
    Φ = e^{Ah},  Γ0 = ∫_0^{h−ε} e^{As} ds B,  Γ1 = e^{A(h−ε)} ∫_0^{ε} e^{As} ds B,

with j = m + 1 when ε > 0 and j = m otherwise.  The integrals are blocks of one
matrix exponential of [[A, B], [0, 0]] (Van Loan 1978), which needs no inverse
of A, so integrating processes are discretised the same way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loopdoctor.model.errors import ModelInputError
from loopdoctor.model.realise import hold_integrals

if TYPE_CHECKING:
    from loopdoctor.model.process import ProcessModel

__all__ = ["DiscreteModel", "DiscreteStepper", "discretise"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: A dead time within this fraction of h of a whole number of samples is whole.
_WHOLE_TOL = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class DiscreteModel:
    """The exact ZOH discretisation of a :class:`~loopdoctor.model.ProcessModel` at h.

    Attributes
    ----------
    model
        The continuous process.
    sample_time
        h, s.
    Phi
        Φ = e^{Ah}, n×n.
    Gamma0
        Γ0, the weight of w(k−m) in x(k+1), state units per %.
    Gamma1
        Γ1, the weight of w(k−m−1) in x(k+1) (zero for a whole-sample delay).
    C
        y(k) = C x(k) + D w(k−j), units of y per state unit.
    D
        Direct term, units of y per % (biproper processes only).
    delay_samples
        m = floor(L/h).
    feedthrough_lag
        j: y(k) contains D·w(k − j); m + 1 with a fractional delay, else m.
    fraction
        ε = L − m·h, s.
    """

    model: ProcessModel
    sample_time: float
    Phi: FloatArray
    Gamma0: FloatArray
    Gamma1: FloatArray
    C: FloatArray
    D: float
    delay_samples: int
    feedthrough_lag: int
    fraction: float

    @property
    def order(self) -> int:
        """Number of process states n."""
        return int(self.Phi.shape[0])

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """H(e^{iωh}) for angular frequencies ω, rad/s (the pulse transfer function)."""
        w = np.asarray(omega, dtype=float)
        z = np.exp(1j * w * self.sample_time)
        m = self.delay_samples
        out = self.D * z ** (-self.feedthrough_lag)
        n = self.order
        if n:
            M = z[..., None, None] * np.eye(n) - self.Phi
            rhs = np.stack([self.Gamma0, self.Gamma1], axis=-1).astype(complex)
            X = np.linalg.solve(M, np.broadcast_to(rhs, (*w.shape, n, 2)))
            cx = np.einsum("i,...ik->...k", self.C, X)
            out = out + (cx[..., 0] + cx[..., 1] / z) * z ** (-m)
        return np.asarray(out, dtype=np.complex128)

    def steady_state(self, w: float) -> FloatArray:
        """The state at which the process is stationary with constant input w, %.

        Raises
        ------
        ModelInputError
            For an integrating process and w ≠ 0 (it drifts at every other input).
        """
        n = self.order
        if not n:
            return np.zeros(0)
        if self.model.integrating:
            if w != 0:
                raise ModelInputError(
                    "w", w, "an integrating process is stationary at input 0 only"
                )
            return np.zeros(n)
        G = self.Gamma0 + self.Gamma1
        return np.asarray(np.linalg.solve(np.eye(n) - self.Phi, G * float(w)), dtype=float)

    def simulate(self, w: ArrayLike, w_initial: float = 0.0) -> FloatArray:
        """y(k) for the held input w(k), k = 0…N−1, from rest at ``w_initial``, units of y.

        y(k) is the output at kh, before w(k) acts (plus the direct term); the
        input before k = 0 is ``w_initial``.  Deviation form: y = 0 at rest at 0.
        """
        wa = np.asarray(w, dtype=float)
        run = DiscreteStepper(self, w_initial)
        y = np.empty(wa.size)
        for k, wk in enumerate(wa):
            y[k] = run.output(float(wk))
            run.update(float(wk))
        return y


class DiscreteStepper:
    """A :class:`DiscreteModel` run one sample at a time (fixed memory, O(n²) per sample).

    Parameters
    ----------
    discrete
        The discretised process.
    w_initial
        The input the process is at rest with when started, % (0 for an
        integrating process); the delay line holds it too.
    """

    __slots__ = ("_past", "discrete", "x")

    def __init__(self, discrete: DiscreteModel, w_initial: float = 0.0) -> None:
        self.discrete = discrete
        self.x: FloatArray = discrete.steady_state(w_initial)
        m = discrete.delay_samples
        # w(k−m−1) … w(k−1), oldest first
        self._past: deque[float] = deque([float(w_initial)] * (m + 1), maxlen=m + 1)

    def output(self, w_now: float | None = None) -> float:
        """y(k) at the current instant, units of y.

        ``w_now`` is the input applied at this instant; it matters only for a
        biproper process without dead time (then it is required).
        """
        d = self.discrete
        y = float(d.C @ self.x) if d.order else 0.0
        if d.D:
            j = d.feedthrough_lag
            if j == 0:
                if w_now is None:
                    raise ModelInputError("w_now", None, "needed: y(k) depends on w(k)")
                y += d.D * w_now
            else:
                y += d.D * self._past[-j]
        return y

    def update(self, w: float) -> None:
        """Apply w over [kh, (k+1)h) and move the state to k + 1."""
        d = self.discrete
        m = d.delay_samples
        past = self._past
        if d.order:
            w_m = w if m == 0 else past[-m]
            self.x = d.Phi @ self.x + d.Gamma0 * w_m + d.Gamma1 * past[0]
        past.append(float(w))


def discretise(model: ProcessModel, sample_time: float) -> DiscreteModel:
    """Discretise ``model`` exactly at sample time h, s; the dead time need not be a multiple of h.

    Raises
    ------
    ModelInputError
        When h is not a finite number > 0, or the process is biproper without
        dead time (its output would depend on the input of the same instant).
    """
    h = float(sample_time)
    if not (math.isfinite(h) and h > 0):
        raise ModelInputError("sample_time", sample_time, "must be a finite number > 0 s")
    ss = model.state_space()
    n = ss.A.shape[0]
    L = model.delay
    m = math.floor(L / h + _WHOLE_TOL)
    eps = L - m * h
    if eps < _WHOLE_TOL * h:
        eps = 0.0
    if n:
        Phi, Gam = hold_integrals(ss.A, ss.B, h)
        if eps == 0.0:
            G0, G1 = Gam, np.zeros(n)
        else:
            E_rest, G_rest = hold_integrals(ss.A, ss.B, h - eps)
            _, G_eps = hold_integrals(ss.A, ss.B, eps)
            G0, G1 = G_rest, E_rest @ G_eps
    else:
        Phi, G0, G1 = np.zeros((0, 0)), np.zeros(0), np.zeros(0)
    j = m + 1 if eps > 0 else m
    if ss.D != 0 and j == 0:
        raise ModelInputError(
            "process",
            model.describe(),
            "a biproper process needs a dead time for a sampled loop (no algebraic loop)",
        )
    return DiscreteModel(model, h, Phi, G0, G1, ss.C, ss.D, m, j, eps)
