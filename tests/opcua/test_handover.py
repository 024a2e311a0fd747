"""Handing the installed loop over to the plant's controller: the loop file and the protocol.

A small asyncua server on loopback stands for a plant controller with K, Ti, Td,
b, setpoint and mode nodes; one variant clamps K (as a PLC clamps a value out of
its range), so the read-back fails and the old parameters must come back.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import pytest

from loopdoctor.errors import LoopFileError, UsageError
from loopdoctor.loopfile import ControllerNodesConfig, parse_loopfile
from loopdoctor.plant.handover import check_controller_nodes, hand_over, parameters
from tests.opcua.helpers import free_port

OPCUA = """
[plant]
type = "opcua"
endpoint = "opc.tcp://127.0.0.1:4840"
sample_time = 1.0
pv = "ns=2;s=Loop1.PV"
op = "ns=2;s=Loop1.OP"
{controller}

[setup]
operating_point_u = 40.0
allowed_deviation_y = 10.0
allowed_deviation_u = 10.0
estimated_gain = 1.0
estimated_delay = 15.0
estimated_time_constant = 40.0
"""

CONTROLLER = """
[plant.controller]
k = "ns=2;s=PID.K"
ti = "ns=2;s=PID.Ti"
td = "ns=2;s=PID.Td"
b = "ns=2;s=PID.b"
setpoint = "ns=2;s=PID.SP"
mode = "ns=2;s=PID.Mode"
auto = 1
manual = 0
time_unit = "min"
"""


def test_the_loop_file_names_the_controller_nodes() -> None:
    loop = parse_loopfile(OPCUA.format(controller=CONTROLLER))
    c = loop.plant.controller  # type: ignore[union-attr]
    assert c == ControllerNodesConfig(
        k="ns=2;s=PID.K",
        ti="ns=2;s=PID.Ti",
        td="ns=2;s=PID.Td",
        b="ns=2;s=PID.b",
        setpoint="ns=2;s=PID.SP",
        mode="ns=2;s=PID.Mode",
        auto=1,
        manual=0,
        time_unit="min",
    )
    assert parse_loopfile(OPCUA.format(controller="")).plant.controller is None  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("change", "key", "allowed"),
    [
        (('k = "ns=2;s=PID.K"', 'k = "PID.K"'), "plant.controller.k", "a node id"),
        (('mode = "ns=2;s=PID.Mode"\n', ""), "plant.controller.mode", "a node id"),
        (("manual = 0", 'manual = "off"'), "plant.controller.manual", "of the same type"),
        (("manual = 0", "manual = 1"), "plant.controller.manual", "different from it"),
        (('time_unit = "min"', 'time_unit = "h"'), "plant.controller.time_unit", '"s", "min"'),
        (("auto = 1", "auto = 1.5"), "plant.controller.auto", "a string, an integer"),
        (("auto = 1", "auto = 1\ngain = 2"), "plant.controller.gain", "unknown key"),
    ],
)
def test_bad_controller_nodes_name_the_key(change: tuple[str, str], key: str, allowed: str) -> None:
    text = OPCUA.format(controller=CONTROLLER.replace(*change))
    with pytest.raises(LoopFileError) as info:
        parse_loopfile(text)
    assert info.value.key == key
    assert allowed in str(info.value)
    assert info.value.exit_code == 2


def test_parameters_in_the_controllers_units() -> None:
    cfg = parse_loopfile(OPCUA.format(controller=CONTROLLER)).plant.controller  # type: ignore[union-attr]
    assert cfg is not None
    values = parameters(cfg, K=0.7, Ti=30.0, Td=6.0, b=0.5, r=50.0)
    assert values == {"K": 0.7, "Ti": 0.5, "Td": 0.1, "b": 0.5, "setpoint": 50.0}


# ---------------------------------------------------------------- against a server


class _Controller:
    """An asyncua server with a plant controller's nodes (in its own event loop)."""

    def __init__(self, clamp_k: float | None, mode: int = 0) -> None:
        self.endpoint = f"opc.tcp://127.0.0.1:{free_port()}"
        self.clamp_k = clamp_k
        self.mode = mode

    async def start(self) -> None:
        from asyncua import Server, ua

        server = Server()
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        idx = await server.register_namespace("urn:test:pid")
        assert idx == 2
        folder = await server.nodes.objects.add_object(ua.NodeId("PID", 2), "2:PID")
        self.nodes: dict[str, Any] = {}
        for name, value in (("K", 2.0), ("Ti", 1.0), ("Td", 0.0), ("b", 1.0), ("SP", 40.0)):
            node = await folder.add_variable(ua.NodeId(f"PID.{name}", 2), f"2:{name}", value)
            await node.set_writable()
            self.nodes[name] = node
        mode = await folder.add_variable(
            ua.NodeId("PID.Mode", 2), "2:Mode", ua.Variant(self.mode, ua.VariantType.Int32)
        )
        await mode.set_writable()
        self.nodes["Mode"] = mode
        if self.clamp_k is not None:
            limit = self.clamp_k

            def clamp(node: Any, attr: Any, dv: Any) -> None:
                v = min(float(dv.Value.Value), limit)
                node.attributes[attr].value = ua.DataValue(ua.Variant(v, ua.VariantType.Double))
                node.attributes[attr].value_callback = None

            server.set_attribute_value_setter(self.nodes["K"].nodeid, clamp)
        await server.start()
        self.server = server

    async def values(self) -> dict[str, Any]:
        return {name: await node.read_value() for name, node in self.nodes.items()}


