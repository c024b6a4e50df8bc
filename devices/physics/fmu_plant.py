"""FMI 2.0 co-simulation FMUs as plants and actuators, through ``fmpy.fmi2.FMU2Slave``.

* `FmuSlave`: one FMU instance with inputs/outputs/parameters mapped by variable name,
  ``doStep`` per physics step; errors name the FMU file and the variable.
* `FmuChamberActuator`: the stepper -> syringe -> chamber model (``chamber.py``) run as our own
  FMU (``devices/physics/fmu``), used by ``soft_pneumatic_3ch`` with ``actuator = "fmu:<path>"``
  (``fmu:builtin`` compiles and uses the shipped source FMU).
* `FmuPlant` (registry name ``fmu``): any FMU as a plant; actuator commands go to the named
  inputs, ground truth comes from named outputs.

The FMU instance is the one stateful object in a plant: it lives in the node's state (created by
``initial_state`` per run, freed by ``finish``), never on the factory.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar
from xml.etree import ElementTree

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.chamber import ChamberParams, ChamberState
from hil.clock import to_ns
from hil.components import Plant, PlantInfo
from hil.errors import HilError
from hil.messages import ActuatorCommand, Message, PlantState
from hil.node import Context, Node

FloatArray = NDArray[np.float64]


class FmuError(HilError):
    """An FMU could not be loaded, instantiated or stepped (message names file and variable)."""


def relative_to(spec: str, base_dir: str) -> str:
    """An FMU spec with a relative file path made relative to ``base_dir`` (the scenario's)."""
    if spec == "builtin" or Path(spec).expanduser().is_absolute():
        return spec
    return str(Path(base_dir) / spec)


def resolve_fmu_path(spec: str) -> Path:
    """``"builtin"`` -> our compiled actuator FMU (built on first use); else a file path."""
    if spec == "builtin":
        from devices.physics.fmu_build import build_fmu

        return build_fmu()
    path = Path(spec).expanduser()
    if not path.is_file():
        raise FmuError(f"FMU file {spec!r} not found (use 'builtin' for the shipped actuator FMU)")
    return path


def fmi_version(path: Path) -> str:
    """The ``fmiVersion`` attribute of an FMU's modelDescription.xml (FmuError if unreadable)."""
    try:
        with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as f:
            root = ElementTree.parse(f).getroot()
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as exc:
        raise FmuError(f"{path}: not a readable FMU (zip with modelDescription.xml): "
                       f"{exc}") from None
    return root.get("fmiVersion", "(missing)")


class FmuSlave:
    """One FMI 2.0 CS instance: ``set_inputs``/``do_step``/``get`` by variable name."""

    def __init__(self, path: str | Path, inputs: Sequence[str], outputs: Sequence[str],
                 parameters: Mapping[str, float] | None = None, instance_name: str = "plant",
                 start_time_s: float = 0.0) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.path = Path(path)
        version = fmi_version(self.path)
        if version != "2.0":
            raise FmuError(f"{self.path}: FMI version {version} is not supported "
                           "(need an FMI 2.0 co-simulation FMU)")
        try:
            md = read_model_description(str(self.path))
        except Exception as exc:  # fmpy raises plain Exceptions for bad archives / XML
            raise FmuError(f"{self.path}: not a readable FMU: {exc}") from None
        if md.fmiVersion != "2.0":
            raise FmuError(f"{self.path}: FMI version {md.fmiVersion} is not supported "
                           "(need an FMI 2.0 co-simulation FMU)")
        if md.coSimulation is None:
            raise FmuError(f"{self.path}: has no co-simulation interface (model exchange only)")
        self._vr = {v.name: v.valueReference for v in md.modelVariables if v.type == "Real"}
        known = {v.name: v.causality for v in md.modelVariables}

        def refs(names: Sequence[str], what: str, causalities: tuple[str, ...]) -> list[int]:
            out = []
            for n in names:
                if n not in self._vr:
                    raise FmuError(f"{self.path}: no Real variable {n!r} ({what}); "
                                   f"variables: {', '.join(sorted(self._vr))}")
                if known[n] not in causalities:
                    raise FmuError(f"{self.path}: variable {n!r} has causality {known[n]!r}, "
                                   f"expected {' or '.join(causalities)} for {what}")
                out.append(self._vr[n])
            return out

        self._in = refs(inputs, "input", ("input",))
        self._out = refs(outputs, "output", ("output", "local", "parameter",
                                             "calculatedParameter", "input"))
        params = dict(parameters or {})
        self._par = refs(list(params), "parameter", ("parameter", "input"))
        self._unzip = tempfile.mkdtemp(prefix="hil-fmu-")
        self.time_s = start_time_s
        try:
            extract(str(self.path), self._unzip)
            self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                                  modelIdentifier=md.coSimulation.modelIdentifier,
                                  instanceName=instance_name)
            self._fmu.instantiate()
        except Exception as exc:
            shutil.rmtree(self._unzip, ignore_errors=True)
            raise FmuError(f"{self.path}: instantiation failed: {exc}") from None
        try:
            self._fmu.setupExperiment(startTime=start_time_s)
            self._fmu.enterInitializationMode()
            if params:
                self._fmu.setReal(self._par, [float(v) for v in params.values()])
            self._fmu.exitInitializationMode()
        except Exception as exc:
            self.close()
            raise FmuError(f"{self.path}: initialisation failed: {exc}") from None
        self._closed = False
        # The value references and value buffers of the per-step calls, made once: fmpy's
        # setReal/getReal build two ctypes arrays per call, which costs more than the FMU's
        # own step (the 1 kHz hot path of the fmu: actuator).
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        self._in_refs = (fmi2ValueReference * len(self._in))(*self._in)
        self._in_buf = (fmi2Real * len(self._in))()
        self._out_refs = (fmi2ValueReference * len(self._out))(*self._out)
        self._out_buf = (fmi2Real * len(self._out))()
        self._held: tuple[float, ...] | None = None
        """The tuple ``advance`` last set as inputs (FMI 2.0 inputs keep their values until
        set again, so a held command, passed again as the same tuple, is not re-sent)."""

    def _set_inputs(self, values: Sequence[float]) -> None:
        """fmi2SetReal of all inputs from the reused buffer (fmpy raises on a bad status)."""
        self._in_buf[:] = values
        self._fmu.fmi2SetReal(self._fmu.component, self._in_refs, len(self._in), self._in_buf)

    def _get_outputs(self) -> list[float]:
        """fmi2GetReal of all outputs into the reused buffer, as floats."""
        self._fmu.fmi2GetReal(self._fmu.component, self._out_refs, len(self._out),
                              self._out_buf)
        return self._out_buf[:]

    def step(self, inputs: ArrayLike, dt_s: float) -> list[float]:
        """Set the inputs, ``doStep(t, dt_s)``, return the outputs (in ``outputs`` order)."""
        fmu = self._fmu
        if self._in:
            self._set_inputs([float(v) for v in np.asarray(inputs, dtype=float).ravel()])
            self._held = None
        status = fmu.fmi2DoStep(fmu.component, self.time_s, dt_s, 1)
        if status != 0:
            raise FmuError(f"{self.path}: fmi2DoStep at t = {self.time_s:.6f} s failed "
                           f"(status {status})")
        self.time_s += dt_s
        return self._get_outputs()

    def advance(self, inputs: Sequence[float], dt_s: float, n_steps: int, sample_at: int = 0
                ) -> tuple[list[float], list[float] | None]:
        """``n_steps`` x ``step(inputs, dt_s)``: the outputs at the end and after step
        ``sample_at`` (1..n_steps; else None). Inputs are set once, outputs read only there."""
        fmu = self._fmu
        if self._in and not (inputs is self._held and type(inputs) is tuple):
            self._set_inputs([float(v) for v in inputs])
            self._held = inputs if type(inputs) is tuple else None
        do_step, comp, t, sampled = fmu.fmi2DoStep, fmu.component, self.time_s, None
        for k in range(1, n_steps + 1):
            status = do_step(comp, t, dt_s, 1)
            if status != 0:
                raise FmuError(f"{self.path}: fmi2DoStep at t = {t:.6f} s failed "
                               f"(status {status})")
            t = self.time_s + k * dt_s
            if k == sample_at:
                sampled = self._get_outputs()
        self.time_s = t
        return self._get_outputs(), sampled

    def outputs(self) -> list[float]:
        """Current outputs (in ``outputs`` order) without stepping."""
        return self._get_outputs()

    def close(self) -> None:
        """Terminate and free the instance; remove the extracted files (idempotent)."""
        if getattr(self, "_closed", True) is False:
            try:
                self._fmu.terminate()
            finally:
                self._fmu.freeInstance()
        self._closed = True
        shutil.rmtree(self._unzip, ignore_errors=True)


