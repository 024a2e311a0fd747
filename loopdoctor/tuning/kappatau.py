"""Kappa-tau tables, frequency-response version (Åström & Hägglund, *PID Controllers:
Theory, Design and Tuning*, 2nd ed., ISA 1995, ch. 4, "kappa-tau tuning").

From the static gain Kp and the ultimate point (Ku, Tu), with κ = 1/(Kp·Ku),
each parameter is f(κ) = a0·exp(a1·κ + a2·κ²):

    K/Ku, Ti/Tu, Td/Tu (PID only), b          for Ms = 1.4 and Ms = 2.0.

Two sets of coefficients:

- :data:`ISSUE_TABLES`: the coefficients the project started from, "believed right" for the
  frequency version but not checked against the book here.
- :data:`REFIT_TABLES`: refitted here as Åström & Hägglund did — a0·exp(a1κ + a2κ²)
  fitted by least squares (in log) to Ms-constrained optimal designs (least
  load-step IAE with Ms ≤ 1.4 or 2.0, continuous loop, derivative filter N = 10;
  :func:`refit_table`) on :func:`training_batch`, 25 processes disjoint from the
  benchmark batch.  b is not refitted (it changes neither Ms nor the load
  response): the starting tables' b coefficients are kept.

What was verified (``benchmarks/bench_tuning.py``, the defining property: the
designed Ms is reached on the 22-process benchmark batch with exact Kp, Ku, Tu,
continuous loop, N = 10), number of processes with |Ms − target| ≤ 0.15:

=========  ==============================  ==============================
table      issue coefficients              refitted coefficients
=========  ==============================  ==============================
PID 1.4    18/22, median 1.45, 1.35–1.72   20/22, median 1.44, 1.38–2.60
PID 2.0     8/22, median 2.18, 1.88–∞      13/22, median 2.09, 1.87–∞
PI 1.4     16/22, median 1.37, 1.17–2.17   21/22, median 1.39, 1.26–1.88
PI 2.0      5/22, median 1.86, 1.53–7.22   11/22, median 1.99, 1.61–4.15
=========  ==============================  ==============================

So the issue's PID Ms 1.4 table is verified (its misses: lag-dominant FOPDT with
κ < 0.1 at 1.65–1.70, and an underdamped process outside the tables' class of
monotone step responses); the other three do not reach their Ms: PID 2.0 is too
aggressive (median 2.18; Ms 3.3–4.8 for κ < 0.1), PI 1.4 and PI 2.0 scatter
widely around a low median (their K/Ku at small κ and their common Ti/Tu
(0.90, −4.4, 2.7) for both Ms are what the refit changes most).  Both sets fail
near κ = 1 with derivative action (unstable for Ms 2.0), where PI is advised.
:data:`DEFAULT_TABLES` takes, per table, the set that measured better: the
issue's PID 1.4, the refitted PID 2.0, PI 1.4 and PI 2.0.  κ alone cannot fix
the Ms for small κ (processes with equal κ < 0.1 have optimal K/Ku differing by
a factor of 3), so no table of this form can be exact there.  For PID 1.4 the
refit has two more processes within ±0.15 but fails badly near κ = 1 (Ms 2.6),
where the issue's table stays at 1.36: the issue's table is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from loopdoctor.model import ProcessModel
from loopdoctor.tuning.errors import TuningInputError

__all__ = [
    "DEFAULT_TABLES",
    "ISSUE_TABLES",
    "KAPPA_TAU_TABLES",
    "REFIT_TABLES",
    "KappaTauTable",
    "kappa_tau_ratios",
    "refit_table",
    "training_batch",
]

Coeffs = tuple[float, float, float]
TableSet = dict[tuple[str, float], "KappaTauTable"]


@dataclass(frozen=True, slots=True)
class KappaTauTable:
    """One table: the (a0, a1, a2) of K/Ku, Ti/Tu, Td/Tu and b, and where it comes from."""

    structure: Literal["PI", "PID"]
    ms: float
    k: Coeffs
    ti: Coeffs
    td: Coeffs | None
    b: Coeffs
    source: str = "issue"

    def ratios(self, kappa: float) -> tuple[float, float, float, float]:
        """(K/Ku, Ti/Tu, Td/Tu, b) at κ."""

        def f(c: Coeffs) -> float:
            return c[0] * math.exp(c[1] * kappa + c[2] * kappa * kappa)

        return (f(self.k), f(self.ti), 0.0 if self.td is None else f(self.td), f(self.b))


_B = {
    ("PID", 1.4): (0.58, -1.3, 3.5),
    ("PID", 2.0): (0.25, 0.56, -0.12),
    ("PI", 1.4): (1.1, -0.0061, 1.8),
    ("PI", 2.0): (0.48, 0.40, -0.17),
}

#: The issue's coefficients (frequency version), (structure, Ms) → table.
ISSUE_TABLES: TableSet = {
    ("PID", 1.4): KappaTauTable(
        "PID", 1.4, (0.33, -0.31, -1.0), (0.76, -1.6, -0.36), (0.17, -0.46, -2.1), _B[("PID", 1.4)]
    ),
    ("PID", 2.0): KappaTauTable(
        "PID", 2.0, (0.72, -1.6, 1.2), (0.59, -1.3, 0.38), (0.15, -1.4, 0.56), _B[("PID", 2.0)]
    ),
    ("PI", 1.4): KappaTauTable(
        "PI", 1.4, (0.053, 2.9, -2.6), (0.90, -4.4, 2.7), None, _B[("PI", 1.4)]
    ),
    ("PI", 2.0): KappaTauTable(
        "PI", 2.0, (0.13, 1.9, -1.3), (0.90, -4.4, 2.7), None, _B[("PI", 2.0)]
    ),
}
#: Former name of :data:`ISSUE_TABLES`.
KAPPA_TAU_TABLES = ISSUE_TABLES

#: Refitted by :func:`refit_table` (K, Ti, Td; b kept from the issue).
REFIT_TABLES: TableSet = {
    ("PID", 1.4): KappaTauTable(
        "PID",
        1.4,
        (0.2959, -0.117, -0.17),
        (0.7505, -2.978, 1.754),
        (0.1549, 0.523, -1.183),
        _B[("PID", 1.4)],
        "refit",
    ),
    ("PID", 2.0): KappaTauTable(
        "PID",
        2.0,
        (0.6446, -0.734, 0.354),
        (0.5711, -1.163, 0.361),
        (0.1317, 0.606, -1.319),
        _B[("PID", 2.0)],
        "refit",
    ),
    ("PI", 1.4): KappaTauTable(
        "PI", 1.4, (0.1057, 0.695, -0.272), (1.3356, -5.154, 3.361), None, _B[("PI", 1.4)], "refit"
    ),
    ("PI", 2.0): KappaTauTable(
        "PI", 2.0, (0.2277, 1.136, -0.66), (1.1249, -3.203, 1.837), None, _B[("PI", 2.0)], "refit"
    ),
}

#: Per table, the set that reached its Ms better on the benchmark batch.
DEFAULT_TABLES: TableSet = {
    ("PID", 1.4): ISSUE_TABLES[("PID", 1.4)],
    ("PID", 2.0): REFIT_TABLES[("PID", 2.0)],
    ("PI", 1.4): REFIT_TABLES[("PI", 1.4)],
    ("PI", 2.0): REFIT_TABLES[("PI", 2.0)],
}

TABLE_SETS: dict[str, TableSet] = {
    "default": DEFAULT_TABLES,
    "issue": ISSUE_TABLES,
    "refit": REFIT_TABLES,
}

#: The range of κ the tables were derived on (Åström & Hägglund 1995).
KAPPA_RANGE = (0.0, 1.0)


def kappa_tau_ratios(
    kappa: float, ms: float, structure: str = "PID", tables: str = "default"
) -> tuple[tuple[float, float, float, float], str | None]:
    """(K/Ku, Ti/Tu, Td/Tu, b) for κ and a target Ms, with a note when interpolated.

    ``tables`` is "default", "issue" or "refit" (see the module docstring).

    For 1.4 < Ms < 2.0 each parameter is interpolated linearly in log between the
    two tables, with weight (1/1.4 − 1/Ms)/(1/1.4 − 1/2); outside [1.4, 2.0] the
    nearest table is used (the caller rescales K to the target Ms when it can).
    """
    if structure not in ("PI", "PID"):
        raise TuningInputError("structure", structure, 'must be "PI" or "PID"')
    if not (math.isfinite(kappa) and kappa > 0):
        raise TuningInputError("kappa", kappa, "κ = 1/(Kp·Ku) must be > 0")
    if tables not in TABLE_SETS:
        raise TuningInputError("tables", tables, "must be one of " + ", ".join(TABLE_SETS))
    lo = TABLE_SETS[tables][(structure, 1.4)].ratios(kappa)
    hi = TABLE_SETS[tables][(structure, 2.0)].ratios(kappa)
    if abs(ms - 1.4) < 1e-9:
        return lo, None
    if abs(ms - 2.0) < 1e-9:
        return hi, None
    if ms < 1.4:
        return lo, f"Ms = {ms:g} is below the tables (1.4, 2.0): the Ms 1.4 table is used"
    if ms > 2.0:
        return hi, f"Ms = {ms:g} is above the tables (1.4, 2.0): the Ms 2.0 table is used"
    w = (1 / 1.4 - 1 / ms) / (1 / 1.4 - 1 / 2.0)
    out = []
    for a, c in zip(lo, hi, strict=True):
        out.append(0.0 if a <= 0 or c <= 0 else math.exp((1 - w) * math.log(a) + w * math.log(c)))
    return (out[0], out[1], out[2], out[3]), (
        f"Ms = {ms:g} lies between the tables: parameters interpolated (weight {w:.2f} on Ms 2.0)"
    )


# --------------------------------------------------------------------------- refitting


def training_batch() -> list[ProcessModel]:
    """Processes the tables are refitted on (after Åström & Hägglund's test batch).

    Disjoint from the benchmark batch (``benchmarks/batch.py``): e^{−s}/(1 + sT)
    and e^{−s}/(1 + sT)² for T from 0.1 to 30, 1/(1 + s)^n for n = 3…8,
    1/((1 + s)(1 + αs)(1 + α²s)(1 + α³s)) and (1 − αs)/(1 + s)³.
    """
    out: list[ProcessModel] = []
    for T in (0.1, 0.3, 0.7, 1.5, 3.0, 7.0, 15.0, 30.0):
        out.append(ProcessModel.fopdt(1.0, 1.0, T))
    for T in (0.1, 0.3, 1.0, 3.0, 10.0):
        out.append(ProcessModel.from_time_constants(1.0, 1.0, (T, T)))
    for n in (3, 5, 6, 7):
        out.append(ProcessModel.from_time_constants(1.0, 0.0, (1.0,) * n))
    for a in (0.2, 0.5, 0.7):
        out.append(ProcessModel.from_time_constants(1.0, 0.0, (1.0, a, a * a, a**3)))
    for a in (0.1, 0.3, 0.6, 1.0, 2.0):
        out.append(ProcessModel.from_time_constants(1.0, 0.0, (1.0, 1.0, 1.0), (-a,)))
    return out


def refit_table(
    ms: float, structure: str, models: list[ProcessModel] | None = None
) -> tuple[Coeffs, Coeffs, Coeffs | None, list[tuple[float, float, float, float]]]:
    """Fit a0·exp(a1κ + a2κ²) to Ms-constrained optimal designs, as Åström & Hägglund did.

    For each process the PI/PID with the least load IAE under Ms ≤ ``ms``
    (continuous loop, N = 10; :func:`best_pid_for_ms`) gives K/Ku, Ti/Tu, Td/Tu
    at its κ; log of each is fitted by linear least squares in (1, κ, κ²).
    Returns the (a0, a1, a2) of K/Ku, Ti/Tu, Td/Tu (None for PI) and the data.
    Takes about a minute.
    """
    import numpy as np

    from loopdoctor.tuning.optimal import best_pid_for_ms

    data: list[tuple[float, float, float, float]] = []
    for m in models if models is not None else training_batch():
        up = m.ultimate_point()
        opt = best_pid_for_ms(m, ms, 0.0, structure=structure).controller
        kappa = 1.0 / (abs(m.gain) * up.gain)
        assert opt.Ti is not None
        data.append((kappa, abs(opt.K) / up.gain, opt.Ti / up.period, opt.Td / up.period))
    arr = np.array(data)
    design = np.column_stack([np.ones(len(arr)), arr[:, 0], arr[:, 0] ** 2])

    def fit(col: int) -> Coeffs:
        y = np.log(np.maximum(arr[:, col], 1e-6))
        c, *_ = np.linalg.lstsq(design, y, rcond=None)
        return (round(float(math.exp(c[0])), 4), round(float(c[1]), 3), round(float(c[2]), 3))

    return fit(1), fit(2), (fit(3) if structure == "PID" else None), data
