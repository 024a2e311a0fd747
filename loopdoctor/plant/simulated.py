"""The simulated plant: process + dead time + valve + measurement noise + load + events.

A thin wrapper around the one simulator, :mod:`loopdoctor.plant.kernel`: the
plant's state lives in the kernel's arrays, and every sample, one sample at a
time (:meth:`SimulatedPlant.advance`) or many at once
(:meth:`SimulatedPlant.run`), is advanced by the same compiled code.

Per sample k (t = k·h): ``read()`` returns y(k); ``write(u)`` gives the command
u(k); ``advance()`` moves the valve with u(k) and holds the process input
w = f(valve position) + load over [k·h, (k+1)·h) (zero-order hold), then applies
the events that fall due at k+1.

Noise (LOOPFILE.md ``[plant.noise]``): white Gaussian noise through a first-order
low-pass filter with time constant Tf, scaled so the *filtered* noise has the
given standard deviation: n(k+1) = a·n(k) + √(1−a²)·σ·v(k), a = e^{−h/Tf}
(the exact sampling of the continuous filter; a = 0 for white noise).  It starts
from its stationary distribution.  The reading is rounded to whole multiples of
``quantisation``.  Same seed, same run.

Load (``[plant.load]``): a random walk, walk(k+1) = walk(k) + σ_w·√h·v'(k), from
0 at t = 0, so that its variance at t is σ_w²·t; its deviates v' come from a
generator of their own, so the measurement noise of a seed does not depend on it.

Events (``[[plant.event]]``), at ``at`` s from the start or ``after_installed``
s after :meth:`SimulatedPlant.installed`:

- ``valve``: the valve is replaced, the new one at rest at the current position;
- ``load_step``: ``size`` % added at the process input;
- ``load_sine``: amplitude·sin(2π(t − t_start)/period) % at the process input,
  until ``until`` (same time base as the event's start) if given;
- ``gain``: the process gain around the current operating point is multiplied by
  ``factor`` (the process input becomes w_e + factor·(w − w_e), w_e its value at
  the event, so the output does not jump);
- ``sensor``: ``frozen`` (y keeps its last value), ``nan`` (y is NaN),
  ``spike`` (y off by ten noise deviations or 20 % of the process's output span,
  whichever is larger; one sample, or ``duration`` s), ``offline`` (status bad,
  y NaN), for ``duration`` s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from loopdoctor.loopfile import EventConfig, SimulatedPlantConfig, ValveConfig
from loopdoctor.plant import kernel as kn
from loopdoctor.plant.base import Measurement
from loopdoctor.plant.process import discretise

__all__ = ["NOISE_BLOCK", "OpenLoopRun", "SimulatedPlant", "run_open_loop"]

#: Normal deviates drawn at a time (the noise sequence of a seed does not depend on it).
NOISE_BLOCK = 4096
_TOL = 1e-9  # tolerance on event instants, s


def _walk_rng(seed: int) -> np.random.Generator:
    """The random walk's own generator (the noise keeps the seed's sequence)."""
    return np.random.default_rng([seed, 1])


class SimulatedPlant:
    """A simulated loop plant implementing :class:`loopdoctor.plant.base.Plant`.

    Parameters
    ----------
    config
        ``[plant]`` of a loop file (``type = "simulated"``).
    u0
        The control signal at which the process starts at rest, % (the
        operator's operating point).
    """

    def __init__(self, config: SimulatedPlantConfig, u0: float = 0.0) -> None:
        self.config = config
        self.h = h = config.sample_time
        self.k = 0
        self.u = float(u0)
        self.installed_at: float | None = None
        self.repairs = 0
        disc = discretise(config.process, h)
        n, m = disc.order, disc.delay_samples
        P = np.zeros(kn.P_MATRICES + n * n + 3 * n)
        P[kn.P_N], P[kn.P_M], P[kn.P_FRAC] = n, m, float(disc.fractional)
        P[kn.P_BIAS], P[kn.P_D] = config.process.bias, disc.d
        P[kn.P_BALANCE] = config.process.balance if config.process.integrating else 0.0
        noise = config.noise
        a = math.exp(-h / noise.time_constant) if noise.time_constant > 0 else 0.0
        P[kn.P_NOISE_STD], P[kn.P_NOISE_A] = noise.std, a
        P[kn.P_NOISE_B] = noise.std * math.sqrt(1.0 - a**2)
        P[kn.P_QUANT] = noise.quantisation
        P[kn.P_WALK_B] = config.load.random_walk * math.sqrt(h)
        P[kn.P_H] = h
        span = config.valve.range[1] - config.valve.range[0]
        P[kn.P_SPIKE] = max(10.0 * noise.std, 0.2 * abs(config.process.gain) * span)
        i = kn.P_MATRICES
        for block in (disc.phi.reshape(-1), disc.gamma0, disc.gamma1, disc.c):
            P[i : i + block.size] = block
            i += block.size
        self._P = P
        S = self._S = np.zeros(kn.S_X + 2 * n + m + 1)
        S[kn.S_SINE_UNTIL] = kn.NO_END
        S[kn.S_GAIN_FACTOR] = 1.0
        S[kn.S_FROZEN] = S[kn.S_LAST_Y] = math.nan
        self.valve = config.valve
        self._set_valve(config.valve, float(u0))
        x0 = S[kn.S_XV]
        w0 = float(kn.flow(S, x0)) - P[kn.P_BALANCE]
        S[kn.S_X : kn.S_X + n] = disc.steady_state(w0)
        S[kn.S_X + 2 * n :] = w0
        # the deviates: noise (row 0, the seed's own sequence) and random walk (row 1)
        self._stepping = bool(P[kn.P_NOISE_B] or P[kn.P_WALK_B])
        self._rng = np.random.default_rng(config.seed)
        self._walk = _walk_rng(config.seed) if P[kn.P_WALK_B] else None
        self._D = np.zeros((2, NOISE_BLOCK))
        self._refill()
        if noise.std > 0:
            S[kn.S_NZ] = noise.std * self._D[0, 0]
            self._pos = 1
            S[kn.S_POS] = 1
        self._pending = list(enumerate(config.events))
        self._observe()
        self._apply_due_events()

    # ------------------------------------------------------------------ Plant protocol

    @property
    def sample_time(self) -> float:
        return self.h

    @property
    def t(self) -> float:
        """Process time of the current sample, s."""
        return self.k * self.h

    @property
    def valve_position(self) -> float:
        """The valve position x, %."""
        return self._x

    @property
    def noise(self) -> float:
        """The measurement noise n(k) at the present sample."""
        return float(self._S[kn.S_NZ])

    @property
    def load(self) -> float:
        """The load at the process input, % (steps and the random walk; not the sine)."""
        return float(self._S[kn.S_LOAD] + self._S[kn.S_WALK])

    @property
    def sensor_fault(self) -> str | None:
        """The sensor fault in force, or None."""
        return kn.FAULTS[int(self._S[kn.S_FAULT])] or None

    def process_output(self) -> float:
        """y(k) without noise, quantisation or sensor fault."""
        return float(kn.process_output(self._P, self._S))

    def read(self) -> Measurement:
        if self._offline:
            return Measurement(self.k * self.h, self._y, "bad", self._x, None, True)
        return Measurement(self.k * self.h, self._y, "good", self._x, None, True)

    def write(self, u: float) -> None:
        if not math.isfinite(u):
            raise ValueError(f"u = {u!r}: the control signal must be finite")
        self.u = float(u)

    def advance(self) -> None:
        if self._stepping:
            if self._pos >= NOISE_BLOCK:
                self._refill()
            self._pos += 1
        self._y, self._x, self._offline = kn.step(self._P, self._S, self._D, self.u)
        self.k += 1
        if self._pending:
            self._apply_due_events()

    def installed(self) -> None:
        if self.installed_at is None:
            self.installed_at = self.t
            self._apply_due_events()

    def close(self) -> None:
        pass

    def repair_valve(self) -> None:
        """Replace the valve by a linear one at the same position.

        The friction goes; the characteristic and the actuator's rate limit stay.
        """
        self.valve = ValveConfig(
            model="linear",
            range=self.valve.range,
            characteristic=self.valve.characteristic,
            rangeability=self.valve.rangeability,
            rate_limit=self.valve.rate_limit,
        )
        self._set_valve(self.valve, self._x)
        self.repairs += 1
        self._observe()

    # ------------------------------------------------------------------ batch

    def run(
        self,
        controller: NDArray[np.float64],
        commands: NDArray[np.float64],
        k_end: int,
        y: NDArray[np.float64],
        u: NDArray[np.float64],
        x: NDArray[np.float64],
    ) -> None:
        """Samples k … k_end − 1 in the compiled loop, the controller in the array C.

        ``controller`` is laid out as :mod:`loopdoctor.plant.kernel`'s C (the
        given ``commands[k]`` or the PID); ``y[k]``, ``u[k]``, ``x[k]`` receive
        the reading, the command and the valve position.  Events are applied
        between the compiled stretches, exactly as :meth:`advance` applies them.
        """
        while self.k < k_end:
            k1 = min(k_end, self._next_due())
            if self._stepping:
                if self._pos >= NOISE_BLOCK:
                    self._refill()
                k1 = min(k1, self.k + NOISE_BLOCK - self._pos)
                self._pos += k1 - self.k
            kn.run(self._P, self._S, self._D, controller, commands, k1, y, u, x)
            self.k = k1
            self.u = float(u[k1 - 1])
            self._observe()
            if self._pending:
                self._apply_due_events()

    # ------------------------------------------------------------------ internals

    def _observe(self) -> None:
        self._y, self._x, self._offline = kn.observe(self._P, self._S)

    def _refill(self) -> None:
        self._rng_block_state: dict[str, Any] = dict(self._rng.bit_generator.state)
        if self._P[kn.P_NOISE_STD] > 0:
            self._D[0] = self._rng.standard_normal(NOISE_BLOCK)
        if self._walk is not None:
            self._walk_block_state: dict[str, Any] | None = dict(self._walk.bit_generator.state)
            self._D[1] = self._walk.standard_normal(NOISE_BLOCK)
        else:
            self._walk_block_state = None
        self._pos = 0
        self._S[kn.S_POS] = 0

    def _set_valve(self, v: ValveConfig, at: float) -> None:
        """A valve at rest at position ``at`` (clipped to its travel)."""
        S = self._S
        lo, hi = float(v.range[0]), float(v.range[1])
        x = lo if at < lo else hi if at > hi else at
        S[kn.S_VMODEL] = kn.VALVE_MODELS.index(v.model)
        S[kn.S_VLO], S[kn.S_VHI] = lo, hi
        S[kn.S_HALF] = v.backlash / 2.0
        S[kn.S_LAG] = (v.stiction - v.slip_jump) / 2.0
        S[kn.S_BRK] = (v.stiction + v.slip_jump) / 2.0
        S[kn.S_CHAR] = kn.CHARACTERISTICS.index(v.characteristic)
        S[kn.S_RANGEABILITY] = v.rangeability
        S[kn.S_RSTEP] = v.rate_limit * self.h
        S[kn.S_XV] = S[kn.S_XF] = S[kn.S_UP] = x
        S[kn.S_MV] = 0.0

    def _due_time(self, e: EventConfig) -> float | None:
        if e.at is not None:
            return e.at
        if self.installed_at is None or e.after_installed is None:
            return None
        return self.installed_at + e.after_installed

    def _next_due(self) -> int:
        """The first sample after the present one at which a pending event falls due."""
        best = 2**62
        for _, e in self._pending:
            due = self._due_time(e)
            if due is not None:
                k = max(self.k + 1, math.floor((due - _TOL) / self.h) - 1)
                while k * self.h < due - _TOL:
                    k += 1
                best = min(best, k)
        return best

    def _apply_due_events(self) -> None:
        if not self._pending:
            return
        keep: list[tuple[int, EventConfig]] = []
        applied = False
        for item in self._pending:
            due = self._due_time(item[1])
            if due is not None and self.t >= due - _TOL:
                self._apply(item[1], due)
                applied = True
            else:
                keep.append(item)
        self._pending = keep
        if applied:
            self._observe()

    def _apply(self, e: EventConfig, due: float) -> None:
        S = self._S
        if e.kind == "valve":
            assert e.valve is not None
            self.valve = e.valve
            self._set_valve(e.valve, float(S[kn.S_XV]))
        elif e.kind == "load_step":
            S[kn.S_LOAD] += e.size
        elif e.kind == "load_sine":
            until = kn.NO_END
            if e.until is not None:
                until = e.until if e.at is not None else (self.installed_at or 0.0) + e.until
            S[kn.S_SINE_ON], S[kn.S_SINE_AMP], S[kn.S_SINE_PERIOD] = 1.0, e.amplitude, e.period
            S[kn.S_SINE_T0], S[kn.S_SINE_UNTIL] = due, until
        elif e.kind == "gain":
            w_now = kn.flow(S, float(S[kn.S_XV])) + S[kn.S_LOAD] + S[kn.S_WALK]
            gf, ga = S[kn.S_GAIN_FACTOR], S[kn.S_GAIN_ANCHOR]
            if gf != 1.0:
                w_now = ga + gf * (w_now - ga)
            S[kn.S_GAIN_ANCHOR] = w_now
            S[kn.S_GAIN_FACTOR] = gf * e.factor
        elif e.kind == "sensor":
            assert e.fault is not None
            S[kn.S_FAULT] = kn.FAULTS.index(e.fault)
            S[kn.S_FAULT_UNTIL] = self.t + max(e.duration, self.h * 0.5)
            S[kn.S_FROZEN] = S[kn.S_LAST_Y]

    # ------------------------------------------------------------------ crash recovery

    def state(self) -> dict[str, Any]:
        """JSON-serialisable state: the same future after :meth:`restore`."""
        return {
            "k": self.k,
            "u": self.u,
            "valve_config": {**asdict(self.valve), "range": list(self.valve.range)},
            "arrays": [v if math.isfinite(v) else None for v in self._S.tolist()],
            "installed_at": self.installed_at,
            "repairs": self.repairs,
            "rng_block_state": self._rng_block_state,
            "walk_block_state": self._walk_block_state,
            "rng_pos": self._pos,
            "pending": [i for i, _ in self._pending],
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state` of a plant built from the same config.

        Raises
        ------
        ValueError
            For a state of a plant with another configuration, or one saved
            before the plant's state lived in the simulator's arrays.
        """
        if "arrays" not in state:
            raise ValueError("the saved plant state is of an older loopdoctor; start afresh")
        values = [math.nan if v is None else float(v) for v in state["arrays"]]
        if len(values) != self._S.size:
            raise ValueError("the saved state is not of a plant with this configuration")
        self.k = int(state["k"])
        self.u = float(state["u"])
        vc = dict(state["valve_config"])
        self.valve = ValveConfig(**{**vc, "range": (float(vc["range"][0]), float(vc["range"][1]))})
        self._S[:] = values
        self.installed_at = state["installed_at"]
        self.repairs = int(state["repairs"])
        self._rng.bit_generator.state = state["rng_block_state"]
        if self._walk is not None and state["walk_block_state"] is not None:
            self._walk.bit_generator.state = state["walk_block_state"]
        pos = int(state["rng_pos"])
        self._refill()
        self._pos = pos
        self._S[kn.S_POS] = pos
        wanted = set(state["pending"])
        self._pending = [(i, e) for i, e in enumerate(self.config.events) if i in wanted]
        self._y, self._x = float(self._S[kn.S_Y]), float(self._S[kn.S_XV])
        self._offline = 1.0 if self.sensor_fault == "offline" else 0.0


