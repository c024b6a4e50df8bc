"""Static geometry of the plants (``continuum_hil.drawings`` entry point ``physics``).

``world/scene/la_phantom``: the LA simulator wall of ``ep_catheter`` (a sphere around the PV
ostium, with the ostium left open) as a wireframe of parallels and meridians, drawn once.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr

from devices.physics import la_phantom
from hil.dashboard.draw import Canvas, Drawings


def draw_la_phantom(canvas: Canvas, name: str, params: Any) -> None:
    if not getattr(params, "phantom_enabled", False):
        return
    p = params.phantom
    opening = math.asin(min(1.0, p.ostium_radius_mm / p.radius_mm))
    polars = np.linspace(opening, math.pi, 12)
    azimuths = np.linspace(0.0, 2 * math.pi, 37)
    strips = [np.stack([la_phantom.wall_point_mm(p, po, az) for az in azimuths])
              for po in polars]
    strips += [np.stack([la_phantom.wall_point_mm(p, po, az) for po in polars])
               for az in azimuths[:-1:3]]
    canvas.scene_points.extend(strips)  # the 3D eye frames the wall too
    canvas.log("world/scene/la_phantom", rr.LineStrips3D(strips, colors=[(200, 120, 120)],
                                                         radii=0.1), static=True)


DRAWINGS = Drawings(statics={"ep_catheter": draw_la_phantom})
