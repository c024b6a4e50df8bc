"""Tasks: what the controller pursues, and the metrics that judge it (from the trace only).

A task is a component (``continuum_hil.tasks``) like a plant or a controller: ``add`` puts its
node into the graph and returns ``{"target": node.port}``; ``metrics`` scores a run's trace
against ground truth. The scenario's ``[task]`` table names one; without it the ``path`` task
follows ``[reference]`` (the tracking tasks of §3.3, §6.6.3).

* ``path``: a target moving along a polyline (or waypoints), `hil.nodes.ReferenceNode`.
* ``lesions``: discrete 3D targets (ablation lesions, §5.6.3, §5.7.5, §5.7.8), one at a time.
  The task moves on when the *measured* tip (the controller's feedback, never ground truth)
  has stayed within ``tolerance_mm`` for ``dwell_s``, or after ``timeout_s`` (missed).
* ``teleop``: a scripted operator (§5.4.4): it sees the measured tip ``reaction_s`` late, moves
  a hand-held set-point towards the current lesion at a bounded hand speed, with tremor, and
  holds it there for the dwell, as a subject does with the 3D input device.
* ``image_targets``: targets in pixels for eye-in-hand visual servoing (§4.3.3): the target is a
  pixel where a scene point must appear; scored by projecting the scene point through the true
  tip camera pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hil import paths
from hil.components import AssemblyContext, Component
from hil.errors import ScenarioError
from hil.messages import Message, Target, TipPose, frozen_array
from hil.metrics import Table, compute, xyz
from hil.node import Context, Node
from hil.nodes import ReferenceNode
from hil.scenario.model import MetricsSpec, ReferenceSpec

FloatArray = NDArray[np.float64]


class Task(Component):
    """Base of a task factory: ``add`` returns ``{"target": path[, "feedback": input]}``;
    ``metrics`` scores a run's trace against ground truth."""

    #: The target message type the task publishes (the controller's ``target`` input).
    target_type: ClassVar[type[Message]] = Target

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        raise NotImplementedError

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        """Points to draw and to measure path deviation against, and whether they close."""
        return np.zeros((0, 3)), False


# -- path following ----------------------------------------------------------------------------
def reference_polyline(ref: ReferenceSpec, scenario_dir: str,
                       file: str = "") -> tuple[FloatArray, bool]:
    """The reference polyline (n, 3) mm of ``[reference]`` and whether it is closed.

    A relative CSV path resolves from the scenario's directory (``--set`` makes it absolute
    from the working directory first).
    """
    if ref.path.endswith(".csv"):
        pts = paths.csv_path(Path(scenario_dir) / ref.path, ref.scale, ref.offset_mm,
                             plane=ref.plane, size_mm=ref.size_mm)
        return pts, bool(np.allclose(pts[0], pts[-1]))
    if ref.path not in paths.BUILTIN:
        raise ScenarioError(file, "reference.path", f"one of {', '.join(paths.BUILTIN)} or a "
                            ".csv file", ref.path)
    return paths.builtin_path(ref.path, ref.points, ref.size_mm * ref.scale, ref.plane,
                              ref.offset_mm), True


