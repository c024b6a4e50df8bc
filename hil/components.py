"""Contracts of the pluggable components a scenario names: plants and controllers.

(Devices are in `hil.device`.) Each component class has a ``Params`` frozen dataclass, which is
the schema of its scenario table, and a factory classmethod that returns graph nodes. Ports by
convention, so the assembler can wire any plant to any controller:

* plant node: input ``actuator_command`` (ActuatorCommand), output ``state`` (PlantState);
* controller node: inputs ``feedback`` (TipPose) and ``target`` (Target; a new target triggers
  a control step), output ``command`` (ActuatorCommand).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from hil.graph import GraphBuilder
from hil.node import Node


@dataclass(frozen=True)
class NoParams:
    """A component without parameters."""


@dataclass(frozen=True)
class PlantInfo:
    """What the rest of the graph may know of a plant: its actuators and their limits."""

    actuator_names: tuple[str, ...]
    lower_limits: tuple[float, ...]
    upper_limits: tuple[float, ...]
    initial_position: tuple[float, ...]
    physics_rate_hz: float


@dataclass(frozen=True)
class AssemblyContext:
    """What a component needs to add itself to a graph.

    ``plant_state`` is the output path of ground truth (``"plant.state"``), ``plant_actuators``
    the plant's actuator names, ``disturbances`` the scenario's time line (kind -> list of
    disturbance tables).
    """

    builder: GraphBuilder
    plant_state: str
    plant_actuators: tuple[str, ...]
    seed: int
    disturbances: dict[str, list[Any]]
    scenario_dir: str
    plant: PlantInfo | None = None
    #: Outputs added so far, by scenario name: ``"fbg.peaks"`` -> ``"fbg.peaks"`` (node.port),
    #: ``"em.sensor0"``, ``"tip_from_fbg.pose"``... Estimators and fusers find their inputs here.
    outputs: dict[str, str] = field(default_factory=dict)

    def output(self, name: str, wanted_by: str) -> str:
        """The node.port of a named output; HilError naming who wanted it and what exists."""
        if name not in self.outputs:
            from hil.errors import HilError
            from hil.registry import unknown_name_hint

            raise HilError(f"{wanted_by}: no output {name!r} in this scenario"
                           f"{unknown_name_hint(name, sorted(self.outputs))}")
        return self.outputs[name]


class Plant:
    """Base of a plant factory (registered under ``continuum_hil.plants``)."""

    Params: ClassVar[type] = NoParams

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        """Build the plant node and describe its actuators.

        Relative file paths in ``params`` (e.g. an FMU) resolve from ``scenario_dir``.
        """
        raise NotImplementedError


class Estimator:
    """Base of an estimator or fuser factory (``continuum_hil.estimators`` / ``.fusers``).

    ``add`` finds its inputs with ``ctx.output(name, ...)``, adds its node(s) and returns
    ``{output name: node.port}``; the assembler records them as ``<name>.<output>`` so that
    later components, the controller's ``feedback`` and the trace (``est.*``) can use them.
    """

    Params: ClassVar[type] = NoParams
    disturbance_kinds: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        raise NotImplementedError


class Controller:
    """Base of a controller factory (registered under ``continuum_hil.controllers``)."""

    Params: ClassVar[type] = NoParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        """Build the controller node (ports: feedback, target -> command)."""
        raise NotImplementedError
