"""The loop file: reading and validating ``docs/LOOPFILE.md`` exactly.

A loop file (TOML) describes one loop: how to reach the process (``[plant]``),
what the operator tells the system (``[setup]``, the paper's Figure 2) and how an
unattended operator answers (``[operator]``).  :func:`load_loopfile` returns a
frozen :class:`LoopFile`; every problem raises one :class:`LoopFileError` that
names the key, its value, what is allowed, and the line.

Examples
--------
>>> loop = parse_loopfile('''
... [plant]
... type = "simulated"
... sample_time = 1.0
... [plant.process]
... gain = 0.9
... delay = 10.0
... time_constants = [10.0, 10.0, 10.0]
... [setup]
... operating_point_u = 40.0
... allowed_deviation_y = 10.0
... allowed_deviation_u = 10.0
... estimated_gain = 1.0
... estimated_delay = 15.0
... estimated_time_constant = 40.0
... output_limits = [0.0, 100.0]
... ''')
>>> loop.plant.process.gain
0.9
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TypeVar

from loopdoctor.errors import LoopFileError

__all__ = [
    "PROCESS_TYPES",
    "TUNING_RULES",
    "ControllerNodesConfig",
    "EventConfig",
    "LoadConfig",
    "LoopFile",
    "NoiseConfig",
    "OpcUaPlantConfig",
    "OperatorConfig",
    "PlantConfig",
    "ProcessConfig",
    "SetupConfig",
    "SimulatedPlantConfig",
    "ValveConfig",
    "load_loopfile",
    "parse_loopfile",
]

ValveModel = Literal["linear", "backlash", "stiction"]
#: ``[setup] process_type``: "auto" lets the experiments find out.
ProcessType = Literal["auto", "self_regulating", "integrating"]
PROCESS_TYPES: tuple[ProcessType, ...] = ("auto", "self_regulating", "integrating")
Characteristic = Literal["linear", "equal_percentage", "quick_opening"]
CHARACTERISTICS: tuple[Characteristic, ...] = ("linear", "equal_percentage", "quick_opening")
EventKind = Literal["valve", "load_step", "load_sine", "gain", "sensor"]
SensorFault = Literal["frozen", "nan", "spike", "offline"]

#: Tuning rules a loop file may name; the first is the default: the rule that measured
#: best in benchmarks/bench_tuning.py (load-disturbance efficiency at the target Ms).
TUNING_RULES: tuple[str, ...] = (
    "model-based",
    "kappa-tau",
    "amigo",
    "amigo-step",
    "simc",
    "lambda",
    "ziegler-nichols",
)
DEFAULT_TUNING_RULE = TUNING_RULES[0]
DEFAULT_ROBUSTNESS = 1.4
#: The sample time may be at most this fraction of the process's time scale.
MAX_SAMPLE_TIME_FRACTION = 0.5
#: Longest plausible estimated time constant or dead time, s: a day. A loop slower
#: than that cannot be commissioned in one session (its experiments take days).
MAX_ESTIMATED_TIME = 86_400.0
#: Smallest plausible u band, as a fraction of the output range: steps of less than
#: 0.1 % drown in the valve's resolution (a few tenths of a percent on real valves).
MIN_U_BAND_FRACTION = 1e-3
#: A y band more than this many times what the whole output range can move y
#: (|estimated_gain| × output range) is no band at all.
MAX_Y_BAND_REACH = 10.0
#: Plausible magnitudes of the estimated gain (in y units per %).
GAIN_MAGNITUDE = (1e-9, 1e9)


@dataclass(frozen=True, slots=True)
class ProcessConfig:
    """y = bias + gain · G(s) · w, with G(0) = 1 and dead time ``delay``; w = f(x) + load.

    Exactly one of ``time_constants`` (with ``zeros``) or ``num``/``den`` is set.
    With ``integrating``, y = bias + gain · G(s)/s · (w − balance): ``gain`` is
    then in units of y per second per %, and ``bias`` is y at t = 0.
    """

    gain: float
    delay: float = 0.0
    time_constants: tuple[float, ...] | None = None
    zeros: tuple[float, ...] = ()
    num: tuple[float, ...] | None = None
    den: tuple[float, ...] | None = None
    bias: float = 0.0
    integrating: bool = False
    balance: float = 0.0

    def time_scale(self) -> float:
        """Average residence time Tar = L + Σ T_den − Σ T_num, s (Åström & Hägglund 1995)."""
        if self.time_constants is not None:
            return self.delay + sum(self.time_constants) - sum(self.zeros)
        assert self.num is not None and self.den is not None
        a0, a1 = self.den[-1], (self.den[-2] if len(self.den) > 1 else 0.0)
        b0, b1 = self.num[-1], (self.num[-2] if len(self.num) > 1 else 0.0)
        return self.delay + a1 / a0 - b1 / b0


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """Measurement noise: white noise through a first-order filter, scaled to ``std``."""

    std: float = 0.0
    time_constant: float = 0.0
    quantisation: float = 0.0  # y is reported in whole multiples of this; 0 = none


@dataclass(frozen=True, slots=True)
class LoadConfig:
    """``[plant.load]``: an unmeasured load at the process input."""

    random_walk: float = 0.0  # σ of a Brownian drift, % per √s; 0 = none


@dataclass(frozen=True, slots=True)
class ValveConfig:
    """The valve between the control signal u and the process input (LOOPFILE.md)."""

    model: ValveModel = "linear"
    backlash: float = 0.0
    stiction: float = 0.0
    slip_jump: float = 0.0
    range: tuple[float, float] = (0.0, 100.0)
    characteristic: Characteristic = "linear"
    rangeability: float = 50.0  # equal_percentage: f = 100·R^(x/100 − 1)
    rate_limit: float = 0.0  # the actuator's fastest travel, % per s; 0 = none


@dataclass(frozen=True, slots=True)
class EventConfig:
    """A scheduled change of the simulated plant.

    Exactly one of ``at`` (s from the start of the run) and ``after_installed``
    (s after the controller went to automatic) is set.
    """

    kind: EventKind
    at: float | None = None
    after_installed: float | None = None
    valve: ValveConfig | None = None
    size: float = 0.0
    amplitude: float = 0.0
    period: float = 0.0
    until: float | None = None
    factor: float = 1.0
    fault: SensorFault | None = None
    duration: float = 0.0


@dataclass(frozen=True, slots=True)
class SimulatedPlantConfig:
    """``[plant] type = "simulated"``."""

    sample_time: float
    process: ProcessConfig
    seed: int = 0
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    valve: ValveConfig = field(default_factory=ValveConfig)
    events: tuple[EventConfig, ...] = ()
    type: Literal["simulated"] = "simulated"
    load: LoadConfig = field(default_factory=LoadConfig)


@dataclass(frozen=True, slots=True)
class ControllerNodesConfig:
    """``[plant.controller]``: the plant's own PID, to which the installed loop is handed over.

    Node ids of the controller's parameters (the loop file's PID form:
    u = K·(b·r − y + (1/Ti)∫(r − y)dt − Td·dy_f/dt), times in ``time_unit``), its
    setpoint, and its mode node with the values that mean automatic and manual.
    """

    k: str
    ti: str
    td: str | None
    b: str | None
    setpoint: str | None
    mode: str
    auto: str | int | bool
    manual: str | int | bool
    time_unit: Literal["s", "min"] = "s"


@dataclass(frozen=True, slots=True)
class OpcUaPlantConfig:
    """``[plant] type = "opcua"``: a real process over OPC UA."""

    endpoint: str
    sample_time: float
    pv: str
    op: str
    valve_position: str | None = None
    security: str | None = None
    username: str | None = None
    password_env: str | None = None
    speed: float = 1.0
    timeout: float = 4.0
    link_loss_abort: float = 30.0
    link_give_up: float = 600.0
    sample_wait: float | None = None
    installed: str | None = None
    controller: ControllerNodesConfig | None = None
    type: Literal["opcua"] = "opcua"


PlantConfig = SimulatedPlantConfig | OpcUaPlantConfig


@dataclass(frozen=True, slots=True)
class SetupConfig:
    """``[setup]``: what the operator supplies before the experiments (Figure 2)."""

    operating_point_u: float
    allowed_deviation_y: float
    allowed_deviation_u: float
    estimated_gain: float
    estimated_delay: float
    estimated_time_constant: float
    output_limits: tuple[float, float] = (0.0, 100.0)
    tuning_rule: str = DEFAULT_TUNING_RULE
    robustness: float = DEFAULT_ROBUSTNESS
    process_type: ProcessType = "auto"
    y_unit: str = ""


@dataclass(frozen=True, slots=True)
class OperatorConfig:
    """``[operator]``: how an unattended operator answers."""

    on_valve_fault: Literal["stop", "repair"] = "stop"


@dataclass(frozen=True, slots=True)
class LoopFile:
    """A whole, validated loop file."""

    plant: PlantConfig
    setup: SetupConfig
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    text: str = field(default="", repr=False)
    source: str | None = None

    def with_setup(self, **changes: Any) -> LoopFile:
        """A copy with some ``[setup]`` values changed and validated again, as in a file.

        Raises
        ------
        LoopFileError
            For an unknown key or a value the loop file would refuse (named as
            ``setup.KEY``).
        """
        current: dict[str, Any] = {
            "operating_point_u": self.setup.operating_point_u,
            "allowed_deviation_y": self.setup.allowed_deviation_y,
            "allowed_deviation_u": self.setup.allowed_deviation_u,
            "estimated_gain": self.setup.estimated_gain,
            "estimated_delay": self.setup.estimated_delay,
            "estimated_time_constant": self.setup.estimated_time_constant,
            "output_limits": list(self.setup.output_limits),
            "tuning_rule": self.setup.tuning_rule,
            "robustness": self.setup.robustness,
            "process_type": self.setup.process_type,
            "y_unit": self.setup.y_unit,
        }
        for key, value in changes.items():
            current[key] = list(value) if isinstance(value, tuple) else value
        setup = _setup(_Table("setup", current))
        _check_setup(setup, self.plant, _Lines(""), self.source)
        return replace(self, setup=setup)


# --------------------------------------------------------------------------- reading


def load_loopfile(path: str | Path) -> LoopFile:
    """Read and validate a loop file.

    Raises
    ------
    LoopFileError
        For a missing file, a TOML syntax error, or any key that breaks LOOPFILE.md.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LoopFileError("path", str(p), "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LoopFileError("path", str(p), f"cannot be read ({exc})") from None
    return parse_loopfile(text, source=str(p))


def parse_loopfile(text: str, source: str | None = None) -> LoopFile:
    """Validate the text of a loop file; see :func:`load_loopfile`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise LoopFileError(
            "(syntax)",
            None,
            f"not valid TOML: {exc}",
            source=source,
            line=int(m.group(1)) if m else None,
        ) from None
    lines = _Lines(text)
    try:
        return _build(doc, text, source, lines)
    except LoopFileError as exc:
        raise exc.located(source, lines.find(exc.key)) from None


class _Lines:
    """Finds the line of a dotted key in the TOML text (for messages)."""

    def __init__(self, text: str) -> None:
        self.entries: list[tuple[str, str, int]] = []  # (table, key, line)
        table = ""
        event_index = -1
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if line.startswith("[["):
                name = line.strip("[] ")
                if name == "plant.event":
                    event_index += 1
                    name = f"plant.event[{event_index}]"
                table = name
                self.entries.append((table, "", number))
            elif line.startswith("["):
                table = line.strip("[] ")
                self.entries.append((table, "", number))
            else:
                m = re.match(r"([A-Za-z0-9_\-\"]+)\s*=", line)
                if m:
                    self.entries.append((table, m.group(1).strip('"'), number))

    def find(self, dotted: str) -> int | None:
        table, _, key = dotted.rpartition(".")
        for t, k, n in self.entries:
            if t == table and k == key:
                return n
        for t, k, n in self.entries:  # the table itself
            if t == dotted and k == "":
                return n
        return None


T = TypeVar("T")


class _Table:
    """A TOML table being read: every key must be consumed exactly once."""

    def __init__(self, name: str, data: Any) -> None:
        if not isinstance(data, Mapping):
            raise LoopFileError(name, data, "must be a table")
        self.name = name
        self.data: Mapping[str, Any] = data
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.name}.{k}" if self.name else k

    def has(self, k: str) -> bool:
        return k in self.data

    def raw(self, k: str) -> Any:
        self.used.add(k)
        return self.data[k]

    def get(self, k: str, conv: Callable[[str, Any], T], default: T) -> T:
        if k not in self.data:
            self.used.add(k)
            return default
        return conv(self.key(k), self.raw(k))

    def opt(self, k: str, conv: Callable[[str, Any], T]) -> T | None:
        if k not in self.data:
            self.used.add(k)
            return None
        return conv(self.key(k), self.raw(k))

    def need(self, k: str, conv: Callable[[str, Any], T], what: str) -> T:
        if k not in self.data:
            raise LoopFileError(self.key(k), None, what, missing=True)
        return conv(self.key(k), self.raw(k))

    def finish(self, allowed: tuple[str, ...] | None = None) -> None:
        for k in self.data:
            if k not in self.used:
                known = ", ".join(sorted(allowed if allowed is not None else self.used))
                raise LoopFileError(self.key(k), self.data[k], f"unknown key; allowed: {known}")


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise LoopFileError(key, v, "must be a number")
    f = float(v)
    if not math.isfinite(f):
        raise LoopFileError(key, v, "must be a finite number")
    return f


def _integer(key: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise LoopFileError(key, v, "must be an integer")
    return v


def _boolean(key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise LoopFileError(key, v, "must be true or false")
    return v


def _string(key: str, v: Any) -> str:
    if not isinstance(v, str):
        raise LoopFileError(key, v, "must be a string")
    return v


def _numbers(key: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list):
        raise LoopFileError(key, v, "must be a list of numbers")
    return tuple(_number(key, x) for x in v)


def _pair(key: str, v: Any) -> tuple[float, float]:
    xs = _numbers(key, v)
    if len(xs) != 2:
        raise LoopFileError(key, v, "must be a list of two numbers [low, high]")
    if not xs[0] < xs[1]:
        raise LoopFileError(key, v, "limits reversed or equal: need low < high")
    return (xs[0], xs[1])


def _choice(options: tuple[str, ...]) -> Callable[[str, Any], str]:
    def conv(key: str, v: Any) -> str:
        s = _string(key, v)
        if s not in options:
            raise LoopFileError(key, v, "must be one of " + ", ".join(f'"{o}"' for o in options))
        return s

    return conv


def _positive(key: str, v: Any) -> float:
    f = _number(key, v)
    if f <= 0:
        raise LoopFileError(key, v, "must be > 0")
    return f


def _nonnegative(key: str, v: Any) -> float:
    f = _number(key, v)
    if f < 0:
        raise LoopFileError(key, v, "must be >= 0")
    return f


# --------------------------------------------------------------------------- building


def _build(doc: Mapping[str, Any], text: str, source: str | None, lines: _Lines) -> LoopFile:
    top = _Table("", doc)
    if not top.has("plant"):
        raise LoopFileError("plant", None, "a [plant] table is required", missing=True)
    if not top.has("setup"):
        raise LoopFileError("setup", None, "a [setup] table is required", missing=True)
    plant = _plant(_Table("plant", top.raw("plant")))
    setup = _setup(_Table("setup", top.raw("setup")))
    operator = OperatorConfig()
    if top.has("operator"):
        t = _Table("operator", top.raw("operator"))
        fault = t.get("on_valve_fault", _choice(("stop", "repair")), "stop")
        t.finish(("on_valve_fault",))
        if fault == "repair" and not isinstance(plant, SimulatedPlantConfig):
            raise LoopFileError(
                "operator.on_valve_fault",
                fault,
                '"repair" works on simulated plants only; use "stop"',
            )
        operator = OperatorConfig(on_valve_fault="repair" if fault == "repair" else "stop")
    top.finish(("plant", "setup", "operator"))
    _check_setup(setup, plant, lines, source)
    return LoopFile(plant=plant, setup=setup, operator=operator, text=text, source=source)


def _plant(t: _Table) -> PlantConfig:
    kind = t.need("type", _choice(("simulated", "opcua")), 'one of "simulated", "opcua"')
    h = t.need("sample_time", _positive, "the sample time in s, > 0")
    if kind == "opcua":
        return _opcua(t, h)
    seed = t.get("seed", _integer, 0)
    if not t.has("process"):
        raise LoopFileError(
            "plant.process", None, "a [plant.process] table is required", missing=True
        )
    process = _process(_Table("plant.process", t.raw("process")))
    noise = NoiseConfig()
    if t.has("noise"):
        n = _Table("plant.noise", t.raw("noise"))
        noise = NoiseConfig(
            std=n.get("std", _nonnegative, 0.0),
            time_constant=n.get("time_constant", _nonnegative, 0.0),
            quantisation=n.get("quantisation", _nonnegative, 0.0),
        )
        n.finish(("std", "time_constant", "quantisation"))
    load = LoadConfig()
    if t.has("load"):
        lt = _Table("plant.load", t.raw("load"))
        load = LoadConfig(random_walk=lt.get("random_walk", _nonnegative, 0.0))
        lt.finish(("random_walk",))
    valve = ValveConfig()
    if t.has("valve"):
        valve = _valve(_Table("plant.valve", t.raw("valve")), ValveConfig())
    events: list[EventConfig] = []
    if t.has("event"):
        raw = t.raw("event")
        if not isinstance(raw, list):
            raise LoopFileError("plant.event", raw, "must be an array of tables [[plant.event]]")
        for i, item in enumerate(raw):
            events.append(_event(_Table(f"plant.event[{i}]", item), valve))
    t.finish(("type", "sample_time", "seed", "process", "noise", "load", "valve", "event"))
    tar = process.time_scale()
    if h > MAX_SAMPLE_TIME_FRACTION * tar and not (process.integrating and tar == 0):
        raise LoopFileError(
            "plant.sample_time",
            h,
            f"far too large for the process: its time scale (delay + time constants) is "
            f"{tar:g} s; allowed: at most {MAX_SAMPLE_TIME_FRACTION * tar:g} s",
        )
    return SimulatedPlantConfig(
        sample_time=h,
        process=process,
        seed=seed,
        noise=noise,
        valve=valve,
        events=tuple(events),
        load=load,
    )


def _opcua(t: _Table, h: float) -> OpcUaPlantConfig:
    endpoint = t.need("endpoint", _string, 'the server address, e.g. "opc.tcp://host:4840"')
    if not endpoint.startswith("opc.tcp://"):
        raise LoopFileError("plant.endpoint", endpoint, 'must start with "opc.tcp://"')
    pv = t.need("pv", _string, 'the node id read as the process variable, e.g. "ns=2;s=Loop1.PV"')
    op = t.need("op", _string, 'the node id written as the control signal, e.g. "ns=2;s=Loop1.OP"')
    for key, node in (("pv", pv), ("op", op)):
        if not re.match(r"^(ns=\d+;)?[isgb]=.+$", node):
            raise LoopFileError(f"plant.{key}", node, 'a node id such as "ns=2;s=Loop1.PV"')
    valve_position = t.opt("valve_position", _string)
    security = t.opt("security", _string)
    if security is not None:
        parts = security.split(",")
        policies = ("Basic256Sha256", "Aes128Sha256RsaOaep", "Aes256Sha256RsaPss")
        if len(parts) < 2 or parts[0] not in policies or parts[1] not in ("Sign", "SignAndEncrypt"):
            raise LoopFileError(
                "plant.security",
                security,
                'must be "POLICY,MODE,client-cert,client-key[,server-cert]" with POLICY one of '
                + ", ".join(policies)
                + ' and MODE "Sign" or "SignAndEncrypt"',
            )
    username = t.opt("username", _string)
    password_env = t.opt("password_env", _string)
    if username is not None and password_env is None:
        raise LoopFileError(
            "plant.password_env",
            None,
            "with a username, name the environment variable that holds the password",
            missing=True,
        )
    speed = t.get("speed", _positive, 1.0)
    timeout = t.get("timeout", _positive, 4.0)
    link_loss_abort = t.get("link_loss_abort", _positive, 30.0)
    link_give_up = t.get("link_give_up", _positive, 600.0)
    if link_give_up < link_loss_abort:
        raise LoopFileError(
            "plant.link_give_up",
            link_give_up,
            f"at least plant.link_loss_abort ({link_loss_abort:g} s): the experiment is "
            "aborted first, the session given up later",
        )
    sample_wait = t.opt("sample_wait", _positive)
    installed = t.opt("installed", _string)
    optional_nodes: tuple[tuple[str, str | None], ...] = (
        ("valve_position", valve_position),
        ("installed", installed),
    )
    for key, maybe in optional_nodes:
        if maybe is not None and not re.match(r"^(ns=\d+;)?[isgb]=.+$", maybe):
            raise LoopFileError(f"plant.{key}", maybe, 'a node id such as "ns=2;s=Loop1.Installed"')
    controller = None
    if t.has("controller"):
        controller = _controller_nodes(_Table("plant.controller", t.raw("controller")))
    t.finish(
        (
            "type",
            "endpoint",
            "sample_time",
            "pv",
            "op",
            "valve_position",
            "security",
            "username",
            "password_env",
            "speed",
            "timeout",
            "link_loss_abort",
            "link_give_up",
            "sample_wait",
            "installed",
            "controller",
        )
    )
    return OpcUaPlantConfig(
        endpoint=endpoint,
        sample_time=h,
        pv=pv,
        op=op,
        valve_position=valve_position,
        security=security,
        username=username,
        password_env=password_env,
        speed=speed,
        timeout=timeout,
        link_loss_abort=link_loss_abort,
        link_give_up=link_give_up,
        sample_wait=sample_wait,
        installed=installed,
        controller=controller,
    )


_NODE_ID = r"^(ns=\d+;)?[isgb]=.+$"


def _mode_value(key: str, v: Any) -> str | int | bool:
    if isinstance(v, bool | str) or (isinstance(v, int) and not isinstance(v, bool)):
        return v
    raise LoopFileError(key, v, "the value the mode node takes: a string, an integer or a boolean")


def _controller_nodes(t: _Table) -> ControllerNodesConfig:
    def node(k: str, required: bool) -> str | None:
        if required:
            text: str | None = t.need(k, _string, 'a node id such as "ns=2;s=Loop1.PID.K"')
        else:
            text = t.opt(k, _string)
        if text is not None and not re.match(_NODE_ID, text):
            raise LoopFileError(t.key(k), text, 'a node id such as "ns=2;s=Loop1.PID.K"')
        return text

    k, ti, mode = node("k", True), node("ti", True), node("mode", True)
    td, b, setpoint = node("td", False), node("b", False), node("setpoint", False)
    auto = t.need("auto", _mode_value, 'the value of the mode node for automatic, e.g. "auto"')
    manual = t.need("manual", _mode_value, 'the value of the mode node for manual, e.g. "manual"')
    if type(auto) is not type(manual) or auto == manual:
        raise LoopFileError(
            "plant.controller.manual",
            manual,
            f"a value of the same type as plant.controller.auto ({auto!r}) and different from it",
        )
    unit = t.get("time_unit", _string, "s")
    if unit not in ("s", "min"):
        raise LoopFileError("plant.controller.time_unit", unit, 'one of "s", "min"')
    t.finish(("k", "ti", "td", "b", "setpoint", "mode", "auto", "manual", "time_unit"))
    assert k is not None and ti is not None and mode is not None
    return ControllerNodesConfig(
        k=k,
        ti=ti,
        td=td,
        b=b,
        setpoint=setpoint,
        mode=mode,
        auto=auto,
        manual=manual,
        time_unit="min" if unit == "min" else "s",
    )


def _process(t: _Table) -> ProcessConfig:
    gain = t.need("gain", _number, "the static gain Kp, a non-zero number")
    if gain == 0:
        raise LoopFileError("plant.process.gain", gain, "must be non-zero")
    delay = t.get("delay", _nonnegative, 0.0)
    bias = t.get("bias", _number, 0.0)
    integrating = t.get("integrating", _boolean, False)
    balance = t.get("balance", _number, 0.0)
    if t.has("balance") and not integrating:
        raise LoopFileError(
            "plant.process.balance",
            balance,
            "only an integrating process has a balance; set integrating = true or leave it out",
        )
    has_tc = t.has("time_constants") or t.has("zeros")
    has_poly = t.has("num") or t.has("den")
    if has_tc and has_poly:
        raise LoopFileError(
            "plant.process.num",
            t.data.get("num"),
            "give either time_constants/zeros or num/den, not both",
        )
    if has_poly:
        num: tuple[float, ...] = t.get("num", _numbers, (1.0,))
        den = t.need("den", _numbers, "the denominator polynomial in s, highest power first")
        t.finish(("gain", "delay", "bias", "integrating", "balance", "num", "den"))
        if not den or den[-1] == 0:
            raise LoopFileError(
                "plant.process.den", list(den), "needs a non-zero constant term (no integrator)"
            )
        if not num or num[-1] == 0:
            raise LoopFileError(
                "plant.process.num", list(num), "needs a non-zero constant term (G(0) = 1)"
            )
        num = _trim(num)
        den = _trim(den)
        if len(num) > len(den):
            raise LoopFileError(
                "plant.process.num", list(num), "degree must not exceed the denominator's"
            )
        import numpy as np

        poles = np.roots(np.asarray(den, dtype=float)) if len(den) > 1 else np.zeros(0)
        if np.any(poles.real >= 0):
            raise LoopFileError(
                "plant.process.den",
                list(den),
                "poles must be stable (negative real parts); open-loop stable processes only",
            )
        return ProcessConfig(
            gain=gain,
            delay=delay,
            num=num,
            den=den,
            bias=bias,
            integrating=integrating,
            balance=balance,
        )
    tcs = t.need("time_constants", _numbers, "a list of time constants in s, each > 0")
    zeros: tuple[float, ...] = t.get("zeros", _numbers, ())
    t.finish(("gain", "delay", "bias", "integrating", "balance", "time_constants", "zeros"))
    for tc in tcs:
        if tc <= 0:
            raise LoopFileError(
                "plant.process.time_constants",
                list(tcs),
                "every time constant must be > 0 (open-loop stable processes only)",
            )
    for z in zeros:
        if z == 0:
            raise LoopFileError(
                "plant.process.zeros", list(zeros), "zero time constants must be non-zero"
            )
    if len(zeros) > len(tcs):
        raise LoopFileError(
            "plant.process.zeros", list(zeros), "at most as many zeros as time constants"
        )
    if not tcs and delay == 0 and not integrating:
        raise LoopFileError(
            "plant.process.time_constants", [], "a static process needs a delay or a lag"
        )
    return ProcessConfig(
        gain=gain,
        delay=delay,
        time_constants=tcs,
        zeros=zeros,
        bias=bias,
        integrating=integrating,
        balance=balance,
    )


def _trim(p: tuple[float, ...]) -> tuple[float, ...]:
    i = 0
    while i < len(p) - 1 and p[i] == 0:
        i += 1
    return p[i:]


_VALVE_KEYS = (
    "model",
    "backlash",
    "stiction",
    "slip_jump",
    "range",
    "characteristic",
    "rangeability",
    "rate_limit",
)


def _valve(t: _Table, base: ValveConfig, *, finish: bool = True) -> ValveConfig:
    model: str = t.get("model", _choice(("linear", "backlash", "stiction")), str(base.model))
    backlash = t.get("backlash", _nonnegative, base.backlash if model == "backlash" else 0.0)
    stiction = t.get("stiction", _nonnegative, base.stiction if model == "stiction" else 0.0)
    slip = t.get("slip_jump", _nonnegative, base.slip_jump if model == "stiction" else 0.0)
    rng = t.get("range", _pair, base.range)
    char = t.get("characteristic", _choice(CHARACTERISTICS), str(base.characteristic))
    rangeability = t.get("rangeability", _number, base.rangeability)
    if not rangeability > 1:
        raise LoopFileError(
            t.key("rangeability"), rangeability, "must be > 1 (the ratio of largest to least flow)"
        )
    rate_limit = t.get("rate_limit", _nonnegative, base.rate_limit)
    if finish:
        t.finish(_VALVE_KEYS)
    valve = _finish_valve(t, model, backlash, stiction, slip, rng)
    return replace(
        valve,
        characteristic=CHARACTERISTICS[CHARACTERISTICS.index(char)],
        rangeability=rangeability,
        rate_limit=rate_limit,
    )


def _finish_valve(
    t: _Table, model: str, backlash: float, stiction: float, slip: float, rng: tuple[float, float]
) -> ValveConfig:
    if model == "backlash" and backlash <= 0:
        raise LoopFileError(t.key("backlash"), backlash, 'model "backlash" needs backlash > 0')
    if model == "stiction":
        if stiction <= 0:
            raise LoopFileError(t.key("stiction"), stiction, 'model "stiction" needs stiction > 0')
        if slip > stiction:
            raise LoopFileError(
                t.key("slip_jump"), slip, f"must be between 0 and stiction ({stiction:g})"
            )
    width = rng[1] - rng[0]
    for k, v in (("backlash", backlash), ("stiction", stiction)):
        if v >= width:
            raise LoopFileError(t.key(k), v, f"must be smaller than the valve travel ({width:g})")
    m: ValveModel = "backlash" if model == "backlash" else "linear"
    if model == "stiction":
        m = "stiction"
    return ValveConfig(model=m, backlash=backlash, stiction=stiction, slip_jump=slip, range=rng)


_EVENT_KEYS: dict[str, tuple[str, ...]] = {
    "valve": _VALVE_KEYS,
    "load_step": ("size",),
    "load_sine": ("amplitude", "period", "until"),
    "gain": ("factor",),
    "sensor": ("fault", "duration"),
}


def _event(t: _Table, current_valve: ValveConfig) -> EventConfig:
    kind = t.need("kind", _choice(tuple(_EVENT_KEYS)), "one of " + ", ".join(_EVENT_KEYS))
    at = t.opt("at", _nonnegative)
    after = t.opt("after_installed", _nonnegative)
    if (at is None) == (after is None):
        raise LoopFileError(
            t.key("at"),
            at,
            "give exactly one of 'at' and 'after_installed' (s)",
            missing=at is None,
        )
    allowed = ("kind", "at", "after_installed", *_EVENT_KEYS[kind])
    valve = None
    size = amplitude = period = duration = 0.0
    factor = 1.0
    until = None
    fault: SensorFault | None = None
    if kind == "valve":
        valve = _valve(t, current_valve, finish=False)
    elif kind == "load_step":
        size = t.need("size", _number, "the load step in % at the process input")
    elif kind == "load_sine":
        amplitude = t.need("amplitude", _positive, "the load amplitude in %, > 0")
        period = t.need("period", _positive, "the load period in s, > 0")
        until = t.opt("until", _nonnegative)
    elif kind == "gain":
        factor = t.need("factor", _number, "the factor multiplying the process gain, non-zero")
        if factor == 0:
            raise LoopFileError(t.key("factor"), factor, "must be non-zero")
    else:
        f = t.need(
            "fault",
            _choice(("frozen", "nan", "spike", "offline")),
            'one of "frozen", "nan", "spike", "offline"',
        )
        fault = f  # type: ignore[assignment]
        duration = t.get("duration", _nonnegative, 0.0)
        if f != "spike" and duration <= 0:
            raise LoopFileError(t.key("duration"), duration, f'a "{f}" fault needs duration > 0 s')
    t.finish(allowed)
    return EventConfig(
        kind=kind,  # type: ignore[arg-type]
        at=at,
        after_installed=after,
        valve=valve,
        size=size,
        amplitude=amplitude,
        period=period,
        until=until,
        factor=factor,
        fault=fault,
        duration=duration,
    )


def _setup(t: _Table) -> SetupConfig:
    def need(k: str, conv: Callable[[str, Any], float], what: str) -> float:
        return t.need(k, conv, what)

    s = SetupConfig(
        operating_point_u=need("operating_point_u", _number, "the manual control signal, %"),
        allowed_deviation_y=need("allowed_deviation_y", _positive, "max |y − y0|, > 0"),
        allowed_deviation_u=need("allowed_deviation_u", _positive, "max |u − u0|, %, > 0"),
        estimated_gain=need("estimated_gain", _number, "a crude static gain, non-zero"),
        estimated_delay=need("estimated_delay", _nonnegative, "a crude dead time, s, >= 0"),
        estimated_time_constant=need(
            "estimated_time_constant", _positive, "a crude time constant, s, > 0"
        ),
        output_limits=t.get("output_limits", _pair, (0.0, 100.0)),
        tuning_rule=t.get("tuning_rule", _choice(TUNING_RULES), DEFAULT_TUNING_RULE),
        robustness=t.get("robustness", _number, DEFAULT_ROBUSTNESS),
        process_type=_process_type(t.get("process_type", _choice(PROCESS_TYPES), "auto")),
        y_unit=t.get("y_unit", _unit, ""),
    )
    t.finish(
        (
            "operating_point_u",
            "allowed_deviation_y",
            "allowed_deviation_u",
            "estimated_gain",
            "estimated_delay",
            "estimated_time_constant",
            "output_limits",
            "tuning_rule",
            "robustness",
            "process_type",
            "y_unit",
        )
    )
    return s


def _process_type(text: str) -> ProcessType:
    for option in PROCESS_TYPES:
        if option == text:
            return option
    raise AssertionError(text)  # _choice admitted only these


def _unit(key: str, v: Any) -> str:
    text = _string(key, v)
    if len(text) > 16 or not text.isprintable() or text != text.strip():
        raise LoopFileError(key, v, 'a short unit of y, up to 16 printable characters, e.g. "°C"')
    return text


def _check_plausible(s: SetupConfig, fail: Callable[[str, Any, str], LoopFileError]) -> None:
    """Setup values that are numbers but cannot describe a loop (relative to one another)."""
    lo_k, hi_k = GAIN_MAGNITUDE
    if not lo_k <= abs(s.estimated_gain) <= hi_k:
        raise fail(
            "setup.estimated_gain",
            s.estimated_gain,
            f"a magnitude between {lo_k:g} and {hi_k:g} (y units per % of u)",
        )
    for key, value in (
        ("setup.estimated_time_constant", s.estimated_time_constant),
        ("setup.estimated_delay", s.estimated_delay),
    ):
        if value > MAX_ESTIMATED_TIME:
            raise fail(
                key,
                value,
                f"at most a day ({MAX_ESTIMATED_TIME:g} s): a slower loop cannot be "
                "commissioned in one session",
            )
    lo, hi = s.output_limits
    span = hi - lo
    if s.allowed_deviation_u < MIN_U_BAND_FRACTION * span:
        raise fail(
            "setup.allowed_deviation_u",
            s.allowed_deviation_u,
            f"at least {MIN_U_BAND_FRACTION * span:g} ({100 * MIN_U_BAND_FRACTION:g} % of the "
            "output range): smaller steps drown in the valve's resolution",
        )
    reach = abs(s.estimated_gain) * span
    if s.process_type != "self_regulating":  # an integrating gain is per second
        reach *= max(1.0, s.estimated_delay + s.estimated_time_constant)
    if s.allowed_deviation_y > MAX_Y_BAND_REACH * reach:
        raise fail(
            "setup.allowed_deviation_y",
            s.allowed_deviation_y,
            f"at most {MAX_Y_BAND_REACH * reach:.4g}: the whole output range moves y by about "
            f"{reach:.4g} (|estimated_gain| × output range), so a larger band protects nothing",
        )


def _check_setup(s: SetupConfig, plant: PlantConfig, lines: _Lines, source: str | None) -> None:
    def fail(key: str, value: Any, allowed: str) -> LoopFileError:
        return LoopFileError(key, value, allowed, source=source, line=lines.find(key))

    if s.estimated_gain == 0:
        raise fail("setup.estimated_gain", s.estimated_gain, "must be non-zero")
    _check_plausible(s, fail)
    if not 1.2 <= s.robustness <= 3.0:
        raise fail(
            "setup.robustness", s.robustness, "the target Ms must be between 1.2 and 3.0 (1.4, 2.0)"
        )
    if s.tuning_rule not in TUNING_RULES:
        raise fail("setup.tuning_rule", s.tuning_rule, "must be one of " + ", ".join(TUNING_RULES))
    lo, hi = s.output_limits
    if not lo <= s.operating_point_u <= hi:
        raise fail(
            "setup.operating_point_u",
            s.operating_point_u,
            f"must lie within output_limits [{lo:g}, {hi:g}]",
        )
    if s.allowed_deviation_u > hi - lo:
        raise fail(
            "setup.allowed_deviation_u",
            s.allowed_deviation_u,
            f"must not exceed the output range ({hi - lo:g})",
        )
    if isinstance(plant, SimulatedPlantConfig):
        vlo, vhi = plant.valve.range
        if lo < vlo - 1e-9 or hi > vhi + 1e-9:
            raise fail(
                "setup.output_limits",
                [lo, hi],
                f"must lie within the valve travel range [{vlo:g}, {vhi:g}]",
            )
    scale = s.estimated_delay + s.estimated_time_constant
    if plant.sample_time > MAX_SAMPLE_TIME_FRACTION * scale and isinstance(plant, OpcUaPlantConfig):
        raise fail(
            "plant.sample_time",
            plant.sample_time,
            f"far too large for the estimated time scale ({scale:g} s); "
            f"at most {MAX_SAMPLE_TIME_FRACTION * scale:g} s",
        )
