"""Valve diagnosis of the installation procedure: backlash, stiction or healthy (not timed in CI).

Each case runs the procedure as the supervisor does, on a simulated plant:
``run_session`` up to the end of the step series (the noise record, the
first-step sizing and the four steps, with the charts' own stationarity tests),
then the same plant continues with the ramp test of :func:`design_ramp` (with
the noise estimate, so with its probing steps), sampled as the ramp chart
drives it; the step series and the ramp are then analysed in one fit
(``analyse_ramp(..., ramp_start=...)``) and :func:`classify_valve` gives the
verdict.  The ramp alone (``previous_direction`` known, no step data) is
scored too, as the supervision's diagnosis would use it.

Cases: the paper's loop (G = 0.9 e^{-10s}/(1+10s)^3, h = 1 s, noise 0.22 through
a 10 s filter) with a backlash valve (d = 2 %), a Choudhury stiction valve
(S = 2 %, J = 1 %) and a linear valve, seeds 1…N (``LOOPDOCTOR_BENCH_SEEDS``,
default 20); and the shared batch (``benchmarks/batch.py``: 22 processes × the
three valves × noise 5, 10, 20 % of the gain, seed 1); and loops the method was
not developed on (``variants``): the paper's process with other valve sizes
(d = 0.8, 4 %; S, J = 1, 0.5 / 4, 2 / 3, 3 / 2.5, 0.5), a noise filter as slow as the
process (30 s), a coarse sample time (h = 5 s) and a white, larger noise, seeds 1–3.
``LOOPDOCTOR_BENCH_VALVE`` = ``paper``, ``batch``, ``variants`` or ``all`` (default)
picks them.

Scores: the verdict's kind per true valve (right, and what it was called
instead), false alarms on linear valves, the errors of d, S and J (% of
travel), the ramp's duration (against the paper's plain ramp of the same loop)
and the analysis CPU time.  Run: ``python -m benchmarks valve``.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.batch import BACKLASH, BATCH, NOISE_LEVELS, SLIP_JUMP, STICTION, VALVES
from loopdoctor.analysis.ramp import PROBE_COUNT, RampDesign, analyse_ramp, design_ramp
from loopdoctor.analysis.valve_verdict import classify_valve
from loopdoctor.loopfile import LoopFile, load_loopfile, parse_loopfile
from loopdoctor.model import ProcessModel
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime.session import SessionOptions, run_session

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PAPER = {
    "backlash": "paper-backlash.toml",
    "stiction": "paper-stiction.toml",
    "linear": "paper.toml",
}


@dataclass(frozen=True, slots=True)
class Case:
    """One scored run."""

    name: str
    valve: str
    noise: float
    joint: str
    ramp_only: str
    d: float
    d_unc: float
    S: float
    J: float
    ramp_time: float
    plain_ramp_time: float
    time_scale: float
    cpu_joint: float
    cpu_ramp: float
    max_dev_y: float
    allowed_y: float


def _seeded(path: Path, seed: int) -> LoopFile:
    text = path.read_text().replace("seed = 1", f"seed = {seed}")
    return parse_loopfile(text, source=f"{path.name}:seed {seed}")


def _ramp_command(design: RampDesign, h: float) -> np.ndarray:
    # the ramp chart commands u(t + h) at the chart time t of each scan
    tt = np.arange(0.0, design.duration, h) + h
    return np.array([design.command(float(x)) for x in tt])


def run_case(loop: LoopFile, name: str, valve: str, noise: float) -> Case:
    """The procedure up to the verdict on one loop."""
    out = run_session(loop, SessionOptions(stop_when=lambda d: d.results.step_test is not None))
    data = out.supervisor.data
    assert data.results.step_test is not None
    st = data.results.step_test.as_dict()
    t = np.asarray(data.history.t)
    y = np.asarray(data.history.y)
    u = np.asarray(data.history.u)
    h = loop.plant.sample_time
    # the same plant, replayed to the end of the step series, runs the ramp
    assert loop.plant.type == "simulated"
    plant = SimulatedPlant(loop.plant, loop.setup.operating_point_u)  # type: ignore[arg-type]
    for uk in u:
        plant.read()
        plant.write(float(uk))
        plant.advance()
    setup = loop.setup
    kw = {
        "u0": data.u0,
        "static_gain": data.gain,
        "dead_time": max(data.dead_time, 0.0),
        "time_constant": max(data.time_constant, h),
        "allowed_deviation_y": setup.allowed_deviation_y,
        "allowed_deviation_u": setup.allowed_deviation_u,
        "output_limits": setup.output_limits,
        "direction": int(st["direction"]),
    }
    design = design_ramp(
        **kw,  # type: ignore[arg-type]
        noise_std=data.noise,
        noise_time_constant=data.noise_time_constant,
        sample_time=h,
        probe_count=PROBE_COUNT,
    )
    plain = design_ramp(**kw, probe_count=0)  # type: ignore[arg-type]
    ur = _ramp_command(design, h)
    yr = np.empty(ur.size)
    for k, uk in enumerate(ur):
        yr[k] = plant.read().y
        plant.write(float(uk))
        plant.advance()
    tr = t[-1] + h + np.arange(ur.size) * h
    model = ProcessModel.from_time_constants(
        data.gain, max(data.dead_time, 0.0), (max(data.time_constant, h),)
    )
    common = {
        "model": model,
        "noise_std": data.noise,
        "noise_time_constant": data.noise_time_constant,
        "allowed_deviation_u": setup.allowed_deviation_u,
        "hysteresis_hint": st["backlash"],
    }
    # the step series starts where its first step's stationary 'before' does
    steps = np.flatnonzero(np.diff(u) != 0) + 1
    k0 = max(0, int(steps[0]) - round(2 * data.time_scale / h)) if steps.size else 0
    c0 = time.process_time()
    joint = analyse_ramp(
        np.r_[t[k0:], tr],
        np.r_[y[k0:], yr],
        np.r_[u[k0:], ur],
        ramp_start=float(tr[0]),
        **common,  # type: ignore[arg-type]
    )
    verdict = classify_valve(st, joint)
    c1 = time.process_time()
    alone = analyse_ramp(tr, yr, ur, previous_direction=-int(st["direction"]), **common)  # type: ignore[arg-type]
    v_alone = classify_valve(st, alone)
    c2 = time.process_time()
    y0 = data.y0 if data.y0 is not None else float(y[0])
    return Case(
        name=name,
        valve=valve,
        noise=noise,
        joint=verdict.kind,
        ramp_only=v_alone.kind,
        d=verdict.backlash,
        d_unc=verdict.backlash_uncertainty,
        S=verdict.stiction,
        J=verdict.slip_jump,
        ramp_time=design.duration,
        plain_ramp_time=plain.duration,
        time_scale=data.time_scale,
        cpu_joint=c1 - c0,
        cpu_ramp=c2 - c1,
        max_dev_y=float(np.max(np.abs(yr - y0))),
        allowed_y=setup.allowed_deviation_y,
    )


def _truth(valve: str) -> str:
    return {"linear": "none", "backlash": "backlash", "stiction": "stiction"}[valve.split()[0]]


#: Loops the method was not tuned on: (name, valve label, loop-file edits).
VARIANTS: list[tuple[str, str, dict[str, str]]] = [
    (
        "d 0.8",
        "backlash 0.8",
        {'model = "backlash"\nbacklash = 2.0': 'model = "backlash"\nbacklash = 0.8'},
    ),
    (
        "d 4",
        "backlash 4",
        {'model = "backlash"\nbacklash = 2.0': 'model = "backlash"\nbacklash = 4.0'},
    ),
    (
        "S1 J0.5",
        "stiction 1/0.5",
        {"stiction = 2.0\nslip_jump = 1.0": "stiction = 1.0\nslip_jump = 0.5"},
    ),
    (
        "S4 J2",
        "stiction 4/2",
        {"stiction = 2.0\nslip_jump = 1.0": "stiction = 4.0\nslip_jump = 2.0"},
    ),
    (
        "S3 J3",
        "stiction 3/3",
        {"stiction = 2.0\nslip_jump = 1.0": "stiction = 3.0\nslip_jump = 3.0"},
    ),
    (
        "S2.5 J0.5",
        "stiction 2.5/.5",
        {"stiction = 2.0\nslip_jump = 1.0": "stiction = 2.5\nslip_jump = 0.5"},
    ),
]
#: Noise and sampling variants, applied to each valve of the paper's loop.
CONDITIONS: list[tuple[str, dict[str, str]]] = [
    ("noise 30 s", {"time_constant = 10.0": "time_constant = 30.0"}),
    ("h = 5 s", {"sample_time = 1.0": "sample_time = 5.0"}),
    ("white 0.4", {"std = 0.22\ntime_constant = 10.0": "std = 0.4\ntime_constant = 0.0"}),
]


def _edited(file: str, edits: dict[str, str], seed: int) -> LoopFile:
    text = (EXAMPLES / file).read_text().replace("seed = 1", f"seed = {seed}")
    for old, new in edits.items():
        if old not in text:
            raise KeyError(f"{old!r} not in {file}")
        text = text.replace(old, new)
    return parse_loopfile(text, source=f"{file}:{edits}:{seed}")


def variants(seeds: int = 3) -> list[Case]:
    """The paper's process with other valves, noise and sample times."""
    out: list[Case] = []
    for seed in range(1, seeds + 1):
        for name, label, edits in VARIANTS:
            file = PAPER["backlash" if label.startswith("backlash") else "stiction"]
            c = run_case(_edited(file, edits, seed), f"{name} s{seed}", label, 0.22)
            out.append(c)
            print(_row(c), flush=True)
        for cond, edits in CONDITIONS:
            for valve, file in PAPER.items():
                c = run_case(_edited(file, edits, seed), f"{cond} s{seed}", valve, 0.22)
                out.append(c)
                print(_row(c), flush=True)
    return out


