"""State-space realisation of a process model and the zero-order-hold integrals.

The rational part is realised as a cascade of first- and second-order sections,
each with unit static gain, built from the roots (not from polynomial
coefficients), which keeps high orders such as ``1/(1 + sT)^8`` accurate.  An
integrating process appends one integrator state after the cascade.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from loopdoctor.model.errors import ModelInputError

__all__ = ["StateSpace", "hold_integrals", "realise", "split_roots"]

FloatArray = NDArray[np.float64]
Section = tuple[FloatArray, FloatArray, FloatArray, float]

_REAL_TOL = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class StateSpace:
    """dx/dt = A x + B u, y = C x + D u (without the dead time).

    Attributes
    ----------
    A
        n×n system matrix, 1/s.
    B
        Input vector (n,), state units per % per s.
    C
        Output vector (n,), units of y per state unit.
    D
        Direct term, units of y per % (non-zero for a biproper process only).
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: float


def split_roots(roots: Sequence[complex]) -> tuple[list[float], list[complex]]:
    """Real roots and one representative (Im > 0) of each conjugate pair.

    Raises
    ------
    ModelInputError
        When a complex root has no conjugate.
    """
    real: list[float] = []
    upper: list[complex] = []
    lower: list[complex] = []
    for r in roots:
        if abs(r.imag) <= _REAL_TOL * max(1.0, abs(r)):
            real.append(float(r.real))
        elif r.imag > 0:
            upper.append(complex(r))
        else:
            lower.append(complex(r))
    for p in upper:
        if not any(abs(p.conjugate() - q) <= 1e-6 * max(1.0, abs(p)) for q in lower):
            raise ModelInputError(
                "roots", list(roots), "complex roots must come in conjugate pairs"
            )
    if len(upper) != len(lower):
        raise ModelInputError("roots", list(roots), "complex roots come in conjugate pairs")
    return real, upper


def realise(
    gain: float,
    poles: Sequence[complex],
    zeros: Sequence[complex],
    integrating: bool = False,
) -> StateSpace:
    """A real cascade realisation of ``gain·Π(1 − s/z)/Π(1 − s/p)`` (times 1/s if integrating).

    Each rational section has unit static gain: real poles with at most one real
    zero, conjugate pole pairs (or two real poles) with up to two zeros.  The
    integrator, when present, is the last state and carries the gain.
    """
    real_p, pair_p = split_roots(poles)
    real_z, pair_z = split_roots(zeros)
    rp = sorted(real_p)
    rz = list(real_z)
    sections: list[Section] = []
    quad_poles: list[tuple[float, float]] = []  # (a1, a2): 1 + a1 s + a2 s^2
    for p in pair_p:
        a2 = 1.0 / abs(p) ** 2
        quad_poles.append((-2.0 * p.real * a2, a2))
    quad_zeros: list[tuple[float, float]] = []
    for z in pair_z:
        b2 = 1.0 / abs(z) ** 2
        quad_zeros.append((-2.0 * z.real * b2, b2))
    for b1, b2 in quad_zeros:
        if quad_poles:
            a1, a2 = quad_poles.pop()
        else:  # combine two real poles
            p1, p2 = rp.pop(), rp.pop()
            a1, a2 = -1.0 / p1 - 1.0 / p2, 1.0 / (p1 * p2)
        sections.append(_second_order(a1, a2, b1, b2))
    for a1, a2 in quad_poles:
        b1 = b2 = 0.0
        if rz:
            z1 = rz.pop()
            b1 = -1.0 / z1
            if rz:
                z2 = rz.pop()
                b1, b2 = b1 - 1.0 / z2, 1.0 / (z1 * z2)
        sections.append(_second_order(a1, a2, b1, b2))
    for pr in rp:
        zr = rz.pop() if rz else None
        sections.append(_first_order(pr, zr))
    if rz:  # more real zeros than remaining poles cannot happen when deg num <= deg den
        raise ModelInputError("zeros", list(zeros), "cannot be realised with the poles")
    if not integrating:
        return _cascade(sections, gain)
    rational = _cascade(sections, 1.0)
    n = rational.A.shape[0]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = rational.A
    A[n, :n] = rational.C  # the integrator's input is the rational part's output
    B = np.zeros(n + 1)
    B[:n] = rational.B
    B[n] = rational.D
    C = np.zeros(n + 1)
    C[n] = gain
    return StateSpace(A=A, B=B, C=C, D=0.0)


def _first_order(p: float, z: float | None) -> Section:
    """(1 − s/z)/(1 − s/p): dx/dt = p(x − u), y = d·u + (1 − d)·x with d = p/z."""
    d = 0.0 if z is None else p / z
    return (np.array([[p]]), np.array([-p]), np.array([1.0 - d]), d)


def _second_order(a1: float, a2: float, b1: float, b2: float) -> Section:
    """(1 + b1 s + b2 s²)/(1 + a1 s + a2 s²), states x1 = v, x2 = √a2·dv/dt."""
    r = math.sqrt(a2)
    d = b2 / a2
    c0, c1 = 1.0 - d, b1 - a1 * d
    A = np.array([[0.0, 1.0 / r], [-1.0 / r, -a1 / a2]])
    B = np.array([0.0, 1.0 / r])
    C = np.array([c0, c1 / r])
    return (A, B, C, d)


def _cascade(sections: list[Section], gain: float) -> StateSpace:
    n = sum(s[0].shape[0] for s in sections)
    A = np.zeros((n, n))
    B = np.zeros(n)
    # the input of section i is y_{i-1} = C_{i-1} x_{i-1} + D_{i-1} u_{i-1}; track how
    # the running output depends on the state (row) and the external input (scalar)
    out_row = np.zeros(n)
    out_d = 1.0
    i0 = 0
    for As, Bs, Cs, Ds in sections:
        k = As.shape[0]
        sl = slice(i0, i0 + k)
        A[sl, sl] = As
        A[sl, :] += np.outer(Bs, out_row)
        B[sl] = Bs * out_d
        new_row = Ds * out_row
        new_row[sl] += Cs
        out_row = new_row
        out_d = Ds * out_d
        i0 += k
    return StateSpace(A=A, B=B, C=gain * out_row, D=gain * out_d)


def hold_integrals(A: FloatArray, B: FloatArray, tau: float) -> tuple[FloatArray, FloatArray]:
    """e^{Aτ} and ∫_0^τ e^{As} ds B for τ in s.

    Both are blocks of one exponential of the augmented matrix [[A, B], [0, 0]]·τ
    (Van Loan 1978), which needs no inverse of A (integrators allowed).
    """
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * tau
    M[:n, n] = B * tau
    E = linalg.expm(M)
    return np.asarray(E[:n, :n]), np.asarray(E[:n, n])