# ------------------------------------------------------------------ chamber actuator FMU

CHAMBER_INPUTS = tuple(f"stepper{i}_command" for i in (1, 2, 3))
CHAMBER_OUTPUTS = (tuple(f"stepper{i}_steps" for i in (1, 2, 3))
                   + tuple(f"chamber{i}_volume_mm3" for i in (1, 2, 3))
                   + tuple(f"chamber{i}_pressure_kpa" for i in (1, 2, 3)))


def chamber_fmu_parameters(params: ChamberParams, max_speed: Sequence[float],
                           lower: Sequence[float], upper: Sequence[float],
                           initial_steps: Sequence[float]) -> dict[str, float]:
    """FMU parameter values (by name) equal to the native model's ``params``."""
    out = {"volume_per_step_mm3": params.volume_per_step_mm3,
           "chamber_area_mm2": params.chamber_area_mm2,
           "atmospheric_pressure_kpa": params.atmospheric_pressure_kpa,
           "time_constant_s": params.time_constant_s}
    for i in range(3):
        c, s = f"chamber{i + 1}_", f"stepper{i + 1}_"
        out[c + "initial_air_volume_mm3"] = params.initial_air_volume_mm3[i]
        out[c + "saturation_pressure_kpa"] = params.saturation_pressure_kpa[i]
        out[c + "max_elongation_mm"] = params.max_elongation_mm[i]
        out[s + "max_speed"] = float(max_speed[i])
        out[s + "lower_steps"] = float(lower[i])
        out[s + "upper_steps"] = float(upper[i])
        out[s + "initial_steps"] = float(initial_steps[i])
    return out


