"""``hold``: a controller that keeps the actuators where they are (device-only experiments).

For runs where nothing is to be controlled (the catheter held in the shape-sensing fixtures of
§5.7.2, a sensor characterisation): at each target it commands ``position``, or the plant's
initial actuator position when none is given. It reads neither feedback nor target values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, Target, TipPose
from hil.node import Context, Node


@dataclass(frozen=True)
class HoldParams:
    """Scenario table of ``hold``."""

    position: tuple[float, ...] = ()
    """Actuator set-point, one value per plant actuator; empty = the plant's initial position."""


class HoldNode(Node):
    """Emits the same ActuatorCommand at every target."""

    def __init__(self, name: str, position: np.ndarray) -> None:
        super().__init__(name)
        self.position = position
        self.declare_input("feedback", TipPose, required=False)
        self.declare_input("target", Target, on_message=self._on_target)
        self.declare_output("command", ActuatorCommand)

    def _on_target(self, ctx: Context, msg: Any) -> None:
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=self.position))


class HoldController(Controller):
    """Hold the actuators still (registered as ``hold``)."""

    Params: ClassVar[type] = HoldParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        if ctx.plant is None:
            raise HilError("the hold controller needs a plant")
        names = ctx.plant.actuator_names
        if params.position and len(params.position) != len(names):
            raise HilError(f"controller.position: expected {len(names)} values (one per actuator:"
                           f" {', '.join(names)}), got {len(params.position)}")
        pos = params.position or ctx.plant.initial_position
        return HoldNode(name, np.clip(np.asarray(pos, dtype=float), ctx.plant.lower_limits,
                                      ctx.plant.upper_limits))
