"""``image_path`` task: a pixel path walked point by point, for visual servoing (§6.3.3).

The target is the pixel where the tracked scene point should appear: the path's points
(a CSV of ``u,v`` px, shifted by ``origin_px``) one per ``step_s``, for ``cycles`` cycles,
after a lead-in (``start_s``) on the first point, in which the controller initialises and
reaches the path. The thesis's Batman path (127 points, 7.91 px apart) at ~0.6 s per point is
76 s per cycle.

Metrics (from the trace, the truth for scoring only, like `hil.tasks.ImageTargetTask`): the
true image position of ``feature_mm`` (projected through the true tip pose with the true
camera) against the current path point, RMSE / mean / max per cycle (thesis Fig. 6.8), and,
when the feedback is a relative image motion (``est.feedback.z_px``), the error the controller
sees (image centre + ``z``, where the template starts, against the path, Fig. 6.6a / 6.7a).
Each also comes ``settled`` (``pixel_error_settled_*``, ``measured_error_settled_*``): only
the last control step on each path point (`dwell_ends`), one sample per point.
With ``robot_mass_g`` > 0 the target carries the scenario's ``tip_mass`` schedule and the
``load.*`` metrics of `hil.tasks.load` score the error against the load's rate (§4.3.3.4,
ch4-load); ``measured_load.*`` are the same figures in the controller's view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hil import paths
from hil.components import AssemblyContext
from hil.messages import Message, frozen_array
from hil.metrics import Table
from hil.node import Context, Node
from hil.scenario.model import MetricsSpec
from hil.tasks import FloatArray, ImageTarget, ImageTargetParams, Task, TaskSeries, pixel_series
from hil.tasks.load import LoadedImageTarget, TipLoadSchedule, load_metrics


@dataclass(frozen=True)
class ImagePathParams:
    """A pixel path for the tracked feature, walked point by point (§6.3.3)."""

    path: str = ""
    """CSV of the path in pixels (columns ``u,v``), relative to the scenario's folder; a
    repeated last point (closed path) is dropped."""
    origin_px: tuple[float, float] = (200.0, 200.0)
    """Added to the file's points (px): the image centre, where the template starts (or
    elsewhere: ch4-load places its path off-centre)."""
    scale: float = 1.0
    """Multiplies the file's points before the origin is added."""
    step_s: float = 0.598
    """Time on each path point (s): 76 s / 127 points."""
    cycles: int = 3
    """How many times the path is walked."""
    start_s: float = 12.0
    """Lead-in on the first point (s): initialisation and reaching the path, not scored."""
    rate_hz: float = 20.0
    """How often the target is published (Hz): the controller's step rate."""
    feature_mm: tuple[float, float, float] = (0.0, 0.0, 120.0)
    """Scoring only: the tracked scene point in the base frame (mm): the centre-ray point of
    the first frame (robot straight, tip at 90 mm, liver plane at 120 mm)."""
    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0
    """Scoring only: pinhole model of the true tip camera (400 x 400, 90° diagonal)."""
    robot_mass_g: float = 0.0
    """> 0: score the error against the ``tip_mass`` schedule (`hil.tasks.load`), its rate in
    % of this mass per second (§4.3.3.4: the 20 g robot); 0: no load metrics."""
    load_rate_pct_s: float = 9.6
    """Load metrics: the slow-loading rate bound (%/s; thesis 9.6 %/s)."""
    load_bound_px: float = 12.0
    """Load metrics: the error bound (px) for ``load.recovery_s`` (thesis 12 px)."""

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("path: a CSV file of u,v pixels is required")
        for name in ("step_s", "rate_hz", "scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"start_s must be finite and >= 0, got {self.start_s}")
        if self.cycles < 1:
            raise ValueError(f"cycles must be >= 1, got {self.cycles}")
        for name in ("robot_mass_g", "load_rate_pct_s", "load_bound_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        self.camera()  # the scoring camera's own checks, at load rather than after the run

    def camera(self) -> ImageTargetParams:
        return ImageTargetParams(feature_mm=self.feature_mm, width_px=self.width_px,
                                 height_px=self.height_px, fov_diag_deg=self.fov_diag_deg)


def load_pixel_path(params: ImagePathParams, scenario_dir: str) -> FloatArray:
    """The path's points (n, 2) px, origin added, closing repeat dropped."""
    pts = paths.csv_path(Path(scenario_dir) / params.path, params.scale, (0.0, 0.0, 0.0),
                         plane="xy", unit="px", what="image path")[:, :2]
    if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    return pts + np.asarray(params.origin_px, dtype=float)


def path_index(params: ImagePathParams, n: int, t_s: float) -> tuple[int, int]:
    """(point index, cycle) at ``t_s``; cycle -1 in the lead-in, ``cycles`` after the end."""
    if t_s < params.start_s:
        return 0, -1
    k = int(math.floor((t_s - params.start_s) / params.step_s + 1e-9))
    cycle = k // n
    return (k % n, cycle) if cycle < params.cycles else (0, params.cycles)


class ImagePathNode(Node):
    """Publishes the current path point in pixels."""

    def __init__(self, name: str, params: ImagePathParams, points_px: FloatArray,
                 load: TipLoadSchedule | None = None) -> None:
        super().__init__(name)
        self.params, self.points, self.load = params, points_px, load
        self.declare_output("target", ImageTarget)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def _tick(self, ctx: Context) -> None:
        k, cycle = path_index(self.params, len(self.points), ctx.time_s)
        uv, t = frozen_array(self.points[k]), ctx.time_s
        if self.load is None:
            ctx.emit("target", ImageTarget(t_sample_s=t, pixel_uv=uv, index=k, cycle=cycle))
        else:
            ctx.emit("target", LoadedImageTarget(
                t_sample_s=t, pixel_uv=uv, index=k, cycle=cycle,
                tip_load_g=self.load.mass_g(t), load_rate_g_s=self.load.rate_g_s(t)))


def _error_stats(prefix: str, err: FloatArray, cycle: FloatArray,
                 cycles: int) -> dict[str, float]:
    """RMSE overall and per cycle (``<prefix>rmse_px_cycleN``, shown in the run's table),
    mean and max per cycle (``cycleN.<prefix>mean_px`` / ``max_px``, in the JSON)."""
    out: dict[str, float] = {}
    ok = np.isfinite(err)
    if np.any(ok):
        out[f"{prefix}rmse_px"] = float(np.sqrt(np.mean(err[ok] ** 2)))
    for c in range(cycles):
        e = err[(cycle == c) & ok]
        if len(e):
            out[f"{prefix}rmse_px_cycle{c + 1}"] = float(np.sqrt(np.mean(e**2)))
            out[f"cycle{c + 1}.{prefix}mean_px"] = float(np.mean(e))
            out[f"cycle{c + 1}.{prefix}max_px"] = float(np.max(e))
    return out


def dwell_ends(index: FloatArray, cycle: FloatArray) -> NDArray[np.bool_]:
    """Mask of the last control step on each path point (before the target moves on).

    The "settled" figures score only these: one sample per point, after the loop has moved
    towards it, as a path is scored when each point gets one control step (the thesis's
    §4.3.3.3 maximum, 11.5 px, is below the 15.7 px between its points, so its errors were
    not taken just after a jump). The plain figures score every control step.
    """
    if len(index) == 0:
        return np.zeros(0, dtype=bool)
    moved = (index[1:] != index[:-1]) | (cycle[1:] != cycle[:-1])
    return np.r_[moved, True]


class ImagePathTask(Task):
    """A pixel path for visual servoing; metric: true image position of the feature vs path."""

    Params: ClassVar[type] = ImagePathParams
    target_type: ClassVar[type[Message]] = ImageTarget

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        load = (TipLoadSchedule.from_disturbances(ctx.disturbances)
                if params.robot_mass_g > 0 else None)
        ctx.builder.add(ImagePathNode(name, params, load_pixel_path(params, ctx.scenario_dir),
                                      load))
        return {"target": f"{name}.target"}

    @classmethod
    def series(cls, table: Table, params: Any) -> TaskSeries | None:
        return pixel_series(table, params.camera().project)

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        cycle = table["target.cycle"]
        keep = (table["t_s"] >= spec.start_s) & (cycle >= 0) & (cycle < params.cycles)
        px = pixel_series(table, params.camera().project)
        seen, goal, err = px.actual[keep], px.goal[keep], px.error[keep]
        cam = params.camera()
        in_image = np.isfinite(err) & (seen[:, 0] >= 0) & (seen[:, 0] < cam.width_px) \
            & (seen[:, 1] >= 0) & (seen[:, 1] < cam.height_px)
        out = {"control_steps": float(np.count_nonzero(keep)),
               "feature_visible_fraction": float(np.mean(in_image)) if len(err) else 0.0}
        cyc = cycle[keep]
        settled = dwell_ends(table["target.index"][keep], cyc)
        out |= _error_stats("pixel_error_", err, cyc, params.cycles)
        out |= _error_stats("pixel_error_settled_", err[settled], cyc[settled], params.cycles)
        views = {"load.": err}  # the true error, and what the controller believed
        if "est.feedback.z_px[0]" in table:  # (relative motion: image centre + z)
            z = np.column_stack([table["est.feedback.z_px[0]"], table["est.feedback.z_px[1]"]])
            centre = np.array([cam.width_px, cam.height_px], dtype=float) / 2  # template start
            believed_err = np.linalg.norm(z[keep] + centre - goal, axis=1)
            views["measured_load."] = believed_err
            out |= _error_stats("measured_error_", believed_err, cyc, params.cycles)
            out |= _error_stats("measured_error_settled_", believed_err[settled], cyc[settled],
                                params.cycles)
        if params.robot_mass_g > 0 and "target.load_rate_g_s" in table:
            for prefix, e in views.items():
                figures = load_metrics(table["t_s"][keep], e, table["target.tip_load_g"][keep],
                                       table["target.load_rate_g_s"][keep], params.robot_mass_g,
                                       params.load_rate_pct_s, params.load_bound_px)
                out |= {prefix + k.removeprefix("load."): v for k, v in figures.items()}
        return out
