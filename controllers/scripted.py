"""``scripted``: open-loop actuator set-points from a time table (excitation, fixtures, holds).

What a lab does to collect training data or to hold a robot still while a sensor is tested:
the actuators follow a scripted trajectory and no feedback is used. ``waypoints`` rows are
``[t_s, u_1, ..., u_n]`` in the plant's actuator units; between rows the set-point is
interpolated linearly (or held, ``interpolation = "hold"``), before the first row it is the
plant's initial position and after the last it stays at the last. No rows: hold the initial
position. Set-points are clipped to the plant's limits, and each step moves at most ``max_step``
per actuator, as a stepper's speed bounds it. Commands go out at ``rate_hz``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, Message, TipPose, frozen_array
from hil.node import Context, Node


@dataclass(frozen=True)
class ScriptedParams:
    """Scenario table of ``scripted``."""

    waypoints: tuple[tuple[float, ...], ...] = ()
    """Rows ``[t_s, u_1, ..., u_n]`` with increasing ``t_s`` (s, then actuator units)."""
    interpolation: Literal["linear", "hold"] = "linear"
    rate_hz: float = 20.0
    """Command rate (Hz)."""
    max_step: tuple[float, ...] = ()
    """Largest change per command and actuator (actuator units); empty = unbounded."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        rows = [tuple(float(v) for v in r) for r in self.waypoints]
        if rows and len({len(r) for r in rows}) != 1:
            raise ValueError("waypoints: every row needs the same length [t_s, u_1, ..., u_n]")
        if rows and not all(np.isfinite(r).all() for r in rows):
            raise ValueError("waypoints must be finite numbers")
        times = [r[0] for r in rows]
        if any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ValueError(f"waypoints: t_s must increase row by row, got {times}")
        if any(not s > 0 for s in self.max_step):
            raise ValueError(f"max_step must be > 0 per actuator, got {list(self.max_step)}")


class ScriptedNode(Node):
    """Sends the scripted set-point every ``1 / rate_hz`` s (inputs are accepted, unused)."""

    def __init__(self, name: str, params: ScriptedParams, u0: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> None:
        super().__init__(name)
        self.params = params
        rows = (np.array(params.waypoints, dtype=float) if params.waypoints
                else np.zeros((0, 1 + len(u0))))
        self.t_s = rows[:, 0]
        self.u = rows[:, 1:]
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.array(params.max_step) if params.max_step else None
        self.declare_input("feedback", TipPose, required=False)
        self.declare_input("target", Message, required=False)
        self.declare_output("command", ActuatorCommand)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"u": self.u0.copy()}

    def setpoint(self, t_s: float) -> np.ndarray:
        """The scripted set-point at ``t_s`` (before clipping and rate limiting)."""
        if len(self.t_s) == 0 or t_s < self.t_s[0]:
            return self.u0
        if self.params.interpolation == "hold" or t_s >= self.t_s[-1]:
            return self.u[int(np.searchsorted(self.t_s, t_s, side="right")) - 1]
        return np.array([np.interp(t_s, self.t_s, col) for col in self.u.T])

    def _tick(self, ctx: Context) -> None:
        goal = np.clip(self.setpoint(ctx.time_s), self.lower, self.upper)
        u = ctx.state["u"]
        if self.max_step is not None:
            goal = u + np.clip(goal - u, -self.max_step, self.max_step)
        ctx.state["u"] = goal
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=frozen_array(goal)))


class ScriptedController(Controller):
    """Open-loop actuator set-points from a time table (registered as ``scripted``)."""

    Params: ClassVar[type] = ScriptedParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        if ctx.plant is None:
            raise HilError(f"controller {name!r}: no plant to script")
        n = len(ctx.plant.actuator_names)
        width = len(params.waypoints[0]) - 1 if params.waypoints else n
        if width != n:
            raise HilError(f"controller {name!r}: waypoints rows need [t_s, then {n} set-points "
                           f"({', '.join(ctx.plant.actuator_names)})], got {width} set-points")
        if params.max_step and len(params.max_step) != n:
            raise HilError(f"controller {name!r}: max_step needs {n} values "
                           f"({', '.join(ctx.plant.actuator_names)}), got {len(params.max_step)}")
        return ScriptedNode(name, params, np.array(ctx.plant.initial_position, dtype=float),
                            np.array(ctx.plant.lower_limits, dtype=float),
                            np.array(ctx.plant.upper_limits, dtype=float))