class PathTask(Task):
    """Follow ``[reference]``: a target moving along a path, or waypoints (§3.3, §6.6.3).

    Metrics: tracking error to the current target and deviation from the path (§6.6.3), per
    cycle, and reach times with a reach tolerance (`hil.metrics.compute`).
    """

    Params: ClassVar[type] = ReferenceSpec

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        pts, closed = reference_polyline(params, ctx.scenario_dir)
        ctx.builder.add(ReferenceNode(name, pts, closed, params))
        return {"target": f"{name}.target"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        return compute(table, path_mm, closed, spec)

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        return reference_polyline(params, scenario_dir, file)


# -- lesion targets ----------------------------------------------------------------------------
@dataclass(frozen=True)
class LesionParams:
    """Discrete targets held until reached (dwell) or missed (timeout)."""

    targets_mm: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 60.0),)
    """Target positions in the robot base frame (mm), visited in this order."""
    tolerance_mm: float = 2.0
    """A target counts as reached while the tip is within this distance (mm), §5.7.8: 2 mm."""
    dwell_s: float = 1.0
    """How long the tip must stay within tolerance (s): the ablation time."""
    timeout_s: float = 30.0
    """After this long on one target without completing the dwell it is missed (s)."""
    rate_hz: float = 20.0
    """How often the task publishes the target and checks the feedback (Hz)."""

    def __post_init__(self) -> None:
        if not self.targets_mm or any(len(p) != 3 for p in self.targets_mm):
            raise ValueError("targets_mm must be a non-empty list of [x, y, z] points")
        if not np.all(np.isfinite(np.asarray(self.targets_mm, dtype=float))):
            raise ValueError("targets_mm must be finite")
        for name in ("tolerance_mm", "dwell_s", "timeout_s", "rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass
class _Progress:
    index: int = 0
    since_s: float = 0.0
    """When the current target appeared."""
    inside_since_s: float | None = None
    """When the measured tip entered the tolerance (None: outside)."""
    done: bool = False


def _step_progress(p: _Progress, params: LesionParams, n: int, t_s: float,
                   distance_mm: float | None) -> None:
    """Advance the lesion sequence at time ``t_s`` given the measured distance to the target."""
    if p.done:
        return
    if distance_mm is not None and distance_mm <= params.tolerance_mm:
        if p.inside_since_s is None:
            p.inside_since_s = t_s
    else:
        p.inside_since_s = None
    dwelt = p.inside_since_s is not None and t_s - p.inside_since_s >= params.dwell_s
    if dwelt or t_s - p.since_s >= params.timeout_s:
        if p.index + 1 >= n:
            p.done = True
        else:
            p.index, p.since_s, p.inside_since_s = p.index + 1, t_s, None


class LesionTargetsNode(Node):
    """Publishes the current lesion; moves on when the measured tip dwelt on it (or timeout)."""

    def __init__(self, name: str, params: LesionParams) -> None:
        super().__init__(name)
        self.params = params
        self.targets = np.asarray(params.targets_mm, dtype=float)
        self.declare_input("feedback", TipPose, required=False)
        self.declare_output("target", Target)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Progress()

    def _tick(self, ctx: Context) -> None:
        """Publish the current target, then judge the measured tip against it: a target that
        is done is replaced at the next tick, so the trace shows its whole dwell."""
        p: _Progress = ctx.state
        goal = self.targets[p.index]
        ctx.emit("target", Target(t_sample_s=ctx.time_s, position_mm=frozen_array(goal),
                                  index=p.index, cycle=0))
        fb = ctx.latest("feedback")
        dist = float(np.linalg.norm(np.asarray(fb.position_mm) - goal)) \
            if isinstance(fb, TipPose) else None
        _step_progress(p, self.params, len(self.targets), ctx.time_s, dist)


def lesion_metrics(table: Table, targets_mm: FloatArray, tolerance_mm: float, dwell_s: float,
                   start_s: float) -> dict[str, float]:
    """Accuracy and efficiency indices of §5.4.4 (Table 5.1) from the trace, on ground truth.

    A lesion is *ablated* if the true tip stayed within ``tolerance_mm`` of it for ``dwell_s``
    while it was the current target. Reported: targets total / reached / missed fraction, the
    longest run of consecutive misses, mean time to complete a lesion (from its appearance), the
    mean true distance to the target while within tolerance (ablation proximity), and the true
    tip's travel distance.
    """
    t = table["t_s"]
    keep = t >= start_s
    t, index = t[keep], table["target.index"][keep].astype(int)
    tip = xyz(table, "gt.tip_position_mm")[keep]
    if len(t) == 0:
        return {"targets_total": float(len(targets_mm)), "targets_reached": 0.0}
    dist = np.linalg.norm(tip - targets_mm[index], axis=1)
    reached: list[bool] = []
    times: list[float] = []
    proximity: list[float] = []
    for k in range(len(targets_mm)):
        rows = np.flatnonzero(index == k)
        ok, inside_since = False, None
        for r in rows:
            if dist[r] <= tolerance_mm:
                proximity.append(float(dist[r]))
                inside_since = t[r] if inside_since is None else inside_since
                if not ok and t[r] - inside_since >= dwell_s - 1e-9:
                    ok = True
                    times.append(float(t[r] - t[rows[0]]))
            else:
                inside_since = None
        reached.append(ok)
    run = longest = 0
    for ok in reached:
        run = 0 if ok else run + 1
        longest = max(longest, run)
    n = len(targets_mm)
    out = {"targets_total": float(n), "targets_reached": float(sum(reached)),
           "missed_fraction": 1.0 - sum(reached) / n,
           "max_consecutive_missed": float(longest),
           "travel_distance_mm": float(np.sum(np.linalg.norm(np.diff(tip, axis=0), axis=1)))}
    if times:
        out["time_per_target_mean_s"] = float(np.mean(times))
    if proximity:
        out["ablation_distance_mean_mm"] = float(np.mean(proximity))
    return out


class LesionTask(Task):
    """Discrete lesion targets with a dwell, autonomous (§5.7.5 targeting, §5.7.8 PVI)."""

    Params: ClassVar[type] = LesionParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(LesionTargetsNode(name, params))
        return {"target": f"{name}.target", "feedback": f"{name}.feedback"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        return lesion_metrics(table, np.asarray(params.targets_mm, dtype=float),
                              params.tolerance_mm, params.dwell_s, spec.start_s)

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        return np.asarray(params.targets_mm, dtype=float), False


# -- scripted teleoperator ---------------------------------------------------------------------
@dataclass(frozen=True)
class TeleopParams(LesionParams):
    """A scripted operator working through the lesions with a 3D input device (§5.4.4)."""

    reaction_s: float = 0.25
    """The operator acts on what the view showed this long ago (s): human visuomotor delay."""
    hand_speed_mm_s: float = 10.0
    """Fastest set-point motion the operator makes (mm/s)."""
    gain_per_s: float = 2.0
    """How hard the operator corrects the seen error (1/s): set-point speed = gain x error."""
    tremor_mm: float = 0.1
    """Hand tremor: Gaussian noise on each set-point increment (mm, 1 sigma)."""
    start_s: float = 0.0
    """The operator starts (and the first lesion's clock) at this time (s); before it the
    set-point is the measured tip (hold), so a controller can initialise (§5.4.2.2)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("reaction_s", "tremor_mm", "start_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("hand_speed_mm_s", "gain_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass
class _Operator:
    progress: _Progress = field(default_factory=_Progress)
    setpoint: FloatArray | None = None
    seen: list[tuple[float, FloatArray]] = field(default_factory=list)


class TeleoperatorNode(LesionTargetsNode):
    """The scripted operator: delayed view of the measured tip in, hand set-point out."""

    params: TeleopParams

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Operator()

    def _tick(self, ctx: Context) -> None:
        op: _Operator = ctx.state
        p, t = self.params, ctx.time_s
        fb = ctx.latest("feedback")
        if t < p.start_s:  # not started: hold the tip where it is
            op.progress.since_s = t
            if isinstance(fb, TipPose):
                ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(
                    np.asarray(fb.position_mm, dtype=float)), index=0, cycle=0))
            return
        if isinstance(fb, TipPose):
            op.seen.append((t, np.asarray(fb.position_mm, dtype=float)))
        while len(op.seen) > 1 and op.seen[1][0] <= t - p.reaction_s:
            op.seen.pop(0)  # keep the newest view at least reaction_s old
        view = op.seen[0][1] if op.seen and op.seen[0][0] <= t - p.reaction_s else None
        goal = self.targets[op.progress.index]
        if view is not None:
            if op.setpoint is None:
                op.setpoint = view.copy()
            dt = 1.0 / p.rate_hz
            step = p.gain_per_s * dt * (goal - view)
            norm = float(np.linalg.norm(step))
            if norm > p.hand_speed_mm_s * dt:
                step *= p.hand_speed_mm_s * dt / norm
            op.setpoint = op.setpoint + step + ctx.rng.normal(0.0, p.tremor_mm, 3)
        if op.setpoint is not None:
            ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(op.setpoint),
                                      index=op.progress.index, cycle=0))
        if view is not None:  # the operator judges the dwell on what the view shows
            _step_progress(op.progress, p, len(self.targets), t,
                           float(np.linalg.norm(view - goal)))


class TeleopTask(LesionTask):
    """A scripted operator ablating lesions through the controller (ch5-teleop, Table 5.1).

    The controller follows the operator's set-point; metrics score the true tip against the
    lesions (not against the set-point), as the thesis scores the subjects.
    """

    Params: ClassVar[type] = TeleopParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(TeleoperatorNode(name, params))
        return {"target": f"{name}.target", "feedback": f"{name}.feedback"}


# -- image-space targets -------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class ImageTarget(Message):
    """Where a scene point should appear in the tip camera image (px, u right, v down)."""

    pixel_uv: FloatArray
    index: int
    cycle: int


@dataclass(frozen=True)
class ImageTargetParams:
    """Image targets for eye-in-hand visual servoing (§4.3.3.1: 5 targets, < 10 px)."""

    targets_px: tuple[tuple[float, float], ...] = ((200.0, 200.0),)
    """Pixel positions (u, v) the tracked feature must reach, in order."""
    feature_mm: tuple[float, float, float] = (0.0, 0.0, 150.0)
    """The tracked scene point in the robot base frame (mm): ground truth for the metric."""
    dwell_s: float = 5.0
    """Each target is held for this long (s)."""
    rate_hz: float = 20.0
    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0
    """Pinhole model of the true tip camera (400 x 400, 90° diagonal), for scoring only."""

    def __post_init__(self) -> None:
        if not self.targets_px or any(len(p) != 2 for p in self.targets_px):
            raise ValueError("targets_px must be a non-empty list of [u, v] pixels")
        if not np.all(np.isfinite(np.asarray(self.targets_px, dtype=float))):
            raise ValueError("targets_px must be finite")
        if not (self.dwell_s > 0 and self.rate_hz > 0 and 0 < self.fov_diag_deg < 180):
            raise ValueError("dwell_s and rate_hz must be > 0, fov_diag_deg in (0, 180)")

    def project(self, tip_mm: FloatArray, rotation: FloatArray) -> FloatArray:
        """Pixels (n, 2) of ``feature_mm`` seen from tip poses (n, 3), (n, 3, 3); NaN behind."""
        f = 0.5 * math.hypot(self.width_px, self.height_px) / math.tan(
            math.radians(self.fov_diag_deg) / 2)
        rel = np.asarray(self.feature_mm, dtype=float) - tip_mm
        cam = np.einsum("nji,nj->ni", rotation, rel)  # R^T (p - c): base -> tip/camera frame
        z = np.where(cam[:, 2] > 1e-9, cam[:, 2], np.nan)
        return np.column_stack([f * cam[:, 0] / z + self.width_px / 2,
                                f * cam[:, 1] / z + self.height_px / 2])


class ImageTargetsNode(Node):
    """Publishes the current pixel target, each held for ``dwell_s``."""

    def __init__(self, name: str, params: ImageTargetParams) -> None:
        super().__init__(name)
        self.params = params
        self.declare_output("target", ImageTarget)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def _tick(self, ctx: Context) -> None:
        n = len(self.params.targets_px)
        k = min(int(ctx.time_s // self.params.dwell_s), n - 1)
        ctx.emit("target", ImageTarget(t_sample_s=ctx.time_s,
                                       pixel_uv=frozen_array(self.params.targets_px[k]),
                                       index=k, cycle=0))


class ImageTargetTask(Task):
    """Pixel targets for visual servoing; metric: pixel error of the true feature projection."""

    Params: ClassVar[type] = ImageTargetParams
    target_type: ClassVar[type[Message]] = ImageTarget

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(ImageTargetsNode(name, params))
        return {"target": f"{name}.target"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        keep = table["t_s"] >= spec.start_s
        tip = xyz(table, "gt.tip_position_mm")[keep]
        rot = np.stack([table[f"gt.tip_rotation[{i}]"] for i in range(9)], axis=1)[keep]
        seen = params.project(tip, rot.reshape(-1, 3, 3))
        goal = np.column_stack([table["target.pixel_uv[0]"], table["target.pixel_uv[1]"]])[keep]
        err = np.linalg.norm(seen - goal, axis=1)
        visible = np.isfinite(err)  # in front of the camera: the error is defined
        in_image = visible & (seen[:, 0] >= 0) & (seen[:, 0] < params.width_px) \
            & (seen[:, 1] >= 0) & (seen[:, 1] < params.height_px)
        out = {"control_steps": float(np.count_nonzero(keep)),
               "feature_visible_fraction": float(np.mean(in_image)) if len(err) else 0.0}
        if np.any(visible):
            e = err[visible]
            out |= {"pixel_error_mean_px": float(np.mean(e)),
                    "pixel_error_rmse_px": float(np.sqrt(np.mean(e ** 2))),
                    "pixel_error_max_px": float(np.max(e))}
            index = table["target.index"][keep][visible]
            for k in np.unique(index):
                tail = e[index == k][-max(1, int(params.rate_hz)):]  # the last second on it
                out[f"target{int(k) + 1}.final_pixel_error_px"] = float(np.mean(tail))
        return out
