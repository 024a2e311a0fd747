"""The report reads like text for a person: the command as typed, details without JSON."""

from __future__ import annotations

from pathlib import Path

from loopdoctor.report import build_report
from loopdoctor.store import SessionStore

LOOP = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples" / "paper.toml"


def test_command_row_and_event_details_are_plain_text(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    with SessionStore.create(
        db,
        loop_text=LOOP.read_text(),
        loop_source=str(LOOP),
        command="serve",
        argv=["serve", "paper.toml", "--speed", "100"],
        meta={"sample_time": 1.0, "plant": "simulated"},
    ) as store:
        for k in range(5):
            store.append_sample(k, float(k), 50.0, float("nan"), 40.0, 40.0, "manual", "good")
        store.record_event(
            3,
            3.0,
            "diagnosis",
            {"cause": "valve_backlash", "play": "d = 1.99 ± 0.058 %", "duration": 14400.0},
        )
        store.finish("tuned", {"outcome": "tuned", "reason": "ok"}, 4.0)
    html = build_report(db, tmp_path / "out").html_path.read_text()
    assert "loopdoctor serve paper.toml --speed 100" in html
    assert "serve serve" not in html
    assert "\\u00b1" not in html and "±" in html
    assert "1.44e+04" not in html and "14 400" in html
    assert '{"cause"' not in html and "cause: valve_backlash" in html
