"""Wiring one session: plant + real-time layer + supervisor + store + story, and resume.

:func:`run_session` is what ``commission``, ``supervise`` and ``demo`` call.
It builds the plant from the loop file (the simulator, or OPC UA), the
real-time layer at the operating point, the supervisor's charts, and a session
store; it scans until the procedure ends, checkpointing so a killed run can be
resumed (``resume=True``): the plant is put in a safe state (manual at the last
good output) and the procedure goes on from the step that was active — an
experiment that was running is redone after the loop is back at its operating
point.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import sys
import threading
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from loopdoctor.control.realtime import RealTimeController
from loopdoctor.errors import UsageError
from loopdoctor.loopfile import LoopFile, OpcUaPlantConfig, SimulatedPlantConfig
from loopdoctor.plant.base import Plant
from loopdoctor.runtime.clock import Clock, RealTimeClock, SimulatedClock
from loopdoctor.runtime.scan import ScanLoop, ScanSample, SupervisorFailure
from loopdoctor.sfc import ScanRecord, chart_to_json, chart_to_svg
from loopdoctor.store import SessionStore
from loopdoctor.supervisor.core import Supervisor
from loopdoctor.supervisor.data import LoopData, PlantHooks
from loopdoctor.supervisor.results import EXPERIMENT_NAMES, Outcome

__all__ = ["SessionOptions", "SessionOutcome", "run_session"]

#: Samples between periodic checkpoints (a chart step change also checkpoints).
CHECKPOINT_EVERY = 250


@dataclass(slots=True)
class SessionOptions:
    """How to run a session."""

    command: str = "commission"
    supervise: bool = False
    duration: float | None = None
    db: Path | None = None
    resume: bool = False
    argv: list[str] = field(default_factory=list)
    story: TextIO | None = None
    progress: bool = False
    speed: float | None = None
    stop_when: Callable[[LoopData], bool] | None = None
    max_process_time: float | None = None
    #: False: a person answers (confirm stationarity, acknowledge results) — the web console
    unattended: bool = True
    #: more consumers of every sample (publishers of the web console)
    recorders: list[Any] = field(default_factory=list)
    #: more listeners of experiments, events and actions
    listeners: list[Any] = field(default_factory=list)
    #: called with every chart record that changed something: (k, t, record)
    on_record: Callable[[int, float, ScanRecord], None] | None = None
    #: commands from other threads, run in the scan thread before each scan:
    #: callables taking the Supervisor
    commands: queue.Queue[Callable[[Supervisor], None]] | None = None
    #: called once the supervisor exists, before the first scan
    on_ready: Callable[[Supervisor], None] | None = None
    #: set from another thread to stop the run at the next scan (the result says "aborted")
    stop: threading.Event | None = None


@dataclass(slots=True)
class SessionOutcome:
    """What a session produced."""

    result: dict[str, Any]
    db: Path | None
    samples: int
    supervisor: Supervisor


class _Listeners:
    """Fan-out to several listeners; experiment ids come from the first."""

    def __init__(self, first: Any, others: list[Any]) -> None:
        self.first = first
        self.others = others

    def experiment_started(self, k: int, t: float, kind: str, params: dict[str, Any]) -> int:
        ident: int = self.first.experiment_started(k, t, kind, params)
        for o in self.others:
            o.experiment_started(k, t, kind, params)
        return ident

    def experiment_ended(
        self,
        ident: int,
        k: int,
        t: float,
        status: str,
        result: dict[str, Any] | None,
        reason: str | None,
    ) -> None:
        for o in (self.first, *self.others):
            o.experiment_ended(ident, k, t, status, result, reason)

    def event(self, k: int, t: float, kind: str, detail: dict[str, Any]) -> None:
        for o in (self.first, *self.others):
            o.event(k, t, kind, detail)

    def action(
        self, k: int, t: float, who: str, origin: str, action: str, detail: dict[str, Any]
    ) -> None:
        for o in (self.first, *self.others):
            o.action(k, t, who, origin, action, detail)


class _StoreListener:
    """Experiments, events and actions into the store; the story to a terminal."""

    def __init__(self, store: SessionStore | None, story: TextIO | None) -> None:
        self.store = store
        self.story = story
        self.n = 0

    def _say(self, t: float, text: str) -> None:
        if self.story is not None:
            h, rem = divmod(round(t), 3600)
            m, s = divmod(rem, 60)
            print(f"[{h:d}:{m:02d}:{s:02d}] {text}", file=self.story, flush=True)

    def experiment_started(self, k: int, t: float, kind: str, params: dict[str, Any]) -> int:
        self._say(t, f"{EXPERIMENT_NAMES.get(kind, kind.replace('_', ' '))} starts")
        if self.store is not None:
            return self.store.begin_experiment(kind, k, t, _jsonable(params))
        self.n += 1
        return self.n

    def experiment_ended(
        self,
        ident: int,
        k: int,
        t: float,
        status: str,
        result: dict[str, Any] | None,
        reason: str | None,
    ) -> None:
        if status != "done":
            self._say(t, f"experiment {status}: {reason}")
        if self.store is not None:
            self.store.end_experiment(ident, k, t, status, _jsonable(result), reason)

    def event(self, k: int, t: float, kind: str, detail: dict[str, Any]) -> None:
        text = detail.get("text")
        if text is None and kind == "abort":
            text = (
                f"{detail.get('experiment')} aborted: {detail.get('reason')}; "
                f"{detail.get('action')}"
            )
        if text is not None:
            self._say(t, str(text))
        if self.store is not None:
            self.store.record_event(k, t, kind, _jsonable(detail))

    def action(
        self, k: int, t: float, who: str, origin: str, action: str, detail: dict[str, Any]
    ) -> None:
        if self.store is not None:
            self.store.record_action(k, t, who, origin, action, _jsonable(detail))


def _jsonable(d: Any) -> Any:
    return json.loads(json.dumps(d, default=_default))


def _default(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    return str(o)


def open_plant(loop: LoopFile, u0: float) -> Plant:
    """The loop file's plant, stationary (simulated) at u0."""
    if isinstance(loop.plant, SimulatedPlantConfig):
        from loopdoctor.plant.simulated import SimulatedPlant

        return SimulatedPlant(loop.plant, u0=u0)
    if isinstance(loop.plant, OpcUaPlantConfig):
        from loopdoctor.plant.opcua import open_opcua_plant

        return open_opcua_plant(loop.plant)
    raise UsageError(f"plant type {loop.plant.type!r} is not supported")  # pragma: no cover


