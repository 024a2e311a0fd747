"""The installation procedure end to end on the paper's loops (what an installation must show)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from loopdoctor.cli import main
from loopdoctor.control.params import PIDParameters
from loopdoctor.loopfile import load_loopfile
from loopdoctor.model import as_process_model
from loopdoctor.runtime.session import SessionOptions, run_session
from loopdoctor.tuning.robustness import maximum_sensitivity

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"

#: the true ultimate point of 0.9 e^{-10 s}/(1 + 10 s)^3 (tests/tuning checks it in closed form)
KU, TU = 2.772, 68.57


def _commission(name: str) -> dict:
    loop = load_loopfile(EXAMPLES / f"{name}.toml")
    return run_session(loop, SessionOptions()).result


def test_paper_loop_is_tuned_within_bounds() -> None:
    r = _commission("paper")
    assert r["outcome"] == "tuned", r["reason"]
    assert r["relay"]["ultimate_gain"] == pytest.approx(KU, rel=0.05)
    assert r["relay"]["ultimate_period"] == pytest.approx(TU, rel=0.05)
    assert r["step_test"]["static_gain"] == pytest.approx(0.9, rel=0.05)
    assert r["ramp_test"]["stiction"] is False
    assert r["step_test"]["backlash"] < 0.5
    c = r["controller"]
    assert c["rule"] == "kappa-tau" and c["robustness"] == 1.4 and c["sample_time"] == 1.0
    pid = PIDParameters(K=c["K"], Ti=c["Ti"], Td=c["Td"], N=c["N"], b=c["b"])
    true = as_process_model(load_loopfile(EXAMPLES / "paper.toml").plant.process)  # type: ignore[arg-type]
    assert maximum_sensitivity(true, pid, 1.0) == pytest.approx(1.4, abs=0.15)
    assert r["max_deviation_y"] <= 10.0
    assert r["noise_std"] == pytest.approx(0.22, rel=0.35)
    assert 1000.0 < r["process_time"] < 8000.0


def test_commission_cli_writes_result_and_session(tmp_path: Path) -> None:
    out = tmp_path / "out"
    doc = tmp_path / "r.json"
    code = main(
        [
            "commission",
            str(EXAMPLES / "paper.toml"),
            "--out",
            str(out),
            "--json",
            str(doc),
            "--quiet",
            "--no-report",
        ]
    )
    assert code == 0
    r = json.loads(doc.read_text())
    assert set(r) >= {
        "outcome",
        "reason",
        "noise_std",
        "step_test",
        "ramp_test",
        "relay",
        "setpoint_step",
        "controller",
        "process_time",
        "max_deviation_y",
        "max_deviation_u",
        "repairs",
    }
    assert r["outcome"] == "tuned" and r["repairs"] == 0
    assert json.loads((out / "result.json").read_text()) == r
    assert (out / "session.db").exists()


def test_commission_bad_loop_file_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (EXAMPLES / "paper.toml").read_text().replace("robustness = 1.4", "robustness = 9")
    )
    code = main(["commission", str(bad), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "setup.robustness" in err and "9" in err
    assert not (tmp_path / "o").exists()


def _with_events(events: str) -> dict:
    text = (
        (EXAMPLES / "paper.toml").read_text().replace("[plant.valve]", events + "\n[plant.valve]")
    )
    from loopdoctor.loopfile import parse_loopfile

    return run_session(parse_loopfile(text), SessionOptions()).result


def test_load_step_during_the_noise_record_is_detected_and_the_record_redone() -> None:
    r = _with_events('[[plant.event]]\nat = 300.0\nkind = "load_step"\nsize = 3.0\n')
    assert r["outcome"] == "tuned"
    (abort,) = [a for a in r["aborts"] if a["experiment"] == "Noise"]
    assert "load disturbance" in abort["reason"]
    # the redone record sees the noise alone, and the loop is tuned at the new operating point
    assert r["noise_std"] == pytest.approx(0.22, rel=0.35)
    assert r["step_test"]["static_gain"] == pytest.approx(0.9, rel=0.08)


@pytest.mark.parametrize(
    ("fault", "duration"), [("frozen", 60), ("nan", 60), ("offline", 60), ("spike", 0)]
)
def test_sensor_fault_holds_the_output_and_redoes_the_experiment(fault: str, duration: int) -> None:
    r = _with_events(
        f'[[plant.event]]\nat = 2900.0\nkind = "sensor"\nfault = "{fault}"\nduration = {duration}\n'
    )
    assert r["outcome"] == "tuned"
    hits = [a for a in r["aborts"] if "sensor fault" in a["reason"]]
    assert hits and 2900.0 <= hits[0]["t"] <= 2920.0
    assert r["max_deviation_y"] <= 10.0


def test_paper_backlash_valve_is_found_and_measured() -> None:
    r = _commission("paper-backlash")
    assert r["outcome"] == "valve_backlash", r["reason"]
    assert r["step_test"]["backlash"] == pytest.approx(2.0, rel=0.05)  # the paper got 2.15
    assert r["step_test"]["static_gain"] == pytest.approx(0.9, rel=0.05)
    assert r["valve"]["kind"] == "backlash"
    assert r["relay"] is None and r["controller"] is None
    assert r["max_deviation_y"] <= 10.0


def test_paper_sticky_valve_is_found() -> None:
    r = _commission("paper-stiction")
    assert r["outcome"] == "valve_stiction", r["reason"]
    assert r["ramp_test"]["stiction_size"] == pytest.approx(2.0, abs=0.4)
    assert r["ramp_test"]["slip_jump"] == pytest.approx(1.0, abs=0.4)
    assert r["max_deviation_y"] <= 10.0


def test_an_analysis_that_raises_ends_the_run_failed_with_its_reason(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A bug or an unforeseen record in an analysis must not crash the session.

    The run ends ``failed``, naming the experiment and the error, the loop in
    manual at the operating point, and what was measured before stays in the result.
    """
    from loopdoctor.supervisor import experiments

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("an unforeseen record")

    monkeypatch.setattr(experiments, "ramp_result", broken)
    loop = load_loopfile(EXAMPLES / "paper.toml")
    out = run_session(loop, SessionOptions())
    r = out.result
    assert r["outcome"] == "failed"
    assert "ramp test analysis failed: an unforeseen record" in r["reason"]
    (abort,) = [a for a in r["aborts"] if a["experiment"] == "ramp_test"]
    assert "an unforeseen record" in abort["reason"]
    # the step series before it is kept, and no controller was installed
    assert r["step_test"]["static_gain"] == pytest.approx(0.9, rel=0.08)
    assert r["controller"] is None
