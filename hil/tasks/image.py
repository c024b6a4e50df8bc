"""``image_targets``: pixels where a scene point must appear in the tip camera (§4.3.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hil.components import AssemblyContext
from hil.errors import ParamError
from hil.messages import Message, frozen_array
from hil.metrics import Table
from hil.node import Context, Node
from hil.scenario.model import MetricsSpec
from hil.tasks.base import FloatArray, Task, TaskSeries, pixel_series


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
        if not self.dwell_s > 0:
            raise ParamError("dwell_s", "a time > 0 s", self.dwell_s)
        if not self.rate_hz > 0:
            raise ParamError("rate_hz", "a rate > 0 Hz", self.rate_hz)
        if not 0 < self.fov_diag_deg < 180:
            raise ParamError("fov_diag_deg", "an angle in (0, 180) deg", self.fov_diag_deg)
        for name in ("width_px", "height_px"):
            if not getattr(self, name) > 0:
                raise ParamError(name, "a size > 0 px", getattr(self, name))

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
    def series(cls, table: Table, params: Any) -> TaskSeries | None:
        return pixel_series(table, params.project)

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        keep = table["t_s"] >= spec.start_s
        px = pixel_series(table, params.project)
        seen, err = px.actual[keep], px.error[keep]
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
