"""Loops the project was not developed on (from benchmarks/bench_fuzz.py), kept as tests.

Each is a case the random-loop benchmark once got wrong; the loop files are
written out here so that they do not change with the generator.
"""

from __future__ import annotations

import pytest

from loopdoctor.loopfile import parse_loopfile
from loopdoctor.runtime.session import SessionOptions, run_session

#: fuzz seed 14: a sticky valve (S 3.2 %, J 1.7 %) whose band swallows the first
#: steps: one size moved nothing, three times it overshot, a third of that moved
#: nothing again, for ever (the first-step sizing now brackets the two)
STICKY_FIRST_STEP = """\
[plant]
type = "simulated"
sample_time = 0.591
seed = 14

[plant.process]
gain = -1.921
delay = 15.87
time_constants = [12.2]
zeros = []
bias = 25.28

[plant.noise]
std = 0.3019
time_constant = 1.695

[plant.valve]
model = "stiction"
stiction = 3.208
slip_jump = 1.665

[setup]
operating_point_u = 62.32
allowed_deviation_y = 13.54
allowed_deviation_u = 10.72
estimated_gain = -1.94
estimated_delay = 10.9
estimated_time_constant = 15.02
output_limits = [0.0, 100.0]
"""

#: fuzz seed 177: backlash 2 % on an underdamped process (ζ = 0.37): the overshoot
#: passed for a slip jump until the valve fit could model a ringing process
RINGING_BACKLASH = """\
[plant]
type = "simulated"
sample_time = 0.307
seed = 177

[plant.process]
gain = 1.348
delay = 7.983
num = [1.0]
den = [92.56, 7.067, 1.0]
bias = -12.56

[plant.noise]
std = 0.2472
time_constant = 0.0

[plant.valve]
model = "backlash"
backlash = 1.995

[setup]
operating_point_u = 26.02
allowed_deviation_y = 15.31
allowed_deviation_u = 11.39
estimated_gain = 2.644
estimated_delay = 14.25
estimated_time_constant = 3.603
output_limits = [0.0, 100.0]
"""

#: fuzz seed 17 (supervision): the process gain grows 7.9× after installation,
#: past the installed PID's gain margin of 6: the loop oscillates and saturates
GAIN_PAST_MARGIN = """\
[plant]
type = "simulated"
sample_time = 0.18
seed = 17

[plant.process]
gain = 1.204
delay = 1.139
num = [1.0]
den = [20.07, 4.071, 1.0]
bias = 49.84

[plant.noise]
std = 0.1566
time_constant = 0.191

[plant.valve]
model = "linear"

[[plant.event]]
after_installed = 279.6
kind = "gain"
factor = 7.86


[setup]
operating_point_u = 55.21
allowed_deviation_y = 6.133
allowed_deviation_u = 7.54
estimated_gain = 1.909
estimated_delay = 2.294
estimated_time_constant = 2.889
output_limits = [0.0, 100.0]
"""


def test_first_steps_inside_a_sticky_valves_band_are_bracketed_and_the_valve_found() -> None:
    r = run_session(parse_loopfile(STICKY_FIRST_STEP), SessionOptions()).result
    assert r["outcome"] == "valve_stiction", r["reason"]
    assert r["step_test"]["static_gain"] == pytest.approx(-1.921, rel=0.05)
    assert r["ramp_test"]["stiction_size"] == pytest.approx(3.208, abs=0.2)
    assert r["ramp_test"]["slip_jump"] == pytest.approx(1.665, abs=0.2)
    assert r["max_deviation_y"] <= 13.54


def test_backlash_on_a_ringing_process_is_backlash_not_stiction() -> None:
    r = run_session(parse_loopfile(RINGING_BACKLASH), SessionOptions()).result
    assert r["outcome"] == "valve_backlash", r["reason"]
    assert r["valve"]["backlash"] == pytest.approx(1.995, abs=0.1)
    assert r["step_test"]["static_gain"] == pytest.approx(1.348, rel=0.05)


def test_a_gain_grown_past_the_margin_is_diagnosed_and_retuned() -> None:
    loop = parse_loopfile(GAIN_PAST_MARGIN)
    opts = SessionOptions(command="supervise", supervise=True, duration=3000.0)
    out = run_session(loop, opts)
    r = out.result
    assert r["commission"]["outcome"] == "tuned"
    events = r["monitor"]["events"]
    (diag, *_) = [e for e in events if e["kind"] == "diagnosis"]
    assert diag["cause"] == "controller_tuning"
    (retuned,) = [e for e in events if e["kind"] == "retuned"]
    old = r["commission"]["controller"]["K"]
    # about 1/7.9 of the gain; the setpoint is the operator's again
    assert 0.08 * old < retuned["controller"]["K"] < 0.2 * old
    later = [e for e in events if e["kind"] == "oscillation" and e["t"] > retuned["t"]]
    assert later == []
    d = out.supervisor.data
    assert d.rt.mode == "auto" and d.rt.r == pytest.approx(d.supervision.setpoint)
