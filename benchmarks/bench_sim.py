"""Closed-loop simulation speed: loopdoctor's two paths against python-control.

The same loop in all three: the paper's process 0.9 e^{-10s}/(1+10s)^3 at h = 1 s,
a Choudhury stiction valve (S = 2, J = 1), filtered measurement noise (std 0.22,
10 s), a PI controller in automatic, 10 000 samples.  python-control gets a
discrete-time ``nlsys`` (dt = h) whose state holds the ZOH-discretised process,
the delay as a buffer of past valve positions, the valve and the PID; the noise
is its input.  loopdoctor runs it through the general scan loop (ScanLoop +
SimulatedPlant + RealTimeController, the supervisor's path, one sample per call
of the compiled kernel of :mod:`loopdoctor.plant.kernel`) and through the batch
path (:func:`loopdoctor.runtime.simulate.simulate_batch`: the same kernel, many
samples per call; what-if runs, bulk data).  All compute the same sequence
(checked), then are timed: best of several runs, interleaved, wall and CPU time
(of the calling thread: idle BLAS threads spinning after a numpy call would
otherwise be counted).  The batch path's first call in a process also
discretises the process (cached afterwards); it is timed separately with the
cache cleared ("cold").  Numba's compilation is cached on disk (``cache=True``):
:func:`compile_cost` measures a first call in a fresh interpreter with an empty
cache and with a warm one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from loopdoctor.control.params import PIDParameters
from loopdoctor.control.realtime import RealTimeController
from loopdoctor.loopfile import (
    NoiseConfig,
    ProcessConfig,
    SimulatedPlantConfig,
    ValveConfig,
)
from loopdoctor.plant.process import discretise
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime.scan import ScanLoop, ScanSample
from loopdoctor.runtime.simulate import simulate_batch

N = 10_000
H = 1.0
U0 = 40.0
PI = PIDParameters(K=0.5, Ti=30.0, Td=0.0, b=1.0)


def _config() -> SimulatedPlantConfig:
    return SimulatedPlantConfig(
        sample_time=H,
        process=ProcessConfig(gain=0.9, delay=10.0, time_constants=(10.0, 10.0, 10.0), bias=14.0),
        seed=1,
        noise=NoiseConfig(std=0.22, time_constant=10.0),
        valve=ValveConfig(model="stiction", stiction=2.0, slip_jump=1.0),
    )


class _Ys:
    def __init__(self) -> None:
        self.y: list[float] = []

    def record(self, s: ScanSample) -> None:
        self.y.append(s.y)


def run_loopdoctor() -> tuple[float, np.ndarray, np.ndarray]:
    """(seconds, y, noise) of N samples through ScanLoop."""
    t0 = time.perf_counter()
    plant = SimulatedPlant(_config(), u0=U0)
    rt = RealTimeController(sample_time=H, output_limits=(0.0, 100.0), u0=U0)
    rt.set_auto(PI, setpoint=50.0)
    plant.installed()
    ys = _Ys()
    noise = np.empty(N)

    class _Noise:
        i = 0

        def record(self, s: ScanSample) -> None:
            noise[self.i] = plant.noise
            self.i += 1

    scan = ScanLoop(plant, rt, recorders=[ys, _Noise()])
    scan.run(samples=N)
    return time.perf_counter() - t0, np.array(ys.y), noise


def run_python_control(noise: np.ndarray) -> tuple[float, np.ndarray]:
    """(seconds, y) of the same loop as a discrete python-control nlsys."""
    import control as ct

    t0 = time.perf_counter()
    proc = discretise(_config().process, H)  # only for its exact Φ, Γ, C
    Phi = np.array(proc.phi)
    G0 = np.array(proc.gamma0)
    C = np.array(proc.c)
    m = proc.delay_samples  # 10: integer delay, so only Γ0 is used
    n = Phi.shape[0]
    K, Ti = PI.K, PI.Ti
    assert Ti is not None
    tt = Ti
    lo, hi = 0.0, 100.0
    lag, brk = 0.5, 1.5
    # state: process x (n) | buffer of m + 1 past valve positions | valve x, moving, dir,
    # u_prev | PID integral
    nb = m + 1
    nstates = n + nb + 4 + 1

    def update(t: float, z: np.ndarray, inp: np.ndarray, params: dict[str, float]) -> np.ndarray:
        x = z[:n]
        buf = z[n : n + nb]
        xv, moving, direction, u_prev = z[n + nb : n + nb + 4]
        integ = z[-1]
        y = 14.0 + C @ x + inp[0]
        r = 50.0
        v = K * (r - y) + integ
        u = min(max(v, lo), hi)
        integ = integ + K * H / Ti * (r - y) + H / tt * (u - v)
        du = u - u_prev
        s = 1.0 if du > 0 else -1.0 if du < 0 else 0.0
        if moving and s != 0 and s == direction:
            xv = u - s * lag
        else:
            moving = 0.0
            off = u - xv
            if s != 0 and ((off > brk and s > 0) or (off < -brk and s < 0)):
                moving, direction, xv = 1.0, s, u - s * lag
        xn = Phi @ x + G0 * buf[1]
        buf = np.r_[buf[1:], xv]
        out: np.ndarray = np.r_[xn, buf, xv, moving, direction, u, integ]
        return out

    def output(t: float, z: np.ndarray, inp: np.ndarray, params: dict[str, float]) -> np.ndarray:
        return np.array([14.0 + C @ z[:n] + inp[0]])

    sys = ct.nlsys(update, output, states=nstates, inputs=1, outputs=1, dt=H)
    z0 = np.r_[proc.steady_state(U0), np.full(nb, U0), U0, 0.0, 0.0, U0, U0]
    T = np.arange(N) * H
    resp = ct.input_output_response(sys, T, noise[None, :], z0)
    return time.perf_counter() - t0, np.asarray(resp.outputs).reshape(-1)


def run_batch() -> tuple[float, np.ndarray]:
    """(seconds, y) of N samples through the batch path."""
    t0 = time.perf_counter()
    res = simulate_batch(_config(), N, u0=U0, output_limits=(0.0, 100.0), pid=PI, setpoint=50.0)
    return time.perf_counter() - t0, res.y


_FIRST_CALL = (
    "import time; t0 = time.perf_counter(); "
    "from benchmarks.bench_sim import run_batch; run_batch(); "
    "print(time.perf_counter() - t0)"
)


def compile_cost() -> tuple[float, float]:
    """(s, s): import + first batch run in a fresh interpreter, empty and warm numba cache."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": root}
        for _ in range(2):
            done = subprocess.run(
                [sys.executable, "-c", _FIRST_CALL],
                env=env,
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            )
            out.append(float(done.stdout.split()[-1]))
    return out[0], out[1]


