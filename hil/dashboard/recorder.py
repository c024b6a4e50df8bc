"""The rerun recorder: a graph tap that queues messages, and a thread that draws them.

On the graph's thread the tap only decimates (a time comparison) and puts the message on a
bounded queue; messages are immutable, so the background thread can draw them later. When the
queue is full a real-time run drops the message and counts it (the loop must never wait); a
simulated-time run waits for room instead, since simulated time has no deadline to miss and a
recording of a deterministic run should be complete.

Timelines: ``step`` (the control step, the trace's row), ``sim_time`` (simulated s, the graph's
clock when the message arrived) and, in real-time runs, ``wall_time``.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import rerun as rr

from hil.dashboard.blueprint import Eye, blueprint, scene_eye
from hil.dashboard.draw import PATH_RADIUS, Canvas, Drawings, Tap, load_drawings
from hil.graph import GraphBuilder
from hil.messages import ActuatorCommand, Message, PlantState, TipPose
from hil.node import Context, Node

NODE = "dashboard"
_STOP = object()


class LogQueue:
    """A bounded queue to a worker thread that calls ``handle(item)``; full -> drop or wait.

    ``dropped`` counts the items refused because the queue was full (``drop_when_full``).
    """

    def __init__(self, handle: Callable[[Any], None], maxsize: int = 4096,
                 drop_when_full: bool = True) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=maxsize)
        self._handle = handle
        self.drop_when_full = drop_when_full
        self.dropped = 0
        self.handled = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="rerun-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, item: Any) -> None:
        """Queue ``item`` (graph thread): never blocks when ``drop_when_full``."""
        if self.drop_when_full:
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                self.dropped += 1
        else:
            self._queue.put(item)

    def close(self, timeout_s: float = 60.0) -> None:
        """Drain what is queued, then stop the worker."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self.error is not None:
                continue
            try:
                self._handle(item)
                self.handled += 1
            except Exception as exc:  # keep draining; the error is reported at the end
                self.error = exc


@dataclass
class _TapState:
    step: int = -1
    next_s: dict[str, float] = field(default_factory=dict)


class DashboardNode(Node):
    """Taps the command, target, ground truth and every traced output for the dashboard.

    ``taps`` maps a trace prefix to (tap, message type, sampled?). Target and ground truth are
    read at each control step (when the trace reads them, so the plant is sampled at no new
    instant); sampled taps likewise; pushed taps are queued as they arrive, at most
    ``rate_hz`` per tap.
    """

    def __init__(self, name: str, taps: dict[str, tuple[Tap, type[Message], bool]],
                 target_type: type[Message], rates_hz: dict[str, float],
                 sink: Callable[[tuple[Any, ...]], None], wall_clock: bool) -> None:
        super().__init__(name)
        self._sink = sink
        self._wall = wall_clock
        self._rates = rates_hz
        self.taps = taps
        self._ports = {prefix: "tap_" + prefix.replace(".", "_") for prefix in taps}
        self._sampled = [p for p, (_, _, sampled) in taps.items() if sampled]
        self.declare_input("command", ActuatorCommand, on_message=self._on_command)
        self.declare_input("target", target_type, required=False)
        self.declare_input("ground_truth", PlantState)
        for prefix, (_, msg_type, sampled) in taps.items():
            handler = None if sampled else (lambda ctx, msg, p=prefix: self._tap(ctx, p, msg))
            self.declare_input(self._ports[prefix], msg_type, required=False, on_message=handler)

    def port(self, prefix: str) -> str:
        return self._ports[prefix]

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _TapState()

    def _put(self, ctx: Context, key: str, msg: Message) -> None:
        wall = time.time() if self._wall else None
        self._sink((key, ctx.state.step, ctx.time_s, wall, msg))

    def _tap(self, ctx: Context, prefix: str, msg: Message) -> None:
        rate = self._rates.get(prefix)
        if rate:  # at most `rate` per second on average, on a grid that does not drift
            now, period = ctx.time_s, 1.0 / rate
            due = ctx.state.next_s.get(prefix)
            if due is not None and now < due - 1e-9:
                return
            ctx.state.next_s[prefix] = (now if due is None else max(due, now - period)) + period
        self._put(ctx, prefix, msg)

    def _on_command(self, ctx: Context, msg: Message) -> None:
        ctx.state.step += 1
        for key, port in (("target", "target"), ("gt", "ground_truth")):
            value = ctx.latest(port)
            if value is not None:
                self._put(ctx, key, value)
        for prefix in self._sampled:
            value = ctx.latest(self._ports[prefix])
            if value is not None:
                self._put(ctx, prefix, value)
        self._put(ctx, "cmd", msg)