class _Progress:
    def __init__(self, stream: TextIO, sup: Supervisor) -> None:
        self.stream = stream
        self.sup = sup
        self.last = -1

    def update(self, t: float) -> None:
        bucket = int(t // 60)
        if bucket == self.last:
            return
        self.last = bucket
        active = [a for a in self.sup.engine.active() if "/" in a]
        phase = active[-1].split("/")[-2] if active else self.sup.engine.active()[0]
        h, rem = divmod(int(t), 3600)
        m = rem // 60
        self.stream.write(f"\r  {phase:<24s} process time {h:d}:{m:02d}  ")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def run_session(loop: LoopFile, options: SessionOptions) -> SessionOutcome:
    """Run (or resume) the procedure on the loop file's plant; the result document."""
    u0 = loop.setup.operating_point_u
    if options.resume and options.db is None:
        raise UsageError("--resume needs the session file (--db or --out)")
    # the plant first: a refused login or an unreachable server leaves no session behind
    plant = open_plant(loop, u0)
    store: SessionStore | None = None
    checkpoint = None
    try:
        if options.db is not None:
            if options.resume:
                store = SessionStore.resume(options.db)
                checkpoint = store.resumed_from
            else:
                store = SessionStore.create(
                    options.db,
                    loop_text=loop.text,
                    loop_source=loop.source,
                    command=options.command,
                    argv=options.argv,
                    meta={
                        "sample_time": loop.plant.sample_time,
                        "plant": loop.plant.type,
                        "supervise": options.supervise,
                        "duration": options.duration,
                    },
                )
        return _run(loop, options, plant, store, checkpoint)
    finally:
        plant.close()
        if store is not None:
            store.close()


def _run(
    loop: LoopFile,
    options: SessionOptions,
    plant: Plant,
    store: SessionStore | None,
    checkpoint: Any,
) -> SessionOutcome:
    setup = loop.setup
    h = loop.plant.sample_time
    rt = RealTimeController(
        sample_time=h, output_limits=setup.output_limits, u0=setup.operating_point_u
    )
    repair = getattr(plant, "repair_valve", None)
    hooks = PlantHooks(installed=plant.installed, repair_valve=repair)
    if hasattr(plant, "link_down_for") and hasattr(plant, "drain_events"):
        remote: Any = plant
        hooks.link_down_for = lambda: float(remote.link_down_for)
        hooks.link_events = lambda: [(e.kind, e.detail) for e in remote.drain_events()]
    listener: Any = _StoreListener(store, options.story)
    if options.listeners:
        listener = _Listeners(listener, list(options.listeners))
    dirty = [False]

    def on_record(k: int, t: float, rec: ScanRecord) -> None:
        if store is not None:
            store.append_chart_record(
                k, t, "loopdoctor", list(rec.fired), list(rec.activated), list(rec.deactivated)
            )
        if rec.activated or rec.deactivated:
            dirty[0] = True
        if options.on_record is not None:
            options.on_record(k, t, rec)

    sup = Supervisor(
        loop,
        rt,
        hooks,
        listener,
        supervise=options.supervise,
        duration=options.duration,
        unattended=options.unattended,
        on_record=on_record,
        stop_when=options.stop_when,
    )
    k0 = 0
    if checkpoint is not None and store is not None:
        state = checkpoint.state
        sup.restore(state["supervisor"])
        rt.restore(state["rt"])
        if state.get("plant") is not None and hasattr(plant, "restore"):
            plant.restore(state["plant"])
        hist = store.samples()
        ok = np.asarray(
            [s == "good" and math.isfinite(y) for s, y in zip(hist.status, hist.y, strict=True)],
            dtype=float,
        )
        sup.data.load_history(
            hist.t, hist.y, hist.u, hist.r, ok, int(hist.k[0]) if len(hist.k) else 0
        )
        k0 = checkpoint.k + 1
        # the safe state: manual at the last good output; a running experiment is redone
        was_auto = rt.mode == "auto" and sup.data.experiment is None
        if not was_auto:
            rt.to_manual()
        sup.data.resumed = True
        sup.data.event(
            "resumed", text=f"resumed after a crash at process time {checkpoint.t:.0f} s"
        )
    elif store is not None:
        store.save_chart(
            "loopdoctor", json.dumps(chart_to_json(sup.chart)), chart_to_svg(sup.chart)
        )
    clock: Clock = SimulatedClock()
    if options.speed is not None or isinstance(loop.plant, OpcUaPlantConfig):
        speed = options.speed
        if speed is None:
            speed = loop.plant.speed if isinstance(loop.plant, OpcUaPlantConfig) else 1.0
        clock = RealTimeClock(speed, t0=k0 * h)
        # paced scans must not stall while an experiment is analysed
        sup.data.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="analysis")
    recorders: list[Any] = [store] if store is not None else []
    recorders.extend(options.recorders)
    if options.on_ready is not None:
        options.on_ready(sup)
    scan = ScanLoop(plant, rt, clock, sup, recorders, k0=k0)
    progress = _Progress(sys.stderr, sup) if options.progress else None
    limit = options.max_process_time
    if limit is None:
        scale = setup.estimated_delay + setup.estimated_time_constant
        limit = 400.0 * scale + (options.duration or 0.0) + 200.0 * h
    n = 0
    try:
        while not sup.done:
            if options.commands is not None:
                while True:
                    try:
                        command = options.commands.get_nowait()
                    except queue.Empty:
                        break
                    command(sup)
            if options.stop is not None and options.stop.is_set():
                sup.data.outcome = sup.data.outcome or Outcome.ABORTED
                if sup.data.outcome is Outcome.ABORTED:
                    sup.data.reason = sup.data.reason or "The run was stopped."
                break
            try:
                s: ScanSample = scan.scan()
            except SupervisorFailure as failure:
                n += 1 + _fail_safe(sup, scan, failure.error)
                break
            n += 1
            if sup.data.resumed and n == 1:
                sup.data.resumed = False
                if rt.mode == "manual" and "Install" not in " ".join(sup.engine.active()):
                    rt.set_auto()
            if progress is not None:
                progress.update(s.t)
            if store is not None and (dirty[0] or n % CHECKPOINT_EVERY == 0):
                dirty[0] = False
                store.checkpoint(s.k, s.t, _state(sup, rt, plant))
            if s.t > limit:
                sup.data.outcome = sup.data.outcome or Outcome.FAILED
                if sup.data.outcome is Outcome.FAILED:
                    sup.data.reason = "The procedure did not finish within its time limit."
                break
    finally:
        if progress is not None:
            progress.close()
        if sup.data.executor is not None:
            sup.data.executor.shutdown(wait=False, cancel_futures=True)
    result = sup.result()
    if isinstance(loop.plant, OpcUaPlantConfig):
        result["link"] = _link_counts(plant)
        if not options.supervise:
            _hand_over(plant, rt, scan, result, listener)
    if options.supervise:
        result = {"commission": result, "monitor": sup.monitor()}
    if store is not None:
        last = scan.last
        if last is not None:
            store.checkpoint(last.k, last.t, _state(sup, rt, plant))
        outcome = result["commission"]["outcome"] if options.supervise else result["outcome"]
        store.finish(outcome, result, scan.t)
    return SessionOutcome(result=result, db=options.db, samples=n, supervisor=sup)