@dataclass(frozen=True, slots=True)
class OpenLoopRun:
    """An open-loop run.

    y[k] is measured at t[k] before u[k] is applied; u[k] is held for one period,
    during which the valve stands at valve_position[k].
    """

    t: NDArray[np.float64]
    y: NDArray[np.float64]
    u: NDArray[np.float64]
    valve_position: NDArray[np.float64]


def open_loop_controller() -> NDArray[np.float64]:
    """The kernel's controller array for a given command sequence, unlimited."""
    C = np.zeros(kn.C_SIZE)
    C[kn.C_LO], C[kn.C_HI] = -math.inf, math.inf
    return C


def run_open_loop(config: SimulatedPlantConfig, u: Any, u0: float | None = None) -> OpenLoopRun:
    """Drive a fresh simulated plant with the command sequence ``u``.

    Parameters
    ----------
    config
        The simulated plant.
    u
        Commands u[k], %, one per sample.
    u0
        The stationary starting point, %; by default u[0].

    Examples
    --------
    >>> from loopdoctor.loopfile import ProcessConfig, SimulatedPlantConfig
    >>> cfg = SimulatedPlantConfig(1.0, ProcessConfig(gain=2.0, time_constants=(5.0,)))
    >>> run = run_open_loop(cfg, [0.0] + [1.0] * 40)
    >>> round(float(run.y[-1]), 3)
    1.998
    """
    commands = np.ascontiguousarray(np.asarray(u, dtype=float).reshape(-1))
    if not np.all(np.isfinite(commands)):
        raise ValueError("u: the control signal must be finite")
    plant = SimulatedPlant(config, float(commands[0]) if u0 is None else float(u0))
    n = commands.size
    y, x, applied = np.empty(n), np.empty(n), np.empty(n)
    plant.run(open_loop_controller(), commands, n, y, applied, x)
    positions = np.empty(n)  # where the valve stands while u[k] is held
    positions[:-1] = x[1:]
    positions[-1] = plant.valve_position
    return OpenLoopRun(
        t=np.arange(n, dtype=np.float64) * config.sample_time,
        y=y,
        u=commands.copy(),
        valve_position=positions,
    )
