"""The one component protocol: plants, devices, estimators, fusers, controllers and tasks.

Every component class (found by name in the ``continuum_hil.<kind>`` entry points) has a
``Params`` frozen dataclass, the schema of its scenario table, and
``add(name, params, ctx) -> {port name: "node.port"}``, which adds its node(s) to
``ctx.builder`` and says where its ports are. The assembler records outputs under
``<name>.<port>`` in ``ctx.outputs``, so later components find their inputs by scenario name
(``"camera.frames"``, ``"fusion.pose"``), and a scenario's ``inputs = {port = "name.output"}``
table can connect any declared input of a component to any output. Ports by convention:

* plant: input ``actuator_command`` (ActuatorCommand), outputs ``state`` (PlantState, sampled;
  ground truth, for emulators and the trace only) and plant-specific ones (``contact``);
* controller: inputs ``feedback`` (TipPose) and ``target`` (a task's target; a new target
  triggers a control step), output ``command`` (ActuatorCommand);
* task: output ``target``; optional input ``feedback`` (what the task sees of the tip);
* device: see `hil.device`; estimator / fuser: outputs of their own choosing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from hil.errors import HilError
from hil.graph import GraphBuilder
from hil.node import Node

if TYPE_CHECKING:
    from hil.estimates import EstimateRun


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


@dataclass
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
    physics_rate_hz: float = 1000.0
    plant_stepping: str = "lazy"

    def output(self, name: str, wanted_by: str) -> str:
        """The node.port of a named output; HilError naming who wanted it and what exists."""
        if name not in self.outputs:
            from hil.errors import HilError
            from hil.registry import unknown_name_hint

            raise HilError(f"{wanted_by}: no output {name!r} in this scenario"
                           f"{unknown_name_hint(name, sorted(self.outputs))}")
        return self.outputs[name]


class Component:
    """Base of every component factory: a ``Params`` schema and ``add``."""

    Params: ClassVar[type] = NoParams
    #: Disturbance kinds (``[[disturbances]] kind``) this component models.
    disturbance_kinds: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        """Add node(s) to ``ctx.builder``; return ``{port: "node.port"}``."""
        raise NotImplementedError


class Plant(Component):
    """Base of a plant factory (registered under ``continuum_hil.plants``).

    Subclasses implement ``create``; ``add`` puts the node in the graph, records the plant's
    actuators in ``ctx`` and returns every output of the node.
    """

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        node, info = cls.create(name, params, ctx.physics_rate_hz, ctx.disturbances,
                                scenario_dir=ctx.scenario_dir)
        if ctx.plant_stepping == "eager":
            step_every_period = getattr(node, "step_every_period", None)
            if step_every_period is None:
                from hil.errors import HilError

                raise HilError(f"plant {name!r} ({cls.__name__}) cannot step eagerly")
            step_every_period()
        ctx.builder.add(node)
        ctx.plant, ctx.plant_actuators = info, info.actuator_names
        return {port: f"{name}.{port}" for port in node.outputs}

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        """Build the plant node and describe its actuators.

        Relative file paths in ``params`` (e.g. an FMU) resolve from ``scenario_dir``.
        """
        raise NotImplementedError


class Estimator(Component):
    """Base of an estimator or fuser factory (``continuum_hil.estimators`` / ``.fusers``).

    ``add`` finds its inputs with ``ctx.output(name, ...)``, adds its node(s) and returns
    ``{output name: node.port}``; the assembler records them as ``<name>.<output>`` so that
    later components, the controller's ``feedback`` and the trace (``est.*``) can use them.
    After the run, ``metrics`` scores it against ground truth (``hil run --json``:
    ``estimators.<name>``).
    """

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        """Figures of this estimator's run; default: every PoseEstimate output against truth
        at its sample times (`hil.estimates.default_metrics`). Override to add your own."""
        from hil.estimates import default_metrics

        return default_metrics(name, run)


class Controller(Component):
    """Base of a controller factory (registered under ``continuum_hil.controllers``).

    Subclasses implement ``create`` (one node); ``add`` adds it and returns its ports.
    """

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        node = cls.create(name, params, ctx)
        ctx.builder.add(node)
        return {port: f"{name}.{port}" for port in (*node.inputs, *node.outputs)}

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        """Build the controller node (ports: feedback, target -> command)."""
        raise NotImplementedError

    @staticmethod
    def require_plant(ctx: AssemblyContext, what: str,
                      actuators: tuple[str, ...] | None = None) -> PlantInfo:
        """The plant the controller drives. A clear error (``what``: the controller, for the
        message) when there is none, or, with ``actuators``, when the plant's actuators are not
        the ones the controller's model is written in (it would drive them with garbage)."""
        if ctx.plant is None:
            raise HilError(f"{what} needs a plant")
        if actuators is not None and tuple(ctx.plant.actuator_names) != actuators:
            raise HilError(f"{what} drives {', '.join(actuators)}; the plant has "
                           f"{', '.join(ctx.plant.actuator_names)}")
        return ctx.plant

    @staticmethod
    def check_per_actuator(values: tuple[float, ...] | None, plant: PlantInfo, key: str) -> None:
        """``values`` (e.g. ``max_step``; empty = unset) must have one entry per actuator."""
        n = len(plant.actuator_names)
        if values and len(values) != n:
            raise HilError(f"{key}: expected {n} values (one per actuator: "
                           f"{', '.join(plant.actuator_names)}), got {len(values)}")
