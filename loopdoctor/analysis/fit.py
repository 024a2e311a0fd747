"""Low-order models with delay fitted to recorded experiments (output error).

The model is simulated with the recorded input (exactly, for a held input; see
:mod:`loopdoctor.model.response`) and its parameters chosen by least squares on y
over all experiments together: one gain and dynamics, one stationary level per
experiment.  The gain and the levels enter linearly and are eliminated at each
evaluation (variable projection, Golub & Pereyra, SIAM J. Numer. Anal. 10 (1973)
413–432); the dead time and time constants are searched with a coarse grid and
refined by a bounded trust-region least-squares solver.

Structures: ``"fopdt"`` K·e^{−sL}/(1 + sT); ``"sopdt"`` K·e^{−sL}/((1 + sT1)(1 + sT2));
``"sopdt_zero"`` K·(1 + sZ)·e^{−sL}/((1 + sT1)(1 + sT2)) (Z < 0: inverse response).

Parameter uncertainties come from the Jacobian, with the residual variance
inflated for coloured residuals by (1 + φ)/(1 − φ), φ their lag-one correlation
(Box & Jenkins, §2.1.5); they do not include the error of the model structure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from loopdoctor.analysis._validate import AnalysisInputError, as_series, check_time
from loopdoctor.loopfile import ProcessConfig
from loopdoctor.model import ProcessModel, convolve_causal

__all__ = ["STRUCTURES", "Experiment", "ModelFit", "fit_model"]

FloatArray = NDArray[np.float64]
Structure = Literal["fopdt", "sopdt", "sopdt_zero"]
STRUCTURES: tuple[str, ...] = ("fopdt", "sopdt", "sopdt_zero")


@dataclass(frozen=True, slots=True)
class Experiment:
    """One recorded open-loop experiment, stationary at its start.

    Attributes
    ----------
    t
        Sample times, s, evenly spaced by the sample time.
    y
        Process variable, units of y (y[k] measured before u[k] was applied).
    u
        The model's input: the control signal, or a valve position computed
        from it, %.
    u_initial
        The input at which the process was stationary before t[0] (default u[0]).
    """

    t: FloatArray
    y: FloatArray
    u: FloatArray
    u_initial: float | None = None

    @staticmethod
    def of(
        t: Sequence[float] | NDArray[Any],
        y: Sequence[float] | NDArray[Any],
        u: Sequence[float] | NDArray[Any],
        u_initial: float | None = None,
    ) -> Experiment:
        """An experiment with checked arrays."""
        ta = as_series("t", t, min_length=3)
        return Experiment(
            ta,
            as_series("y", y, length=ta.size),
            as_series("u", u, length=ta.size),
            u_initial,
        )

    @property
    def sample_time(self) -> float:
        """h, s."""
        return float(self.t[1] - self.t[0])

    @property
    def start_input(self) -> float:
        """The stationary input before the first sample, %."""
        return float(self.u[0]) if self.u_initial is None else float(self.u_initial)


@dataclass(frozen=True, slots=True)
class ModelFit:
    """A model fitted to recorded experiments.

    Attributes
    ----------
    structure
        ``"fopdt"``, ``"sopdt"`` or ``"sopdt_zero"``.
    gain
        Static gain K, units of y per %.
    delay
        Dead time L, s.
    time_constants
        Lags (largest first), s.
    zeros
        Numerator time constants, s.
    residual_rms
        RMS of y − model over all samples, units of y.
    bias
        y at input 0 in steady state, from the first experiment (y = bias + K·u).
    levels
        The fitted stationary y at the start of each experiment.
    gain_uncertainty, delay_uncertainty
        One standard error, from the noise (not the structure).
    time_constant_uncertainties
        One standard error of each time constant, s.
    samples
        Number of samples fitted.
    """

    structure: str
    gain: float
    delay: float
    time_constants: tuple[float, ...]
    zeros: tuple[float, ...]
    residual_rms: float
    bias: float
    levels: tuple[float, ...]
    gain_uncertainty: float
    delay_uncertainty: float
    time_constant_uncertainties: tuple[float, ...]
    samples: int

    def model(self) -> ProcessModel:
        """The fitted dynamics as a :class:`~loopdoctor.model.ProcessModel`."""
        return ProcessModel.from_time_constants(
            self.gain, self.delay, self.time_constants, self.zeros
        )

    def time_scale(self) -> float:
        """Average residence time L + ΣT − ΣZ, s."""
        return self.delay + sum(self.time_constants) - sum(self.zeros)

    def process_config(self) -> ProcessConfig:
        """The model as the loop file's ``[plant.process]`` (for the tuning's model class)."""
        zeros = tuple(z for z in self.zeros if z != 0.0)
        return ProcessConfig(
            gain=self.gain,
            delay=self.delay,
            time_constants=self.time_constants,
            zeros=zeros,
            bias=self.bias,
        )


# ----------------------------------------------------------------------------- core


class _Problem:
    """The variable-projection residual for a set of experiments."""

    def __init__(self, experiments: Sequence[Experiment], structure: str) -> None:
        self.exps = list(experiments)
        self.structure = structure
        self.y = np.concatenate([e.y for e in self.exps])
        self.n = self.y.size
        self.du = [np.diff(e.u, prepend=e.start_input) for e in self.exps]
        self.h = [e.sample_time for e in self.exps]
        self.span = max(e.t[-1] - e.t[0] + e.sample_time for e in self.exps)
        self.hmin = min(self.h)
        # level indicator columns
        cols = []
        for i, e in enumerate(self.exps):
            c = np.zeros(self.n)
            start = sum(x.y.size for x in self.exps[:i])
            c[start : start + e.y.size] = 1.0
            cols.append(c)
        self.levels = np.column_stack(cols)
        self.evaluations = 0

    def lags(self, theta: FloatArray) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The time constants of the poles and of the zeros for theta, s."""
        if self.structure == "fopdt":
            return (math.exp(theta[1]),), ()
        tcs = (math.exp(theta[1]), math.exp(theta[2]))
        if self.structure == "sopdt":
            return tcs, ()
        return tcs, (float(theta[3]),)

    def model(self, theta: FloatArray) -> ProcessModel:
        tcs, zeros = self.lags(theta)
        return ProcessModel.from_time_constants(1.0, float(theta[0]), tcs, zeros)

    def regressor(self, theta: FloatArray) -> FloatArray:
        self.evaluations += 1
        m = self.model(theta)
        parts = []
        for du, h in zip(self.du, self.h, strict=True):
            parts.append(convolve_causal(du, m.step_table(h, du.size)))
        return np.concatenate(parts)

    def solve(self, theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(beta = [K, levels...], residual, design matrix) for theta."""
        phi = self.regressor(theta)
        A = np.column_stack([phi, self.levels])
        beta, *_ = np.linalg.lstsq(A, self.y, rcond=None)
        return beta, self.y - A @ beta, A

    def residual(self, theta: FloatArray) -> FloatArray:
        return self.solve(theta)[1]

    def bounds(self) -> tuple[list[float], list[float]]:
        lo_t, hi_t = math.log(self.hmin / 50.0), math.log(20.0 * self.span)
        lo = [0.0, lo_t]
        hi = [0.9 * self.span, hi_t]
        if self.structure != "fopdt":
            lo.append(lo_t)
            hi.append(hi_t)
        if self.structure == "sopdt_zero":
            lo.append(-2.0 * self.span)
            hi.append(2.0 * self.span)
        return lo, hi


def _rss(p: _Problem, theta: FloatArray) -> float:
    r = p.residual(theta)
    return float(np.dot(r, r))


def _refine(p: _Problem, theta0: FloatArray) -> FloatArray:
    lo, hi = p.bounds()
    x0 = np.clip(theta0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    scale = np.ones_like(x0)
    scale[0] = max(p.span / 20.0, p.hmin)
    if p.structure == "sopdt_zero":
        scale[3] = max(p.span / 20.0, p.hmin)
    res = optimize.least_squares(
        p.residual,
        x0,
        bounds=(lo, hi),
        x_scale=scale,
        diff_step=1e-4,
        xtol=1e-10,
        ftol=1e-12,
        max_nfev=400,
    )
    return np.asarray(res.x, dtype=float)


def _grid_start(p: _Problem, hint: ProcessModel | None) -> FloatArray:
    """A FOPDT starting point: the best of a coarse grid (and the hint)."""
    best: tuple[float, FloatArray] | None = None
    candidates: list[FloatArray] = []
    if hint is not None:
        T = max(sum((-1.0 / q).real for q in hint.poles), p.hmin)
        candidates.append(np.array([hint.delay, math.log(T)]))
    scale = p.span
    for T in np.geomspace(max(p.hmin / 2, scale / 2000), scale / 2, 9):
        for L in np.linspace(0.0, scale / 3, 9):
            candidates.append(np.array([L, math.log(T)]))
    for c in candidates:
        v = _rss(p, c)
        if best is None or v < best[0]:
            best = (v, c)
    assert best is not None
    return best[1]


def _lag1(x: FloatArray) -> float:
    den = float(np.dot(x, x))
    if den <= 0 or x.size < 3:
        return 0.0
    return min(max(float(np.dot(x[1:], x[:-1])) / den, 0.0), 0.999)


def _result(p: _Problem, theta: FloatArray, noise_std: float | None) -> ModelFit:
    beta, r, A = p.solve(theta)
    K = float(beta[0])
    if K == 0.0 or not math.isfinite(K):
        raise AnalysisInputError("experiments", None, "the input does not move y: no model")
    # full Jacobian of the model output: theta by finite differences (gain applied)
    k = theta.size
    J = np.empty((p.n, k + A.shape[1]))
    base = A @ beta
    for i in range(k):
        step = 1e-5 * max(abs(theta[i]), 1.0) if i != 0 else 1e-4 * max(p.hmin, theta[0])
        th = theta.copy()
        th[i] += step
        J[:, i] = (p.regressor(th) * K + A[:, 1:] @ beta[1:] - base) / step
    J[:, k:] = A
    dof = max(p.n - J.shape[1], 1)
    s2 = float(np.dot(r, r)) / dof
    if noise_std is not None:
        s2 = max(s2, noise_std**2)
    phi = _lag1(r)
    s2 *= (1 + phi) / (1 - phi)
    try:
        cov = np.linalg.pinv(J.T @ J) * s2
    except np.linalg.LinAlgError:  # pragma: no cover - pinv does not raise in practice
        cov = np.full((J.shape[1], J.shape[1]), np.inf)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    tcs, zeros = p.lags(theta)
    tc_unc = tuple(float(T * sd[1 + i]) for i, T in enumerate(tcs))
    order = sorted(range(len(tcs)), key=lambda i: -tcs[i])
    levels = tuple(float(v) for v in beta[1:])
    first = p.exps[0]
    return ModelFit(
        structure=p.structure,
        gain=K,
        delay=float(theta[0]),
        time_constants=tuple(tcs[i] for i in order),
        zeros=zeros,
        residual_rms=math.sqrt(float(np.dot(r, r)) / p.n),
        bias=levels[0] - K * first.start_input,
        levels=levels,
        gain_uncertainty=float(sd[k]),
        delay_uncertainty=float(sd[0]),
        time_constant_uncertainties=tuple(tc_unc[i] for i in order),
        samples=p.n,
    )


def fit_model(
    experiments: Sequence[Experiment],
    structure: str = "fopdt",
    *,
    initial: ProcessModel | None = None,
    noise_std: float | None = None,
) -> ModelFit:
    """Fit a low-order model with delay to all the recorded open-loop experiments.

    Parameters
    ----------
    experiments
        Each stationary at its start (see :class:`Experiment`); steps and ramps.
    structure
        ``"fopdt"``, ``"sopdt"`` or ``"sopdt_zero"``.
    initial
        A rough model to start from (e.g. the operator's estimates), optional.
    noise_std
        The measurement noise std; the uncertainties use at least this level.

    Returns
    -------
    ModelFit

    Examples
    --------
    >>> t = np.arange(300.0)
    >>> u = np.where(t < 20, 0.0, 1.0)
    >>> y = 2.0 + ProcessModel.fopdt(1.5, 7.0, 12.0).simulate(u, 1.0)
    >>> fit = fit_model([Experiment.of(t, y, u)])
    >>> round(fit.gain, 3), round(fit.delay, 2), round(fit.time_constants[0], 2)
    (1.5, 7.0, 12.0)
    """
    if structure not in STRUCTURES:
        raise AnalysisInputError("structure", structure, f"must be one of {STRUCTURES}")
    if not experiments:
        raise AnalysisInputError("experiments", experiments, "needs at least one experiment")
    for i, e in enumerate(experiments):
        check_time(e.t, e.sample_time)
        if e.y.size != e.t.size or e.u.size != e.t.size:
            raise AnalysisInputError(f"experiments[{i}]", None, "t, y and u must have equal length")
    if all(np.ptp(np.r_[e.u, e.start_input]) == 0 for e in experiments):
        raise AnalysisInputError("experiments", None, "the input never changes: nothing to fit")
    p = _Problem(experiments, "fopdt")
    theta = _refine(p, _grid_start(p, initial))
    if structure == "fopdt":
        return _result(p, theta, noise_std)
    L, T = float(theta[0]), math.exp(theta[1])
    p2 = _Problem(experiments, structure)
    starts: list[FloatArray] = []
    for a in (0.15, 0.4, 0.8):
        T2 = a * T
        L2 = max(L - 0.5 * T2, 0.0)
        T1 = max(T - 0.5 * T2, p.hmin)
        start = [L2, math.log(T1), math.log(T2)]
        if structure == "sopdt_zero":
            start.append(0.0)
        starts.append(np.array(start))
    scored = sorted(starts, key=lambda x: _rss(p2, x))
    best: tuple[float, FloatArray] | None = None
    for x0 in scored[:2]:
        th = _refine(p2, x0)
        v = _rss(p2, th)
        if best is None or v < best[0]:
            best = (v, th)
    assert best is not None
    return _result(p2, best[1], noise_std)
