"""Plant nodes: wrap a pure plant model (explicit state, ``step``) as a graph node.

The node advances the model at the physics rate with the latest actuator set-point, lazily,
and offers ground truth (`PlantState`: actuator positions, tip pose and backbone) as a sampled
output that readers evaluate at their own rates. Registered plant
factories (``continuum_hil.plants``) build these from their scenario ``Params``.
"""

from __future__ import annotations

import dataclasses
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import disturbances as dist
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot
from hil.clock import NS_PER_S, to_ns
from hil.components import Plant, PlantInfo
from hil.errors import GraphError, HilError
from hil.messages import ActuatorCommand, ActuatorState, ActuatorTrack, Message, PlantState
from hil.node import Context, Node


class PlantModel(Protocol):
    """What a pure plant model offers (see tendon_planar.py, pneumatic_3ch.py)."""

    actuator_names: tuple[str, ...]

    def actuator_limits(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def initial_state(self) -> RobotState: ...
    # optional: ``advance(state, command, n_steps, dt_s)`` (n steps, held command) and
    # ``advance_rows(state, commands (m, n), counts, dt_s)`` (row i held for counts[i] steps)
    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState: ...
    def tip_position_mm(self, state: RobotState) -> NDArray[np.float64]: ...
    def tip_rotation(self, state: RobotState) -> NDArray[np.float64]: ...
    def backbone_mm(self, state: RobotState, n_points: int = 20) -> NDArray[np.float64]: ...


@dataclass(eq=False)
class PlantRun:
    """The plant node's run-time state: the model state, steps done, the held set-point."""

    model_state: RobotState
    steps_done: int = 0
    target: NDArray[np.float64] | None = None
    """Latest actuator set-point (command, or the drives' positions); None holds still."""
    published: tuple[RobotState, PlantState] | None = None
    """The last ground truth built, for the model state it was built from."""


def advance_model(model: PlantModel, state: RobotState, command: ArrayLike, n_steps: int,
                  dt_s: float) -> RobotState:
    """``n_steps`` physics steps with a held command: the model's ``advance`` when it has one."""
    fast = getattr(model, "advance", None)
    if fast is not None:
        return fast(state, command, n_steps, dt_s)  # type: ignore[no-any-return]
    for _ in range(n_steps):
        state = model.step(state, command, dt_s)
    return state


class PlantNode(Node):
    """A plant model advanced lazily at ``physics_rate_hz``; ground truth is a sampled output.

    Physics step k happens at t = k / physics_rate_hz, but only when someone needs it: when an
    actuator input arrives (the steps up to now run with the previous set-point, then the new
    one is held), or when a reader samples ``state`` (the steps up to now run, then the
    outputs are evaluated). The step sequence is the same as stepping every 1/rate; a 1 kHz
    plant read at 20 Hz costs 20 output evaluations per second, not 1000 publishes.

    With ``actuator_track`` connected (lazily emulated drives), each run of steps reads the
    track first and steps with the rotor positions tick by tick: step j uses the row of the
    last motion tick before t = j / rate, as it would after an ``actuator_position`` message
    at every tick that moved a rotor.
    """

    def __init__(self, name: str, model: PlantModel, physics_rate_hz: float,
                 backbone_points: int = 20) -> None:
        super().__init__(name)
        self.model = model
        self.dt_s = 1.0 / physics_rate_hz
        self.dt_ns = to_ns(self.dt_s)
        if self.dt_ns <= 0:
            raise ValueError(f"physics_rate_hz {physics_rate_hz} gives a step under 1 ns")
        self.backbone_points = backbone_points
        self.declare_input("actuator_command", ActuatorCommand, required=False,
                           on_message=self._on_setpoint, feedthrough=False)
        # when drives are emulated, the plant follows their measured rotor positions
        self.declare_input("actuator_position", ActuatorState, required=False,
                           on_message=self._on_setpoint, feedthrough=False)
        self.declare_input("actuator_track", ActuatorTrack, required=False, feedthrough=False)
        self.declare_output("state", PlantState, calc=self._sample)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return PlantRun(self.model.initial_state())

    def step_every_period(self) -> None:
        """Step at every physics period too (``plant_stepping = "eager"``): the same steps,
        run when due instead of when read, to check the lazy engine against a fixed-step one."""
        self.declare_periodic(self.dt_s, self.advance, offset_s=self.dt_s, name="physics")

    def finish(self, ctx: Context) -> None:
        close = getattr(self.model, "close", None)
        if close is not None:
            close(ctx.state.model_state)  # frees an FMU actuator instance

    def advance(self, ctx: Context) -> RobotState:
        """Run the physics steps due by now with the held set-point; the model state now."""
        run: PlantRun = ctx.state
        due = ctx.time_ns // self.dt_ns
        n = due - run.steps_done
        if n > 0:
            track = ctx.latest("actuator_track")
            if track is not None:
                assert isinstance(track, ActuatorTrack)
                self._follow(run, track, due)
            else:
                target = run.target if run.target is not None else \
                    run.model_state.actuator_position
                run.model_state = advance_model(self.model, run.model_state, target, n,
                                                self.dt_s)
            run.steps_done = due
        return run.model_state

    def _follow(self, run: PlantRun, track: ActuatorTrack, due: int) -> None:
        """Steps ``steps_done + 1 .. due``: step j holds the row of tick
        ``(j * dt_ns - 1) // tick_ns``, one model advance per run of steps on one row."""
        dt_ns, tick_ns = self.dt_ns, track.tick_ns
        ticks = track.ticks.tolist()
        j = run.steps_done + 1
        i = bisect_right(ticks, (j * dt_ns - 1) // tick_ns) - 1
        if i < 0:
            raise GraphError(f"{self.name}.actuator_track starts at tick {ticks[:1]}, after "
                             f"the one physics step {j} needs (does a second node read it?)")
        used: list[int] = []  # row of each run of steps, and the run's length
        counts: list[int] = []
        while j <= due:
            stop = due + 1
            if i + 1 < len(ticks):
                stop = min(stop, (ticks[i + 1] * tick_ns + dt_ns) // dt_ns)
            if stop > j:  # (rows finer than the physics step: all but the last are skipped)
                used.append(i)
                counts.append(stop - j)
            if stop <= due:
                i += 1
            j = stop
        rows = track.position
        many = getattr(self.model, "advance_rows", None)
        if many is not None:  # one call for every run (the same floats, no state per row)
            run.model_state = many(run.model_state, rows[used], counts, self.dt_s)
        else:
            state = run.model_state
            for k, n in zip(used, counts, strict=True):
                state = advance_model(self.model, state, rows[k], n, self.dt_s)
            run.model_state = state

    def _on_setpoint(self, ctx: Context, msg: Message) -> None:
        self.advance(ctx)  # steps up to now still use the previous set-point
        drives = ctx.latest("actuator_position")
        cmd = drives if drives is not None else msg
        assert isinstance(cmd, ActuatorCommand | ActuatorState)
        ctx.state.target = cmd.position

    def _sample(self, ctx: Context) -> PlantState:
        s = self.advance(ctx)
        run: PlantRun = ctx.state
        if run.published is not None and run.published[0] is s:
            return run.published[1]
        t = run.steps_done * self.dt_ns / NS_PER_S  # when the physics was last stepped
        fields = {"actuator_position": s.actuator_position,
                  "tip_position_mm": self.model.tip_position_mm(s),
                  "tip_rotation": self.model.tip_rotation(s),
                  "backbone_mm": self.model.backbone_mm(s, self.backbone_points)}
        msg = _plant_state(t, fields, None if run.published is None else run.published[1])
        run.published = (s, msg)
        return msg


def _plant_state(t_s: float, fields: dict[str, NDArray[np.float64]],
                 prev: PlantState | None) -> PlantState:
    """A `PlantState` at ``t_s``. The models return read-only arrays, mostly the same objects
    as last time (a held actuator, a body that did not move), which a message shares as they
    are; then the message is built like `Message.arrived` builds its copies (no per-field
    checks). A writable array takes the checked constructor, which copies it."""
    if prev is None or any(not isinstance(a, np.ndarray) or a.flags.writeable
                           for a in fields.values()):
        return PlantState(t_sample_s=t_s, t_arrival_s=t_s, **fields)
    msg = object.__new__(PlantState)
    msg.__dict__.update(prev.__dict__)
    msg.__dict__.update(fields, t_sample_s=t_s, t_arrival_s=t_s)
    return msg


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
