"""Frequency response, continuous phase and the ultimate point of a process model.

The phase is summed factor by factor (an arctangent for each real root, the
argument of a real quadratic for each conjugate pair, −ωL for the dead time and
−π/2 for an integrator), so it is continuous in ω without unwrapping and has no
2π-aliased crossings.  The ultimate point is the lowest frequency where that
phase reaches −180° (Åström & Hägglund, *PID Controllers*, 2nd ed., 1995, §2.7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from loopdoctor.model.errors import ModelInputError
from loopdoctor.model.realise import split_roots

if TYPE_CHECKING:
    from loopdoctor.model.process import ProcessModel

__all__ = ["UltimatePoint", "frequency_response", "phase", "ultimate_point"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True, slots=True)
class UltimatePoint:
    """Where the phase of G(iω) first reaches −180° (the relay experiment's target).

    Attributes
    ----------
    gain
        Ultimate gain Ku = 1/|G(iωu)|, as a magnitude (> 0), % per unit of y.
    frequency
        Ultimate frequency ωu, rad/s.
    period
        Ultimate period Tu = 2π/ωu, s.
    """

    gain: float
    frequency: float
    period: float


def frequency_response(model: ProcessModel, omega: ArrayLike) -> ComplexArray:
    """G(iω) for angular frequencies ω, rad/s (complex array of the shape of ``omega``).

    An integrating process is infinite at ω = 0.
    """
    w = np.asarray(omega, dtype=float)
    s = 1j * w
    g = np.full(w.shape, complex(model.gain), dtype=complex)
    for z in model.zeros:
        g = g * (1.0 - s / z)
    for p in model.poles:
        g = g / (1.0 - s / p)
    if model.integrating:
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(w == 0, complex(math.inf, 0.0), g / np.where(w == 0, 1.0, s))
    return np.asarray(g * np.exp(-s * model.delay), dtype=np.complex128)


def phase(model: ProcessModel, omega: ArrayLike) -> FloatArray:
    """Continuous phase of G(iω)/sign(K), rad: 0 at ω → 0, −π/2 there when integrating."""
    w = np.asarray(omega, dtype=float)
    ph = -w * model.delay
    if model.integrating:
        ph = ph - 0.5 * math.pi
    real_p, pair_p = split_roots(model.poles)
    real_z, pair_z = split_roots(model.zeros)
    for p in real_p:
        ph = ph - np.arctan2(w, -p)  # arg(1 − iω/p), p < 0
    for z in real_z:
        ph = ph + np.arctan2(-w / z, 1.0)
    for pc in pair_p:
        a2 = 1.0 / abs(pc) ** 2
        a1 = -2.0 * pc.real * a2
        ph = ph - np.arctan2(a1 * w, 1.0 - a2 * w**2)
    for zc in pair_z:
        a2 = 1.0 / abs(zc) ** 2
        a1 = -2.0 * zc.real * a2
        ph = ph + np.arctan2(a1 * w, 1.0 - a2 * w**2)
    return np.asarray(ph, dtype=float)


def ultimate_point(model: ProcessModel) -> UltimatePoint:
    """The lowest frequency where the continuous phase reaches −180°, with Ku = 1/|G(iωu)|.

    The phase is scanned on a logarithmic grid from 10⁻⁴ to 10⁵ over the
    process's time scale and the first crossing refined by Brent's method.

    Raises
    ------
    ModelInputError
        When the phase never reaches −180° (e.g. a first-order process without
        delay, or a pure integrator with one lag).
    """
    tar = model.time_scale()
    w = np.geomspace(1e-4 / tar, 1e5 / tar, 9001)
    ph = phase(model, w) + math.pi
    below = np.nonzero(ph <= 0)[0]
    if below.size == 0:
        raise ModelInputError(
            "process", model.describe(), "its phase never reaches -180°: no ultimate point"
        )
    i = int(below[0])
    if i == 0:
        wu = float(w[0])
    else:
        wu = float(
            optimize.brentq(
                lambda x: float(phase(model, np.array([x]))[0] + math.pi),
                float(w[i - 1]),
                float(w[i]),
                xtol=1e-14,
                rtol=1e-13,
            )
        )
    mag = float(abs(frequency_response(model, np.array([wu]))[0]))
    return UltimatePoint(gain=1.0 / mag, frequency=wu, period=2.0 * math.pi / wu)
