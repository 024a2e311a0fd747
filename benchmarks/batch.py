"""The shared batch of test processes for the tuning and commissioning benchmarks.

22 stable processes in the spirit of Åström & Hägglund's test batch (*Advanced
PID Control*, 2006, §7.2): first order with delay from lag- to delay-dominant,
second order (distinct, equal, far apart, underdamped), 1/(1 + sT)^n for n = 3,
4, 8, four distinct lags, right-half-plane zeros, a lead (LHP zero), a
reverse-acting process, a slow thermal process sampled at 5 s, and the paper's
process.  Each case gives what a loop file needs: the process, the sample time,
an operating point, the allowed deviations, and the operator's crude estimates
of gain, dead time and time constant — deliberately off by a factor 1.5–2 from
the apparent values of the true step response.

>>> from benchmarks.batch import BATCH, VALVES, NOISE_LEVELS
>>> len(BATCH) >= 20
True
>>> text = BATCH[0].loop_toml(valve="stiction", noise=0.1)
>>> BATCH[0].loopfile(valve="backlash", noise=0.2).plant.valve.model
'backlash'
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache

from loopdoctor.loopfile import LoopFile, ProcessConfig, parse_loopfile
from loopdoctor.model import ProcessModel
from loopdoctor.tuning.fit import reduce_model

__all__ = ["BATCH", "NOISE_LEVELS", "VALVES", "BatchProcess", "by_name", "cases"]

#: Valve models every case is run with (LOOPFILE.md).
VALVES: tuple[str, ...] = ("linear", "backlash", "stiction")
#: Measurement-noise standard deviations, as a fraction of |gain| (y per % of u).
NOISE_LEVELS: tuple[float, ...] = (0.05, 0.10, 0.20)
#: Valve fault sizes, % of travel (the paper's: backlash d = 2, stiction S = 2, J = 1).
BACKLASH = 2.0
STICTION = 2.0
SLIP_JUMP = 1.0

_FACTORS = (1.5, 0.5, 2.0, 1 / 1.5)


@dataclass(frozen=True, slots=True)
class BatchProcess:
    """One process of the batch with what its loop file needs.

    Attributes
    ----------
    name
        Short identifier.
    description
        The transfer function in words.
    process
        The true process (bias included), as in ``[plant.process]``.
    sample_time
        h, s.
    operating_point_u
        Manual control signal at which the process is stationary, %.
    allowed_deviation_u, allowed_deviation_y
        Experiment limits (% and units of y).
    estimate_factors
        (gain, delay, time constant) factors applied to the apparent FOPDT values
        to make the crude estimates.
    """

    name: str
    description: str
    process: ProcessConfig
    sample_time: float
    operating_point_u: float = 50.0
    allowed_deviation_u: float = 10.0
    allowed_deviation_y: float = 0.0
    estimate_factors: tuple[float, float, float] = (1.5, 2.0, 0.5)

    def model(self) -> ProcessModel:
        """The true process as a :class:`ProcessModel`."""
        return ProcessModel.from_config(self.process)

    def allowed_y(self) -> float:
        """Allowed |y − y0|: as given, else 1.2·|K|·allowed_deviation_u."""
        if self.allowed_deviation_y > 0:
            return self.allowed_deviation_y
        return round(1.2 * abs(self.process.gain) * self.allowed_deviation_u, 3)

    def apparent(self) -> tuple[float, float, float]:
        """(K, L, T) of the FOPDT least-squares fit to the true step response."""
        return _apparent(self.name)

    def crude_estimates(self) -> tuple[float, float, float]:
        """(gain, delay, time constant) as an operator would guess them: off by 1.5–2."""
        k, L, T = self.apparent()
        fk, fl, ft = self.estimate_factors
        return (round(k * fk, 4), round(max(L, 0.05 * T) * fl, 3), round(T * ft, 3))

    def loop_toml(
        self,
        valve: str = "linear",
        noise: float = 0.1,
        *,
        seed: int = 1,
        noise_time_constant: float | None = None,
        tuning_rule: str | None = None,
        robustness: float = 1.4,
    ) -> str:
        """The loop file (TOML text) for this process with a valve and a noise level.

        Parameters
        ----------
        valve
            "linear", "backlash" (d = 2 %) or "stiction" (S = 2 %, J = 1 %).
        noise
            Noise standard deviation as a fraction of |gain| (0.05–0.20 in the batch).
        seed
            Noise seed.
        noise_time_constant
            First-order noise filter, s (default 2 h).
        tuning_rule
            ``[setup] tuning_rule`` (omitted: the project default).
        robustness
            ``[setup] robustness``, the target Ms.
        """
        if valve not in VALVES:
            raise ValueError(f"valve = {valve!r}: must be one of {', '.join(VALVES)}")
        if not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"noise = {noise!r}: must be >= 0")
        p = self.process
        lines = [
            f"# batch process {self.name}: {self.description}",
            "[plant]",
            'type = "simulated"',
            f"sample_time = {self.sample_time!r}",
            f"seed = {int(seed)}",
            "",
            "[plant.process]",
            f"gain = {p.gain!r}",
            f"delay = {p.delay!r}",
        ]
        if p.time_constants is not None:
            lines.append(f"time_constants = {_toml_list(p.time_constants)}")
            lines.append(f"zeros = {_toml_list(p.zeros)}")
        else:
            assert p.num is not None and p.den is not None
            lines.append(f"num = {_toml_list(p.num)}")
            lines.append(f"den = {_toml_list(p.den)}")
        lines.append(f"bias = {p.bias!r}")
        tn = 2 * self.sample_time if noise_time_constant is None else noise_time_constant
        lines += [
            "",
            "[plant.noise]",
            f"std = {round(noise * abs(p.gain), 6)!r}",
            f"time_constant = {float(tn)!r}",
            "",
            "[plant.valve]",
            f'model = "{valve}"',
        ]
        if valve == "backlash":
            lines.append(f"backlash = {BACKLASH!r}")
        elif valve == "stiction":
            lines.append(f"stiction = {STICTION!r}")
            lines.append(f"slip_jump = {SLIP_JUMP!r}")
        k, L, T = self.crude_estimates()
        lines += [
            "",
            "[setup]",
            f"operating_point_u = {self.operating_point_u!r}",
            f"allowed_deviation_y = {self.allowed_y()!r}",
            f"allowed_deviation_u = {self.allowed_deviation_u!r}",
            f"estimated_gain = {k!r}",
            f"estimated_delay = {L!r}",
            f"estimated_time_constant = {T!r}",
            "output_limits = [0.0, 100.0]",
        ]
        if tuning_rule is not None:
            lines.append(f'tuning_rule = "{tuning_rule}"')
        lines.append(f"robustness = {float(robustness)!r}")
        return "\n".join(lines) + "\n"

    def loopfile(self, valve: str = "linear", noise: float = 0.1, **kw: object) -> LoopFile:
        """:meth:`loop_toml` parsed and validated by :func:`loopdoctor.loopfile.parse_loopfile`."""
        text = self.loop_toml(valve, noise, **kw)  # type: ignore[arg-type]
        return parse_loopfile(text, source=f"batch:{self.name}:{valve}:{noise:g}")


def _toml_list(xs: tuple[float, ...]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


def _tc(
    name: str,
    description: str,
    gain: float,
    delay: float,
    tcs: tuple[float, ...],
    h: float,
    zeros: tuple[float, ...] = (),
    index: int = 0,
    **kw: float,
) -> BatchProcess:
    f = _FACTORS
    factors = (f[index % 4], f[(index + 1) % 4], f[(index + 2) % 4])
    return BatchProcess(
        name=name,
        description=description,
        process=ProcessConfig(
            gain=gain, delay=delay, time_constants=tcs, zeros=zeros, bias=kw.pop("bias", 20.0)
        ),
        sample_time=h,
        estimate_factors=factors,
        **kw,  # type: ignore[arg-type]
    )


BATCH: tuple[BatchProcess, ...] = (
    _tc("fo_lag", "e^{-s}/(1+20s): lag dominant, τ = 0.05", 1.0, 1.0, (20.0,), 0.25, index=0),
    _tc("fo_tau10", "2e^{-2s}/(1+18s): τ = 0.1", 2.0, 2.0, (18.0,), 0.5, index=1),
    _tc("fo_tau25", "0.5e^{-5s}/(1+15s): τ = 0.25", 0.5, 5.0, (15.0,), 1.0, index=2),
    _tc("fo_tau50", "e^{-10s}/(1+10s): balanced, τ = 0.5", 1.0, 10.0, (10.0,), 1.0, index=3),
    _tc("fo_tau75", "1.5e^{-15s}/(1+5s): τ = 0.75", 1.5, 15.0, (5.0,), 1.0, index=4),
    _tc("fo_delay", "e^{-19s}/(1+s): delay dominant, τ = 0.95", 1.0, 19.0, (1.0,), 0.5, index=5),
    _tc(
        "fo_integrating", "0.5e^{-2s}/(1+100s): near integrating", 0.5, 2.0, (100.0,), 0.5, index=6
    ),
    _tc("so_distinct", "e^{-s}/((1+10s)(1+3s))", 1.0, 1.0, (10.0, 3.0), 0.25, index=7),
    _tc("so_equal", "0.8e^{-2s}/(1+5s)^2", 0.8, 2.0, (5.0, 5.0), 0.5, index=8),
    _tc("so_slow_fast", "2e^{-5s}/((1+40s)(1+2s))", 2.0, 5.0, (40.0, 2.0), 1.0, index=9),
    _tc("so_delay", "e^{-10s}/((1+2s)(1+s)): delay dominant", 1.0, 10.0, (2.0, 1.0), 0.5, index=10),
    BatchProcess(
        name="so_underdamped",
        description="e^{-2s}/(25s^2+4s+1): ζ = 0.4, ωn = 0.2 rad/s",
        process=ProcessConfig(gain=1.0, delay=2.0, num=(1.0,), den=(25.0, 4.0, 1.0), bias=20.0),
        sample_time=0.25,
        estimate_factors=(2.0, 1 / 1.5, 1.5),
    ),
    _tc("lag3", "1/(1+5s)^3", 1.0, 0.0, (5.0, 5.0, 5.0), 0.5, index=11),
    _tc("lag4", "1/(1+2s)^4", 1.0, 0.0, (2.0,) * 4, 0.2, index=12),
    _tc("lag8", "1/(1+s)^8", 1.0, 0.0, (1.0,) * 8, 0.2, index=13),
    _tc(
        "paper",
        "0.9e^{-10s}/(1+10s)^3: Wallén's Section 4",
        0.9,
        10.0,
        (10.0,) * 3,
        1.0,
        index=14,
        bias=14.0,
        operating_point_u=40.0,
        allowed_deviation_y=10.0,
    ),
    _tc(
        "four_lags",
        "1/((1+10s)(1+5s)(1+2.5s)(1+1.25s))",
        1.0,
        0.0,
        (10.0, 5.0, 2.5, 1.25),
        0.5,
        index=15,
    ),
    _tc(
        "rhp_zero",
        "(1-5s)/(1+5s)^3: RHP zero, α = 1",
        1.0,
        0.0,
        (5.0,) * 3,
        0.5,
        zeros=(-5.0,),
        index=16,
    ),
    _tc(
        "rhp_zero_weak",
        "(1-2s)/(1+10s)^3: RHP zero, α = 0.2",
        1.0,
        0.0,
        (10.0,) * 3,
        1.0,
        zeros=(-2.0,),
        index=17,
    ),
    _tc(
        "lead",
        "(1+6s)e^{-s}/((1+10s)(1+2s)(1+s)): LHP zero",
        1.0,
        1.0,
        (10.0, 2.0, 1.0),
        0.25,
        zeros=(6.0,),
        index=18,
    ),
    _tc(
        "thermal",
        "2.5e^{-60s}/((1+600s)(1+120s)): slow thermal, h = 5 s",
        2.5,
        60.0,
        (600.0, 120.0),
        5.0,
        index=19,
        bias=60.0,
        operating_point_u=30.0,
    ),
    _tc(
        "reverse",
        "-1.5e^{-3s}/((1+12s)(1+4s)): reverse acting",
        -1.5,
        3.0,
        (12.0, 4.0),
        0.5,
        index=20,
        bias=80.0,
    ),
)


@cache
def _apparent(name: str) -> tuple[float, float, float]:
    case = by_name(name)
    fit = reduce_model(case.model(), 1).model
    tcs = fit.time_constants
    assert tcs is not None
    return (fit.gain, fit.delay, tcs[0])


def by_name(name: str) -> BatchProcess:
    """The batch process called ``name``."""
    for case in BATCH:
        if case.name == name:
            return case
    raise KeyError(f"no batch process {name!r}; have: {', '.join(c.name for c in BATCH)}")


def cases() -> Iterator[tuple[BatchProcess, str, float]]:
    """Every (process, valve, noise fraction) combination of the batch."""
    for case in BATCH:
        for valve in VALVES:
            for noise in NOISE_LEVELS:
                yield case, valve, noise