def _link_counts(plant: Plant) -> dict[str, int] | None:
    """What the link to a remote plant delivered and missed (the result's ``link``)."""
    stats = getattr(plant, "stats", None)
    if stats is None:
        return None
    return {
        "samples": stats.samples,
        "missed_scans": stats.stale,  # scans that found no new sample in time
        "superseded": stats.superseded,  # samples overtaken before a scan took them
        "reconnects": stats.reconnects,
        "writes": stats.writes,
    }


def _hand_over(
    plant: Plant, rt: RealTimeController, scan: ScanLoop, result: dict[str, Any], listener: Any
) -> None:
    """After an installation over OPC UA: hand the loop over, or say that nothing controls it.

    A tuned loop runs on loopdoctor's PID until the command ends. With
    ``[plant.controller]`` nodes the final PID is written to the plant's controller,
    read back and switched to automatic (``result["handover"]``); without them the
    OP stays where loopdoctor left it, and the result's reason says so.
    """
    last = scan.last
    k, t = (last.k, last.t) if last is not None else (0, 0.0)
    ctrl = result.get("controller")
    if result.get("outcome") != "tuned" or ctrl is None or rt.mode != "auto":
        return
    hand = getattr(plant, "hand_over", None)
    done = None if hand is None else hand(ctrl["K"], ctrl["Ti"], ctrl["Td"], ctrl["b"], rt.r)
    if done is not None:
        result["handover"] = done.as_dict()
        listener.event(k, t, "handover", {"text": done.reason, **done.as_dict()})
        result["reason"] = (
            "The loop is tuned and the plant's controller runs it in automatic."
            if done.done
            else f"The loop is tuned, but {done.reason}; nothing controls it once loopdoctor stops."
        )
        return
    u = rt.u
    text = (
        f"loopdoctor's controller ran the loop until now; from here nothing controls it: "
        f"the plant holds OP at u = {u:.4g} % (manual at the last output). Keep it in "
        "automatic with loopdoctor supervise, or name the plant controller's nodes in "
        "[plant.controller] to hand the loop over"
    )
    result["handover"] = None
    listener.event(k, t, "handover", {"text": text, "done": False})
    result["reason"] = (
        "The loop is tuned, but nothing controls it once loopdoctor stops: the OP is held "
        f"at u = {u:.4g} % (no [plant.controller] nodes to hand it over to)."
    )


