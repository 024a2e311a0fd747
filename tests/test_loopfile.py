"""The loop-file reader against LOOPFILE.md: every example reads, bad input is named."""

from __future__ import annotations

from pathlib import Path

import pytest

from loopdoctor.errors import LoopFileError
from loopdoctor.loopfile import (
    OpcUaPlantConfig,
    SimulatedPlantConfig,
    load_loopfile,
    parse_loopfile,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "loopdoctor" / "examples"

BASE = """\
[plant]
type = "simulated"
sample_time = 1.0
seed = 3

[plant.process]
gain = 0.9
delay = 10.0
time_constants = [10.0, 10.0, 10.0]
bias = 14.0

[setup]
operating_point_u = 40.0
allowed_deviation_y = 10.0
allowed_deviation_u = 10.0
estimated_gain = 1.0
estimated_delay = 15.0
estimated_time_constant = 40.0
output_limits = [0.0, 100.0]
"""


@pytest.mark.parametrize("name", ["paper", "paper-backlash", "paper-stiction", "paper-session"])
def test_examples_read(name: str) -> None:
    loop = load_loopfile(EXAMPLES / f"{name}.toml")
    assert isinstance(loop.plant, SimulatedPlantConfig)
    assert loop.plant.process.gain == 0.9
    assert loop.plant.process.time_constants == (10.0, 10.0, 10.0)
    assert loop.plant.noise.std == 0.22
    assert loop.setup.robustness == 1.4


def test_session_event_and_defaults() -> None:
    loop = load_loopfile(EXAMPLES / "paper-session.toml")
    assert isinstance(loop.plant, SimulatedPlantConfig)
    (ev,) = loop.plant.events
    assert ev.kind == "valve" and ev.after_installed == 3600.0 and ev.at is None
    assert ev.valve is not None
    assert (ev.valve.model, ev.valve.stiction, ev.valve.slip_jump) == ("stiction", 2.0, 1.0)
    assert loop.operator.on_valve_fault == "repair"
    base = parse_loopfile(BASE)
    assert base.setup.tuning_rule == "model-based"
    assert base.plant.valve.model == "linear"  # type: ignore[union-attr]
    assert base.operator.on_valve_fault == "stop"


def test_integers_accepted_for_numbers() -> None:
    loop = parse_loopfile(BASE.replace("sample_time = 1.0", "sample_time = 2"))
    assert loop.plant.sample_time == 2.0


def _error(text: str) -> LoopFileError:
    with pytest.raises(LoopFileError) as info:
        parse_loopfile(text, source="x.toml")
    return info.value


def test_unknown_key_names_key_and_line() -> None:
    err = _error(BASE.replace("bias = 14.0", "bias = 14.0\ngian = 3"))
    assert err.key == "plant.process.gian"
    assert err.line == 11
    assert "unknown key" in str(err) and "gain" in str(err)


def test_wrong_type() -> None:
    err = _error(BASE.replace("gain = 0.9", 'gain = "high"'))
    assert err.key == "plant.process.gain" and "number" in str(err)
    assert err.line == 7


def test_negative_time_constant() -> None:
    err = _error(BASE.replace("[10.0, 10.0, 10.0]", "[10.0, -1.0]"))
    assert err.key == "plant.process.time_constants"
    assert "> 0" in str(err)


def test_limits_reversed() -> None:
    err = _error(BASE.replace("output_limits = [0.0, 100.0]", "output_limits = [100.0, 0.0]"))
    assert err.key == "setup.output_limits" and "reversed" in str(err)


def test_operating_point_outside_limits() -> None:
    err = _error(BASE.replace("operating_point_u = 40.0", "operating_point_u = 140.0"))
    assert err.key == "setup.operating_point_u"
    assert "[0, 100]" in str(err)


def test_sample_time_far_too_large() -> None:
    err = _error(BASE.replace("sample_time = 1.0", "sample_time = 60.0"))
    assert err.key == "plant.sample_time"
    assert "time scale" in str(err)


def test_missing_key() -> None:
    err = _error(BASE.replace("estimated_gain = 1.0\n", ""))
    assert err.key == "setup.estimated_gain" and err.missing


def test_num_den_process_and_unstable_den() -> None:
    text = BASE.replace(
        "time_constants = [10.0, 10.0, 10.0]", "num = [-5.0, 1.0]\nden = [100.0, 20.0, 1.0]"
    )
    loop = parse_loopfile(text)
    assert loop.plant.process.den == (100.0, 20.0, 1.0)  # type: ignore[union-attr]
    err = _error(text.replace("den = [100.0, 20.0, 1.0]", "den = [100.0, -20.0, 1.0]"))
    assert err.key == "plant.process.den" and "stable" in str(err)


def test_event_needs_exactly_one_time() -> None:
    text = BASE + '\n[[plant.event]]\nkind = "load_step"\nsize = 2.0\n'
    err = _error(text.replace("[setup]", '[[plant.event]]\nkind = "gain"\nfactor = 3\n\n[setup]'))
    assert err.key == "plant.event[0].at"


def test_event_keys_checked_per_kind() -> None:
    text = BASE.replace(
        "[setup]",
        '[[plant.event]]\nat = 5.0\nkind = "load_step"\nsize = 1.0\nperiod = 3.0\n\n[setup]',
    )
    err = _error(text)
    assert err.key == "plant.event[0].period" and "unknown" in str(err)


def test_stiction_slip_jump_bounded() -> None:
    text = BASE.replace(
        "[setup]", '[plant.valve]\nmodel = "stiction"\nstiction = 1.0\nslip_jump = 2.0\n\n[setup]'
    )
    err = _error(text)
    assert err.key == "plant.valve.slip_jump"


def test_opcua_plant() -> None:
    text = BASE.split("[plant.process]")[0].replace('type = "simulated"', 'type = "opcua"')
    text = text.replace("seed = 3\n", "")
    text += (
        'endpoint = "opc.tcp://127.0.0.1:4840"\npv = "ns=2;s=Loop1.PV"\nop = "ns=2;s=Loop1.OP"\n'
    )
    text += BASE[BASE.index("[setup]") :]
    loop = parse_loopfile(text)
    assert isinstance(loop.plant, OpcUaPlantConfig)
    assert loop.plant.pv == "ns=2;s=Loop1.PV"
    err = _error(text + '\n[operator]\non_valve_fault = "repair"\n')
    assert err.key == "operator.on_valve_fault"


def test_toml_syntax_error_has_line() -> None:
    err = _error(BASE.replace("gain = 0.9", "gain = = 0.9"))
    assert err.line == 7


def test_with_setup_validates_like_the_file() -> None:
    loop = parse_loopfile(BASE)
    assert loop.with_setup(operating_point_u=45).setup.operating_point_u == 45.0
    for changes, key in (
        ({"allowed_deviation_y": -1.0}, "setup.allowed_deviation_y"),
        ({"estimated_time_constant": 0.0}, "setup.estimated_time_constant"),
        ({"output_limits": (50.0, 10.0)}, "setup.output_limits"),
        ({"tuning_rule": "guess"}, "setup.tuning_rule"),
        ({"gain": 2.0}, "setup.gain"),
    ):
        with pytest.raises(LoopFileError) as info:
            loop.with_setup(**changes)
        assert info.value.key == key


@pytest.mark.parametrize(
    ("line", "replacement", "key", "allowed"),
    [
        # values an operator typed that would start a session with no band or no end
        (
            "allowed_deviation_y = 10.0",
            "allowed_deviation_y = 1e300",
            "allowed_deviation_y",
            "a larger band protects nothing",
        ),
        (
            "estimated_time_constant = 40.0",
            "estimated_time_constant = 1e300",
            "estimated_time_constant",
            "at most a day (86400 s)",
        ),
        ("estimated_delay = 15.0", "estimated_delay = 90000.0", "estimated_delay", "at most a day"),
        (
            "allowed_deviation_u = 10.0",
            "allowed_deviation_u = 5e-324",
            "allowed_deviation_u",
            "at least 0.1 (0.1 % of the output range)",
        ),
        (
            "estimated_gain = 1.0",
            "estimated_gain = 1e-12",
            "estimated_gain",
            "a magnitude between 1e-09 and 1e+09",
        ),
        (
            "output_limits = [0.0, 100.0]",
            'output_limits = [0.0, 100.0]\ny_unit = " bar"',
            "y_unit",
            "up to 16 printable characters",
        ),
        (
            "output_limits = [0.0, 100.0]",
            'output_limits = [0.0, 100.0]\nprocess_type = "level"',
            "process_type",
            "auto",
        ),
    ],
)
def test_implausible_setups_are_refused_with_the_key(
    line: str, replacement: str, key: str, allowed: str
) -> None:
    err = _error(BASE.replace(line, replacement))
    assert err.key == f"setup.{key}"
    assert allowed in str(err), str(err)
    assert err.exit_code == 2


def test_the_y_band_is_judged_by_what_the_output_range_can_do() -> None:
    # |K| · range = 100: a band of 900 is plausible, 1100 is not
    assert parse_loopfile(BASE.replace("allowed_deviation_y = 10.0", "allowed_deviation_y = 900.0"))
    process = 'output_limits = [0.0, 100.0]\nprocess_type = "self_regulating"'
    text = BASE.replace("output_limits = [0.0, 100.0]", process)
    assert _error(text.replace("allowed_deviation_y = 10.0", "allowed_deviation_y = 1100.0"))
    # an integrating process's gain is per second: over its time scale (55 s) y goes further
    loop = parse_loopfile(
        text.replace('"self_regulating"', '"integrating"').replace(
            "allowed_deviation_y = 10.0", "allowed_deviation_y = 1100.0"
        )
    )
    assert loop.setup.process_type == "integrating"


def test_process_type_and_y_unit() -> None:
    loop = parse_loopfile(BASE)
    assert loop.setup.process_type == "auto" and loop.setup.y_unit == ""
    extra = 'output_limits = [0.0, 100.0]\nprocess_type = "integrating"\ny_unit = "°C"'
    loop = parse_loopfile(BASE.replace("output_limits = [0.0, 100.0]", extra))
    assert loop.setup.process_type == "integrating" and loop.setup.y_unit == "°C"
    assert loop.with_setup(y_unit="m").setup == loop.setup.__class__(
        **{**{f: getattr(loop.setup, f) for f in loop.setup.__dataclass_fields__}, "y_unit": "m"}
    )


def test_an_implausible_setup_exits_2_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from loopdoctor import cli

    path = tmp_path / "loop.toml"
    path.write_text(BASE.replace("allowed_deviation_y = 10.0", "allowed_deviation_y = 1e300"))
    assert cli.main(["commission", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "setup.allowed_deviation_y" in err and "1e+300" in err
    assert not (tmp_path / "out").exists()
