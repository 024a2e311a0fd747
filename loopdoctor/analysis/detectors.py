"""Incremental detectors for the safety net: fed one sample at a time, O(1) memory.

* :class:`SensorFaultDetector` — NaN, bad status, a value frozen where noise is
  expected, a spike far outside the noise that u cannot explain.
* :class:`LoadDisturbanceDetector` — during open-loop experiments, a drift or
  jump of y that the known u cannot explain: y is compared with a model's
  prediction from u (the operator's crude estimates before the step tests, the
  step-test model after), and a sustained residual well beyond the noise and
  the model's uncertainty raises the alarm.

Both are pure state machines: no clock, no I/O; the caller feeds samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from loopdoctor.analysis._validate import (
    AnalysisInputError,
    check_finite,
    check_nonnegative,
    check_positive,
)
from loopdoctor.model import DiscreteStepper, ProcessModel

__all__ = ["LoadCheck", "LoadDisturbanceDetector", "SensorFaultDetector"]


def _phi(tau: float, h: float) -> float:
    return math.exp(-h / tau) if tau > 0 else 0.0


class SensorFaultDetector:
    """Sensor faults, one sample at a time.

    Parameters
    ----------
    noise_std
        Measurement noise std, units of y (0: no noise expected, no frozen test).
    sample_time
        h, s.
    noise_time_constant
        Correlation time of the noise, s.
    resolution
        The sensor's quantisation step, units of y (0 for none): changes at most
        this big count as "no change" for the frozen test.
    spike_sigma
        A spike is a change beyond this many standard deviations of the noise's
        sample-to-sample change (plus what u explains), which returns within
        ``spike_samples`` samples.
    spike_samples
        The longest spike, samples.
    gain, time_constant
        Process gain (units of y per %) and shortest time constant (s), when known:
        a change of u by Δu can move y by up to |K|·Δu·(1 − e^{−h/T}) per sample.

    Examples
    --------
    >>> det = SensorFaultDetector(noise_std=0.1, sample_time=1.0)
    >>> [det.update(y) for y in (1.0, 1.05, float("nan"))]
    [None, None, 'nan']
    """

    def __init__(
        self,
        noise_std: float,
        sample_time: float,
        *,
        noise_time_constant: float = 0.0,
        resolution: float = 0.0,
        spike_sigma: float = 8.0,
        spike_samples: int = 5,
        gain: float | None = None,
        time_constant: float | None = None,
    ) -> None:
        self.sigma = check_nonnegative("noise_std", noise_std)
        self.h = check_positive("sample_time", sample_time)
        tau = check_nonnegative("noise_time_constant", noise_time_constant)
        self.resolution = check_nonnegative("resolution", resolution)
        self.spike_sigma = check_positive("spike_sigma", spike_sigma)
        if spike_samples < 1:
            raise AnalysisInputError("spike_samples", spike_samples, "must be at least 1")
        self.spike_samples = int(spike_samples)
        phi = _phi(tau, self.h)
        # the noise's sample-to-sample change has std σ·sqrt(2(1 − φ)) (AR(1))
        self.delta_std = self.sigma * math.sqrt(2.0 * (1.0 - phi))
        # consecutive 'no change' samples for a frozen value: p^n < 1e-9 under noise
        p = 0.0
        if self.delta_std > 0:
            p = min(2.0 * self.resolution / (self.delta_std * math.sqrt(2 * math.pi)), 0.5)
        self.frozen_samples = 5 if p <= 0 else max(5, math.ceil(math.log(1e-9) / math.log(p)))
        self.gain = None if gain is None else abs(check_finite("gain", gain))
        self.time_constant = (
            None if time_constant is None else check_positive("time_constant", time_constant)
        )
        self._prev: float | None = None
        self._same = 0
        self._u_prev: float | None = None
        self._u_env = 0.0
        self._jump_from: float | None = None
        self._jump_age = 0
        self._jump_size = 0.0
        self.samples = 0

    def _explained(self) -> float:
        if self.gain is None:
            return 0.0
        T = self.time_constant if self.time_constant is not None else self.h
        return self.gain * self._u_env * (1.0 - math.exp(-self.h / T))

    def update(self, y: float, status: str = "good", u: float | None = None) -> str | None:
        """The fault this sample shows, or None.

        Parameters
        ----------
        y
            The sample, units of y.
        status
            ``"good"``, ``"uncertain"`` or ``"bad"`` (not good is a fault).
        u
            The control signal applied before this sample, %, when known.

        Returns
        -------
        str or None
            ``"nan"``, ``"bad_status"``, ``"frozen"``, ``"spike"`` (reported when
            y has returned, on the sample that shows the return) or None.
        """
        self.samples += 1
        if u is not None and math.isfinite(u):
            if self._u_prev is not None:
                # |Δu| summed with a forgetting of one time constant
                T = self.time_constant if self.time_constant is not None else self.h
                self._u_env = self._u_env * math.exp(-self.h / T) + abs(u - self._u_prev)
            self._u_prev = u
        if status != "good":
            self._reset()
            return "bad_status"
        if not math.isfinite(y):
            self._reset()
            return "nan"
        prev = self._prev
        self._prev = y
        if prev is None:
            return None
        change = y - prev
        if self.delta_std > 0:
            self._same = self._same + 1 if abs(change) <= self.resolution else 0
            if self._same >= self.frozen_samples:
                return "frozen"
        limit = self.spike_sigma * self.delta_std + self._explained()
        if limit <= 0:
            return None
        if self._jump_from is not None:
            self._jump_age += 1
            if abs(y - self._jump_from) < 0.5 * abs(self._jump_size):
                self._jump_from = None
                return "spike"
            if self._jump_age >= self.spike_samples:
                self._jump_from = None  # it stayed: a step of y, not a spike
        if abs(change) > limit and self._jump_from is None:
            self._jump_from = prev
            self._jump_size = change
            self._jump_age = 0
        return None

    def _reset(self) -> None:
        self._prev = None
        self._same = 0
        self._jump_from = None


@dataclass(frozen=True, slots=True)
class LoadCheck:
    """One sample's verdict of the load-disturbance detector.

    Attributes
    ----------
    alarm
        True while a sustained unexplained residual is seen.
    residual
        y − prediction, units of y.
    filtered_residual
        The residual low-pass filtered over the detector's time constant.
    threshold
        The filtered residual's allowed size now, units of y.
    """

    alarm: bool
    residual: float
    filtered_residual: float
    threshold: float


class LoadDisturbanceDetector:
    """A load disturbance during open-loop experiments, one sample at a time.

    The residual r = y − ŷ, ŷ the model's response to the applied u, is low-pass
    filtered over T_f = max(L + ΣT, 5·τ_noise, 5·h)/2; the alarm rises when
    |r_f| exceeds ``n_sigma`` standard deviations of the filtered noise plus
    ``model_uncertainty`` times the recent size of the predicted response, for
    T_f in a row.  So the experiments' own responses, even through a wrong
    model, do not raise it unless they exceed the model's stated uncertainty.

    Parameters
    ----------
    model
        The process model (gain included): the step-test fit, or the operator's
        estimates (then use :meth:`from_estimates`).
    sample_time
        h, s.
    y0, u0
        The stationary operating point at the start.
    noise_std, noise_time_constant
        The measurement noise.
    model_uncertainty
        The relative error of the model's response tolerated (0.25 for a
        step-test model: its gain is known to a few %, its dynamics are a FOPDT's).
    n_sigma
        Standard deviations of the filtered noise tolerated.
    """

    def __init__(
        self,
        model: ProcessModel,
        sample_time: float,
        *,
        y0: float,
        u0: float,
        noise_std: float,
        noise_time_constant: float = 0.0,
        model_uncertainty: float = 0.25,
        n_sigma: float = 5.0,
    ) -> None:
        self.h = check_positive("sample_time", sample_time)
        self.sigma = check_nonnegative("noise_std", noise_std)
        tau = check_nonnegative("noise_time_constant", noise_time_constant)
        self.unc = check_nonnegative("model_uncertainty", model_uncertainty)
        self.n_sigma = check_positive("n_sigma", n_sigma)
        self.y0 = check_finite("y0", y0)
        self.u0 = check_finite("u0", u0)
        # the model's response to u − u0 from rest, one sample at a time
        self._sim = DiscreteStepper(model.discretise(self.h))
        scale = max(model.time_scale(), self.h)
        self.filter_time = 0.5 * max(scale, 5.0 * tau, 5.0 * self.h)
        a = 1.0 - math.exp(-self.h / self.filter_time)
        self._a = a
        phi = _phi(tau, self.h)
        b = 1.0 - a
        # stationary variance of the EMA of AR(1) noise: σ²·a/(2 − a)·(1 + φb)/(1 − φb)
        self.filtered_std = self.sigma * math.sqrt(a / (2 - a) * (1 + phi * b) / (1 - phi * b))
        self._env_decay = math.exp(-self.h / (2.0 * scale))
        self._env = 0.0
        self._rf = 0.0
        self._over = 0
        self._persist = max(1, math.ceil(self.filter_time / self.h))

    @classmethod
    def from_estimates(
        cls,
        estimated_gain: float,
        estimated_delay: float,
        estimated_time_constant: float,
        sample_time: float,
        *,
        y0: float,
        u0: float,
        noise_std: float,
        noise_time_constant: float = 0.0,
    ) -> LoadDisturbanceDetector:
        """Before the step tests, from the operator's crude estimates.

        They are right "by orders of magnitude at least" (the paper): the response
        may be three times the predicted one or a third, and late or early, so
        the experiments' own responses are tolerated up to twice the predicted
        size; a disturbance while u is still (noise estimation, stationarity
        waits) is caught as well as with a good model.
        """
        model = ProcessModel.from_time_constants(
            check_finite("estimated_gain", estimated_gain),
            check_nonnegative("estimated_delay", estimated_delay),
            (check_positive("estimated_time_constant", estimated_time_constant),),
        )
        return cls(
            model,
            sample_time,
            y0=y0,
            u0=u0,
            noise_std=noise_std,
            noise_time_constant=noise_time_constant,
            model_uncertainty=2.0,
        )

    def update(self, y: float, u: float) -> LoadCheck:
        """Feed y[k] (measured before u[k]) and the u[k] then applied."""
        pred = self._sim.output()
        self._env = max(abs(pred), self._env * self._env_decay)
        self._sim.update(u - self.u0)
        if not math.isfinite(y):
            return LoadCheck(False, math.nan, self._rf, math.inf)
        r = y - self.y0 - pred
        self._rf += self._a * (r - self._rf)
        thr = self.n_sigma * self.filtered_std + self.unc * self._env
        thr = max(thr, 1e-12 * max(abs(self.y0), 1.0))
        self._over = self._over + 1 if abs(self._rf) > thr else 0
        return LoadCheck(self._over >= self._persist, r, self._rf, thr)
