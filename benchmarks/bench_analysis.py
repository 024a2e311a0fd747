"""Accuracy of the experiment analysis over a spread of loops (not timed in CI).

For each process (FOPDT lag- to delay-dominant, (1 + sT)^-n for n = 3, 4, 8, the
paper's), noise level (5 % and 20 % of the gain, filtered with the process's
time scale/4) and sample time (Tar/100, Tar/20, Tar/5), the simulator runs:

1. the four-step series (stages 8·Tar) with a 1 % backlash valve → static gain, backlash;
2. the ramp test designed from the step results, on a Choudhury valve with
   S = 2 %, J = 1 % → S, J (and one linear-valve ramp: false alarms);
3. the relay with the on-line amplitude adaptation and convergence test on a
   linear valve → Ku, Tu against the continuous process's true ultimate point.

Prints one row per loop and the bias and worst error of each quantity.  Errors
of d, S, J are absolute (% of valve travel); a missed stiction is counted as
missed; Ku/Tu are not scored when the oscillation has fewer than 8 samples per
period (h/Tu > 1/8: the relay cannot resolve it; Ku err then shows NaN).
Run: ``python -m benchmarks analysis``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from loopdoctor.analysis import (
    adapt_relay_amplitude,
    analyse_ramp,
    analyse_relay,
    analyse_step_series,
    check_relay_convergence,
    design_ramp,
    relay_hysteresis,
)
from loopdoctor.control.relay import ZeroCrossingRelay
from loopdoctor.loopfile import NoiseConfig, ProcessConfig, SimulatedPlantConfig, ValveConfig
from loopdoctor.model import ProcessModel
from loopdoctor.plant.simulated import SimulatedPlant, run_open_loop

PROCESSES: list[tuple[str, float, float, tuple[float, ...]]] = [
    ("fopdt lag L/T=0.1", 1.0, 2.0, (20.0,)),
    ("fopdt L/T=1", -2.0, 10.0, (10.0,)),
    ("fopdt delay L/T=10", 0.5, 20.0, (2.0,)),
    ("(1+5s)^-3", 1.5, 0.0, (5.0,) * 3),
    ("(1+5s)^-4", 1.0, 0.0, (5.0,) * 4),
    ("(1+5s)^-8", -0.8, 0.0, (5.0,) * 8),
    ("paper", 0.9, 10.0, (10.0,) * 3),
]
NOISE = (0.05, 0.20)
H_FRACTIONS = (1 / 100, 1 / 20, 1 / 5)
U0, AY, AU = 50.0, 10.0, 10.0


def config(
    K: float,
    L: float,
    tcs: tuple[float, ...],
    h: float,
    sigma: float,
    tau: float,
    valve: ValveConfig,
    seed: int,
) -> SimulatedPlantConfig:
    return SimulatedPlantConfig(
        sample_time=h,
        process=ProcessConfig(gain=K, delay=L, time_constants=tcs),
        seed=seed,
        noise=NoiseConfig(std=sigma, time_constant=tau),
        valve=valve,
    )


def relay_experiment(
    cfg: SimulatedPlantConfig, sigma: float, K: float, time_scale: float
) -> tuple[float, float, float]:
    h = cfg.sample_time
    p = SimulatedPlant(cfg, U0)
    y0 = cfg.process.gain * U0  # the stationary level (the procedure measures it)
    ay = max(AY * abs(K) / 1.0, 30 * sigma)  # allowed deviation scaled to the gain
    relay = ZeroCrossingRelay(
        min(1.0 / abs(K) * 0.1 * ay, AU),
        relay_hysteresis(sigma),
        U0,
        direction=1 if K > 0 else -1,
    )
    ys: list[float] = []
    us: list[float] = []
    adapting, adaptations, switches = True, 0, 0
    tar = cfg.process.time_scale()
    n_max = round(400 * tar / h)
    for k in range(n_max):
        m = p.read()
        ys.append(m.y)
        u = relay.update(y0 - m.y)
        us.append(u)
        p.write(u)
        p.advance()
        if k > 2 and us[-1] != us[-2]:
            switches += 1
            ya, ua = np.array(ys), np.array(us)
            if adapting:
                adv = adapt_relay_amplitude(
                    ya,
                    ua,
                    bias=U0,
                    noise_std=sigma,
                    allowed_deviation_y=ay,
                    allowed_deviation_u=AU,
                )
                if adv.change and adaptations < 4:
                    relay.amplitude = adv.amplitude
                    adaptations += 1
                elif adv.half_periods >= 2:
                    adapting = False
            else:
                conv = check_relay_convergence(ya, ua, bias=U0, sample_time=h, noise_std=sigma)
                if conv.converged:
                    break
    ya, ua = np.array(ys), np.array(us)
    t = np.arange(ya.size) * h
    res = analyse_relay(t, ya, ua, bias=U0, static_gain=K, time_scale=time_scale)
    return res.ultimate_gain, res.ultimate_period, res.samples_per_period


def main() -> None:
    rows = []
    t_start = time.perf_counter()
    print(
        f"{'process':<20} {'noise':>5} {'h/Tar':>6} | {'K err%':>7} {'d err':>6} | "
        f"{'S err':>6} {'J err':>6} {'lin':>4} | {'Ku err%':>7} {'Tu err%':>7} {'h/Tu':>5}"
    )
    seed = 0
    for name, K, L, tcs in PROCESSES:
        true = ProcessModel.from_time_constants(K, L, tcs)
        tar = true.time_scale()
        up_true = true.ultimate_point()
        ku_true, tu_true = up_true.gain, up_true.period
        for frac in NOISE:
            for hf in H_FRACTIONS:
                seed += 1
                h = tar * hf
                sigma = frac * abs(K)
                tau = tar / 4
                a = 5.0
                stage = round(8 * tar / h)
                u = np.concatenate(
                    [np.full(round(2 * tar / h), U0)]
                    + [np.full(stage, lv) for lv in (U0 - a, U0, U0 + a, U0)]
                )
                cfg = config(K, L, tcs, h, sigma, tau, ValveConfig("backlash", backlash=1.0), seed)
                run = run_open_loop(cfg, u)
                s = analyse_step_series(
                    run.t,
                    run.y,
                    run.u,
                    noise_std=sigma,
                    noise_time_constant=tau,
                    allowed_deviation_u=AU,
                )
                model = ProcessModel.from_time_constants(
                    s.static_gain, s.dead_time, (s.time_constant,)
                )
                design = design_ramp(
                    u0=U0,
                    static_gain=s.static_gain,
                    dead_time=s.dead_time,
                    time_constant=s.time_constant,
                    allowed_deviation_y=AY * abs(K),
                    allowed_deviation_u=AU,
                )
                ur = np.array([design.command(x) for x in np.arange(0.0, design.duration, h)])
                cfg_s = config(
                    K,
                    L,
                    tcs,
                    h,
                    sigma,
                    tau,
                    ValveConfig("stiction", stiction=2.0, slip_jump=1.0),
                    seed,
                )
                rr = run_open_loop(cfg_s, ur)
                ramp = analyse_ramp(
                    rr.t,
                    rr.y,
                    rr.u,
                    model=model,
                    noise_std=sigma,
                    noise_time_constant=tau,
                    allowed_deviation_u=AU,
                    previous_direction=0,
                )
                rl = run_open_loop(config(K, L, tcs, h, sigma, tau, ValveConfig(), seed), ur)
                lin = analyse_ramp(
                    rl.t,
                    rl.y,
                    rl.u,
                    model=model,
                    noise_std=sigma,
                    noise_time_constant=tau,
                    allowed_deviation_u=AU,
                    previous_direction=0,
                )
                # as the procedure would: the static gain and time scale of the step tests
                ku, tu, spp = relay_experiment(
                    config(K, L, tcs, h, sigma, tau, ValveConfig(), seed),
                    sigma,
                    s.static_gain,
                    s.dead_time + s.time_constant,
                )
                row = (
                    100 * (s.static_gain / K - 1),
                    s.backlash - 1.0,
                    (ramp.stiction_size - 2.0) if ramp.stiction else math.nan,
                    (ramp.slip_jump - 1.0) if ramp.stiction else math.nan,
                    float(lin.stiction),
                    100 * (ku / ku_true - 1) if spp >= 8 else math.nan,
                    100 * (tu / tu_true - 1) if spp >= 8 else math.nan,
                    spp,
                )
                rows.append(row)
                print(
                    f"{name:<20} {frac:>5.2f} {hf:>6.3f} | {row[0]:>7.2f} {row[1]:>6.3f} | "
                    f"{row[2]:>6.2f} {row[3]:>6.2f} {'FA' if row[4] else 'ok':>4} | "
                    f"{row[5]:>7.2f} {row[6]:>7.2f} {1 / row[7]:>5.2f}",
                    flush=True,
                )
    arr = np.array(rows)
    names = ["K err %", "d err", "S err", "J err", "false alarms", "Ku err %", "Tu err %"]
    print()
    print(f"{'quantity':<14} {'bias':>8} {'worst':>8} {'missed':>7}")
    for i, nm in enumerate(names):
        col = arr[:, i]
        ok = col[np.isfinite(col)]
        missed = int(np.count_nonzero(~np.isfinite(col)))
        if nm == "false alarms":
            print(f"{nm:<14} {int(col.sum()):>8d} of {col.size}")
            continue
        print(f"{nm:<14} {np.mean(ok):>8.3f} {np.max(np.abs(ok)):>8.3f} {missed:>7d}")
    print(f"\n{len(rows)} loops in {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
