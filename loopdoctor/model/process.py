"""A linear process with dead time: the one process model of loopdoctor.

The model is ``G(s) = K · Π(1 − s/z_j) / Π(1 − s/p_i) · e^{−sL}`` with ``G(0) = K``
(self-regulating), or that rational part times ``1/s`` for an integrating process
(a level, a pressure on a vessel: ``K`` is then the integrating gain, units of y
per second per %).  It is stored by its poles ``p_i`` (all with negative real
part) and zeros ``z_j``.  A factor ``(1 + sT)`` of LOOPFILE.md is a root at
``−1/T`` (``T < 0`` in a numerator: a right-half-plane zero).  Keeping roots
rather than polynomials keeps the frequency response and the state-space
realisation (a cascade of first- and second-order sections) accurate for high
orders such as ``1/(1 + sT)^8``.

Examples
--------
The paper's process (Wallén, Section 4):

>>> g = ProcessModel.from_time_constants(0.9, 10.0, (10.0, 10.0, 10.0))
>>> u = g.ultimate_point()
>>> round(u.gain, 3), round(u.period, 2)
(2.772, 68.57)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loopdoctor.loopfile import ProcessConfig
from loopdoctor.model import frequency, response
from loopdoctor.model.discrete import DiscreteModel, discretise
from loopdoctor.model.errors import ModelInputError
from loopdoctor.model.frequency import UltimatePoint
from loopdoctor.model.realise import StateSpace, hold_integrals, realise, split_roots

__all__ = ["LagModel", "ProcessModel", "as_process_model"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


class LagModel(Protocol):
    """Anything described by gain, delay and (1 + sT) factors (e.g. an analysis fit)."""

    @property
    def gain(self) -> float: ...
    @property
    def delay(self) -> float: ...
    @property
    def time_constants(self) -> tuple[float, ...]: ...
    @property
    def zeros(self) -> tuple[float, ...]: ...


@dataclass(frozen=True, slots=True)
class ProcessModel:
    """A stable rational process with dead time, optionally with an integrator.

    Attributes
    ----------
    gain
        K: the static gain G(0), units of y per % of u, or for an integrating
        process the integrating gain, units of y per s per %; negative for a
        reverse-acting process.
    delay
        Dead time L, s (>= 0).
    poles
        Poles p_i of the rational part, 1/s, each with negative real part;
        complex ones in conjugate pairs.
    zeros
        Finite zeros z_j, 1/s, non-zero; at most as many as poles (plus one when
        integrating).
    integrating
        Whether G(s) has a pole at s = 0 besides ``poles``: K·R(s)/s, R(0) = 1.
    """

    gain: float
    delay: float = 0.0
    poles: tuple[complex, ...] = ()
    zeros: tuple[complex, ...] = ()
    integrating: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0):
            raise ModelInputError("gain", self.gain, "must be a finite, non-zero number")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ModelInputError("delay", self.delay, "must be a finite number >= 0 s")
        for p in self.poles:
            if not (np.isfinite(p) and p.real < 0):
                raise ModelInputError(
                    "poles", list(self.poles), "every pole must be finite with real part < 0"
                )
        for z in self.zeros:
            if not (np.isfinite(z) and z != 0):
                raise ModelInputError("zeros", list(self.zeros), "zeros must be finite, non-zero")
        if len(self.zeros) > len(self.poles):
            raise ModelInputError(
                "zeros", list(self.zeros), f"at most as many zeros as poles ({len(self.poles)})"
            )
        split_roots(self.poles)
        split_roots(self.zeros)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_time_constants(
        cls,
        gain: float,
        delay: float,
        time_constants: Sequence[float],
        zeros: Sequence[float] = (),
        *,
        integrating: bool = False,
    ) -> ProcessModel:
        """K·Π(1 + sZ_j)/Π(1 + sT_i)·e^{−sL} (·1/s if integrating); T, Z in s, Z < 0 a RHP zero.

        A zero time constant Z = 0 is the factor 1 and is left out.
        """
        for T in time_constants:
            if not (math.isfinite(T) and T > 0):
                raise ModelInputError(
                    "time_constants", list(time_constants), "each must be finite and > 0 s"
                )
        for Z in zeros:
            if not math.isfinite(Z):
                raise ModelInputError("zeros", list(zeros), "each must be finite")
        return cls(
            gain=float(gain),
            delay=float(delay),
            poles=tuple(complex(-1.0 / T) for T in time_constants),
            zeros=tuple(complex(-1.0 / Z) for Z in zeros if Z != 0),
            integrating=integrating,
        )

    @classmethod
    def fopdt(cls, gain: float, delay: float, time_constant: float) -> ProcessModel:
        """First order plus dead time K·e^{−sL}/(1 + sT); L, T in s."""
        return cls.from_time_constants(gain, delay, (time_constant,))

    @classmethod
    def sopdt(cls, gain: float, delay: float, t1: float, t2: float) -> ProcessModel:
        """Second order plus dead time K·e^{−sL}/((1 + sT1)(1 + sT2)); L, T1, T2 in s."""
        return cls.from_time_constants(gain, delay, (t1, t2))

    @classmethod
    def lags(cls, gain: float, delay: float, time_constant: float, n: int) -> ProcessModel:
        """n equal lags K·e^{−sL}/(1 + sT)^n; L, T in s, n >= 0."""
        if n < 0:
            raise ModelInputError("n", n, "must be a whole number >= 0")
        return cls.from_time_constants(gain, delay, (time_constant,) * n)

    @classmethod
    def underdamped(
        cls,
        gain: float,
        delay: float,
        time_constant: float,
        damping: float,
        zero: float | None = None,
    ) -> ProcessModel:
        """K·(1 + sZ)·e^{−sL}/(1 + 2ζTs + T²s²): a pole pair with ω0 = 1/T, damping ζ > 0.

        ζ >= 1 gives two real poles.  ``zero`` is the time constant Z of an
        optional zero, s (Z < 0: right half-plane).
        """
        if not (math.isfinite(time_constant) and time_constant > 0):
            raise ModelInputError("time_constant", time_constant, "must be finite and > 0 s")
        if not (math.isfinite(damping) and damping > 0):
            raise ModelInputError("damping", damping, "must be finite and > 0")
        w0 = 1.0 / time_constant
        if damping < 1.0:
            wd = w0 * math.sqrt(1.0 - damping * damping)
            poles: tuple[complex, ...] = (
                complex(-damping * w0, wd),
                complex(-damping * w0, -wd),
            )
        else:
            root = w0 * math.sqrt(damping * damping - 1.0)
            poles = (complex(-damping * w0 - root), complex(-damping * w0 + root))
        zeros = () if zero is None or zero == 0 else (complex(-1.0 / zero),)
        return cls(gain=float(gain), delay=float(delay), poles=poles, zeros=zeros)

    @classmethod
    def from_polynomials(
        cls,
        gain: float,
        num: Sequence[float],
        den: Sequence[float],
        delay: float = 0.0,
        *,
        integrating: bool = False,
    ) -> ProcessModel:
        """K·(num(s)/num(0))/(den(s)/den(0))·e^{−sL} (·1/s if integrating), highest power first."""
        n = np.trim_zeros(np.asarray(num, dtype=float), "f")
        d = np.trim_zeros(np.asarray(den, dtype=float), "f")
        if d.size == 0 or d[-1] == 0:
            raise ModelInputError("den", list(den), "needs a non-zero constant term")
        if n.size == 0 or n[-1] == 0:
            raise ModelInputError("num", list(num), "needs a non-zero constant term")
        poles = tuple(complex(r) for r in np.roots(d)) if d.size > 1 else ()
        zeros = tuple(complex(r) for r in np.roots(n)) if n.size > 1 else ()
        return cls(
            gain=float(gain), delay=float(delay), poles=poles, zeros=zeros, integrating=integrating
        )

    @classmethod
    def from_config(cls, config: ProcessConfig) -> ProcessModel:
        """The process of a loop file (``[plant.process]``), bias and balance ignored.

        An integrating process (``integrating = true``) is gain·G(s)/s with the
        gain in units of y per s per %; its input is then w − balance.
        """
        integrating = config.integrating
        if config.time_constants is not None:
            return cls.from_time_constants(
                config.gain,
                config.delay,
                config.time_constants,
                config.zeros,
                integrating=integrating,
            )
        assert config.num is not None and config.den is not None
        return cls.from_polynomials(
            config.gain, config.num, config.den, config.delay, integrating=integrating
        )

    # ------------------------------------------------------------------ properties

    def with_gain(self, gain: float) -> ProcessModel:
        """The same dynamics with another gain (static or integrating, as the model is)."""
        return replace(self, gain=float(gain))

    def with_delay(self, delay: float) -> ProcessModel:
        """The same dynamics with another dead time, s."""
        return replace(self, delay=float(delay))

    @property
    def static_gain(self) -> float | None:
        """G(0), units of y per %; None for an integrating process."""
        return None if self.integrating else self.gain

    @property
    def integrating_gain(self) -> float | None:
        """lim s·G(s) at s → 0, units of y per s per %; None for a self-regulating process."""
        return self.gain if self.integrating else None

    @property
    def order(self) -> int:
        """Number of states of the realisation (poles, plus one for an integrator)."""
        return len(self.poles) + (1 if self.integrating else 0)

    @property
    def time_constants(self) -> tuple[float, ...] | None:
        """−1/p for each pole when all poles are real, else None, s."""
        real, pairs = split_roots(self.poles)
        return None if pairs else tuple(-1.0 / p for p in real)

    @property
    def lag_time_constants(self) -> tuple[float, ...]:
        """−1/p for each pole, s, in the order given; the model must have real poles only.

        Unlike :attr:`time_constants` (None then), complex poles are an error here:
        for code that builds only real-pole models (the analysis fits).

        Raises
        ------
        ModelInputError
            When a pole is complex.
        """
        return _real_time_constants("poles", self.poles)

    @property
    def zero_time_constants(self) -> tuple[float, ...]:
        """−1/z for each real zero, s (negative: a right-half-plane zero).

        Raises
        ------
        ModelInputError
            When a zero is complex.
        """
        return _real_time_constants("zeros", self.zeros)

    def time_scale(self) -> float:
        """Average residence time Tar = L + Σ(−1/p) − Σ(−1/z), s (Åström & Hägglund 1995).

        Falls back to L + Σ|1/p| when zeros make the sum non-positive, and to 1 s
        for a pure integrator without dead time.
        """
        tar = self.delay + sum((-1.0 / p).real for p in self.poles)
        tar -= sum((-1.0 / z).real for z in self.zeros)
        if tar <= 0:
            tar = self.delay + sum(abs(1.0 / p) for p in self.poles)
        if tar <= 0:
            tar = 1.0
        return float(tar)

    def describe(self) -> str:
        """A one-line description for tables and notes."""
        tcs = self.time_constants
        parts = [f"K={self.gain:g}", f"L={self.delay:g}"]
        if tcs is not None:
            parts.append("T=(" + ", ".join(f"{t:.4g}" for t in tcs) + ")")
        else:
            parts.append(f"poles={len(self.poles)}")
        if self.zeros:
            parts.append("z=(" + ", ".join(f"{z:.4g}" for z in self.zeros) + ")")
        if self.integrating:
            parts.append("integrating")
        return " ".join(parts)

    # ------------------------------------------------------------------ frequency domain

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """G(iω) for angular frequencies ω, rad/s (complex, the shape of ``omega``)."""
        return frequency.frequency_response(self, omega)

    def phase(self, omega: ArrayLike) -> FloatArray:
        """Continuous phase of G(iω)/sign(K), rad (dead time and integrator included)."""
        return frequency.phase(self, omega)

    def ultimate_point(self) -> UltimatePoint:
        """The lowest frequency where the phase reaches −180°, with Ku = 1/|G(iωu)|.

        Raises
        ------
        ModelInputError
            When the phase never reaches −180°.
        """
        return frequency.ultimate_point(self)

    # ------------------------------------------------------------------ time domain

    def state_space(self) -> StateSpace:
        """A real cascade realisation of G(s) without the dead time (gain included)."""
        return realise(self.gain, self.poles, self.zeros, self.integrating)

    def discretise(self, sample_time: float) -> DiscreteModel:
        """The exact zero-order-hold discretisation at h = ``sample_time``, s."""
        return discretise(self, sample_time)

    def step_response(self, t: ArrayLike) -> FloatArray:
        """y(t) for a unit step of the input at t = 0 (exact), units of y per %; t increasing."""
        return response.step_response(self, t)

    def impulse_response(self, t: ArrayLike) -> FloatArray:
        """y(t) for a unit impulse at t = 0, units of y per % per s (strictly proper only).

        The impulse response of G is the step response of s·G(s); for a
        strictly proper G that is C e^{Aτ} B, τ = t − L.
        """
        times = np.asarray(t, dtype=float)
        ss = self.state_space()
        if ss.D != 0:
            raise ModelInputError(
                "process", self.describe(), "is biproper: its impulse has a Dirac"
            )
        y = np.zeros_like(times)
        tau = times - self.delay
        for k in np.nonzero(tau >= 0)[0]:
            E, _ = hold_integrals(ss.A, ss.B, float(tau[k]))
            y[k] = float(ss.C @ E @ ss.B)
        return y

    def unit_step(self, tau: ArrayLike) -> FloatArray:
        """Step response without the gain, τ in s (0 for τ ≤ L); see :mod:`.response`."""
        return response.unit_step(self, tau)

    def step_table(self, sample_time: float, n: int) -> FloatArray:
        """s(i·h)/K for i = 0…n−1, s(0) = 0; h in s."""
        return response.step_table(self, sample_time, n)

    def simulate(
        self, u: ArrayLike, sample_time: float, u_initial: float | None = None
    ) -> FloatArray:
        """y[k] − y(0⁻) for the held input u (u[k] over [t_k, t_k + h)), units of y."""
        return response.simulate(self, u, sample_time, u_initial)


def _real_time_constants(name: str, roots: tuple[complex, ...]) -> tuple[float, ...]:
    """−1/r for each root r, s, in the order given; a complex pair is an error."""
    real, pairs = split_roots(roots)
    if pairs:
        raise ModelInputError(name, list(roots), "has complex roots, no time constants")
    return tuple(-1.0 / r for r in real)


def as_process_model(model: ProcessModel | LagModel | ProcessConfig) -> ProcessModel:
    """A :class:`ProcessModel` from a model, a loop-file process, or any (1 + sT) description."""
    if isinstance(model, ProcessModel):
        return model
    if isinstance(model, ProcessConfig):
        return ProcessModel.from_config(model)
    try:
        return ProcessModel.from_time_constants(
            model.gain, model.delay, tuple(model.time_constants), tuple(model.zeros)
        )
    except AttributeError:
        raise ModelInputError(
            "model",
            model,
            "a ProcessModel, a ProcessConfig, or an object with gain, delay, "
            "time_constants and zeros",
        ) from None
