"""Turn a validated `Scenario` into a `Graph`: components found by name, wired by role.

Every component is added by the one protocol (`hil.components.Component.add`): plant, devices,
estimators, fusers, the task and the controller, in that order; their outputs are recorded by
scenario name. Default wiring: plant.state -> ground_truth -> (feedback) -> controller and task;
task.target -> controller.target; controller.command -> plant.actuator_command after the
actuation delay, or through the drives' bytes. A component's ``inputs`` table overrides or adds
connections by name. The recorder taps target, truth, estimates and commands.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil import registry
from hil.components import AssemblyContext, PlantInfo
from hil.errors import HilError, ScenarioError
from hil.estimates import EstimateLog
from hil.graph import Graph, GraphBuilder
from hil.nodes import GroundTruthPose, TraceRecorder
from hil.scenario.model import ComponentSpec, Scenario
from hil.streams import StreamSpec, StreamWatch
from hil.tasks import reference_polyline

RECORDER = "recorder"
ESTIMATE_LOG = "estimate_log"
STREAMS = "streams"
TASK = "task"


@dataclass(frozen=True)
class Assembly:
    """A graph plus what the run needs to score it."""

    graph: Graph
    path_mm: NDArray[np.float64]
    closed: bool
    plant: PlantInfo
    task: Any = None
    """The task component class (it scores the run) and its parameters."""
    task_params: Any = None
    estimators: tuple[EstimatorEntry, ...] = ()
    """Every estimator and fuser, to be scored after the run (empty: no estimate log)."""


@dataclass(frozen=True)
class EstimatorEntry:
    """An estimator or fuser of the scenario: its class, parameters and logged outputs."""

    name: str
    cls: Any
    params: Any
    ports: dict[str, str]
    """Output port -> node.port path, as logged by the estimate log."""


def reference_path(sc: Scenario) -> tuple[NDArray[np.float64], bool]:
    """The reference polyline (n, 3) mm of ``sc`` and whether it is closed."""
    scenario_dir = str(Path(sc.file).parent) if sc.file else str(Path.cwd())
    return reference_polyline(sc.reference, scenario_dir, sc.file)


def _check_disturbances(sc: Scenario, claimed: set[str]) -> None:
    for i, d in enumerate(sc.disturbances):
        if d.kind not in claimed:
            raise ScenarioError(sc.file, f"disturbances[{i}].kind", "a kind handled by this "
                                f"scenario's components ({', '.join(sorted(claimed)) or 'none'})",
                                d.kind)


def assemble(sc: Scenario) -> Assembly:
    """Build and validate the graph of a scenario; errors name the scenario file."""
    try:
        return _assemble(sc)
    except ScenarioError:
        raise
    except (HilError, ValueError) as exc:
        raise HilError(f"{sc.file or 'scenario'}: {exc}") from None


def _add(kind: str, name: str, spec: ComponentSpec, ctx: AssemblyContext,
         claimed: set[str], wiring: list[tuple[str, str, str]]) -> tuple[Any, dict[str, str]]:
    """Add one component by the common protocol; record its outputs and its named inputs."""
    comp = registry.load(kind, spec.type)
    claimed |= set(comp.disturbance_kinds)
    ports = comp.add(name, spec.params, ctx)
    outputs = ctx.builder.outputs_paths()
    ctx.outputs.update({f"{name}.{port}": path for port, path in ports.items()
                        if path in outputs})
    for port, src in spec.inputs.items():
        wiring.append((f"{spec.key}.inputs.{port}", src, ports.get(port, f"{name}.{port}")))
    return comp, ports


@dataclass
class _Devices:
    """What the devices added: trace taps, required streams, the actuator device's ports."""

    taps: dict[str, str]  # trace column prefix -> output path
    streams: list[tuple[StreamSpec, str]]  # required device streams -> output path
    actuator: dict[str, str]
    actuator_name: str = ""


def _add_devices(sc: Scenario, ctx: AssemblyContext, claimed: set[str],
                 wiring: list[tuple[str, str, str]]) -> _Devices:
    out = _Devices({}, [], {})
    for name, spec in sc.devices.items():
        dev, ports = _add("devices", name, spec, ctx, claimed, wiring)
        period, link = 1.0 / spec.params.rate_hz, spec.params.link
        if dev.role == "actuator":
            if out.actuator:
                raise ScenarioError(sc.file, f"devices.{name}", "at most one actuator device")
            out.actuator, out.actuator_name = ports, name
            measured = {"state": ports["state"]} if "state" in ports else {}
        else:
            measured = ports
            out.taps |= {f"dev.{name}.{port}": path for port, path in ports.items()}
        out.streams += [(StreamSpec(name, port, link, period), path)
                        for port, path in measured.items()]
    return out


