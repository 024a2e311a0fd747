"""The verdict on the valve: evidence combined by inverse variances, kinds, reasons."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loopdoctor.analysis._validate import AnalysisInputError
from loopdoctor.analysis.ramp import RampResult
from loopdoctor.analysis.valve_verdict import classify_valve
from loopdoctor.model import ProcessModel

MODEL = ProcessModel.from_time_constants(0.9, 15.0, (14.0, 8.0))


def ramp_result(kind: str = "backlash", **kw: object) -> RampResult:
    base = RampResult(
        stiction=kind != "none",
        kind=kind,
        stiction_size=2.0,
        stiction_uncertainty=0.1,
        slip_jump=0.0,
        slip_jump_uncertainty=0.1,
        slip_jump_visible=kind == "stiction",
        min_stiction=0.5,
        likelihood_ratio=400.0 if kind != "none" else 2.0,
        lr_slip=60.0 if kind == "stiction" else 0.3,
        backlash=2.0,
        backlash_uncertainty=0.1,
        hysteresis=2.0,
        hysteresis_uncertainty=0.1,
        gain=0.9,
        model=MODEL,
        residual_rms=0.22,
        noise_ar=0.9,
        innovation_std=0.1,
        joint=False,
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def test_independent_estimates_are_weighted_by_inverse_variance() -> None:
    steps = {"backlash": 1.8, "backlash_uncertainty": 0.2}
    v = classify_valve(steps, ramp_result())
    # (2.0/0.1² + 1.8/0.2²)/(1/0.1² + 1/0.2²) = 245/125, s.e. 1/√125
    assert v.kind == "backlash"
    assert v.backlash == pytest.approx(245.0 / 125.0)
    assert v.backlash_uncertainty == pytest.approx(1.0 / math.sqrt(125.0))
    assert v.stiction == v.backlash and v.slip_jump == 0.0
    assert v.sources == ("steps", "ramp")
    assert v.significance == pytest.approx(math.exp(-200.0))  # χ²₂ tail of 400
    assert "backlash" in v.reason and "1.96" in v.reason


def test_joint_fit_is_not_counted_twice_and_disagreement_keeps_the_ramp() -> None:
    steps = {"backlash": 1.8, "backlash_uncertainty": 0.2}
    v = classify_valve(steps, ramp_result(joint=True))
    assert v.backlash == 2.0 and v.sources == ("steps+ramp",)
    far = classify_valve({"backlash": 0.5, "backlash_uncertainty": 0.1}, ramp_result())
    assert far.backlash == 2.0 and "disagrees" in far.reason


def test_stiction_reports_s_and_j_with_the_hysteresis_s_minus_j() -> None:
    r = ramp_result(
        "stiction", stiction_size=2.05, slip_jump=1.02, hysteresis=1.03, hysteresis_uncertainty=0.06
    )
    v = classify_valve({"backlash": 1.0, "backlash_uncertainty": 0.1}, r)
    assert v.kind == "stiction"
    assert (v.stiction, v.slip_jump, v.backlash) == (2.05, 1.02, 1.03)
    # p of J = 0: half the χ²₁ tail of 60
    assert v.significance == pytest.approx(0.5 * math.erfc(math.sqrt(30.0)))
    assert "jumps by J" in v.reason


def test_steps_and_ramp_together_can_show_a_play_the_ramp_alone_does_not() -> None:
    r = ramp_result("none", backlash=0.9, backlash_uncertainty=0.4, likelihood_ratio=5.0)
    v = classify_valve({"backlash": 1.0, "backlash_uncertainty": 0.15}, r)
    assert v.kind == "backlash" and v.backlash > 3 * v.backlash_uncertainty
    # below the size worth stopping for it stays "none"
    small = classify_valve(
        {"backlash": 0.3, "backlash_uncertainty": 0.05}, replace(r, backlash=0.3)
    )
    assert small.kind == "none" and small.stiction == 0.0


def test_steps_alone() -> None:
    v = classify_valve({"backlash": 2.1, "backlash_uncertainty": 0.1, "min_backlash": 0.5}, None)
    assert v.kind == "backlash" and v.sources == ("steps",)
    assert math.isnan(v.fault_statistic) and "did not run" in v.reason
    assert classify_valve({"backlash": 0.2, "backlash_uncertainty": 0.1}, None).kind == "none"
    doc = v.as_dict()
    json.dumps(doc)  # NaN became None
    assert doc["fault_statistic"] is None and doc["sources"] == ["steps"]


def test_bad_input_is_named() -> None:
    with pytest.raises(AnalysisInputError, match="ramp"):
        classify_valve(None, None)
    with pytest.raises(AnalysisInputError, match="series"):
        classify_valve({"backlash": 1.0}, ramp_result())
    with pytest.raises(AnalysisInputError, match="min_size"):
        classify_valve(None, ramp_result(), min_size=-1.0)


@settings(max_examples=60, deadline=None)
@given(
    d1=st.floats(0.0, 5.0),
    s1=st.floats(0.01, 1.0),
    d2=st.floats(0.0, 5.0),
    s2=st.floats(0.01, 1.0),
)
def test_combination_lies_between_and_is_more_precise(
    d1: float, s1: float, d2: float, s2: float
) -> None:
    v = classify_valve(
        {"backlash": d2, "backlash_uncertainty": s2},
        ramp_result(backlash=d1, backlash_uncertainty=s1),
    )
    if v.sources == ("steps", "ramp"):
        assert min(d1, d2) - 1e-12 <= v.backlash <= max(d1, d2) + 1e-12
        assert v.backlash_uncertainty <= min(s1, s2) + 1e-12
    else:
        assert v.backlash == d1  # they disagreed: the ramp's is kept
    assert v.kind in ("none", "backlash")
