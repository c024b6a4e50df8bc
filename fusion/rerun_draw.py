"""How the estimators' own messages are drawn (``continuum_hil.drawings`` entry point ``fusion``).

Pose estimates (`PoseEstimate`, `FusedPose`) are drawn by the core (``world/estimates/NAME``);
here the rest:

* `Motion2dEstimate` (template / FBG image motion): ``camera/template``, the last motion as an
  arrow from the image centre (px), and ``metrics/motion/NAME/beta`` (coherence);
* `SlamStatus`: ``metrics/slam/NAME/inliers`` and a line in ``events`` on each change of the
  tracking state (loss of track, relocalisation);
* `ShapeEstimate`: ``world/estimates/NAME/shape``, the reconstructed backbone at the gratings.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from fusion.fbg_shape import ShapeEstimate
from fusion.template_motion import Motion2dEstimate
from fusion.vo.node import SlamStatus
from hil.dashboard.draw import Canvas, Drawings, Tap


def draw_motion(canvas: Canvas, tap: Tap, msg: Motion2dEstimate) -> None:
    shape = canvas.state.get("camera_shape", (480, 640))
    centre = [shape[1] / 2.0, shape[0] / 2.0]
    dz = np.nan_to_num(np.asarray(msg.dz_px, dtype=float))
    canvas.log(f"camera/template/{tap.component}", rr.Arrows2D(
        origins=[centre], vectors=[dz * 5.0], labels=[f"{tap.component} β={msg.beta:.2f}"]))
    if np.isfinite(msg.beta):
        canvas.scalar(f"metrics/motion/{tap.component}/beta", msg.beta)


def draw_slam_status(canvas: Canvas, tap: Tap, msg: SlamStatus) -> None:
    canvas.scalar(f"metrics/slam/{tap.component}/inliers", msg.inliers)
    key = f"slam_state/{tap.prefix}"
    if canvas.state.get(key) != msg.state:
        canvas.state[key] = msg.state
        level = "WARN" if msg.state_code == 2 else "INFO"
        kind = "lost_track" if msg.state_code == 2 else "tracking"
        canvas.log("events", rr.TextLog(f"[{kind}] {tap.component}: {msg.state} "
                                        f"({msg.inliers} inliers)", level=level))


def draw_shape(canvas: Canvas, tap: Tap, msg: ShapeEstimate) -> None:
    pts = np.asarray(msg.backbone_mm, dtype=float)
    if pts.ndim == 2 and len(pts) > 1 and np.all(np.isfinite(pts)):
        canvas.log(f"world/estimates/{tap.component}/shape",
                   rr.LineStrips3D([pts], colors=[(44, 160, 44)]))


DRAWINGS = Drawings(messages={Motion2dEstimate: draw_motion, SlamStatus: draw_slam_status,
                              ShapeEstimate: draw_shape},
                    max_rate_hz={SlamStatus: 0.0})
