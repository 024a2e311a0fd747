"""The loop as really operated: ZOH-sampled process with fractional delay and the discrete PID.

Process: the exact zero-order-hold discretisation of the process model,
:meth:`loopdoctor.model.ProcessModel.discretise` (a
:class:`~loopdoctor.model.DiscreteModel`; Åström & Wittenmark,
*Computer-Controlled Systems*, 3rd ed., §2.3): with L = m·h + ε, 0 ≤ ε < h,

    x(k+1) = Φ x(k) + Γ0 w(k−m) + Γ1 w(k−m−1),   y(k) = C x(k) + D w(k−j),

with j = m + 1 when ε > 0 and j = m otherwise.

Controller (the real-time PID of the project, written here as it runs)::

    P(k) = K (b r(k) − y(k))
    D(k) = a D(k−1) − K Td N/(Td + N h) (y(k) − y(k−1)),   a = Td/(Td + N h)
    v(k) = P + I + D,   u(k) = sat(v(k))
    I(k+1) = I(k) + K h/Ti (r(k) − y(k)) + (h/Tt)(u(k) − v(k))

Without saturation its feedback part is the pulse transfer function

    C(z) = K + K h/(Ti (z − 1)) + K Td N/(Td + N h) · (z − 1)/(z − a),

and the loop transfer function L(z) = C(z) H(z) on the unit circle gives the
sampled-data sensitivity exactly (at the sampling instants).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loopdoctor.control.params import PIDParameters
from loopdoctor.model import DiscreteModel, ProcessModel
from loopdoctor.tuning.errors import TuningInputError

__all__ = [
    "ClosedLoop",
    "LoadResponse",
    "closed_loop",
    "discrete_controller_response",
    "load_iae",
    "load_response",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def check_sample_time(sample_time: float) -> float:
    """The sample time as a float, or a clear error; 0 means continuous time."""
    h = float(sample_time)
    if not (math.isfinite(h) and h >= 0):
        raise TuningInputError("sample_time", sample_time, "must be a finite number >= 0 s")
    return h


def discrete_controller_response(
    pid: PIDParameters, omega: ArrayLike, sample_time: float
) -> ComplexArray:
    """C(e^{iωh}) of the real-time PID's feedback part (module docstring), % per unit."""
    w = np.asarray(omega, dtype=float)
    h = sample_time
    z = np.exp(1j * w * h)
    c = pid.K + 0j * z
    if pid.Ti is not None:
        c = c + pid.K * h / (pid.Ti * (z - 1.0))
    if pid.Td > 0:
        a = pid.Td / (pid.Td + pid.N * h)
        c = c + pid.K * pid.Td * pid.N / (pid.Td + pid.N * h) * (z - 1.0) / (z - a)
    return np.asarray(c, dtype=np.complex128)


@dataclass(frozen=True, slots=True, eq=False)
class ClosedLoop:
    """s(k+1) = A s(k) + Br r(k) + Bl l(k);  y(k) = Cy s(k);  u(k) = Cu s(k) + Dur r(k).

    l is a load added to the process input (w = u + l), in %.
    """

    A: FloatArray
    Br: FloatArray
    Bl: FloatArray
    Cy: FloatArray
    Cu: FloatArray
    Dur: float

    def spectral_radius(self) -> float:
        """max |eigenvalue| of A; the loop is stable when < 1."""
        if self.A.size == 0:
            return 0.0
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))


def closed_loop(process: DiscreteModel, pid: PIDParameters) -> ClosedLoop:
    """The linear closed loop of the sampled process and the real-time PID (no saturation).

    State: process x (n), input history w(k−1) … w(k−m−1), I(k), D(k−1), y(k−1).
    """
    n = process.order
    m = process.delay_samples
    q = m + 1
    h = process.sample_time
    dim = n + q + 3
    iI, iD, iy = n + q, n + q + 1, n + q + 2
    buf = n  # index of w(k−1)

    Cy = np.zeros(dim)
    Cy[:n] = process.C
    if process.D != 0:
        Cy[buf + process.feedthrough_lag - 1] += process.D

    K = pid.K
    a = pid.Td / (pid.Td + pid.N * h) if pid.Td > 0 else 0.0
    c = K * pid.Td * pid.N / (pid.Td + pid.N * h) if pid.Td > 0 else 0.0
    ki_h = K * h / pid.Ti if pid.Ti is not None else 0.0

    # u(k) = −(K + c) y(k) + I(k) + a D(k−1) + c y(k−1) + K b r(k)
    Cu = -(K + c) * Cy
    Cu[iI] += 1.0
    Cu[iD] += a
    Cu[iy] += c
    Dur = K * pid.b

    A = np.zeros((dim, dim))
    Br = np.zeros(dim)
    Bl = np.zeros(dim)
    # process: x(k+1) = Φ x + Γ0 w(k−m) + Γ1 w(k−m−1)
    A[:n, :n] = process.Phi
    if m == 0:  # w(k) = u(k) + l(k)
        A[:n, :] += np.outer(process.Gamma0, Cu)
        Br[:n] += process.Gamma0 * Dur
        Bl[:n] += process.Gamma0
    else:
        A[:n, buf + m - 1] += process.Gamma0
    A[:n, buf + m] += process.Gamma1
    # input history shifts: w(k) enters first
    A[buf, :] = Cu
    Br[buf] = Dur
    Bl[buf] = 1.0
    for i in range(1, q):
        A[buf + i, buf + i - 1] = 1.0
    # integral state
    if pid.Ti is not None:
        A[iI, :] = -ki_h * Cy
        A[iI, iI] += 1.0
        Br[iI] = ki_h
    # derivative state D(k) = a D(k−1) − c (y(k) − y(k−1))
    A[iD, :] = -c * Cy
    A[iD, iD] += a
    A[iD, iy] += c
    # y(k−1) ← y(k)
    A[iy, :] = Cy
    return ClosedLoop(A=A, Br=Br, Bl=Bl, Cy=Cy, Cu=Cu, Dur=Dur)


