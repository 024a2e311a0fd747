"""Handing an installed loop over to the plant's own controller, over OPC UA.

After ``commission`` the final PID runs in loopdoctor; once loopdoctor exits,
nothing would control the plant. With ``[plant.controller]`` nodes in the loop
file (the plant controller's K, Ti, Td, b, setpoint and mode) the installation
ends with a hand-over:

1. read the controller's present parameters and mode (kept for a rollback, and
   reported);
2. write the final PID's parameters and the setpoint, and read each back: a
   value the server changed (a clamp, a float32 rounding beyond 1e-5) or refused
   means no hand-over;
3. write the mode "automatic" and read it back: the plant's controller takes the
   loop bumplessly from the output loopdoctor left (its own manual-to-auto
   transfer: loopdoctor writes no OP after this point);
4. on any failure write the old parameters back and leave the mode in manual.

The mode node is checked when the plant is opened: it must be in manual, or
loopdoctor's outputs would not reach the valve (:func:`check_controller_nodes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from loopdoctor.errors import LoopFileError, PlantError, UsageError
from loopdoctor.loopfile import ControllerNodesConfig

if TYPE_CHECKING:
    ua: Any
else:
    from asyncua import ua

__all__ = ["HandOver", "check_controller_nodes", "hand_over"]

#: Relative tolerance of a read-back parameter (float32 nodes keep about 7 digits).
READ_BACK_RTOL = 1e-5


@dataclass(frozen=True, slots=True)
class HandOver:
    """What the hand-over did.

    Attributes
    ----------
    done
        The plant's controller has the final parameters (verified) and is in automatic.
    written
        The values written, by parameter name (K, Ti, Td, b, setpoint, mode).
    previous
        The controller's values before the hand-over, by the same names.
    reason
        One sentence for a person: what happened, and what failed if it did.
    rolled_back
        After a failure, the previous parameters were written back.
    """

    done: bool
    written: dict[str, Any] = field(default_factory=dict)
    previous: dict[str, Any] = field(default_factory=dict)
    reason: str = ""
    rolled_back: bool = False

    def as_dict(self) -> dict[str, Any]:
        """The ``handover`` part of the result document."""
        return {
            "done": self.done,
            "written": _plain(self.written),
            "previous": _plain(self.previous),
            "reason": self.reason,
            "rolled_back": self.rolled_back,
        }


def _plain(values: dict[str, Any]) -> dict[str, Any]:
    """JSON-safe: a value that is no finite number, string or boolean becomes None."""

    def plain(v: Any) -> bool:
        if isinstance(v, bool | str) or v is None:
            return True
        return isinstance(v, int | float) and math.isfinite(v)

    return {name: v if plain(v) else None for name, v in values.items()}


def _nodes(cfg: ControllerNodesConfig) -> dict[str, str]:
    nodes = {"K": cfg.k, "Ti": cfg.ti, "Td": cfg.td, "b": cfg.b, "setpoint": cfg.setpoint}
    return {name: node for name, node in nodes.items() if node is not None}


def _key(name: str) -> str:
    return "plant.controller." + {"K": "k", "Ti": "ti", "Td": "td"}.get(name, name)


async def check_controller_nodes(client: Any, cfg: ControllerNodesConfig) -> None:
    """Check at opening: every node exists, is writable, and the mode is manual.

    Raises
    ------
    LoopFileError
        A node that does not exist or is not writable (exit code 2).
    UsageError
        The plant's controller is in automatic: loopdoctor's outputs would not act
        (exit code 2, nothing written).
    """
    nodes = {**_nodes(cfg), "mode": cfg.mode}
    for name, text in nodes.items():
        key = _key(name)
        try:
            node = client.get_node(text)
            dv = await node.read_data_value(raise_on_bad_status=False)
        except Exception as exc:
            raise LoopFileError(
                key, text, f"cannot be read ({exc or type(exc).__name__})"
            ) from None
        status = dv.StatusCode.name if dv.StatusCode is not None else "Good"
        if status in ("BadNodeIdUnknown", "BadNodeIdInvalid", "BadAttributeIdInvalid"):
            raise LoopFileError(key, text, f"no such node on the server ({status})")
        access = await node.get_user_access_level()
        if ua.AccessLevel.CurrentWrite not in access:
            raise LoopFileError(key, text, "must be writable by loopdoctor's user")
        if name == "mode":
            value = dv.Value.Value if dv.Value is not None else None
            if value == cfg.auto:
                raise UsageError(
                    f"plant.controller.mode {text} is {value!r} (automatic): put the plant's "
                    f"controller in manual ({cfg.manual!r}) before loopdoctor takes the loop"
                )


async def _read(client: Any, text: str) -> Any:
    dv = await client.get_node(text).read_data_value(raise_on_bad_status=False)
    return dv.Value.Value if dv.Value is not None else None


async def _write(client: Any, text: str, value: Any) -> None:
    node = client.get_node(text)
    vtype = await node.read_data_type_as_variant_type()
    if isinstance(value, float) and vtype not in (ua.VariantType.Double, ua.VariantType.Float):
        raise PlantError(f"{text}: a {vtype.name} node cannot take the number {value:g}")
    await node.write_value(ua.DataValue(Value=ua.Variant(value, vtype)))


def _agrees(written: Any, read: Any) -> bool:
    if isinstance(written, float):
        if isinstance(read, bool) or not isinstance(read, int | float):
            return False
        return math.isclose(float(read), written, rel_tol=READ_BACK_RTOL, abs_tol=1e-12)
    return bool(read == written)


def parameters(
    cfg: ControllerNodesConfig, K: float, Ti: float | None, Td: float, b: float, r: float
) -> dict[str, float]:
    """The values to write, in the controller's units (times in ``cfg.time_unit``)."""
    if Ti is None:
        raise PlantError("the final controller has no integral action; the plant's needs Ti")
    scale = 60.0 if cfg.time_unit == "min" else 1.0
    values = {"K": float(K), "Ti": float(Ti) / scale, "Td": float(Td) / scale, "b": float(b)}
    values["setpoint"] = float(r)
    return {name: values[name] for name in _nodes(cfg)}