SKIPPED_PREFIXES = ("est.feedback",)
"""Taps not drawn: the controller's feedback is one of the other estimates (or the truth)."""


def tap_of(prefix: str, path: str) -> Tap:
    component, _, port = path.partition(".")
    if prefix.startswith("est."):
        component, _, port = prefix.removeprefix("est.").partition(".")
    elif prefix.startswith("dev."):
        component, _, port = prefix.removeprefix("dev.").partition(".")
    return Tap(prefix, component, port)


class Recorder:
    """One run's rerun recording: the stream, its drawings, the queue and the graph tap.

    ``sinks`` are rerun sinks (`rr.FileSink`, `rr.GrpcSink`). Call `attach` on the assembly
    before the run (it adds the tap and logs the static geometry and the blueprint), `close`
    after it (drains the queue, flushes; returns the number of dropped messages). Rates per
    simulated second: ``video_hz`` camera frames, ``series_hz`` messages of every other
    stream (their time series drawn whole), ``scene_hz`` updates of the 3-D scene.
    """

    def __init__(self, sinks: list[Any], *, realtime: bool, video_hz: float = 5.0,
                 series_hz: float = 20.0, scene_hz: float = 10.0, queue_size: int = 4096,
                 application_id: str = "continuum-hil", recording_id: str | None = None,
                 drawings: Drawings | None = None) -> None:
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id,
                                      send_properties=False)
        self.rec.set_sinks(*sinks)
        self.realtime = realtime
        self.video_hz = video_hz
        self.series_hz = series_hz
        self.drawings = drawings or load_drawings()
        self.canvas = Canvas(self.rec)
        self.canvas.state["video_hz"] = video_hz
        self.canvas.state["scene_hz"] = scene_hz
        self.queue = LogQueue(self._draw, maxsize=queue_size, drop_when_full=realtime)
        self._taps: dict[str, Tap] = {"gt": Tap("gt", "plant", "state"),
                                      "target": Tap("target", "task", "target"),
                                      "cmd": Tap("cmd", "controller", "command")}
        self.unknown_types: set[str] = set()
        self.eye: Eye | None = None
        """The 3D eye of the blueprint (set by `attach`)."""

    # -- before the run ----------------------------------------------------------------
    def attach(self, assembly: Any, scenario: Any = None) -> Any:
        """The assembly with the dashboard tap added to its graph (a rebuilt, checked graph)."""
        graph = assembly.graph
        b = GraphBuilder()
        for node in graph.nodes.values():
            b.add(node)
        for c in graph.connections:
            b.connect(c.src, c.dst, c.delay_s)
        for m in graph.memory_links:
            b.memory_link(".".join(m.a), ".".join(m.b), m.params)
        for e in graph.external_links:
            b.external_link(".".join(e.end), e.url)
        trace = graph.nodes["recorder"]
        sources = {c.dst.name: c.src for c in graph.connections if c.dst.node == "recorder"}
        taps: dict[str, tuple[Tap, type[Message], bool]] = {}
        rates: dict[str, float] = {}
        for prefix, port in trace.taps.items():  # type: ignore[attr-defined]
            src = sources.get(port)
            if src is None or prefix in SKIPPED_PREFIXES:
                continue
            if self.drawings.drawer(src.msg_type) is None:
                self.unknown_types.add(src.msg_type.__name__)
                continue
            tap = tap_of(prefix, src.path)
            self._taps[prefix] = tap
            taps[prefix] = (tap, src.msg_type, src.sampled)
            rate = self.drawings.rate_hz(src.msg_type)
            if self.drawings.is_video(src.msg_type):
                rate = self.video_hz
            rate = self.series_hz if rate is None else rate
            if rate > 0:
                rates[prefix] = rate
        node = DashboardNode(NODE, taps, sources["target"].msg_type, rates, self.queue.put,
                             wall_clock=self.realtime)
        b.add(node)
        b.connect(sources["command"], f"{NODE}.command")
        b.connect(sources["target"], f"{NODE}.target")
        b.connect(sources["ground_truth"], f"{NODE}.ground_truth")
        for prefix in taps:
            b.connect(sources[trace.taps[prefix]], f"{NODE}.{node.port(prefix)}")  # type: ignore[attr-defined]
        self.canvas.state["path_mm"] = np.asarray(assembly.path_mm, dtype=float)
        self._draw_static(assembly, scenario)
        camera = any(self.drawings.is_video(t) for _, t, _ in taps.values())
        estimates = any(p.startswith("est.") and issubclass(t, TipPose)
                        for p, (_, t, _) in taps.items())
        scene = self._scene_points(scenario)
        self.eye = scene_eye(scene)
        self.canvas.state["ellipsoid_max_mm"] = max(
            0.25 * float(np.linalg.norm(np.ptp(scene, axis=0))), 5.0)
        self.rec.send_blueprint(blueprint(self.eye, camera=camera, estimates=estimates))
        self.queue.start()
        return replace(assembly, graph=b.build())

    def _scene_points(self, scenario: Any) -> np.ndarray:
        """What the 3D eye frames (mm): the reference path, the robot from its base along
        +z to its length (a plant's ``length_mm``) and the static geometry drawn."""
        points = [np.asarray(self.canvas.state["path_mm"], dtype=float).reshape(-1, 3),
                  np.zeros((1, 3)), *self.canvas.scene_points]
        length = getattr(getattr(getattr(scenario, "plant", None), "params", None),
                         "length_mm", None)
        if isinstance(length, int | float) and np.isfinite(length) and length > 0:
            points.append(np.array([[0.0, 0.0, float(length)]]))
        return np.vstack(points)

    def _draw_static(self, assembly: Any, scenario: Any) -> None:
        path = np.asarray(assembly.path_mm, dtype=float)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if len(path):
            closed = bool(getattr(assembly, "closed", False))
            strip = np.vstack([path, path[:1]]) if closed else path
            self.rec.log("world/reference/path", rr.LineStrips3D(
                [strip], colors=[(90, 160, 255)], radii=PATH_RADIUS), static=True)
        if scenario is None:
            return
        components = [(scenario.plant.key, "plant", scenario.plant)]
        components += [(spec.key, name, spec) for name, spec in scenario.devices.items()]
        for _, name, spec in components:
            draw = self.drawings.statics.get(spec.type)
            if draw is not None:
                draw(self.canvas, name, spec.params)

    # -- on the worker thread -------------------------------------------------------------
    def _draw(self, item: tuple[str, int, float, float | None, Message]) -> None:
        key, step, t_s, wall, msg = item
        drawer = self.drawings.drawer(type(msg))
        if drawer is None:
            return
        self.canvas.set_time(max(step, 0), t_s, wall)
        drawer(self.canvas, self._taps[key], msg)
        if key not in ("gt", "target", "cmd"):
            self.canvas.latest[key] = msg

    # -- after the run ---------------------------------------------------------------------
    def close(self) -> int:
        """Drain the queue, send the batched series, flush the sinks; the dropped count."""
        self.queue.close()
        self.canvas.flush()
        self.rec.flush()
        self.rec.disconnect()
        if self.queue.error is not None:
            raise RuntimeError(f"the rerun recorder failed: {self.queue.error!r}") \
                from self.queue.error
        return self.queue.dropped
