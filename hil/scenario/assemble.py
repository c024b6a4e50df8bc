"""Turn a validated `Scenario` into a `Graph`: components found by name, wired by role.

Wiring: plant.state -> ground_truth -> (feedback) -> controller; reference.target ->
controller.target; controller.command -> plant.actuator_command after the actuation delay
(the loop closes through that delay); devices, estimators and fusers add themselves and
return their outputs; the recorder taps target, truth, estimates and commands.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil import paths, registry
from hil.components import AssemblyContext, PlantInfo
from hil.errors import HilError, ScenarioError
from hil.graph import Graph, GraphBuilder
from hil.nodes import GroundTruthPose, ReferenceNode, TraceRecorder
from hil.scenario.model import Scenario
from hil.streams import StreamSpec, StreamWatch

RECORDER = "recorder"
STREAMS = "streams"


@dataclass(frozen=True)
class Assembly:
    """A graph plus what the run needs to score it."""

    graph: Graph
    path_mm: NDArray[np.float64]
    closed: bool
    plant: PlantInfo


def reference_path(sc: Scenario) -> tuple[NDArray[np.float64], bool]:
    """The reference polyline (n, 3) mm and whether it is closed."""
    ref = sc.reference
    if ref.path.endswith(".csv"):
        base = Path(sc.file).parent if sc.file else Path.cwd()
        pts = paths.csv_path(base / ref.path, ref.scale, ref.offset_mm, plane=ref.plane,
                             size_mm=ref.size_mm)
        return pts, bool(np.allclose(pts[0], pts[-1]))
    if ref.path not in paths.BUILTIN:
        raise ScenarioError(sc.file, "reference.path", f"one of {', '.join(paths.BUILTIN)} or a "
                            ".csv file", ref.path)
    return paths.builtin_path(ref.path, ref.points, ref.size_mm * ref.scale, ref.plane,
                              ref.offset_mm), True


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


def _assemble(sc: Scenario) -> Assembly:
    b = GraphBuilder()
    disturbances: dict[str, list[Any]] = {}
    for d in sc.disturbances:
        disturbances.setdefault(d.kind, []).append(d)
    claimed: set[str] = set()

    plant_cls = registry.load("plants", sc.plant.type)
    claimed |= set(getattr(plant_cls, "disturbance_kinds", ()))
    scenario_dir = str(Path(sc.file).parent) if sc.file else "."
    plant_node, info = plant_cls.create("plant", sc.plant.params, sc.physics_rate_hz, disturbances,
                                        scenario_dir=scenario_dir)
    b.add(plant_node)
    ctx = AssemblyContext(b, "plant.state", info.actuator_names, sc.seed, disturbances,
                          scenario_dir, plant=info)

    taps: dict[str, str] = {}  # trace column prefix -> output path
    streams: list[tuple[StreamSpec, str]] = []  # required device streams -> output path
    actuator: dict[str, str] = {}
    actuator_name = ""
    for name, spec in sc.devices.items():
        dev = registry.load("devices", spec.type)
        claimed |= set(getattr(dev, "disturbance_kinds", ()))
        outputs = dev.add(name, spec.params, ctx)
        ctx.outputs.update({f"{name}.{out}": path for out, path in outputs.items()})
        period, link = 1.0 / spec.params.rate_hz, spec.params.link
        measured = {"state": outputs["state"]} if dev.role == "actuator" and "state" in outputs \
            else outputs if dev.role != "actuator" else {}
        streams += [(StreamSpec(name, out, link, period), path) for out, path in measured.items()]
        if getattr(dev, "role", "sensor") == "actuator":
            if actuator:
                raise ScenarioError(sc.file, f"devices.{name}", "at most one actuator device")
            actuator, actuator_name = outputs, name
        else:
            taps |= {f"dev.{name}.{out}": path for out, path in outputs.items()}
    for kind, table in (("estimators", sc.estimators),
                        ("fusers", {"fusion": sc.fusion} if sc.fusion else {})):
        for name, spec in table.items():
            comp = registry.load(kind, spec.type)
            claimed |= set(getattr(comp, "disturbance_kinds", ()))
            outputs = comp.add(name, spec.params, ctx)
            ctx.outputs.update({f"{name}.{out}": path for out, path in outputs.items()})
            taps |= {f"est.{name}.{out}": path for out, path in outputs.items()}

    path_mm, closed = reference_path(sc)
    b.add(ReferenceNode("reference", path_mm, closed, sc.reference))
    b.add(GroundTruthPose("ground_truth"))
    b.connect("plant.state", "ground_truth.plant")

    ctrl_cls = registry.load("controllers", sc.controller.type)
    claimed |= set(getattr(ctrl_cls, "disturbance_kinds", ()))
    b.add(ctrl_cls.create("controller", sc.controller.params, ctx))
    feedback = "ground_truth.pose" if sc.feedback == "ground_truth" else \
        ctx.outputs.get(sc.feedback, sc.feedback)
    b.connect(feedback, "controller.feedback")
    b.connect("reference.target", "controller.target")
    if actuator:  # commands reach the plant through the drives' bytes (the link closes the loop)
        b.connect("controller.command", actuator["command"])
        # emulated drives (memory link) move the simulated plant with their rotor positions;
        # real drives (a real bus) move it with the position actual they report each SYNC
        b.connect(actuator.get("actuators", actuator.get("state", "")), "plant.actuator_position")
        if "state" in actuator:
            taps[f"dev.{actuator_name}.state"] = actuator["state"]
            if "actuator_state" in b.node("controller").inputs:
                b.connect(actuator["state"], "controller.actuator_state")
    else:
        delay = sc.actuation_delay_s if sc.actuation_delay_s >= 0 else 1.0 / sc.physics_rate_hz
        b.connect("controller.command", "plant.actuator_command", delay_s=delay)
    _check_disturbances(sc, claimed)

    if streams:
        b.add(StreamWatch(STREAMS, [(spec, b.output_port(p).msg_type) for spec, p in streams]))
        for i, (_, path) in enumerate(streams):
            b.connect(path, f"{STREAMS}.{StreamWatch.port(i)}")
    taps = {"est.feedback": feedback} | taps
    b.add(TraceRecorder(RECORDER, {k: b.output_port(v).msg_type for k, v in taps.items()}))
    b.connect("controller.command", f"{RECORDER}.command")
    b.connect("reference.target", f"{RECORDER}.target")
    b.connect("plant.state", f"{RECORDER}.ground_truth")
    for prefix, path in taps.items():
        b.connect(path, f"{RECORDER}.{TraceRecorder.port_name(prefix)}")
    return Assembly(b.build(), path_mm, closed, info)
