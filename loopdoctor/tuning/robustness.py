"""Robustness of a PID loop: maximum sensitivity Ms, Mt, gain and phase margins.

Ms = max_ω |1/(1 + L(iω))| is the inverse of the shortest distance from the
Nyquist curve of the loop transfer function L = C·G to −1 (Åström & Hägglund,
*PID Controllers: Theory, Design and Tuning*, 1995, §4.2).  It is evaluated

- continuously, with C(s) = K(1 + 1/(sTi) + sTd/(1 + sTd/N)), or
- for the sampled loop as operated at sample time h: L(z) = C(z)·H(z) on the
  unit circle z = e^{iωh}, 0 < ω ≤ π/h, with the exact ZOH process H and the
  real-time PID's C(z) (see :mod:`loopdoctor.tuning.sampled`).

A frequency grid (logarithmic, plus a linear one up to π/h for the sampled
loop) is evaluated once per process; the peak is then refined by a bounded
scalar search.  Stability: the eigenvalues of the closed-loop matrix (sampled
loop, exact) or the Nyquist criterion on the grid (continuous: the open loop is
stable, so the winding of 1 + L(iω) over 0 < ω < ∞ must be +π/2 with integral
action and 0 without).  An unstable loop has Ms = ∞.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from loopdoctor.control.params import PIDParameters
from loopdoctor.model import DiscreteModel, ProcessModel
from loopdoctor.tuning.errors import TuningInputError
from loopdoctor.tuning.sampled import (
    check_sample_time,
    closed_loop,
    discrete_controller_response,
)

__all__ = [
    "LoopAnalyzer",
    "Robustness",
    "continuous_controller_response",
    "maximum_sensitivity",
    "robustness",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True, slots=True)
class Robustness:
    """Robustness figures of one loop.

    Attributes
    ----------
    ms
        Maximum sensitivity max|S|, ∞ for an unstable loop.
    ms_frequency
        Frequency of the peak of |S|, rad/s.
    mt
        Maximum complementary sensitivity max|L/(1 + L)|.
    gain_margin
        Factor by which the loop gain may grow before instability (∞ if the phase
        never crosses −180° with |L| < 1).
    phase_margin
        Phase margin, degrees (smallest over the gain crossovers; 180 if none).
    stable
        Whether the closed loop is stable.
    sample_time
        h, s, for the sampled loop; 0 for the continuous one.
    """

    ms: float
    ms_frequency: float
    mt: float
    gain_margin: float
    phase_margin: float
    stable: bool
    sample_time: float


def continuous_controller_response(pid: PIDParameters, omega: ArrayLike) -> ComplexArray:
    """C(iω) = K(1 + 1/(iωTi) + iωTd/(1 + iωTd/N)) (feedback part, LOOPFILE.md)."""
    s = 1j * np.asarray(omega, dtype=float)
    c = pid.K + 0 * s
    if pid.Ti is not None:
        c = c + pid.K / (pid.Ti * s)
    if pid.Td > 0:
        c = c + pid.K * pid.Td * s / (1.0 + s * pid.Td / pid.N)
    return np.asarray(c, dtype=np.complex128)


class LoopAnalyzer:
    """Robustness of many controllers on one process (the process response is cached).

    Parameters
    ----------
    model
        The process.
    sample_time
        h, s: the loop as operated, sampled with the real-time PID; 0 for the
        continuous loop.
    points
        Number of grid points per decade of frequency (logarithmic part).
    """

    def __init__(self, model: ProcessModel, sample_time: float = 0.0, points: int = 150) -> None:
        self.model = model
        self.sample_time = h = check_sample_time(sample_time)
        tar = model.time_scale()
        lo = 1e-4 / tar
        if h > 0:
            hi = math.pi / h
            decades = max(1.0, math.log10(hi / lo))
            log_part = np.geomspace(lo, hi, int(points * decades))
            lin_part = np.linspace(hi / 1000, hi, 1000)
            self.sampled: DiscreteModel | None = model.discretise(h)
        else:
            fastest = max([abs(p) for p in model.poles] + [abs(z) for z in model.zeros] + [1 / tar])
            hi = 1e4 * max(1.0 / tar, fastest)
            decades = math.log10(hi / lo)
            log_part = np.geomspace(lo, hi, int(points * decades))
            lin_part = np.zeros(0)
            if model.delay > 0:  # keep the delay's rotation fine near crossover
                lin_part = np.linspace(0.05 / model.delay, 20 / model.delay, 1000)
            self.sampled = None
        self.omega: FloatArray = np.unique(np.concatenate([log_part, lin_part]))
        self.process_response: ComplexArray = self._process(self.omega)
        # controller basis on the grid: C = K (1 + i_term/Ti + d_term(Td, N))
        if self.sampled is not None:
            z = np.exp(1j * self.omega * h)
            self._z: ComplexArray = np.asarray(z, dtype=np.complex128)
            self._i_basis: ComplexArray = np.asarray(h / (z - 1.0), dtype=np.complex128)
        else:
            s_ = 1j * self.omega
            self._z = np.asarray(s_, dtype=np.complex128)
            self._i_basis = np.asarray(1.0 / s_, dtype=np.complex128)

    @property
    def integral_basis(self) -> ComplexArray:
        """The integral part of C/(K/Ti) on the grid: h/(z − 1), or 1/(iω)."""
        return self._i_basis

    def _unit_controller(self, pid: PIDParameters) -> ComplexArray:
        """C(·)/K on the grid."""
        c = np.ones_like(self._z)
        if pid.Ti is not None:
            c = c + self._i_basis / pid.Ti
        if pid.Td > 0:
            if self.sampled is not None:
                h = self.sample_time
                a = pid.Td / (pid.Td + pid.N * h)
                c = c + pid.Td * pid.N / (pid.Td + pid.N * h) * (self._z - 1.0) / (self._z - a)
            else:
                c = c + pid.Td * self._z / (1.0 + self._z * pid.Td / pid.N)
        return c

    # -------------------------------------------------------------- responses

    def _process(self, omega: FloatArray) -> ComplexArray:
        if self.sampled is not None:
            return self.sampled.frequency_response(omega)
        return self.model.frequency_response(omega)

    def _controller(self, pid: PIDParameters, omega: FloatArray) -> ComplexArray:
        if self.sampled is not None:
            return discrete_controller_response(pid, omega, self.sample_time)
        return continuous_controller_response(pid, omega)

    def loop_response(self, pid: PIDParameters, omega: ArrayLike | None = None) -> ComplexArray:
        """L(iω) (or L(e^{iωh})) on the grid or at given frequencies, rad/s."""
        if omega is None:
            return pid.K * self._unit_controller(pid) * self.process_response
        w = np.asarray(omega, dtype=float)
        return self._controller(pid, w) * self._process(w)

    # -------------------------------------------------------------- stability

    def is_stable(self, pid: PIDParameters, *, exact: bool = True) -> bool:
        """Whether the closed loop is stable.

        For the sampled loop with ``exact`` the eigenvalues of the closed-loop
        matrix decide; otherwise the Nyquist criterion on the grid.
        """
        if exact and self.sampled is not None:
            return closed_loop(self.sampled, pid).spectral_radius() < 1.0 - 1e-10
        return self._winding_stable(self.loop_response(pid), pid)

    def _winding_stable(self, loop: ComplexArray, pid: PIDParameters) -> bool:
        ret = 1.0 + loop
        if not np.all(np.isfinite(ret)):
            return False
        ang = np.unwrap(np.angle(ret))
        total = float(ang[-1] - ang[0])
        start = float(np.angle(ret[0]))
        if pid.Ti is not None:
            # as ω → 0+, 1 + L → −iσ∞ with σ = sign(K·G(0)); the closed loop is stable
            # iff the whole winding from there is +π/2 (the indentation adds −π, the
            # negative frequencies mirror the positive ones)
            sigma = 1.0 if pid.K * self.model.gain > 0 else -1.0
            return abs(start + sigma * math.pi / 2 + total - math.pi / 2) < math.pi / 4
        return abs(start) < math.pi / 4 and abs(total) < math.pi / 4

    # -------------------------------------------------------------- sensitivity

    def sensitivity_peak(self, pid: PIDParameters, *, refine: bool = True) -> tuple[float, float]:
        """(Ms, ω at the peak); Ms = ∞ for an unstable loop (grid Nyquist test)."""
        loop = self.loop_response(pid)
        if not self._winding_stable(loop, pid):
            return math.inf, math.nan
        mag = np.abs(1.0 + loop)
        i = int(np.argmin(mag))
        if mag[i] <= 0:
            return math.inf, float(self.omega[i])
        if not refine:
            return _parabolic_peak(self.omega, 1.0 / mag, i)
        return self._refine(pid, i, lambda L: np.abs(1.0 + L), 1.0 / float(mag[i]))

    def _refine(
        self,
        pid: PIDParameters,
        i: int,
        dist: object,
        grid_peak: float,
    ) -> tuple[float, float]:
        assert callable(dist)
        w = self.omega
        lo = float(w[max(i - 1, 0)])
        hi = float(w[min(i + 1, w.size - 1)])
        if self.sampled is not None:
            hi = min(hi, math.pi / self.sample_time)
        if hi <= lo:
            return grid_peak, float(w[i])

        def f(x: float) -> float:
            return float(dist(self.loop_response(pid, np.array([x])))[0])

        res = optimize.minimize_scalar(
            f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10 * hi}
        )
        d = float(res.fun)
        if d <= 0:
            return math.inf, float(res.x)
        peak = 1.0 / d
        if peak < grid_peak:
            return grid_peak, float(w[i])
        return peak, float(res.x)

    def maximum_sensitivity(self, pid: PIDParameters, *, refine: bool = True) -> float:
        """Ms of the loop (∞ when unstable)."""
        ms, _ = self.sensitivity_peak(pid, refine=refine)
        if refine and math.isfinite(ms) and not self.is_stable(pid):
            return math.inf
        return ms

    def max_gain(
        self, pid: PIDParameters, ms: float, *, refine: bool = True, for_lower_gains: bool = False
    ) -> float:
        """The largest stabilising |K| with Ms ≤ ms, the Ti, Td, N of ``pid`` kept.

        With Q = L/K, |1 + K·Q(ω)| ≥ 1/ms is a quadratic inequality in K at each ω:
        it fails between the roots K1,2(ω) = (−Re Q ∓ √((Re Q)² − |Q|²(1 − 1/ms²)))/|Q|².
        The closed loop, stable for small K (integral action of the right sign),
        can only lose stability at Kc = 1/|Q(ω180)|, where Q is real and negative
        (1 + Kc·Q = 0); Kc lies inside a violation interval.  The answer is the
        left end of the union of the violation intervals that contains Kc (or of
        the last one, without Kc): every K below Kc is stable, and this is the
        largest such K meeting the bound — above a low-gain hump of |S| that
        slow integral action can cause, where the first violation would be far
        too cautious.  With ``for_lower_gains`` the bound must hold for every
        smaller gain too (the loop stays within it if the process gain drops):
        then the first violation, min K1(ω), is the answer.  With ``refine`` the
        end point is refined between grid points.  Returns a magnitude; ∞ when
        no gain reaches ``ms``.
        """
        if not ms > 1:
            raise TuningInputError("ms", ms, "the target maximum sensitivity must be > 1")
        sign = 1.0 if self.model.gain > 0 else -1.0
        unit = pid.with_changes(K=sign)
        q = sign * self._unit_controller(pid) * self.process_response
        r = 1.0 / ms
        k1, k2 = _violation(q, r)
        ok = np.isfinite(k1)
        if not np.any(ok):
            return math.inf
        kc = _critical_gain(q, self.sampled is not None)
        idx = np.nonzero(ok)[0]
        order = idx[np.argsort(k1[idx])]
        # merge the intervals (k1, k2) in order of their left ends
        starts: list[int] = []  # grid index whose k1 starts each merged interval
        right = -math.inf
        ends: list[float] = []
        for j in order:
            if k1[j] > right * (1 + 1e-9):
                starts.append(int(j))
                ends.append(float(k2[j]))
                right = float(k2[j])
            else:
                right = max(right, float(k2[j]))
                ends[-1] = right
        chosen = len(starts) - 1
        if for_lower_gains:
            chosen = 0
        elif math.isfinite(kc):
            below = [n for n, j in enumerate(starts) if k1[j] <= kc]
            chosen = below[-1] if below else 0
        elif math.isfinite(ends[-1]):
            return math.inf  # beyond the last interval every gain meets the bound
        i = starts[chosen]
        members = [int(j) for j in order if ends[chosen] >= k1[j] >= k1[i]]
        w = self.omega

        def f(x: float) -> float:
            qx = self.loop_response(unit, np.array([x]))
            return float(_violation(qx, r)[0][0])

        best = float(k1[i])
        if refine:
            for j in sorted(members, key=lambda m: float(k1[m]))[:3]:
                lo, hi = float(w[max(j - 1, 0)]), float(w[min(j + 1, w.size - 1)])
                if hi > lo:
                    res = optimize.minimize_scalar(
                        f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-9 * hi}
                    )
                    if math.isfinite(float(res.fun)):
                        best = min(best, float(res.fun))
        return best

    def _crossing(self, pid: PIDParameters, f: object, k: int) -> complex:
        """L at the root of f(L(ω)) between grid points k and k + 1 (Brent's method)."""
        assert callable(f)
        w = self.omega

        def g(x: float) -> float:
            return float(f(self.loop_response(pid, np.array([x]))[0]))

        x = optimize.brentq(g, float(w[k]), float(w[k + 1]), xtol=1e-14 * float(w[k + 1]))
        return complex(self.loop_response(pid, np.array([x]))[0])

    def _gain_margin(self, pid: PIDParameters, loop: ComplexArray) -> float:
        im = loop.imag
        best = math.inf
        for k in np.nonzero((im[:-1] > 0) != (im[1:] > 0))[0]:
            if not (loop[k].real < 0 or loop[k + 1].real < 0):
                continue
            z = self._crossing(pid, lambda L: L.imag, int(k))
            if -1.0 < z.real < 0.0:
                best = min(best, -1.0 / z.real)
        return best

    def _phase_margin(self, pid: PIDParameters, loop: ComplexArray) -> float:
        mag = np.abs(loop)
        best = 180.0
        for k in np.nonzero((mag[:-1] > 1) != (mag[1:] > 1))[0]:
            z = self._crossing(pid, lambda L: abs(L) - 1.0, int(k))
            best = min(best, 180.0 - abs(math.degrees(math.atan2(z.imag, z.real))))
        return best

    def robustness(self, pid: PIDParameters) -> Robustness:
        """Ms, Mt, gain and phase margins and stability of the loop."""
        stable = self.is_stable(pid)
        loop = self.loop_response(pid)
        if not stable:
            return Robustness(math.inf, math.nan, math.inf, 1.0, 0.0, False, self.sample_time)
        ms, w_ms = self.sensitivity_peak(pid)
        if not math.isfinite(ms):  # grid Nyquist test disagrees with the exact one
            ms, w_ms = 1.0 / float(np.min(np.abs(1.0 + loop))), math.nan
        comp = np.abs(loop / (1.0 + loop))
        j = int(np.argmax(comp))
        mt, _ = self._refine(
            pid, j, lambda L: np.abs(1.0 + L) / np.maximum(np.abs(L), 1e-300), float(comp[j])
        )
        return Robustness(
            ms=ms,
            ms_frequency=w_ms,
            mt=mt,
            gain_margin=self._gain_margin(pid, loop),
            phase_margin=self._phase_margin(pid, loop),
            stable=True,
            sample_time=self.sample_time,
        )


def _violation(q: ComplexArray, r: float) -> tuple[FloatArray, FloatArray]:
    """(K1, K2) with |1 + K q| < r exactly for K1 < K < K2 at each frequency (∞, ∞ if never)."""
    re = q.real
    q2 = np.abs(q) ** 2
    disc = re * re - q2 * (1.0 - r * r)
    ok = (re < 0) & (disc >= 0) & (q2 > 0)
    k1 = np.full(q.shape, math.inf)
    k2 = np.full(q.shape, math.inf)
    root = np.sqrt(np.where(ok, disc, 0.0))
    k1[ok] = (-re[ok] - root[ok]) / q2[ok]
    k2[ok] = (-re[ok] + root[ok]) / q2[ok]
    return k1, k2


def _critical_gain(q: ComplexArray, sampled: bool) -> float:
    """The smallest K > 0 with 1 + K q(ω) = 0 (q real negative), by interpolation; ∞ if none."""
    im = q.imag
    best = math.inf
    for k in np.nonzero((im[:-1] > 0) != (im[1:] > 0))[0]:
        t = im[k] / (im[k] - im[k + 1])
        re = q[k].real + t * (q[k + 1].real - q[k].real)
        if re < 0:
            best = min(best, -1.0 / re)
    if sampled and q[-1].real < 0:  # z = −1 is real
        best = min(best, 1.0 / abs(q[-1]))
    return best


def _parabolic_peak(w: FloatArray, s: FloatArray, i: int) -> tuple[float, float]:
    """Peak of s around grid index i by a parabola in log ω."""
    if i == 0 or i == s.size - 1:
        return float(s[i]), float(w[i])
    x0, x1, x2 = np.log(w[i - 1 : i + 2])
    y0, y1, y2 = s[i - 1 : i + 2]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    if a >= 0:
        return float(y1), float(w[i])
    xv = -b / (2 * a)
    c = y1 - a * x1 * x1 - b * x1
    return float(max(y1, a * xv * xv + b * xv + c)), float(math.exp(xv))


def robustness(model: ProcessModel, pid: PIDParameters, sample_time: float = 0.0) -> Robustness:
    """Ms, Mt, margins of a PID on a process, continuous (h = 0) or sampled at h, s.

    Examples
    --------
    >>> from loopdoctor.control.params import PIDParameters
    >>> from loopdoctor.model import ProcessModel
    >>> g = ProcessModel.fopdt(1.0, 1.0, 1.0)
    >>> r = robustness(g, PIDParameters(K=0.5, Ti=1.0))
    >>> r.stable, round(r.ms, 2)
    (True, 1.59)
    """
    return LoopAnalyzer(model, sample_time).robustness(pid)


def maximum_sensitivity(model: ProcessModel, pid: PIDParameters, sample_time: float = 0.0) -> float:
    """Ms of a PID on a process, continuous (h = 0) or sampled at h, s; ∞ if unstable."""
    return LoopAnalyzer(model, sample_time).maximum_sensitivity(pid)
