"""How FBG peaks are drawn in the dashboard (``continuum_hil.drawings`` entry point ``fbg``).

* ``fbg/wavelength_nm/{k}``: each grating's peak wavelength (nm), ``k`` = channel x gratings +
  grating, as in the trace;
* ``world/fiber/gratings``: the gratings on the true backbone, coloured by strain. The strain is
  the wavelength shift from the first scan, ``Δλ / (λ0 (1 - p_e))`` with the photo-elastic
  coefficient p_e = 0.22, averaged over the channels (cores) of each grating; gratings are drawn
  equally spaced along the backbone (a picture, not the as-built layout).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from devices.fbg.messages import FbgPeaks
from hil.dashboard.draw import Canvas, Drawings, Tap, qualified
from hil.messages import PlantState

PHOTO_ELASTIC = 0.22
STRAIN_FULL_SCALE = 2e-3
"""Strain drawn full red / full blue (2000 µε)."""


def _colours(strain: np.ndarray) -> np.ndarray:
    s = np.clip(np.nan_to_num(strain) / STRAIN_FULL_SCALE, -1.0, 1.0)
    red = np.where(s > 0, 255, 255 * (1 + s))
    blue = np.where(s < 0, 255, 255 * (1 - s))
    green = 255 * (1 - np.abs(s))
    return np.stack([red, green, blue], axis=1).astype(np.uint8)


def draw_peaks(canvas: Canvas, tap: Tap, msg: FbgPeaks) -> None:
    base = qualified("fbg", tap.component, "fbg")
    wl = np.asarray(msg.wavelength_nm, dtype=float)
    flat = wl.reshape(-1)
    for k, value in enumerate(flat):
        if np.isfinite(value):
            canvas.scalar(f"{base}/wavelength_nm/{k}", value)
    first = canvas.state.setdefault(f"fbg_first/{tap.prefix}", wl)
    if first.shape != wl.shape:
        return
    strain = np.nanmean((wl - first) / (first * (1 - PHOTO_ELASTIC)), axis=0) \
        if wl.ndim == 2 else (wl - first) / (first * (1 - PHOTO_ELASTIC))
    gt = canvas.latest.get("gt")
    if not isinstance(gt, PlantState) or gt.backbone_mm.ndim != 2 or len(gt.backbone_mm) < 2:
        return
    entity = qualified("world/fiber", tap.component, "fbg") + "/gratings"
    if not canvas.scene_due(entity):
        return
    bb = gt.backbone_mm
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(bb, axis=0), axis=1))])
    s = np.linspace(0, arc[-1], len(strain) + 2)[1:-1]
    pts = np.column_stack([np.interp(s, arc, bb[:, i]) for i in range(3)])
    canvas.log(entity, rr.Points3D(pts, radii=1.0, colors=_colours(strain)))


DRAWINGS = Drawings(messages={FbgPeaks: draw_peaks})
