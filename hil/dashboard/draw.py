"""How each message type is drawn in rerun: the drawing registry and the `Canvas` drawers use.

A drawer is ``draw(canvas, tap, msg)``: it turns one message of the tapped output ``tap`` into
rerun archetypes (``canvas.log``) or scalar samples (``canvas.scalar``, batched into columns).
Drawers run on the recorder's background thread, never on the graph's.

Message types of the core (`hil.messages`) are drawn here. A device family or estimator that
adds a message type registers its drawers in its own folder (``rerun_draw.py``) and names it in
the ``continuum_hil.drawings`` entry points: the entry point is a `Drawings` object, so the core
imports no family. A `Drawings` may also draw static geometry of a component (a plant's phantom,
a camera's scene) from the component's validated parameters, once, before the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

import numpy as np
import rerun as rr

from hil.messages import (
    ActuatorCommand,
    ActuatorState,
    Event,
    Message,
    PlantState,
    PoseEstimate,
    Target,
    TipPose,
    TissueContact,
)

GROUP = "continuum_hil.drawings"
PATH_RADIUS = -2.5
"""Line radius of the reference path in UI points (negative: rerun's screen-size radius), so
it is seen at any scene scale."""
BACKBONE_RADIUS = -3.0
"""Line radius of the true backbone, UI points."""


@dataclass(frozen=True)
class Tap:
    """One tapped output: its trace prefix (``est.slam.pose``), source node and port."""

    prefix: str
    component: str
    port: str


class Canvas:
    """What a drawer draws on: rerun logging at the current time, scalars batched in columns.

    ``latest`` holds the last message drawn per tap prefix and ``"gt"`` (ground truth), so a
    drawer may place its data on the robot (the fiber's gratings on the backbone).
    """

    def __init__(self, rec: rr.RecordingStream, batch_rows: int = 512,
                 flush_every_s: float = 2.0) -> None:
        self.rec = rec
        self.latest: dict[str, Message] = {}
        self.state: dict[str, Any] = {}
        """Per-drawer memory (a baseline wavelength, a colour map), keyed by the drawer."""
        self._batch_rows = batch_rows
        self._flush_every_s = flush_every_s
        self._flushed_s = time.monotonic()
        self._times: tuple[int, float, float | None] = (0, 0.0, None)
        self._series: dict[str, tuple[list[int], list[float], list[float], list[float]]] = {}
        self._styled: set[str] = set()
        self._due_s: dict[str, float] = {}
        self.scene_points: list[np.ndarray] = []
        """Static geometry (n, 3) mm that the 3D eye should frame (a phantom's wall)."""

    def set_time(self, step: int, sim_time_s: float, wall_time_s: float | None) -> None:
        """The time of what is drawn next: control step, simulated s, wall clock s (or None).

        Every ``flush_every_s`` of wall-clock time the batched series are sent, so a live plot
        lags by about that much, not by a whole batch (and a fast run pays for few sends)."""
        now = time.monotonic()
        if now - self._flushed_s >= self._flush_every_s:
            self._flushed_s = now
            self.flush()
        self._times = (step, sim_time_s, wall_time_s)
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("sim_time", duration=sim_time_s)
        if wall_time_s is not None:
            self.rec.set_time("wall_time", timestamp=wall_time_s)

    def log(self, entity: str, archetype: Any, static: bool = False) -> None:
        self.rec.log(entity, archetype, static=static)

    @property
    def sim_time_s(self) -> float:
        return self._times[1]

    def due(self, key: str, rate_hz: float) -> bool:
        """True at most ``rate_hz`` times per simulated second per ``key`` (decimation of a
        drawing inside a drawer whose message is drawn at full rate)."""
        now = self._times[1]
        due = self._due_s.get(key)
        if due is not None and now < due - 1e-9:
            return False
        self._due_s[key] = now + 1.0 / rate_hz if rate_hz > 0 else now
        return True

    def scene_due(self, entity: str) -> bool:
        """`due` at the 3-D scene rate, ``state["scene_hz"]`` (0 or absent: every message).
        The 3-D entities are most of a recording's cost, and a tip moving a few mm/s looks
        the same at 10 Hz; the time series beside them keep the series rate."""
        return self.due(entity, self.state.get("scene_hz", 0.0))

    def style(self, entity: str, name: str | None = None,
              colour: tuple[int, int, int] | None = None) -> None:
        """The legend name and colour of the series ``entity`` (static, once per entity)."""
        if entity in self._styled:
            return
        self._styled.add(entity)
        self.rec.log(entity, rr.SeriesLines(names=[name or series_name(entity)],
                                            colors=None if colour is None else [colour]),
                     static=True)

    def scalar(self, entity: str, value: float) -> None:
        """One sample of the time series ``entity`` at the current time (sent in batches)."""
        self.style(entity)
        steps, sims, walls, values = self._series.setdefault(entity, ([], [], [], []))
        step, sim, wall = self._times
        steps.append(step)
        sims.append(sim)
        walls.append(math.nan if wall is None else wall)
        values.append(float(value))
        if len(values) >= self._batch_rows:
            self._send(entity)

    def flush(self) -> None:
        for entity in list(self._series):
            self._send(entity)

    def _send(self, entity: str) -> None:
        steps, sims, walls, values = self._series.pop(entity)
        if not values:
            return
        indexes = [rr.TimeColumn("step", sequence=steps),
                   rr.TimeColumn("sim_time", duration=sims)]
        if not any(math.isnan(w) for w in walls):
            indexes.append(rr.TimeColumn("wall_time", timestamp=walls))
        self.rec.send_columns(entity, indexes=indexes,
                              columns=rr.Scalars.columns(scalars=np.asarray(values)))


Drawer = Callable[[Canvas, Tap, Any], None]
StaticDrawer = Callable[[Canvas, str, Any], None]
"""``draw(canvas, component_name, params)``: static geometry of one component, drawn once."""


@dataclass
class Drawings:
    """A family's drawers: by message type, by component type (static), and their rates.

    ``max_rate_hz`` caps how often a message type is drawn (decimation on the graph thread,
    before anything is queued): 0 draws every message (events), a type without an entry is
    drawn at the recorder's series rate, and ``video`` types at its video rate.
    """

    messages: dict[type, Drawer] = field(default_factory=dict)
    statics: dict[str, StaticDrawer] = field(default_factory=dict)
    max_rate_hz: dict[type, float] = field(default_factory=dict)
    video: set[type] = field(default_factory=set)

    def update(self, other: Drawings) -> None:
        self.messages |= other.messages
        self.statics |= other.statics
        self.max_rate_hz |= other.max_rate_hz
        self.video |= other.video

    def is_video(self, msg_type: type) -> bool:
        return any(cls in self.video for cls in msg_type.__mro__)

    def drawer(self, msg_type: type) -> Drawer | None:
        """The drawer of ``msg_type`` or of its nearest registered base class."""
        for cls in msg_type.__mro__:
            if cls in self.messages:
                return self.messages[cls]
        return None

    def rate_hz(self, msg_type: type) -> float | None:
        for cls in msg_type.__mro__:
            if cls in self.max_rate_hz:
                return self.max_rate_hz[cls]
        return None


def load_drawings() -> Drawings:
    """The core's drawings plus every ``continuum_hil.drawings`` entry point."""
    out = core_drawings()
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        found = ep.load()
        if not isinstance(found, Drawings):
            raise TypeError(f"entry point {GROUP}:{ep.name} ({ep.value}) is not a Drawings")
        out.update(found)
    return out


# ------------------------------------------------------------------ helpers for drawers


def qualified(base: str, component: str, default: str) -> str:
    """``base`` for the component named as usual (``em``), ``base/<component>`` otherwise."""
    return base if component == default else f"{base}/{component}"


def index_suffix(port: str) -> str:
    """``sensor0`` -> ``sensor_0`` (the entity convention); other names unchanged."""
    head = port.rstrip("0123456789")
    return f"{head}_{port[len(head):]}" if head != port and head else port


SERIES_PREFIXES = ("metrics/estimate_error_mm/", "metrics/")


def series_name(entity: str) -> str:
    """A legend name for a series path: ``metrics/estimate_error_mm/slam`` -> ``slam``,
    ``metrics/actuator/0/command`` -> ``actuator 0 command``, ``fbg/wavelength_nm/3`` -> ``FBG 3``,
    ``metrics/tracking_error_mm`` -> ``tracking error (mm)``."""
    head, _, k = entity.rpartition("/wavelength_nm/")
    if head and k:
        return f"{head.upper()} {k}"
    rest = next((entity.removeprefix(p) for p in SERIES_PREFIXES if entity.startswith(p)),
                entity)
    words = rest.replace("/", " ").replace("_", " ")
    for unit in ("mm", "nm", "n", "px", "s"):
        if words.endswith(f" {unit}"):
            return f"{words[:-len(unit) - 1]} ({'N' if unit == 'n' else unit})"
    return words


def covariance_ellipsoid(cov_mm2: np.ndarray, frame: np.ndarray | None = None,
                         sigmas: float = 2.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Half sizes (3,) mm and rotation (xyzw quaternion) of the ``sigmas`` ellipsoid.

    ``cov_mm2`` is in the base frame; with ``frame`` (the 3x3 rotation of the entity it is drawn
    under) the rotation is expressed in that frame.
    """
    cov = np.asarray(cov_mm2, dtype=float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        return None
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    if frame is not None:
        vecs = np.asarray(frame, dtype=float).T @ vecs
    return sigmas * np.sqrt(np.clip(vals, 0.0, None)), quaternion_xyzw(vecs)


def quaternion_xyzw(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        w = 0.5 * math.sqrt(1.0 + t)
        f = 0.25 / w
        q = [(r[2, 1] - r[1, 2]) * f, (r[0, 2] - r[2, 0]) * f, (r[1, 0] - r[0, 1]) * f, w]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        v = 0.5 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        f = 0.25 / v
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) * f]
        q[i], q[j], q[k] = v, (r[j, i] + r[i, j]) * f, (r[k, i] + r[i, k]) * f
    out = np.array(q)
    return out / np.linalg.norm(out)


def path_deviation_mm(path_mm: np.ndarray, point_mm: np.ndarray) -> float:
    """Distance (mm) from ``point_mm`` to the polyline ``path_mm`` (n, 3)."""
    a, b = path_mm[:-1], path_mm[1:]
    if len(a) == 0:
        return float(np.linalg.norm(point_mm - path_mm[0])) if len(path_mm) else math.nan
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point_mm - a, ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - point_mm, axis=1)))


# ------------------------------------------------------------------ the core's drawers

ESTIMATE_COLOURS = [(255, 127, 14), (40, 190, 40), (150, 70, 230), (0, 200, 220),
                    (140, 86, 40), (30, 30, 30), (240, 210, 0), (255, 0, 255)]
"""Estimate colours (3D marker, ellipsoid and error series alike): none blue (the reference),
red (the targets) or grey (the robot)."""


def draw_plant_state(canvas: Canvas, tap: Tap, msg: PlantState) -> None:
    """Ground truth: backbone polyline, tip frame, the actuators' true positions."""
    canvas.latest["gt"] = msg
    if canvas.scene_due("world/robot"):
        if msg.backbone_mm.ndim == 2 and len(msg.backbone_mm) > 1:
            canvas.log("world/robot/backbone", rr.LineStrips3D(
                [msg.backbone_mm], colors=[(200, 200, 200)], radii=BACKBONE_RADIUS))
        canvas.log("world/robot/tip", rr.Transform3D(translation=msg.tip_position_mm,
                                                     mat3x3=msg.tip_rotation))
    if not canvas.state.get("tip_marker"):  # static child: drawn wherever the tip frame is
        canvas.state["tip_marker"] = True
        canvas.log("world/robot/tip/marker", rr.Points3D([[0.0, 0.0, 0.0]], radii=1.2,
                                                         colors=[(250, 250, 250)]), static=True)
    for i, x in enumerate(msg.actuator_position.reshape(-1)):
        canvas.scalar(f"metrics/actuator/{i}/position", x)
    target = canvas.latest.get("target")
    if isinstance(target, Target | TipPose):
        canvas.scalar("metrics/tracking_error_mm",
                      float(np.linalg.norm(msg.tip_position_mm - target.position_mm)))
    path = canvas.state.get("path_mm")
    if path is not None and len(path):
        canvas.scalar("metrics/path_deviation_mm", path_deviation_mm(path, msg.tip_position_mm))


def draw_target(canvas: Canvas, tap: Tap, msg: Target) -> None:
    canvas.latest["target"] = msg
    if canvas.scene_due("world/targets"):
        canvas.log("world/targets", rr.Points3D([msg.position_mm], radii=1.5,
                                                colors=[(255, 60, 60)]))


def draw_command(canvas: Canvas, tap: Tap, msg: ActuatorCommand) -> None:
    for i, x in enumerate(msg.position.reshape(-1)):
        canvas.scalar(f"metrics/actuator/{i}/command", x)


def draw_actuator_state(canvas: Canvas, tap: Tap, msg: ActuatorState) -> None:
    for i, x in enumerate(msg.position.reshape(-1)):
        canvas.scalar(f"metrics/actuator/{i}/{tap.component}", x)


def estimate_entity(tap: Tap) -> str:
    base = f"world/estimates/{tap.component}"
    return base if tap.port == "pose" else f"{base}/{tap.port}"


def draw_pose_estimate(canvas: Canvas, tap: Tap, msg: TipPose) -> None:
    """A pose estimate: its frame, a labelled marker and its 2-sigma covariance ellipsoid
    (one call; none while larger than ``state["ellipsoid_max_mm"]``, a quarter of the scene),
    and its error against the latest truth; the 3-D shapes at the scene rate
    (`Canvas.scene_due`), the error series at every message drawn."""
    entity = estimate_entity(tap)
    if not canvas.scene_due(entity):
        _estimate_error(canvas, tap, msg, entity)
        return
    colours = canvas.state.setdefault("estimate_colours", {})
    name = entity.removeprefix("world/estimates/")
    colour = colours.get(entity)
    if colour is None:  # what does not change is logged once, static: marker, label, style
        colour = colours[entity] = ESTIMATE_COLOURS[len(colours) % len(ESTIMATE_COLOURS)]
        canvas.log(entity, rr.Points3D([[0.0, 0.0, 0.0]], radii=1.0, colors=[colour],
                                       labels=[name]), static=True)
        canvas.log(entity, rr.Ellipsoids3D.from_fields(
            colors=[colour], fill_mode="MajorWireframe", line_radii=-1.0), static=True)
    ell = covariance_ellipsoid(msg.position_cov_mm2, msg.rotation) \
        if isinstance(msg, PoseEstimate) else None
    if ell is not None and np.max(ell[0]) <= canvas.state.get("ellipsoid_max_mm", np.inf):
        shape = rr.Ellipsoids3D.from_fields(half_sizes=[ell[0]], quaternions=[ell[1]])
    else:  # none, or an uninformative (prior) covariance that would hide the scene
        shape = rr.Ellipsoids3D.from_fields(half_sizes=np.zeros((0, 3)),
                                            quaternions=np.zeros((0, 4)))
    canvas.rec.log(entity, rr.Transform3D(translation=msg.position_mm, mat3x3=msg.rotation),
                   shape)
    _estimate_error(canvas, tap, msg, entity)


def _estimate_error(canvas: Canvas, tap: Tap, msg: TipPose, entity: str) -> None:
    """The estimate's error (mm) against the latest truth, in its marker's colour."""
    gt = canvas.latest.get("gt")
    if isinstance(gt, PlantState):
        series = f"metrics/estimate_error_mm/{tap.component}"
        colour = canvas.state.get("estimate_colours", {}).get(entity)
        canvas.style(series, entity.removeprefix("world/estimates/"), colour)
        canvas.scalar(series,
                      float(np.linalg.norm(msg.position_mm - gt.tip_position_mm)))


EVENT_LEVELS = {"fault": "ERROR", "lost_track": "WARN", "occlusion": "WARN",
                "rejected": "WARN", "ablation": "INFO"}


def draw_event(canvas: Canvas, tap: Tap, msg: Event) -> None:
    level = next((v for k, v in EVENT_LEVELS.items() if msg.kind.startswith(k)), "INFO")
    canvas.log("events", rr.TextLog(f"[{msg.kind}] {msg.source}: {msg.text}", level=level))


def draw_contact(canvas: Canvas, tap: Tap, msg: TissueContact) -> None:
    canvas.scalar("metrics/contact/force_n", msg.force_n)
    was = canvas.state.get("in_contact", False)
    if msg.in_contact != was:
        canvas.state["in_contact"] = msg.in_contact
        canvas.log("events", rr.TextLog(f"[contact] {tap.component}: tip "
                                        f"{'touches' if msg.in_contact else 'leaves'} the wall "
                                        f"({msg.force_n:.3f} N)", level="INFO"))


def core_drawings() -> Drawings:
    return Drawings(messages={PlantState: draw_plant_state, Target: draw_target,
                              ActuatorCommand: draw_command, ActuatorState: draw_actuator_state,
                              TipPose: draw_pose_estimate, Event: draw_event,
                              TissueContact: draw_contact},
                    max_rate_hz={Event: 0.0})