def _timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(best wall s, best CPU s) of ``repeats`` calls."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        c0 = time.thread_time()
        w0 = time.perf_counter()
        fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.thread_time() - c0)
    return wall, cpu


def main() -> None:
    # cold: the first batch run with the discretisation not yet cached
    discretise.cache_clear()
    c0 = time.thread_time()
    cold_wall, y_fu = run_batch()
    cold_cpu = time.thread_time() - c0
    _, y_ld, noise = run_loopdoctor()
    _, y_pc = run_python_control(noise)
    agree_pc = float(np.max(np.abs(y_ld - y_pc)))
    agree_fu = float(np.max(np.abs(y_ld - y_fu)))
    best = {"scan": (np.inf, np.inf), "batch": (np.inf, np.inf), "pc": (np.inf, np.inf)}
    runs: dict[str, Callable[[], object]] = {
        "scan": run_loopdoctor,
        "batch": run_batch,
        "pc": lambda: run_python_control(noise),
    }
    for _ in range(3):  # interleaved, so that a burst of load hits all alike
        for name, fn in runs.items():
            w, c = _timed(fn, 1 if name == "pc" else 3)
            best[name] = (min(best[name][0], w), min(best[name][1], c))
    pc_w, pc_c = best["pc"]
    rows = [
        ("loopdoctor ScanLoop (general path)", *best["scan"]),
        ("loopdoctor batch kernel (warm)", *best["batch"]),
        ("loopdoctor batch kernel (cold: discretisation not cached)", cold_wall, cold_cpu),
        ("python-control nlsys (dt = h)", pc_w, pc_c),
    ]
    print("| simulator | wall s | wall µs/sample | CPU µs/sample | python-control / this (CPU) |")
    print("|---|---:|---:|---:|---:|")
    for name, w, c in rows:
        print(f"| {name} | {w:.4f} | {w / N * 1e6:.2f} | {c / N * 1e6:.2f} | {pc_c / c:.1f}× |")
    print(
        f"\nspeed-up over python-control, batch kernel: {pc_c / best['batch'][1]:.1f}× CPU, "
        f"{pc_w / best['batch'][0]:.1f}× wall (cold: {pc_c / cold_cpu:.1f}× CPU); "
        f"scan loop: {pc_c / best['scan'][1]:.1f}× CPU"
    )
    print(
        f"max |Δy|: python-control vs scan loop {agree_pc:.2e}, batch vs scan loop {agree_fu:.2e}"
    )
    empty, warm = compile_cost()
    print(
        f"fresh interpreter, import + first batch run: {empty:.2f} s with an empty numba "
        f"cache (compilation), {warm:.2f} s with the cache filled"
    )
    with open("/proc/loadavg") as f:
        print(f"load average at the end: {f.read().split()[0]}")


if __name__ == "__main__":
    main()