def _fail_safe(sup: Supervisor, scan: ScanLoop, exc: Exception) -> int:
    """The supervisor raised: leave the loop safe, say why, keep the record.

    The loop goes to manual at the operating point u0 (where the operator brought
    it, stationary) and is scanned without the supervisor until u is there (at
    once, or at the output's rate limit), each sample recorded; the run ends
    ``failed``.  Returns the number of those scans.
    """
    d = sup.data
    rt = d.rt
    rt.set_manual(d.u0)
    if d.experiment is not None:
        with contextlib.suppress(Exception):
            d.end("aborted", None, f"internal error: {exc!r}")
    d.event(
        "error",
        text=f"internal error in the supervisor: {exc!r}",
        traceback="".join(traceback.format_exception(exc)),
    )
    d.outcome = Outcome.FAILED
    d.reason = (
        f"Internal error in the supervisor ({type(exc).__name__}: {exc}); the loop was put "
        f"in manual at the operating point u0 = {d.u0:.4g} %. Everything recorded is kept; "
        "please report this with the session file."
    )
    scan.supervisor = None
    n = 0
    lo, hi = rt.output_limits
    target = min(max(d.u0, lo), hi)
    while n < 1000 and abs(rt.u - target) > 1e-9:
        scan.scan()
        n += 1
    return n


def _state(sup: Supervisor, rt: RealTimeController, plant: Plant) -> dict[str, Any]:
    plant_state = None
    state_fn = getattr(plant, "state", None)
    if callable(state_fn):
        plant_state = state_fn()
    return {"supervisor": sup.state(), "rt": rt.state(), "plant": plant_state}
