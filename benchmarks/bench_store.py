"""Session store: the cost of recording, per sample, per checkpoint, and against a scan loop.

Budget: recording costs under 10 % of a commission run's CPU; a
commission run simulates about 5 000 samples with analysis in well under 2 s,
so about 20 µs per sample at most.

Rows:

- ``append_sample``: the buffered call alone (no commit), µs per sample;
- ``checkpoint, N buffered``: one commit of N buffered samples and a realistic
  state blob (the simulated plant's and the real-time layer's state), µs;
- ``recorded sample, checkpoint every N``: append + the share of one
  checkpoint, µs per sample;
- ``commission-like session``: 5 000 samples, a checkpoint every 64 samples
  and at each of 40 step changes, 200 chart records, 30 events, 10
  experiments, 5 actions, finish and close: total CPU ms and µs per sample;
- ``scan loop`` rows: 5 000 scans of the project's ScanLoop (simulated plant +
  real-time layer, no charts, no analysis) without and with the store as a
  recorder checkpointing every 64 samples: the overhead against a bare scan
  loop, a harsher denominator than a whole commission run;
- ``commission run`` rows: the runtime's whole commission procedure
  (``loopdoctor.runtime.session.run_session`` on ``examples/paper.toml``:
  charts, experiments, analysis, tuning) without a session file and with one
  (samples, chart records, experiments, events, checkpoints at every step
  change and every 250 samples, the chart drawing, finish): the issue's measure.

CPU is ``time.process_time`` (the process's own CPU, not the disk's wait); the
median of several repeats is shown.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from loopdoctor.control.realtime import RealTimeController
from loopdoctor.loopfile import SimulatedPlantConfig, load_loopfile
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime.scan import ScanLoop, ScanSample
from loopdoctor.store import SessionStore

EXAMPLE = Path(__file__).resolve().parents[1] / "loopdoctor" / "examples" / "paper.toml"
REPEATS = 5
N = 5000


def _median_cpu(fn: Callable[[], Any], repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def _new_store(d: Path, name: str) -> SessionStore:
    path = d / f"{name}.db"
    return SessionStore.create(
        path,
        loop_text=EXAMPLE.read_text(),
        loop_source=str(EXAMPLE),
        command="bench",
        argv=[],
        meta={},
        overwrite=True,
    )


def _plant_and_rt() -> tuple[SimulatedPlant, RealTimeController]:
    loop = load_loopfile(EXAMPLE)
    assert isinstance(loop.plant, SimulatedPlantConfig)
    plant = SimulatedPlant(loop.plant, u0=loop.setup.operating_point_u)
    rt = RealTimeController(
        sample_time=loop.plant.sample_time,
        output_limits=loop.setup.output_limits,
        u0=loop.setup.operating_point_u,
    )
    return plant, rt


def _state() -> dict[str, Any]:
    plant, rt = _plant_and_rt()
    return {"plant": plant.state(), "rt": rt.state(), "chart": {"active": ["Relay"], "t": 12.0}}


def bench_append(d: Path) -> float:
    store = _new_store(d, "append")
    n = 50_000

    def run() -> None:
        base = store.k_last + 1 if store.k_last is not None else 0
        for k in range(base, base + n):
            store.append_sample(k, k * 1.0, 50.0 + math.sin(k), 50.0, 40.0, 40.0, "auto", "good")

    cpu = _median_cpu(run, 3)
    store.close()
    return cpu / n * 1e6


def bench_checkpoint(d: Path, buffered: int) -> float:
    store = _new_store(d, f"cp{buffered}")
    state = _state()
    k = -1
    times = []
    for _ in range(200):
        for _ in range(buffered):
            k += 1
            store.append_sample(k, k * 1.0, 50.0, 50.0, 40.0, 40.0, "auto", "good")
        t0 = time.process_time()
        store.checkpoint(max(k, 0), max(k, 0) * 1.0, state)
        times.append(time.process_time() - t0)
    store.close()
    return statistics.median(times) * 1e6


def bench_commission_like(d: Path) -> float:
    state = _state()

    def run() -> None:
        store = _new_store(d, "commission")
        steps = set(range(0, N, N // 40))
        exp = None
        for k in range(N):
            t = float(k)
            if k in steps:
                store.append_chart_record(k, t, "installation", ["T"], ["S"], ["P"])
                store.append_chart_record(k, t, "steps", ["T2"], ["S2"], ["P2"])
                if exp is not None:
                    store.end_experiment(exp, k, t, "done", {"static_gain": 0.9}, None)
                    exp = None
                if (k // (N // 40)) % 4 == 0:
                    exp = store.begin_experiment("steps", k, t, {"size": 5.0})
            store.append_sample(k, t, 50.0 + math.sin(k), 50.0, 40.0, 40.0, "auto", "good")
            if k % 167 == 0:
                store.record_event(k, t, "status", {"ne107": "good"})
            if k % 1000 == 0:
                store.record_action(k, t, "unattended", "unattended", "confirm", {})
            if k in steps or k % 64 == 63:
                store.checkpoint(k, t, state)
        store.finish("tuned", {"outcome": "tuned"}, float(N))
        store.close()

    return _median_cpu(run)


def bench_scan_loop(d: Path, with_store: bool) -> float:
    def run() -> None:
        plant, rt = _plant_and_rt()
        recorders: list[Any] = []
        store = None
        if with_store:
            store = _new_store(d, "scan")

            class Checkpointing:
                def record(self, s: ScanSample) -> None:
                    assert store is not None
                    store.record(s)
                    if s.k % 64 == 63:
                        store.checkpoint(s.k, s.t, {"plant": plant.state(), "rt": rt.state()})

            recorders.append(Checkpointing())
        loop = ScanLoop(plant, rt, recorders=recorders)
        rt.set_manual(45.0)
        loop.run(samples=N)
        if store is not None:
            store.close()

    return _median_cpu(run)


def bench_commission_run(d: Path) -> tuple[float, float, int]:
    """CPU s of a whole commission run without and with the store (alternating), samples."""
    from loopdoctor.runtime.session import SessionOptions, run_session

    loop = load_loopfile(EXAMPLE)
    without: list[float] = []
    with_db: list[float] = []
    samples = 0
    for i in range(REPEATS):
        for store in (False, True):
            db = d / f"commission-{i}.db" if store else None
            t0 = time.process_time()
            out = run_session(loop, SessionOptions(command="commission", db=db))
            (with_db if store else without).append(time.process_time() - t0)
            samples = out.samples
    return statistics.median(without), statistics.median(with_db), samples


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rows: list[tuple[str, str]] = []
        append = bench_append(d)
        rows.append(("append_sample (buffered), µs/sample", f"{append:.2f}"))
        for buffered in (0, 64, 1000):
            cp = bench_checkpoint(d, buffered)
            rows.append((f"checkpoint, {buffered} samples buffered, µs", f"{cp:.0f}"))
            if buffered:
                label = f"recorded sample, checkpoint every {buffered}, µs/sample"
                rows.append((label, f"{append + cp / buffered:.2f}"))
        total = bench_commission_like(d)
        rows.append((f"commission-like session ({N} samples), CPU ms", f"{total * 1e3:.1f}"))
        rows.append(("commission-like session, µs/sample", f"{total / N * 1e6:.2f}"))
        bare = bench_scan_loop(d, with_store=False)
        recorded = bench_scan_loop(d, with_store=True)
        rows.append((f"scan loop, {N} scans, no store, CPU ms", f"{bare * 1e3:.1f}"))
        rows.append(
            (f"scan loop, {N} scans, store + checkpoint/64, CPU ms", f"{recorded * 1e3:.1f}")
        )
        rows.append(
            ("recording overhead vs. the bare scan loop", f"{(recorded - bare) / bare * 100:.1f} %")
        )
        rows.append(("recording, µs/sample in the scan loop", f"{(recorded - bare) / N * 1e6:.2f}"))
        plain, stored, n = bench_commission_run(d)
        rows.append(
            (f"commission run ({n} samples), no session file, CPU ms", f"{plain * 1e3:.0f}")
        )
        rows.append(
            (f"commission run ({n} samples), with session file, CPU ms", f"{stored * 1e3:.0f}")
        )
        rows.append(
            ("recording share of a commission run", f"{(stored - plain) / plain * 100:.1f} %")
        )
    width = max(len(r[0]) for r in rows)
    print(f"| {'measure'.ljust(width)} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for name, value in rows:
        print(f"| {name.ljust(width)} | {value} |")
