"""Supervision scenarios from loop files (what supervision must show)."""

from __future__ import annotations

import json
from pathlib import Path

from loopdoctor.cli import main
from loopdoctor.loopfile import load_loopfile
from loopdoctor.runtime.session import SessionOptions, run_session

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"


def _supervise(name: str, hours: float) -> dict:
    loop = load_loopfile(EXAMPLES / f"{name}.toml")
    opts = SessionOptions(command="supervise", supervise=True, duration=hours * 3600.0)
    return run_session(loop, opts).result


def _events(r: dict, kind: str) -> list[dict]:
    return [e for e in r["monitor"]["events"] if e["kind"] == kind]


def test_sticky_valve_after_installation_is_diagnosed() -> None:
    r = _supervise("sticky-after-install", 4.5)
    assert r["commission"]["outcome"] == "tuned"
    installed = r["commission"]["process_time"]
    (alarm, *_) = _events(r, "oscillation")
    assert alarm["t"] > installed + 3600.0  # not before the valve starts to stick
    (diag,) = _events(r, "diagnosis")
    assert diag["cause"] == "valve_stiction"
    assert r["monitor"]["ne107"] == "maintenance_required"


def test_external_oscillation_is_recognised_and_not_alarmed_twice() -> None:
    r = _supervise("external-oscillation", 4.0)
    installed = r["commission"]["process_time"]
    alarms = _events(r, "oscillation")
    diags = _events(r, "diagnosis")
    assert [d["cause"] for d in diags] == ["external"]
    assert len(alarms) == 1
    assert installed + 1800.0 < alarms[0]["t"] < installed + 9000.0
    assert abs(alarms[0]["period"] - 400.0) < 40.0


def test_tripled_gain_is_retuned_and_stops_oscillating() -> None:
    r = _supervise("gain-change", 5.0)
    installed = r["commission"]["process_time"]
    diags = _events(r, "diagnosis")
    assert diags and diags[0]["cause"] == "controller_tuning"
    (retuned,) = _events(r, "retuned")
    old = r["commission"]["controller"]["K"]
    assert retuned["controller"]["K"] < 0.6 * old  # about a third of the gain for a 3× process
    later = [a for a in _events(r, "oscillation") if a["t"] > retuned["t"]]
    assert later == [] and r["monitor"]["supervised_time"] > retuned["t"] - installed + 3600.0


def test_healthy_loop_with_load_steps_never_alarms_in_24_hours() -> None:
    r = _supervise("healthy-loads", 24.0)
    assert r["commission"]["outcome"] == "tuned"
    assert r["monitor"]["events"] == []
    assert r["monitor"]["supervised_time"] >= 24 * 3600.0


def test_supervise_cli(tmp_path: Path) -> None:
    doc = tmp_path / "s.json"
    code = main(
        [
            "supervise",
            str(EXAMPLES / "paper.toml"),
            "--duration",
            "30m",
            "--out",
            str(tmp_path / "o"),
            "--json",
            str(doc),
            "--quiet",
            "--no-report",
        ]
    )
    assert code == 0
    r = json.loads(doc.read_text())
    assert set(r) == {"commission", "monitor"}
    assert r["commission"]["outcome"] == "tuned"
    assert r["monitor"]["events"] == [] and r["monitor"]["supervised_time"] >= 1800.0
