"""The setup form is validated on the server: a form passes exactly when LOOPFILE.md allows it.

An oracle written from LOOPFILE.md's ``[setup]`` rules (not from the code)
says which keys a form breaks; the server's two checks (the form's model, then
``LoopFile.with_setup``) must accept exactly the forms that break none, and
otherwise name one of the broken keys.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from loopdoctor.errors import LoopFileError
from loopdoctor.loopfile import TUNING_RULES, load_loopfile
from loopdoctor.web.app import SetupForm

LOOP = load_loopfile(Path(__file__).resolve().parents[2] / "loopdoctor" / "examples" / "paper.toml")
VALVE_RANGE = (0.0, 100.0)  # paper.toml's valve: the default travel range

junk = st.sampled_from(["", "abc", None, True, [1.0], {"a": 1}, math.nan, math.inf, -math.inf])
number = st.floats(-200.0, 200.0, allow_nan=False) | st.integers(-200, 200)


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def broken_keys(f: dict[str, Any]) -> set[str]:
    """The keys of the form that LOOPFILE.md's [setup] rules refuse."""
    bad: set[str] = set()
    lim = f["output_limits"]
    limits_ok = (
        isinstance(lim, list) and len(lim) == 2 and all(_num(x) for x in lim) and lim[0] < lim[1]
    )
    if not limits_ok or lim[0] < VALVE_RANGE[0] - 1e-9 or lim[1] > VALVE_RANGE[1] + 1e-9:
        bad.add("output_limits")
    u0 = f["operating_point_u"]
    if not _num(u0) or (limits_ok and not lim[0] <= u0 <= lim[1]):
        bad.add("operating_point_u")
    for key in ("allowed_deviation_y", "allowed_deviation_u", "estimated_time_constant"):
        if not (_num(f[key]) and f[key] > 0):
            bad.add(key)
    du = f["allowed_deviation_u"]
    if limits_ok and _num(du) and not 1e-3 * (lim[1] - lim[0]) <= du <= lim[1] - lim[0]:
        bad.add("allowed_deviation_u")  # at least 0.1 % of the output range, at most all of it
    gain = f["estimated_gain"]
    if not (_num(gain) and 1e-9 <= abs(gain) <= 1e9):
        bad.add("estimated_gain")
    if not (_num(f["estimated_delay"]) and 0 <= f["estimated_delay"] <= 86_400):
        bad.add("estimated_delay")
    tc = f["estimated_time_constant"]
    if _num(tc) and tc > 86_400:
        bad.add("estimated_time_constant")  # at most a day
    dy, delay = f["allowed_deviation_y"], f["estimated_delay"]
    if limits_ok and all(_num(v) for v in (dy, gain, delay, tc)):
        # a y band far beyond what the whole output range can move y protects nothing
        reach = abs(gain) * (lim[1] - lim[0]) * max(1.0, delay + tc)
        if dy > 10 * reach:
            bad.add("allowed_deviation_y")
    if f["tuning_rule"] not in TUNING_RULES:
        bad.add("tuning_rule")
    if not (_num(f["robustness"]) and 1.2 <= f["robustness"] <= 3.0):
        bad.add("robustness")
    return bad


def server_says(form: dict[str, Any]) -> set[str] | None:
    """None when the server accepts the form; else the keys it names."""
    try:
        values = SetupForm.model_validate(form).model_dump()
    except ValidationError as exc:
        return {str(e["loc"][0]) for e in exc.errors()}
    values["output_limits"] = tuple(values["output_limits"])
    try:
        LOOP.with_setup(**values)
    except LoopFileError as exc:
        return {exc.key.removeprefix("setup.")}
    return None


#: Mostly sensible values, so that a single broken key is found alone.
VALID: dict[str, st.SearchStrategy[Any]] = {
    "operating_point_u": st.floats(0.0, 100.0) | st.integers(0, 100),
    "allowed_deviation_y": st.floats(0.001, 50.0),
    "allowed_deviation_u": st.floats(0.1, 50.0) | st.integers(1, 100),
    "estimated_gain": st.floats(-5.0, 5.0).filter(lambda g: g != 0),
    "estimated_delay": st.floats(0.0, 100.0) | st.just(0),
    "estimated_time_constant": st.floats(0.01, 500.0),
    "output_limits": st.just([0.0, 100.0])
    | st.tuples(st.floats(0.0, 49.0), st.floats(51.0, 100.0)).map(list),
    "tuning_rule": st.sampled_from(TUNING_RULES),
    "robustness": st.floats(1.2, 3.0),
}
#: Anything, good or bad.
ANY: dict[str, st.SearchStrategy[Any]] = {
    **{k: number | junk for k in VALID},
    "output_limits": st.lists(number, max_size=3) | junk,
    "tuning_rule": st.sampled_from(TUNING_RULES) | st.text(max_size=8) | junk,
    "robustness": st.floats(1.0, 3.5) | junk,
}


@st.composite
def forms(draw: st.DrawFn) -> dict[str, Any]:
    """A form with up to three keys drawn from anything, the rest sensible."""
    wild = draw(st.sets(st.sampled_from(sorted(VALID)), max_size=3))
    return {k: draw(ANY[k] if k in wild else VALID[k]) for k in VALID}


@settings(max_examples=400, deadline=None)
@given(form=forms())
def test_the_server_accepts_exactly_the_forms_loopfile_allows(form: dict[str, Any]) -> None:
    bad = broken_keys(form)
    named = server_says(form)
    if not bad:
        assert named is None, (form, named)
    else:
        assert named is not None, (form, bad)
        assert named & bad, (form, bad, named)


@settings(max_examples=100, deadline=None)
@given(
    u0=st.floats(0.0, 100.0),
    dy=st.floats(0.01, 50.0),
    du=st.floats(0.1, 50.0),
    gain=st.floats(-5.0, 5.0).filter(lambda g: abs(g) > 0.05),
    delay=st.floats(0.0, 100.0),
    tc=st.floats(1.0, 500.0),
    rule=st.sampled_from(TUNING_RULES),
    ms=st.floats(1.2, 3.0),
)
def test_valid_forms_pass(
    u0: float, dy: float, du: float, gain: float, delay: float, tc: float, rule: str, ms: float
) -> None:
    form = {
        "operating_point_u": u0,
        "allowed_deviation_y": dy,
        "allowed_deviation_u": du,
        "estimated_gain": gain,
        "estimated_delay": delay,
        "estimated_time_constant": tc,
        "output_limits": [0.0, 100.0],
        "tuning_rule": rule,
        "robustness": ms,
    }
    assert server_says(form) is None
