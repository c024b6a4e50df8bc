"""How the estimators' own messages are drawn (``continuum_hil.drawings`` entry point ``fusion``).

Pose estimates (`PoseEstimate`, `FusedPose`) are drawn by the core (``world/estimates/NAME``);
here the rest:

* `Motion2dEstimate` (template / FBG image motion): ``camera/template/NAME``, the tracked
  block as a box where it was found in the frame (``box_px``, from `template_motion`) with the
  last motion as an arrow from its centre (x5, px; from the image centre for a motion without
  a box, e.g. the FBG's), and ``metrics/motion/NAME/beta`` (coherence);
* `SlamStatus`: ``camera/features/NAME``, the tracked (inlier) features on the image at the
  recorder's video rate (cleared when not tracking); ``metrics/slam/NAME/inliers``, and a line
  in ``events`` on each change of the tracking state (loss of track, relocalisation);
* `ShapeEstimate`: ``world/estimates/NAME/shape``, the reconstructed backbone at the gratings.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from fusion.fbg_shape import ShapeEstimate
from fusion.template_motion import Motion2dEstimate
from fusion.vo.node import SlamStatus
from hil.dashboard.draw import Canvas, Drawings, Tap

TEMPLATE_COLOUR = (255, 80, 200)
FEATURE_COLOUR = (60, 255, 60)


def draw_motion(canvas: Canvas, tap: Tap, msg: Motion2dEstimate) -> None:
    entity = f"camera/template/{tap.component}"
    dz = np.nan_to_num(np.asarray(msg.dz_px, dtype=float))
    label = f"{tap.component} β={msg.beta:.3f}"
    box = getattr(msg, "box_px", None)
    if box is not None and np.all(np.isfinite(box)):
        u, v, w, h = (float(x) for x in box)
        centre = [u + w / 2.0, v + h / 2.0]
        canvas.rec.log(entity, rr.Boxes2D(mins=[[u, v]], sizes=[[w, h]], labels=[label],
                                          colors=[TEMPLATE_COLOUR], radii=-2.0),
                       rr.Arrows2D(origins=[centre], vectors=[dz * 5.0],
                                   colors=[TEMPLATE_COLOUR], radii=-2.0))
    else:
        shape = canvas.state.get("camera_shape", (480, 640))
        centre = [shape[1] / 2.0, shape[0] / 2.0]
        canvas.log(entity, rr.Arrows2D(origins=[centre], vectors=[dz * 5.0], labels=[label],
                                       colors=[TEMPLATE_COLOUR], radii=-2.0))
    if np.isfinite(msg.beta):
        canvas.scalar(f"metrics/motion/{tap.component}/beta", msg.beta)


def draw_slam_status(canvas: Canvas, tap: Tap, msg: SlamStatus) -> None:
    canvas.scalar(f"metrics/slam/{tap.component}/inliers", msg.inliers)
    features = getattr(msg, "features_px", None)
    entity = f"camera/features/{tap.component}"
    if canvas.due(entity, canvas.state.get("video_hz", 5.0)):
        if features is not None and len(features):
            canvas.log(entity, rr.Points2D(features, radii=-2.5, colors=[FEATURE_COLOUR]))
        else:
            canvas.log(entity, rr.Clear(recursive=False))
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
