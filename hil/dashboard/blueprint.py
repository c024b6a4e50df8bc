"""The blueprint sent with every recording: 3D world, tip camera, time series, event log.

The 3D eye is placed from the scene's extent (`scene_eye`): the robot from its base to its
length and the reference path, so the backbone, the path, the targets and the estimates (all
near the path) are in view from the start, whatever the scale of the scenario. Time series
show the whole run (not a window that follows the cursor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import rerun.blueprint as rrb

EYE_DIRECTION = np.array([1.0, -1.3, 1.1])
"""From the look target towards the eye (base frame, z up): front-right and above, so a path
in a horizontal plane is seen as an ellipse, not edge-on."""
EYE_FOV_DEG = 55.0
"""The viewer's vertical view angle (rerun's default eye, as measured on its screenshots)."""
EYE_FILL = 0.85
"""Share of the view's half-height (and of as much width) that the scene may fill."""


@dataclass(frozen=True)
class Eye:
    """An orbital 3D eye: where it is and what it looks at (mm, base frame, z up)."""

    position_mm: tuple[float, float, float]
    look_target_mm: tuple[float, float, float]


def eye_axes(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors (towards the eye, screen right, screen up) of an eye with +z up."""
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    right = np.cross([0.0, 0.0, 1.0], d)
    right /= np.linalg.norm(right)
    return d, right, np.cross(d, right)


def scene_eye(points_mm: np.ndarray) -> Eye | None:
    """The eye that frames every point of ``points_mm`` (n, 3), seen from `EYE_DIRECTION`: the
    nearest distance at which each point is within `EYE_FILL` of the half view angle,
    vertically and horizontally (the view is at least as wide as high), looking at the point
    that centres their projection on the screen; None without a finite point."""
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not len(pts):
        return None
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    d, right, up = eye_axes(EYE_DIRECTION)
    slope = EYE_FILL * math.tan(math.radians(EYE_FOV_DEG) / 2)
    # depth of a point = D - q.d; it fits when |q.up| <= slope * depth (and the same for right)
    distance = 20.0
    for _ in range(3):  # fit, then centre the projected extent on the screen and fit again
        q = pts - centre
        distance = max(float(np.max(q @ d + np.maximum(np.abs(q @ up), np.abs(q @ right))
                                    / slope)), 20.0)
        depth = distance - q @ d
        for axis in (right, up):
            seen = (q @ axis) / depth
            centre = centre + 0.5 * (seen.min() + seen.max()) * distance * axis
    position = centre + distance * d
    return Eye(tuple(float(v) for v in position), tuple(float(v) for v in centre))


WHOLE_RUN = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))
"""The x axis of every time series: the whole recording, however long it has grown."""


def _series(origin: str, name: str, contents: list[str] | None = None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name, contents=contents or ["$origin/**"],
                              axis_x=WHOLE_RUN, plot_legend=rrb.PlotLegend("LeftTop"))


def blueprint(eye: Eye | None = None, camera: bool = True,
              estimates: bool = True) -> rrb.Blueprint:
    """Layout of the dashboard (views by entity path, see the README).

    ``camera``: the scenario has a tip camera (else no camera view); ``estimates``: it has
    estimators (their error against truth is shown beside the tracking error).
    """
    controls = None if eye is None else rrb.EyeControls3D(
        position=eye.position_mm, look_target=eye.look_target_mm, eye_up=[0.0, 0.0, 1.0])
    world = rrb.Spatial3DView(origin="world", contents=["world/**"], eye_controls=controls,
                              name="robot (grey), reference (blue), targets (red), estimates")
    tracking = _series("metrics", "tracking error, path deviation (mm)",
                       ["metrics/tracking_error_mm", "metrics/path_deviation_mm"])
    errors = _series("metrics/estimate_error_mm", "estimate error vs truth (mm)")
    others = [_series("fbg", "FBG peak wavelength (nm)"),
              _series("metrics/actuator", "actuators: command vs position"),
              _series("metrics", "all metrics")]
    events = rrb.TextLogView(origin="events", name="events")
    if estimates:
        plots: list[rrb.Container | rrb.View] = [errors, rrb.Tabs(tracking, *others)]
    else:
        plots = [rrb.Tabs(tracking, *others)]
    right: list[rrb.Container | rrb.View] = list(plots)
    if camera:
        right.insert(0, rrb.Spatial2DView(origin="camera", name="tip camera: template box, "
                                          "SLAM features"))
    shares = [4] + [3] * (len(right) - 1) if camera else [1] * len(right)
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(world, events, row_shares=[5, 1]),
                       rrb.Vertical(*right, row_shares=shares),
                       column_shares=[5, 4]),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
