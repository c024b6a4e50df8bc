"""Plant nodes: wrap a pure plant model (explicit state, ``step``) as a graph node.

The node steps the model at the physics rate with the latest actuator command and publishes
ground truth (`PlantState`): actuator positions, tip pose and backbone. Registered plant
factories (``continuum_hil.plants``) build these from their scenario ``Params``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import disturbances as dist
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot
from hil.components import Plant, PlantInfo
from hil.errors import HilError
from hil.messages import ActuatorCommand, ActuatorState, PlantState
from hil.node import Context, Node


class PlantModel(Protocol):
    """What a pure plant model offers (see tendon_planar.py, pneumatic_3ch.py)."""

    actuator_names: tuple[str, ...]

    def actuator_limits(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def initial_state(self) -> RobotState: ...
    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState: ...
    def tip_position_mm(self, state: RobotState) -> NDArray[np.float64]: ...
    def tip_rotation(self, state: RobotState) -> NDArray[np.float64]: ...
    def backbone_mm(self, state: RobotState, n_points: int = 20) -> NDArray[np.float64]: ...


class PlantNode(Node):
    """Steps a plant model at ``physics_rate_hz``; emits ground truth after every step."""

    def __init__(self, name: str, model: PlantModel, physics_rate_hz: float,
                 backbone_points: int = 20) -> None:
        super().__init__(name)
        self.model = model
        self.dt_s = 1.0 / physics_rate_hz
        self.backbone_points = backbone_points
        self.declare_input("actuator_command", ActuatorCommand, required=False)
        # when drives are emulated, the plant follows their measured rotor positions
        self.declare_input("actuator_position", ActuatorState, required=False)
        self.declare_output("state", PlantState)
        self.declare_periodic(self.dt_s, self._step, offset_s=self.dt_s)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return self.model.initial_state()

    def start(self, ctx: Context) -> None:
        self._publish(ctx)

    def finish(self, ctx: Context) -> None:
        close = getattr(self.model, "close", None)
        if close is not None:
            close(ctx.state)  # frees an FMU actuator instance

    def _step(self, ctx: Context) -> None:
        state: RobotState = ctx.state
        drives = ctx.latest("actuator_position")
        cmd = drives if drives is not None else ctx.latest("actuator_command")
        target = cmd.position if isinstance(cmd, ActuatorCommand | ActuatorState) \
            else state.actuator_position
        ctx.state = self.model.step(state, target, self.dt_s)
        self._publish(ctx)

    def _publish(self, ctx: Context) -> None:
        s = ctx.state
        ctx.emit("state", PlantState(
            t_sample_s=ctx.time_s,
            actuator_position=s.actuator_position,
            tip_position_mm=self.model.tip_position_mm(s),
            tip_rotation=self.model.tip_rotation(s),
            backbone_mm=self.model.backbone_mm(s, self.backbone_points),
        ))


def _info(model: PlantModel, rate_hz: float) -> PlantInfo:
    lo, hi = model.actuator_limits()
    init = lo  # both plants start at the lower limits (clamped zero for the tendon robot)
    if isinstance(model, TendonPlanarRobot):
        init = model.initial_state().actuator_position
    return PlantInfo(tuple(model.actuator_names), tuple(map(float, lo)), tuple(map(float, hi)),
                     tuple(map(float, init)), rate_hz)


class TendonPlanarPlant(Plant):
    """2-tendon planar robot with insertion + rotation (§3.2.2.1), CC body (Eq. 3.9)."""

    Params = TendonPlanarParams

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        model = TendonPlanarRobot(params)
        return PlantNode(name, model, physics_rate_hz), _info(model, physics_rate_hz)


class Pneumatic3ChamberPlant(Plant):
    """3-chamber pneumatic robot (§3.2.2.2, §4.3.1, §6.3.1): steppers -> chambers -> body.

    ``actuator = "ideal" | "native" | "fmu:<path>"`` and ``body = "cc" | "rod"`` select the
    ideal (CC, Eq. 6.41) or the realistic plant; load disturbances need ``body = "rod"``.
    """

    Params = Pneumatic3ChamberParams
    disturbance_kinds = dist.SOFT_ROBOT_KINDS

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        events = dist.parse(disturbances, dist.SOFT_ROBOT_KINDS)
        if events and params.body != "rod":
            kinds = sorted({e.kind for e in events})
            raise HilError(f"plant: disturbances {', '.join(kinds)} load the body, which the "
                           "CC body ignores; set plant.body = \"rod\"")
        if params.actuator.startswith("fmu:"):
            from devices.physics.fmu_plant import relative_to

            fmu = relative_to(params.actuator.removeprefix("fmu:"), scenario_dir)
            params = dataclasses.replace(params, actuator=f"fmu:{fmu}")
        model = Pneumatic3ChamberRobot(params, events)
        return PlantNode(name, model, physics_rate_hz), _info(model, physics_rate_hz)