def _row(c: Case) -> str:
    mark = "" if c.joint == _truth(c.valve) else " <-- wrong"
    return (
        f"{c.name:<16} {c.valve:<9} {c.noise:>5.2f} | {c.joint:<8} {c.ramp_only:<8} | "
        f"{c.d:>6.3f} {c.d_unc:>5.3f} {c.S:>6.3f} {c.J:>6.3f} | "
        f"{c.ramp_time / c.time_scale:>5.1f} {c.ramp_time / c.plain_ramp_time:>5.2f} | "
        f"{c.cpu_joint:>5.2f} {c.cpu_ramp:>5.2f} | {c.max_dev_y / c.allowed_y:>4.2f}{mark}"
    )


def summarise(title: str, cases: list[Case]) -> None:
    """Accuracy per valve kind, false alarms, size errors, time."""
    print(f"\n{title}: {len(cases)} runs")
    print(f"{'valve':<9} {'runs':>4} | {'joint right':>11} {'called':<28} | {'ramp alone':>10}")
    for valve in VALVES:
        cs = [c for c in cases if c.valve.split()[0] == valve]
        if not cs:
            continue
        truth = _truth(valve)
        right = sum(c.joint == truth for c in cs)
        alone = sum(c.ramp_only == truth for c in cs)
        called = Counter(c.joint for c in cs if c.joint != truth)
        calls = ", ".join(f"{k} {n}" for k, n in called.items()) or "-"
        print(
            f"{valve:<9} {len(cs):>4} | {right:>4} ({100 * right / len(cs):5.1f} %) {calls:<28} | "
            f"{alone:>4} ({100 * alone / len(cs):5.1f} %)"
        )
    # sizes are scored on the standard valves (d = 2, S = 2, J = 1)
    bl = [c for c in cases if c.valve == "backlash" and c.joint == "backlash"]
    sc = [c for c in cases if c.valve == "stiction" and c.joint == "stiction"]
    if bl:
        err = np.array([c.d - BACKLASH for c in bl])
        within = int(np.sum(np.abs(err) <= 0.05 * BACKLASH))
        rms = math.sqrt(np.mean(err**2))
        print(
            f"backlash d − {BACKLASH}: bias {err.mean():+.3f}, rms {rms:.3f}, "
            f"worst {err[np.argmax(np.abs(err))]:+.3f}; within 5 %: {within} of {len(bl)}; "
            f"mean reported s.e. {np.mean([c.d_unc for c in bl]):.3f}"
        )
    if sc:
        es = np.array([c.S - STICTION for c in sc])
        ej = np.array([c.J - SLIP_JUMP for c in sc])
        print(
            f"stiction S − {STICTION}: bias {es.mean():+.3f}, rms {math.sqrt(np.mean(es**2)):.3f}; "
            f"J − {SLIP_JUMP}: bias {ej.mean():+.3f}, rms {math.sqrt(np.mean(ej**2)):.3f}"
        )
    rt = np.array([c.ramp_time / c.time_scale for c in cases])
    ratio = np.array([c.ramp_time / c.plain_ramp_time for c in cases])
    cpu = np.array([c.cpu_joint for c in cases])
    over = sum(c.max_dev_y > c.allowed_y for c in cases)
    print(
        f"ramp test: {rt.mean():.1f} time scales (L + T) on average, {ratio.mean():.2f}× the plain "
        f"ramp (max {ratio.max():.2f}×); y left the allowed band in {over} runs; "
        f"joint analysis CPU mean {cpu.mean():.2f} s, max {cpu.max():.2f} s"
    )


