"""A short loss of the link to the plant pauses the procedure; it is no sensor fault."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from loopdoctor.control.sample import ScanSample
from loopdoctor.loopfile import LoopFile, load_loopfile
from loopdoctor.plant.base import Measurement
from loopdoctor.plant.simulated import SimulatedPlant
from loopdoctor.runtime import session
from loopdoctor.runtime.session import SessionOptions, run_session
from loopdoctor.store import SessionStore
from loopdoctor.supervisor.safety import SensorWatch

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"


def _sample(k: int, *, link_ok: bool = True, y: float = 50.0) -> ScanSample:
    status = "good" if link_ok else "bad"
    return ScanSample(
        k,
        float(k),
        y if link_ok else math.nan,
        math.nan,
        40.0,
        "manual",
        status,
        link_ok,
        link_ok,
        None,
    )


def test_samples_without_the_link_leave_the_sensor_watch_as_it_was() -> None:
    watch = SensorWatch(1.0)
    assert [watch.update(_sample(k)) for k in range(3)] == [None] * 3
    assert [watch.update(_sample(k, link_ok=False)) for k in range(3, 17)] == [None] * 14
    assert watch.update(_sample(17)) is None
    # a bad sample with the link up is a sensor fault, latched for five good samples
    assert (
        watch.update(
            ScanSample(18, 18.0, math.nan, math.nan, 40.0, "manual", "bad", False, True, None)
        )
        == "offline"
    )
    assert [watch.update(_sample(k)) for k in range(19, 24)] == ["offline"] * 4 + [None]


class _Blip:
    """The simulated plant with its link down (as an OPC UA plant reports it) over [a, b)."""

    def __init__(self, loop: LoopFile, u0: float, a: int, b: int) -> None:
        assert not isinstance(loop.plant, str)
        self.plant = SimulatedPlant(loop.plant, u0)  # type: ignore[arg-type]
        self.a, self.b = a, b

    def read(self) -> Measurement:
        m = self.plant.read()
        if self.a <= self.plant.k < self.b:
            return m._replace(y=math.nan, status="bad", link_ok=False)
        return m

    def __getattr__(self, name: str) -> Any:
        return getattr(self.plant, name)


def test_a_14_s_link_loss_in_the_step_test_pauses_it_then_redoes_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loop = load_loopfile(EXAMPLES / "paper.toml")
    monkeypatch.setattr(session, "open_plant", lambda lf, u0: _Blip(lf, u0, 600, 614))
    db = tmp_path / "s.db"
    out = run_session(loop, SessionOptions(db=db))
    assert out.result["outcome"] == "tuned", out.result["reason"]
    with SessionStore.open(db) as store:
        aborts = [e.detail for e in store.events("abort")]
        assert not [a for a in aborts if "sensor" in str(a.get("reason"))], aborts
        # the plant held its output meanwhile: the step test is redone, for the link
        assert [a["reason"] for a in aborts] == [
            "the link to the plant was down for 14.0 s of process time during the steps experiment"
        ]
        (lost,) = store.events("link_lost")
        (back,) = store.events("link_restored")
    assert lost.k == 600
    assert back.detail["process_time"] == pytest.approx(14.0)
    assert "14.0 s of process time" in back.detail["text"]


def test_a_permanent_link_loss_aborts_the_experiment_then_gives_up_with_one_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loop = load_loopfile(EXAMPLES / "paper.toml")
    monkeypatch.setattr(session, "open_plant", lambda lf, u0: _Blip(lf, u0, 600, 10**9))
    db = tmp_path / "s.db"
    out = run_session(loop, SessionOptions(db=db))
    r = out.result
    assert r["outcome"] == "failed"
    assert r["reason"] == (
        "The link to the plant was down for 600 s (plant.link_give_up = 600 s): gave up."
    )
    with SessionStore.open(db) as store:
        aborts = [str(e.detail.get("reason")) for e in store.events("abort")]
        status = [e.detail["text"] for e in store.events("link_down")]
    # the experiment stopped at link_loss_abort (30 s), for the link, not the sensor
    assert aborts and all("link" in a and "sensor" not in a for a in aborts), aborts
    # the story said it every 30 s meanwhile
    assert len(status) == 20
    assert status[0] == "the link to the plant has been down for 30 s; giving up after 600 s"
