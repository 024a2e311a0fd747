"""Valve models: linear, backlash and Choudhury stiction, exactly as LOOPFILE.md defines them.

All positions are in % of travel.  The command u is first limited to the travel
range; the valve position x never leaves it.

- **linear**: x = u.
- **backlash** (play d): if u > x + d/2 then x = u − d/2; if u < x − d/2 then
  x = u + d/2; else x stays.  At the start x = u (the play is centred).
- **stiction**: the two-parameter data-driven model of Choudhury, Thornhill & Shah,
  "Modelling valve stiction", Control Engineering Practice 13 (2005) 641–658,
  with S = deadband + stickband and J = slip jump.  The valve sticks whenever
  the command stops or reverses.  After a reversal it moves only once the
  command has moved more than S from where the valve stuck; after a stop
  without reversal, more than J; while moving, x = u − sign(du)·(S − J)/2.

  Equivalently (and this is how it is computed): a stuck valve at x_s breaks away
  once |u − x_s| > (S + J)/2, in the direction of u − x_s, jumping to
  u − sign(du)·(S − J)/2.  When the valve stuck after moving up, x_s = u_s − (S − J)/2,
  so breaking away upwards needs u > u_s + J and downwards u < u_s − S, which
  are the model's two thresholds; the jump is J either way.  At the start the
  valve is at rest at x = u, i.e. centred, as the backlash is; it first moves
  once u has moved (S + J)/2, with a jump of J.  With J = 0 the model is a
  backlash of width S.

These classes are the plain-Python reference of the friction models: the
simulator (:mod:`loopdoctor.plant.kernel`) computes the same models on its state
arrays and is tested against them sample for sample (``tests/plant/test_valve.py``).
The characteristic and the actuator's rate limit of LOOPFILE.md are the
simulator's (they act after the friction).
"""

from __future__ import annotations

from typing import Any

from loopdoctor.loopfile import ValveConfig

__all__ = ["BacklashValve", "LinearValve", "StictionValve", "Valve", "make_valve"]


class Valve:
    """Base: travel limits and the common interface ``update(u) -> x``."""

    __slots__ = ("high", "low", "x")

    model = "linear"

    def __init__(self, u0: float, travel: tuple[float, float] = (0.0, 100.0)) -> None:
        self.low, self.high = float(travel[0]), float(travel[1])
        self.x = self._clip(float(u0))

    def _clip(self, u: float) -> float:
        return self.low if u < self.low else self.high if u > self.high else u

    def update(self, u: float) -> float:
        """The valve position after the command u, %."""
        self.x = self._clip(u)
        return self.x

    def state(self) -> dict[str, Any]:
        return {"x": self.x}

    def restore(self, state: dict[str, Any]) -> None:
        self.x = float(state["x"])


class LinearValve(Valve):
    """x = u within the travel limits."""

    __slots__ = ()


class BacklashValve(Valve):
    """A valve with play (deadband) ``backlash``, %."""

    __slots__ = ("half",)

    model = "backlash"

    def __init__(self, u0: float, backlash: float, travel: tuple[float, float] = (0.0, 100.0)):
        super().__init__(u0, travel)
        self.half = backlash / 2.0

    def update(self, u: float) -> float:
        u = self._clip(u)
        x = self.x
        if u > x + self.half:
            x = u - self.half
        elif u < x - self.half:
            x = u + self.half
        self.x = self._clip(x)
        return self.x


class StictionValve(Valve):
    """Choudhury's stiction model with S = ``stiction`` and J = ``slip_jump``, %."""

    __slots__ = ("break_away", "direction", "lag", "moving", "u_prev")

    model = "stiction"

    def __init__(
        self,
        u0: float,
        stiction: float,
        slip_jump: float,
        travel: tuple[float, float] = (0.0, 100.0),
    ) -> None:
        super().__init__(u0, travel)
        self.lag = (stiction - slip_jump) / 2.0  # how far x lags u while moving
        self.break_away = (stiction + slip_jump) / 2.0
        self.moving = False
        self.direction = 0  # sign of the last motion
        self.u_prev = self._clip(float(u0))

    def update(self, u: float) -> float:
        u = self._clip(u)
        du = u - self.u_prev
        self.u_prev = u
        s = 1 if du > 0 else -1 if du < 0 else 0
        if self.moving:
            if s != 0 and s == self.direction:
                self.x = self._clip(u - s * self.lag)
                return self.x
            self.moving = False  # a stop or a reversal: the valve sticks where it is
        if s != 0:
            offset = u - self.x
            if (offset > self.break_away and s > 0) or (offset < -self.break_away and s < 0):
                self.moving = True
                self.direction = s
                self.x = self._clip(u - s * self.lag)
        return self.x

    def state(self) -> dict[str, Any]:
        return {
            "x": self.x,
            "moving": self.moving,
            "direction": self.direction,
            "u_prev": self.u_prev,
        }

    def restore(self, state: dict[str, Any]) -> None:
        self.x = float(state["x"])
        self.moving = bool(state["moving"])
        self.direction = int(state["direction"])
        self.u_prev = float(state["u_prev"])


def make_valve(config: ValveConfig, u0: float) -> Valve:
    """The valve of a loop file, at rest at position u0."""
    if config.model == "backlash":
        return BacklashValve(u0, config.backlash, config.range)
    if config.model == "stiction":
        return StictionValve(u0, config.stiction, config.slip_jump, config.range)
    return LinearValve(u0, config.range)