@dataclass(frozen=True, slots=True, eq=False)
class LoadResponse:
    """Response of the sampled loop to a unit load step at the process input.

    Attributes
    ----------
    t
        Sample instants k·h, s.
    y
        Process output deviation, units of y per % of load.
    u
        Control signal, %.
    iae
        h·Σ|y(k)|, units·s per %.
    converged
        Whether the response settled within the horizon.
    """

    t: FloatArray
    y: FloatArray
    u: FloatArray
    iae: float
    converged: bool


_BLOCK = 128


def _simulate_step(loop: ClosedLoop, n_min: int, n_max: int, tol: float) -> tuple[FloatArray, bool]:
    """y(k) for l(k) = 1, r = 0 from rest, by blocks of powers of the augmented matrix."""
    dim = loop.A.shape[0]
    Ah = np.zeros((dim + 1, dim + 1))
    Ah[:dim, :dim] = loop.A
    Ah[:dim, dim] = loop.Bl
    Ah[dim, dim] = 1.0
    # observability block obs[i] = Ĉ Â^i, i < _BLOCK, by doubling
    obs = np.zeros((1, dim + 1))
    obs[0, :dim] = loop.Cy
    P = Ah
    while obs.shape[0] < _BLOCK:
        obs = np.vstack([obs, obs @ P])
        P = P @ P
    # P is now Â^_BLOCK
    s = np.zeros(dim + 1)
    s[dim] = 1.0
    chunks: list[FloatArray] = []
    peak = 0.0
    total = 0
    converged = False
    while total < n_max:
        yb = obs @ s
        chunks.append(yb)
        total += _BLOCK
        peak = max(peak, float(np.max(np.abs(yb))))
        if not np.all(np.isfinite(yb)) or peak > 1e12:
            break
        if total >= n_min and float(np.max(np.abs(yb))) <= tol * peak:
            converged = True
            break
        s = P @ s
    return np.concatenate(chunks), converged


def load_response(
    model: ProcessModel | DiscreteModel,
    pid: PIDParameters,
    sample_time: float | None = None,
    *,
    duration: float | None = None,
    tol: float = 1e-5,
) -> LoadResponse:
    """Simulate the sampled loop's response to a unit load step at the process input.

    Parameters
    ----------
    model
        The process (continuous, discretised at ``sample_time``) or an already
        sampled one.
    pid
        The controller (its sign must match the process gain's for a stable loop).
    sample_time
        h, s (needed with a continuous model).
    duration
        Simulated time, s; by default until |y| has fallen below ``tol`` times its
        peak (at least 10 process time scales, at most 2000).
    tol
        Settling criterion for the default duration.
    """
    sp = _sampled(model, sample_time)
    h = sp.sample_time
    loop = closed_loop(sp, pid)
    tar = sp.model.time_scale() + (pid.Ti or 0.0)
    if duration is not None:
        n = max(1, math.ceil(duration / h))
        y, conv = _simulate_step(loop, n, n, 0.0)
        y = y[:n]
        conv = True
    else:
        n_min = max(_BLOCK, math.ceil(10 * tar / h))
        n_max = max(n_min, math.ceil(2000 * tar / h))
        y, conv = _simulate_step(loop, n_min, n_max, tol)
    t = np.arange(y.size, dtype=float) * h
    # u(k) = Cu s(k): recover from y through the loop is awkward; simulate u alongside
    u = _control_signal(loop, y.size)
    return LoadResponse(t=t, y=y, u=u, iae=float(h * np.sum(np.abs(y))), converged=conv)


def _control_signal(loop: ClosedLoop, n: int) -> FloatArray:
    swapped = ClosedLoop(loop.A, loop.Br, loop.Bl, loop.Cu, loop.Cy, loop.Dur)
    u, _ = _simulate_step(swapped, n, n, 0.0)
    return u[:n]


def load_iae(
    model: ProcessModel | DiscreteModel,
    pid: PIDParameters,
    sample_time: float | None = None,
) -> float:
    """IAE = h·Σ|y(k)| of the sampled loop after a unit load step at the process input.

    Units of y · s per % of load; ``inf`` when the loop is unstable or does not
    settle (no integral action, or a very slow mode).
    """
    sp = _sampled(model, sample_time)
    if pid.Ti is None:
        return math.inf
    loop = closed_loop(sp, pid)
    tar = sp.model.time_scale() + pid.Ti
    h = sp.sample_time
    n_min = max(_BLOCK, math.ceil(10 * tar / h))
    y, conv = _simulate_step(loop, n_min, max(n_min, math.ceil(2000 * tar / h)), 1e-5)
    if not conv:
        return math.inf
    return float(h * np.sum(np.abs(y)))


def _sampled(model: ProcessModel | DiscreteModel, sample_time: float | None) -> DiscreteModel:
    """The discretised process: ``model`` itself, or its ZOH discretisation at h > 0 s."""
    if isinstance(model, DiscreteModel):
        return model
    if sample_time is None:
        raise TuningInputError("sample_time", None, "needed with a continuous model, > 0 s")
    h = check_sample_time(sample_time)
    if h == 0:
        raise TuningInputError("sample_time", sample_time, "must be > 0 s to sample")
    return model.discretise(h)