def _cfg(endpoint: str) -> ControllerNodesConfig:
    return ControllerNodesConfig(
        k="ns=2;s=PID.K",
        ti="ns=2;s=PID.Ti",
        td="ns=2;s=PID.Td",
        b="ns=2;s=PID.b",
        setpoint="ns=2;s=PID.SP",
        mode="ns=2;s=PID.Mode",
        auto=1,
        manual=0,
        time_unit="min",
    )


@pytest.fixture
def run() -> Iterator[Any]:
    loop = asyncio.new_event_loop()
    yield loop.run_until_complete
    loop.close()


async def _session(ctl: _Controller, body: Any) -> Any:
    from asyncua import Client

    await ctl.start()
    try:
        async with Client(ctl.endpoint, timeout=4) as client:
            return await body(client)
    finally:
        await ctl.server.stop()


def test_hand_over_writes_verifies_and_switches_to_automatic(run: Any) -> None:
    ctl = _Controller(clamp_k=None)
    cfg = _cfg(ctl.endpoint)

    async def body(client: Any) -> Any:
        await check_controller_nodes(client, cfg)
        result = await hand_over(client, cfg, K=0.71, Ti=26.9, Td=7.2, b=0.58, r=50.0)
        return result, await ctl.values()

    result, values = run(_session(ctl, body))
    assert result.done, result.reason
    assert result.previous == {
        "K": 2.0,
        "Ti": 1.0,
        "Td": 0.0,
        "b": 1.0,
        "setpoint": 40.0,
        "mode": 0,
    }
    assert values["K"] == 0.71 and values["b"] == 0.58 and values["SP"] == 50.0
    assert values["Ti"] == pytest.approx(26.9 / 60) and values["Td"] == pytest.approx(7.2 / 60)
    assert values["Mode"] == 1
    assert "written and read back, mode automatic" in result.reason


def test_a_value_the_plant_changes_rolls_the_old_parameters_back(run: Any) -> None:
    ctl = _Controller(clamp_k=0.5)
    cfg = _cfg(ctl.endpoint)

    async def body(client: Any) -> Any:
        result = await hand_over(client, cfg, K=0.71, Ti=26.9, Td=7.2, b=0.58, r=50.0)
        return result, await ctl.values()

    result, values = run(_session(ctl, body))
    assert not result.done and result.rolled_back
    assert "K read back as 0.5, not 0.71" in result.reason
    assert "the previous parameters were written back" in result.reason
    assert values == {"K": 0.5, "Ti": 1.0, "Td": 0.0, "b": 1.0, "SP": 40.0, "Mode": 0}


def test_a_controller_in_automatic_is_refused_at_opening(run: Any) -> None:
    ctl = _Controller(clamp_k=None, mode=1)
    cfg = _cfg(ctl.endpoint)

    async def body(client: Any) -> Any:
        with pytest.raises(UsageError, match=r"is 1 \(automatic\): put the plant's controller"):
            await check_controller_nodes(client, cfg)
        return await ctl.values()

    assert run(_session(ctl, body))["Mode"] == 1