async def hand_over(
    client: Any,
    cfg: ControllerNodesConfig,
    K: float,
    Ti: float | None,
    Td: float,
    b: float,
    r: float,
) -> HandOver:
    """Hand the loop over to the plant's controller (see the module docstring)."""
    nodes = _nodes(cfg)
    previous: dict[str, Any] = {}
    try:
        for name, text in {**nodes, "mode": cfg.mode}.items():
            previous[name] = await _read(client, text)
        values = parameters(cfg, K, Ti, Td, b, r)
    except Exception as exc:
        return HandOver(False, previous=previous, reason=f"not handed over: {exc}")
    written: dict[str, Any] = {}
    try:
        for name, value in values.items():
            await _write(client, nodes[name], value)
            written[name] = value
        for name, value in values.items():
            back = await _read(client, nodes[name])
            if not _agrees(value, back):
                raise PlantError(f"{name} read back as {back!r}, not {value!r}")
        await _write(client, cfg.mode, cfg.auto)
        written["mode"] = cfg.auto
        mode = await _read(client, cfg.mode)
        if mode != cfg.auto:
            raise PlantError(f"the mode read back as {mode!r}, not {cfg.auto!r}")
    except Exception as exc:
        rolled = await _roll_back(client, cfg, nodes, previous)
        return HandOver(
            False,
            written=written,
            previous=previous,
            reason=f"not handed over: {exc}; "
            + ("the previous parameters were written back" if rolled else "ROLLBACK FAILED")
            + f", the plant's controller stays in manual ({cfg.manual!r})",
            rolled_back=rolled,
        )
    unit = cfg.time_unit
    return HandOver(
        True,
        written=written,
        previous=previous,
        reason=f"handed over to the plant's controller: K = {values['K']:.4g}, "
        f"Ti = {values['Ti']:.4g} {unit}"
        + (f", Td = {values['Td']:.4g} {unit}" if "Td" in values else "")
        + " written and read back, mode automatic",
    )


async def _roll_back(
    client: Any, cfg: ControllerNodesConfig, nodes: dict[str, str], previous: dict[str, Any]
) -> bool:
    ok = True
    for name, text in nodes.items():
        if name in previous and previous[name] is not None:
            try:
                await _write(client, text, previous[name])
            except Exception:
                ok = False
    try:
        await _write(client, cfg.mode, cfg.manual)
    except Exception:
        ok = False
    return ok