def _wire_actuation(sc: Scenario, b: GraphBuilder, devs: _Devices, named: set[str]) -> None:
    """controller.command -> the plant: through the drives' bytes, or after the delay."""
    act = devs.actuator
    if not act:
        delay = sc.actuation_delay_s if sc.actuation_delay_s >= 0 else 1.0 / sc.physics_rate_hz
        b.connect("controller.command", "plant.actuator_command", delay_s=delay)
        return
    b.connect("controller.command", act["command"])  # the link closes the loop
    # emulated drives (memory link) move the simulated plant with their rotor positions;
    # real drives (a real bus) move it with the position actual they report each SYNC
    if "actuator_track" in act:
        b.connect(act["actuator_track"], "plant.actuator_track")
    else:
        b.connect(act.get("actuators", act.get("state", "")), "plant.actuator_position")
    if "state" in act:
        devs.taps[f"dev.{devs.actuator_name}.state"] = act["state"]
        if "actuator_state" in b.node("controller").inputs and \
                "controller.actuator_state" not in named:
            b.connect(act["state"], "controller.actuator_state")


def _add_watch_and_trace(b: GraphBuilder, devs: _Devices, taps: dict[str, str],
                         target: str) -> None:
    if devs.streams:
        b.add(StreamWatch(STREAMS, [(spec, b.output_port(p).msg_type)
                                    for spec, p in devs.streams]))
        for i, (_, path) in enumerate(devs.streams):
            b.connect(path, f"{STREAMS}.{StreamWatch.port(i)}")
    b.add(TraceRecorder(RECORDER, {k: b.output_port(v).msg_type for k, v in taps.items()},
                        target_type=b.output_port(target).msg_type))
    b.connect("controller.command", f"{RECORDER}.command")
    b.connect(target, f"{RECORDER}.target")
    b.connect("plant.state", f"{RECORDER}.ground_truth")
    for prefix, path in taps.items():
        b.connect(path, f"{RECORDER}.{TraceRecorder.port_name(prefix)}")


def _assemble(sc: Scenario) -> Assembly:
    b = GraphBuilder()
    disturbances: dict[str, list[Any]] = {}
    for d in sc.disturbances:
        disturbances.setdefault(d.kind, []).append(d)
    claimed: set[str] = set()
    wiring: list[tuple[str, str, str]] = []  # (scenario key, source name, input path)
    scenario_dir = str(Path(sc.file).parent) if sc.file else "."
    ctx = AssemblyContext(b, "plant.state", (), sc.seed, disturbances, scenario_dir,
                          physics_rate_hz=sc.physics_rate_hz, plant_stepping=sc.plant_stepping)
    _add("plants", "plant", sc.plant, ctx, claimed, wiring)
    info = ctx.plant
    assert info is not None
    ctx.outputs.pop("plant.state", None)  # ground truth is not a measurement: opt in explicitly

    devs = _add_devices(sc, ctx, claimed, wiring)
    b.add(GroundTruthPose("ground_truth"))
    b.connect("plant.state", "ground_truth.plant")
    ctx.outputs["ground_truth.pose"] = "ground_truth.pose"
    estimates: dict[str, str] = {}
    entries: list[EstimatorEntry] = []
    for kind, table in (("estimators", sc.estimators), ("fusers", sc.fusers)):
        for name, spec in table.items():
            cls, ports = _add(kind, name, spec, ctx, claimed, wiring)
            outs = {port: path for port, path in ports.items()
                    if ctx.outputs.get(f"{name}.{port}") == path}
            estimates |= {f"est.{name}.{port}": path for port, path in outs.items()}
            entries.append(EstimatorEntry(name, cls, spec.params, outs))

    feedback = "ground_truth.pose" if sc.feedback == "ground_truth" else \
        ctx.outputs.get(sc.feedback, sc.feedback)
    task_spec = sc.task or ComponentSpec("path", sc.reference, "reference")
    task_cls, task_ports = _add("tasks", TASK, task_spec, ctx, claimed, wiring)
    _add("controllers", "controller", sc.controller, ctx, claimed, wiring)
    named = {w[2] for w in wiring}
    for dst in ("controller.feedback", task_ports.get("feedback", "")):
        if dst and dst not in named:
            b.connect(feedback, dst)
    if "controller.target" not in named:
        b.connect(task_ports["target"], "controller.target")
    _wire_actuation(sc, b, devs, named)
    for key, src, dst in wiring:
        b.connect(ctx.output(src, wanted_by=key), dst)
    _check_disturbances(sc, claimed)
    _add_watch_and_trace(b, devs, {"est.feedback": feedback} | devs.taps | estimates,
                         task_ports["target"])
    if entries:
        _add_estimate_log(b, entries, sc.metrics.truth_rate_hz)
    path_mm, closed = task_cls.path_mm(task_spec.params, scenario_dir, sc.file)
    return Assembly(b.build(), path_mm, closed, info, task_cls, task_spec.params, tuple(entries))


def _add_estimate_log(b: GraphBuilder, entries: list[EstimatorEntry],
                      truth_rate_hz: float) -> None:
    paths = {path for e in entries for path in e.ports.values()}
    log = EstimateLog(ESTIMATE_LOG, {p: b.output_port(p).msg_type for p in sorted(paths)},
                      truth_rate_hz)
    b.add(log)
    b.connect("plant.state", f"{ESTIMATE_LOG}.truth")
    for path, port in log.ports.items():
        b.connect(path, f"{ESTIMATE_LOG}.{port}")