class FmuChamberActuator:
    """The chamber actuator of ``chamber.py`` computed by the SyringeChamber FMU."""

    def __init__(self, spec: str, params: ChamberParams, max_speed: Sequence[float],
                 lower: Sequence[float], upper: Sequence[float]) -> None:
        self.path = resolve_fmu_path(spec)
        self.params = params
        self.limits = (tuple(max_speed), tuple(lower), tuple(upper))

    def open(self, initial_steps: Sequence[float]) -> tuple[FmuSlave, ChamberState]:
        """A new FMU instance at ``initial_steps`` and its settled chamber state."""
        pars = chamber_fmu_parameters(self.params, *self.limits, initial_steps)
        slave = FmuSlave(self.path, CHAMBER_INPUTS, CHAMBER_OUTPUTS, pars, "actuator")
        return slave, _chamber_state(slave.outputs())

    @staticmethod
    def step(slave: FmuSlave, command_steps: ArrayLike, dt_s: float) -> ChamberState:
        """One physics step of the FMU."""
        cmd = np.asarray(command_steps, dtype=float)
        if cmd.shape != (3,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"actuator_command must be 3 finite values, got {cmd.tolist()}")
        if not (np.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        return _chamber_state(slave.step(cmd, dt_s))


    @staticmethod
    def advance(slave: FmuSlave, command_steps: Sequence[float], n_steps: int, dt_s: float,
                tick: int = 0) -> tuple[ChamberState, ChamberState | None]:
        """``n_steps`` physics steps with the command held (checked by the caller): the end
        state and the state after step ``tick`` (1..n_steps; else None)."""
        end, at_tick = slave.advance(command_steps, dt_s, n_steps, tick)
        return _chamber_state(end), None if at_tick is None else _chamber_state(at_tick)


def _chamber_state(values: list[float]) -> ChamberState:
    """The chamber state of the FMU's 9 outputs (floats, as ``FmuSlave`` returns them)."""
    return ChamberState.of_floats(tuple(values[0:3]), tuple(values[3:6]), tuple(values[6:9]))


# ------------------------------------------------------------------------ generic plant


@dataclass(frozen=True)
class FmuPlantParams:
    """Scenario table of a plant that is any FMI 2.0 co-simulation FMU."""

    path: str = "builtin"
    """FMU file (relative to the working directory), or ``builtin`` (our actuator FMU)."""
    inputs: list[str] = field(default_factory=lambda: list(CHAMBER_INPUTS))
    """FMU input variables fed by the actuator command, in actuator order."""
    actuator_outputs: list[str] = field(
        default_factory=lambda: [f"stepper{i}_steps" for i in (1, 2, 3)])
    """Outputs reported as actuator positions (same count as ``inputs``)."""
    tip_outputs: list[str] = field(
        default_factory=lambda: [f"chamber{i}_elongation_mm" for i in (1, 2, 3)])
    """Three outputs reported as the tip position x, y, z (mm)."""
    parameters: dict[str, float] = field(default_factory=dict)
    """FMU parameter values set before initialisation, by variable name."""
    lower_limits: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Actuator lower limits (actuator units), one per input."""
    upper_limits: list[float] = field(default_factory=lambda: [1500.0, 1500.0, 1500.0])
    """Actuator upper limits (actuator units), one per input."""

    def __post_init__(self) -> None:
        n = len(self.inputs)
        if len(self.actuator_outputs) != n:
            raise ValueError(f"actuator_outputs must have {n} names (one per input), got "
                             f"{len(self.actuator_outputs)}")
        if len(self.tip_outputs) != 3:
            raise ValueError(f"tip_outputs must have 3 names (x, y, z), got "
                             f"{len(self.tip_outputs)}")
        if len(self.lower_limits) != n or len(self.upper_limits) != n:
            raise ValueError(f"lower_limits/upper_limits must have {n} values")


class FmuPlantNode(Node):
    """An FMU stepped at the physics rate, lazily (like `PlantNode`); outputs are ground truth.

    ``doStep`` k runs at t = k / rate when a set-point arrives or a reader samples ``state``.
    """

    def __init__(self, name: str, params: FmuPlantParams, path: Path, rate_hz: float) -> None:
        super().__init__(name)
        self.params, self.path, self.dt_s = params, path, 1.0 / rate_hz
        self.dt_ns = to_ns(self.dt_s)
        self.declare_input("actuator_command", ActuatorCommand, required=False,
                           on_message=self._on_command, feedthrough=False)
        self.declare_output("state", PlantState, calc=self._sample)

    def initial_state(self, rng: np.random.Generator) -> Any:
        p = self.params
        slave = FmuSlave(self.path, p.inputs, [*p.actuator_outputs, *p.tip_outputs],
                         p.parameters, self.name)
        outputs = slave.outputs()
        return {"slave": slave, "outputs": outputs, "steps": 0,
                "target": np.asarray(outputs[:len(p.inputs)], dtype=float)}

    def finish(self, ctx: Context) -> None:
        ctx.state["slave"].close()

    def step_every_period(self) -> None:
        """``plant_stepping = "eager"``: doStep at every physics period (see `PlantNode`)."""
        self.declare_periodic(self.dt_s, self._advance, offset_s=self.dt_s, name="physics")

    def _advance(self, ctx: Context) -> None:
        st = ctx.state
        due = ctx.time_ns // self.dt_ns
        for _ in range(due - st["steps"]):
            st["outputs"] = st["slave"].step(st["target"], self.dt_s)
        st["steps"] = max(st["steps"], due)

    def _on_command(self, ctx: Context, msg: Message) -> None:
        self._advance(ctx)
        assert isinstance(msg, ActuatorCommand)
        ctx.state["target"] = np.clip(msg.position, self.params.lower_limits,
                                      self.params.upper_limits)

    def _sample(self, ctx: Context) -> PlantState:
        self._advance(ctx)
        n = len(self.params.inputs)
        out = np.asarray(ctx.state["outputs"], dtype=float)
        tip = out[n:n + 3]
        t = ctx.state["steps"] * self.dt_s
        return PlantState(
            t_sample_s=t, t_arrival_s=t, actuator_position=out[:n], tip_position_mm=tip,
            tip_rotation=np.eye(3), backbone_mm=np.vstack([np.zeros(3), tip]))


class FmuPlant(Plant):
    """Any FMI 2.0 co-simulation FMU as the plant (fmpy ``FMU2Slave``, doStep per physics step)."""

    Params: ClassVar[type] = FmuPlantParams

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        params = dataclasses.replace(params, path=relative_to(params.path, scenario_dir))
        path = resolve_fmu_path(params.path)
        probe = FmuSlave(path, params.inputs, [*params.actuator_outputs, *params.tip_outputs],
                         params.parameters, name)  # fail at assembly, not mid-run
        init = probe.outputs()[:len(params.inputs)]
        probe.close()
        names = tuple(params.inputs)
        info = PlantInfo(names, tuple(params.lower_limits), tuple(params.upper_limits),
                         tuple(float(v) for v in init), physics_rate_hz)
        return FmuPlantNode(name, params, path, physics_rate_hz), info