def _header() -> None:
    print(
        f"{'loop':<16} {'valve':<9} {'noise':>5} | {'joint':<8} {'ramp':<8} | "
        f"{'d':>6} {'s.e.':>5} {'S':>6} {'J':>6} | {'T/Tar':>5} {'×pl':>5} | "
        f"{'cpu j':>5} {'cpu r':>5} | {'dev':>4}"
    )


def main() -> None:
    which = os.environ.get("LOOPDOCTOR_BENCH_VALVE", "all")
    seeds = int(os.environ.get("LOOPDOCTOR_BENCH_SEEDS", "20"))
    t0 = time.perf_counter()
    if which in ("paper", "all"):
        _header()
        paper: list[Case] = []
        for valve, file in PAPER.items():
            for seed in range(1, seeds + 1):
                c = run_case(_seeded(EXAMPLES / file, seed), f"paper s{seed}", valve, 0.22)
                paper.append(c)
                print(_row(c), flush=True)
        summarise("The paper's loop at its noise (0.22, filtered 10 s)", paper)
    if which in ("batch", "all"):
        print()
        _header()
        batch: list[Case] = []
        for case in BATCH:
            for valve in VALVES:
                for noise in NOISE_LEVELS:
                    c = run_case(case.loopfile(valve, noise), case.name, valve, noise)
                    batch.append(c)
                    print(_row(c), flush=True)
        summarise("The batch (22 processes × 3 valves × 3 noise levels)", batch)
    if which in ("variants", "all"):
        print()
        _header()
        summarise("Variants of the paper's loop (valve sizes, noise, sampling)", variants())
    print(f"\n{time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    # a single loop file: python -m benchmarks.bench_valve FILE [valve]
    import sys

    if len(sys.argv) > 1:
        lf = load_loopfile(sys.argv[1])
        _header()
        print(
            _row(
                run_case(lf, Path(sys.argv[1]).stem, sys.argv[2] if len(sys.argv) > 2 else "?", 0.0)
            )
        )
    else:
        main()
