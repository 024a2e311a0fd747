"""The one simulator: a loop's plant (and, for batch runs, its PID) advanced in arrays.

Everything a simulated plant is made of lives in three float arrays, laid out by
the index constants below, and is advanced by compiled functions (numba,
``cache=True``: compiled once per machine, then loaded from the cache):

- ``P`` (parameters, fixed for a run): the exact zero-order-hold matrices Φ, Γ0,
  Γ1, C and D of :mod:`loopdoctor.plant.process`, the bias, the integrating
  process's balance, the noise filter, the quantisation, the random walk's
  step, the spike size;
- ``S`` (state: what changes, and what events change): the sample index, the
  valve (model, play, stiction, travel, characteristic, rate limit and its
  friction state), the noise, the load (step, sine, random walk), the gain
  event, the sensor fault, the process state x and the delay line;
- ``D`` (2 × n): the normal deviates of the noise (row 0) and of the random
  walk (row 1), drawn by the caller.

For a batch run a fourth array ``C`` holds the PID of :mod:`loopdoctor.control.pid`
as :class:`~loopdoctor.control.realtime.RealTimeController` drives it.

One sample (LOOPFILE.md; t = k·h; x is the process state, x_v the valve position)::

    y(k)    = q(bias + C x(k) + D w_d(k) + n(k))      q: quantisation; then a sensor fault
    u(k)    = the command (given, or the PID)
    x_f     = friction(u(k))                          linear / backlash / Choudhury stiction
    x_v     = x_v + clip(x_f − x_v, ±R h)             the actuator's rate limit R (0: none)
    w(k)    = f(x_v) + load + sine + walk             f: the inherent characteristic
    w(k)    = w_e + g·(w(k) − w_e)                    after gain events
    x(k+1)  = Φ x(k) + Γ0 w(k−m) + Γ1 w(k−m−1)       w minus the balance, integrating
    n(k+1)  = a n(k) + b v(k),  walk += σ_w √h v'(k)

Units: u, x_v, x_f, w, loads in %; y, n, bias in the units of y; t, h in s.

Events are not the kernel's business: the caller stops the kernel at the
sample an event falls due, changes ``S`` and continues
(:class:`loopdoctor.plant.simulated.SimulatedPlant`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = [
    "advance",
    "measure",
    "observe",
    "run",
    "step",
]

FloatArray = NDArray[np.float64]

# ---------------------------------------------------------------- P: parameters
P_N = 0  # process order n
P_M = 1  # whole samples of dead time m = floor(L/h)
P_FRAC = 2  # 1 when the dead time has a fractional part (D then sees w(k−m−1))
P_BIAS = 3  # y offset
P_D = 4  # the direct term D (biproper processes)
P_BALANCE = 5  # integrating: the flow at which y holds still, %
P_NOISE_STD = 6  # σ of the filtered noise
P_NOISE_A = 7  # a = e^{−h/Tf}
P_NOISE_B = 8  # b = σ √(1 − a²)
P_QUANT = 9  # the reading's resolution, 0 = none
P_WALK_B = 10  # σ_w √h, the random walk's step deviation, %
P_H = 11  # the sample time h, s
P_SPIKE = 12  # the offset of a "spike" sensor fault
P_MATRICES = 13  # Φ (n×n, row-major), Γ0 (n), Γ1 (n), C (n) from here on

# ---------------------------------------------------------------- S: state
S_K = 0  # the sample index k
S_VMODEL = 1  # 0 linear, 1 backlash, 2 stiction
S_VLO = 2  # travel limits, %
S_VHI = 3
S_HALF = 4  # backlash: half the play d/2
S_LAG = 5  # stiction: (S − J)/2, how far x lags u while moving
S_BRK = 6  # stiction: (S + J)/2, the break-away offset
S_CHAR = 7  # 0 linear, 1 equal percentage, 2 quick opening
S_RANGEABILITY = 8  # R of the equal-percentage characteristic
S_RSTEP = 9  # rate limit × h: the largest travel per sample, %; 0 = none
S_XV = 10  # the valve position x, %
S_XF = 11  # the position the friction model gives (x before the rate limit)
S_UP = 12  # stiction: the last command (clipped)
S_MV = 13  # stiction: the direction while moving, 0 when stuck
S_NZ = 14  # the noise n(k)
S_POS = 15  # the index of the next deviate in D
S_WALK = 16  # the random-walk load, %
S_LOAD = 17  # the sum of load steps, %
S_SINE_ON = 18  # a load sine is running
S_SINE_AMP = 19
S_SINE_PERIOD = 20
S_SINE_T0 = 21
S_SINE_UNTIL = 22  # s; a large number for none
S_GAIN_FACTOR = 23  # the product of gain events' factors
S_GAIN_ANCHOR = 24  # the process input at the last gain event
S_FAULT = 25  # 0 none, 1 frozen, 2 nan, 3 spike, 4 offline
S_FAULT_UNTIL = 26  # s
S_FROZEN = 27  # the frozen reading
S_LAST_Y = 28  # the last reading taken without a sensor fault
S_Y = 29  # the reading at the present sample (step/observe)
S_RING_HEAD = 30  # the oldest entry of the delay line
S_X = 31  # the process state x (n), a scratch copy (n), the delay line (m + 1)

FAULTS = ("", "frozen", "nan", "spike", "offline")
VALVE_MODELS = ("linear", "backlash", "stiction")
CHARACTERISTICS = ("linear", "equal_percentage", "quick_opening")
NO_END = 1e300  # "until" without an end, s

# ---------------------------------------------------------------- C: the controller
C_MODE = 0  # 0: the given command sequence, 1: the PID in automatic
C_LO = 1  # output limits, %
C_HI = 2
C_STEP = 3  # rate limit × h, %; 0 = none
C_K = 4  # PID: K, b, r and the coefficients of PID._set_coefficients
C_B = 5
C_R = 6
C_AD = 7
C_BD = 8
C_BI = 9
C_AO = 10
C_I = 11  # PID state: I(k+1), D(k), y(k−1), u(k−1)
C_D = 12
C_YP = 13
C_U = 14
C_INIT = 15  # 1 until the first good sample (then the bumpless start)
C_GAP = 16  # 1 after a bad sample (the next good one has no derivative step)
C_INIT_ON_R = 17  # 1: start with I = u − K (b r − y) (the output is u), else as RealTimeController
C_SIZE = 18


@njit(cache=True)
def flow(S: FloatArray, x: float) -> float:
    """f(x), % of full flow, of the valve in S at position x (LOOPFILE.md)."""
    char = S[S_CHAR]
    if char == 0.0:
        return x
    z = x / 100.0
    if char == 1.0:
        return float(100.0 * S[S_RANGEABILITY] ** (z - 1.0))
    return 100.0 * (1.0 - (1.0 - z) ** 2)


@njit(cache=True)
def process_output(P: FloatArray, S: FloatArray) -> float:
    """bias + C x(k) + D w_d(k): the process output without noise."""
    n = int(P[P_N])
    c0 = P_MATRICES + n * n + 2 * n
    y = P[P_BIAS]
    for j in range(n):
        y = y + P[c0 + j] * S[S_X + j]
    d = P[P_D]
    if d != 0.0:
        m = int(P[P_M])
        ring = S_X + 2 * n
        head = int(S[S_RING_HEAD])
        # w(k−m−1) with a fractional delay (or none), else w(k−m)
        older = P[P_FRAC] != 0.0 or m == 0
        w = S[ring + head] if older else S[ring + (head + 1) % (m + 1)]
        y += d * w
    return float(y)


@njit(cache=True)
def measure(P: FloatArray, S: FloatArray) -> float:
    """The reading y(k): process output, noise, quantisation, then any sensor fault."""
    y = process_output(P, S)
    if P[P_NOISE_STD] > 0.0:
        y = y + S[S_NZ]
    q = P[P_QUANT]
    if q > 0.0:
        y = q * math.floor(y / q + 0.5)
    fault = S[S_FAULT]
    if fault == 0.0:
        return y
    if fault == 1.0:
        return float(S[S_FROZEN])
    if fault == 3.0:
        return float(y + P[P_SPIKE])
    return math.nan


@njit(cache=True)
def _friction(S: FloatArray, u: float) -> float:
    """The friction model's position for the command u (plant/valve.py's update)."""
    lo = S[S_VLO]
    hi = S[S_VHI]
    uc = lo if u < lo else (hi if u > hi else u)
    model = S[S_VMODEL]
    if model == 0.0:
        return uc
    x = S[S_XF]
    if model == 1.0:
        half = S[S_HALF]
        if uc > x + half:
            x = uc - half
        elif uc < x - half:
            x = uc + half
        return float(lo if x < lo else (hi if x > hi else x))
    du = uc - S[S_UP]
    S[S_UP] = uc
    s = 1.0 if du > 0 else (-1.0 if du < 0 else 0.0)
    if S[S_MV] != 0.0:
        if s != 0.0 and s == S[S_MV]:
            x = uc - s * S[S_LAG]
            return float(lo if x < lo else (hi if x > hi else x))
        S[S_MV] = 0.0  # a stop or a reversal: the valve sticks where it is
    if s != 0.0:
        offset = uc - x
        brk = S[S_BRK]
        if (offset > brk and s > 0) or (offset < -brk and s < 0):
            S[S_MV] = s
            x = uc - s * S[S_LAG]
            x = lo if x < lo else (hi if x > hi else x)
    return float(x)


@njit(cache=True)
def advance(P: FloatArray, S: FloatArray, D: FloatArray, u: float) -> None:
    """Hold the command u over one period: valve, process input, process, noise; k += 1."""
    xf = _friction(S, u)
    S[S_XF] = xf
    rstep = S[S_RSTEP]
    if rstep > 0.0:
        last = S[S_XV]
        lo = last - rstep
        hi = last + rstep
        xf = lo if xf < lo else (hi if xf > hi else xf)
    S[S_XV] = xf
    w = flow(S, xf) + S[S_LOAD] + S[S_WALK]
    k = S[S_K]
    if S[S_SINE_ON] != 0.0:
        t = k * P[P_H]
        if t >= S[S_SINE_UNTIL]:
            S[S_SINE_ON] = 0.0
        else:
            w += S[S_SINE_AMP] * math.sin(2.0 * math.pi * (t - S[S_SINE_T0]) / S[S_SINE_PERIOD])
    gf = S[S_GAIN_FACTOR]
    if gf != 1.0:
        ga = S[S_GAIN_ANCHOR]
        w = ga + gf * (w - ga)
    w = w - P[P_BALANCE]
    # the process: x(k+1) = Φ x + Γ0 w_new + Γ1 w_old through the delay line
    n = int(P[P_N])
    m = int(P[P_M])
    ring = S_X + 2 * n
    head = int(S[S_RING_HEAD])
    w_old = S[ring + head]
    w_new = w if m == 0 else S[ring + (head + 1) % (m + 1)]
    phi = P_MATRICES
    g0 = phi + n * n
    g1 = g0 + n
    new = S_X + n
    for i in range(n):
        acc = P[phi + i * n] * S[S_X]
        for j in range(1, n):
            acc = acc + P[phi + i * n + j] * S[S_X + j]
        S[new + i] = acc + P[g0 + i] * w_new + P[g1 + i] * w_old
    for i in range(n):
        S[S_X + i] = S[new + i]
    S[ring + head] = w
    S[S_RING_HEAD] = (head + 1) % (m + 1)
    # noise and random walk
    b = P[P_NOISE_B]
    wb = P[P_WALK_B]
    if b != 0.0 or wb != 0.0:
        pos = int(S[S_POS])
        if b != 0.0:
            S[S_NZ] = P[P_NOISE_A] * S[S_NZ] + b * D[0, pos]
        if wb != 0.0:
            S[S_WALK] = S[S_WALK] + wb * D[1, pos]
        S[S_POS] = pos + 1
    k += 1.0
    S[S_K] = k
    if S[S_FAULT] != 0.0 and k * P[P_H] >= S[S_FAULT_UNTIL] - 1e-9:
        S[S_FAULT] = 0.0


@njit(cache=True)
def observe(P: FloatArray, S: FloatArray) -> tuple[float, float, float]:
    """(y, x, offline): the present reading (kept in S), the valve position, 1 if offline."""
    y = measure(P, S)
    S[S_Y] = y
    return y, S[S_XV], 1.0 if S[S_FAULT] == 4.0 else 0.0


@njit(cache=True)
def step(P: FloatArray, S: FloatArray, D: FloatArray, u: float) -> tuple[float, float, float]:
    """One period of the per-sample plant: the reading y(k) is taken, u held, y(k+1) read."""
    if S[S_FAULT] == 0.0:
        S[S_LAST_Y] = S[S_Y]
    advance(P, S, D, u)
    return observe(P, S)


@njit(cache=True)
def _limit(C: FloatArray, v: float) -> float:
    """v clipped to the output limits narrowed by the rate limit around the last u."""
    lo = C[C_LO]
    hi = C[C_HI]
    step = C[C_STEP]
    if step:
        last = C[C_U]
        if last - step > lo:
            lo = last - step
        if last + step < hi:
            hi = last + step
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True)
def _control(C: FloatArray, command: float, y: float, good: bool) -> float:
    """u(k): the command through the limits, or the PID as RealTimeController drives it."""
    if C[C_MODE] == 0.0:
        u = _limit(C, command)
    elif not good:
        C[C_GAP] = 1.0  # the output is held, the PID frozen
        return float(C[C_U])
    else:
        K = C[C_K]
        b = C[C_B]
        r = C[C_R]
        if C[C_GAP] != 0.0:
            C[C_YP] = y  # PID.resume: no derivative step after a gap
            C[C_GAP] = 0.0
        if C[C_INIT] != 0.0:  # PID.reset at the first good sample
            start = r if C[C_INIT_ON_R] != 0.0 else y
            C[C_I] = C[C_U] - K * (b * start - y)
            C[C_D] = 0.0
            C[C_YP] = y
            C[C_INIT] = 0.0
        # PID.update
        p = K * (b * r - y)
        d = C[C_AD] * C[C_D] - C[C_BD] * (y - C[C_YP])
        v = p + C[C_I] + d
        u = _limit(C, v)
        C[C_I] += C[C_BI] * (r - y) + C[C_AO] * (u - v)
        C[C_D] = d
        C[C_YP] = y
    C[C_U] = u
    return u


@njit(cache=True)
def run(
    P: FloatArray,
    S: FloatArray,
    D: FloatArray,
    C: FloatArray,
    commands: FloatArray,
    k1: int,
    Y: FloatArray,
    U: FloatArray,
    X: FloatArray,
) -> None:
    """Samples S[S_K] … k1 − 1 in one loop: read y(k), u(k) from C, advance.

    Parameters
    ----------
    P, S, D
        The plant's parameters, state and deviates (module docstring); S and the
        deviate index advance.
    C
        The controller (the ``C_*`` layout): mode 0 takes ``commands[k]``
        through the output limits and the rate limit, mode 1 is the PID.
    commands
        u(k), %, for mode 0 (one per sample index; unused in mode 1).
    k1
        The sample index to stop at (exclusive).
    Y, U, X
        Receive y(k) (units of y), u(k) (%, held over the period) and the valve
        position when y(k) is read (%), at index k.
    """
    k = int(S[S_K])
    while k < k1:
        y = measure(P, S)
        fault = S[S_FAULT]
        if fault == 0.0:
            S[S_LAST_Y] = y
        Y[k] = y
        X[k] = S[S_XV]
        u = _control(C, commands[k], y, fault != 4.0 and math.isfinite(y))
        U[k] = u
        advance(P, S, D, u)
        k += 1
    S[S_Y] = measure(P, S)
